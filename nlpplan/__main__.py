import signal
import sys


def _stopped_early(signum, frame):
    # SIGTERM before the CLI installs its handlers (during the imports): nothing is written yet
    raise SystemExit(128 + signum)


signal.signal(signal.SIGTERM, _stopped_early)
try:
    from nlpplan.app.cli import main
except KeyboardInterrupt:
    print("nlpplan: interrupted (SIGINT); no output written", file=sys.stderr)
    sys.exit(130)

sys.exit(main())
