import sys

from nlpplan.app.cli import main

sys.exit(main())
