import atexit
import os
import shutil
import sys
import tempfile
from pathlib import Path

# The independent numpy reference lives beside the tests.
sys.path.insert(0, str(Path(__file__).parent))
# and the tests of every part (tests/<part>/): some share their scenes and helpers
for _part in sorted(p for p in Path(__file__).parent.iterdir() if p.is_dir()
                    and not p.name.startswith(("_", "."))):
    sys.path.insert(0, str(_part))

# Compiled code goes to a cache of this test session, not the user's (~/.cache/nlpplan),
# unless NLPPLAN_CACHE says where: tests then also prove the cold compile path. Under
# pytest-xdist the controller sets it before it starts the workers, so they share one cache
# (its lock files let one compile what both ask for) and it is removed once, at the end.
if "NLPPLAN_CACHE" not in os.environ:
    os.environ["NLPPLAN_CACHE"] = tempfile.mkdtemp(prefix="nlpplan-test-cache-")
    atexit.register(shutil.rmtree, os.environ["NLPPLAN_CACHE"], True)

try:  # no per-example time limit: a loaded machine or a parallel run is no failure
    from hypothesis import settings

    settings.register_profile("nlpplan", deadline=None)
    settings.load_profile("nlpplan")
except ImportError:
    pass
