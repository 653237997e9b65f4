"""The benchmark behind ``nlpplan bench``: every solver side by side, in one process.

What is timed (rows of ``bench.json``, see ``ROW_KEYS``):

- every nlpplan solver (``SOLVER_METHODS``: IPOPT exact / Gauss-Newton / L-BFGS, LM
  Gauss-Newton and exact, SQP Gauss-Newton, trust-region exact), each on the compiled
  problem (CasADi's generated code: ``solver.kernels`` off, the point kernels have their
  own table) and on CasADi's virtual machine;
- ``paper-lm``: the paper's finite-difference LM with the section 6.1 bookkeeping;
- ``scipy-lsq``: ``scipy.optimize.least_squares`` with its defaults (trust-region
  reflective, its own 2-point finite differences) on the problem's residual (compiled),
  unconstrained; capped in time (``capped``);
- ``eval-cost/...`` and ``eval-cost+jac/...``: one evaluation alone, per implementation
  (compiled, virtual machine, the paper's numpy, scipy-style forward differences).

Scenes (``scene_config``): the paper's Figure 2 pass-by, seeded, with N points in the cloud
and M cameras on the path, and a history of ``HISTORY`` images taken along the approach (a
video-rate history, as in a SLAM system, instead of the paper's two images). ``cold_s`` is
the wall time of ``Solver.solve`` from the straight path; ``warm_s`` the wall time of the
re-solve after *one more noisy image taken at the current camera* (``one_more_image``: the
structure re-estimated by bundle adjustment over all images, the prior rebuilt at the new
estimate, the interest point moved to its centroid), started from the cold solution with its
warm data (multipliers, damping, last Hessian): the receding-horizon case between two
frames. Both exclude building the scene and computing the ellipsoid bound (one cost
evaluation). Timings are medians over repetitions, interleaved between the methods so that
other load on the machine affects them alike; a method whose runs at one grid point exceed
``rep_budget_s`` is not repeated further (``reps`` says how often it ran).
``peak_rss_mb`` is the process's peak resident memory during that method's runs (reset
through ``/proc/self/clear_refs`` before each run where Linux allows it, else the process's
peak so far), so it includes everything the process holds (CasADi, the other methods'
problems of that grid point).

``summary`` checks the first round's acceptance targets (``acceptance``) and ``colmap`` plans
on a real reconstruction (lund_door) at full size and with ``cost.subset``. Measured
numbers and how to reproduce them: benchmarks/README.md.

Modules: ``grid`` (methods, grid options, the scene of a grid point), ``timing``
(clocks, memory, machine, the scipy baseline), ``runner`` (one grid point; the real scene),
``report`` (acceptance, ``bench.md``, ``scaling.png``), ``run`` (``run_bench``).
"""

from __future__ import annotations

from nlpplan.app.bench.grid import (
    FULL,
    HISTORY,
    QUICK,
    ROW_KEYS,
    SOLVER_METHODS,
    SUBSETS,
    Method,
    methods,
    one_more_image,
    scene_config,
)
from nlpplan.app.bench.report import acceptance, exponent, markdown, plot
from nlpplan.app.bench.run import default_colmap, run_bench
from nlpplan.app.bench.runner import Runner, colmap_rows
from nlpplan.app.bench.timing import machine_info, scipy_solve

__all__ = ["FULL", "HISTORY", "QUICK", "ROW_KEYS", "SOLVER_METHODS", "SUBSETS", "Method",
           "Runner", "acceptance", "colmap_rows", "default_colmap", "exponent", "machine_info",
           "markdown", "methods", "one_more_image", "plot", "run_bench", "scene_config",
           "scipy_solve"]
