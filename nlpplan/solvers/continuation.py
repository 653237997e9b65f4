"""The sharpness continuation's schedule, shared by the Python planner
(``planner.refine.sharpen``) and the embedded C export (``codegen.export`` compiles these
constants into ``nlpplan_planner.c``, which applies the same rule).

Stage 0 is the solve at the configured sharpness; while a stage's ``stage_gap`` exceeds
``gap_tol`` (and fewer than ``CONTINUATION_STAGES`` re-solves ran), the next stage solves
from its plan, cold multipliers, at ``CONTINUATION_FACTOR`` times its sharpness. Among
the stages within ``gap_tol`` the first of least hard cost is kept, else the last.
"""

from __future__ import annotations

# At most this many warm re-solves, each this many times sharper than the one before.
CONTINUATION_STAGES = 4
CONTINUATION_FACTOR = 4.0


def stage_gap(smooth: float, hard: float) -> float:
    """Relative smooth-vs-hard cost gap ``|smooth - hard| / hard`` [-] of one stage's plan
    (``smooth`` at the stage's sharpness, ``hard`` under the hard visibility test)."""
    return abs(float(smooth) - float(hard)) / float(hard)
