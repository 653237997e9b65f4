import sys
from pathlib import Path

# The independent numpy reference lives beside the tests.
sys.path.insert(0, str(Path(__file__).parent))
