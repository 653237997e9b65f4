"""Wall split of whole plans by phase: where a plan's time goes around the solve.

Accumulating wall-clock timers around the planner's steps (``Planner.bounds``, the LM loop,
``Solver.result``'s final cost evaluation, the continuation's smooth-vs-hard gap, the
never-worse guard) and the point kernels' evaluations (``codegen.kernels.problem._Core``:
cost, gradient, Hessian, hard, constraints; inside the phases above, so the rows overlap);
mean per plan over the repetitions after one untimed plan.

- ``bench``: the bench scene at N = 1000, M = 12 (lm, exact Hessian, the kernels): the cold
  plan after one more image (from the straight path), the warm plan from the previous plan
  as a session made it before (``w0`` only) and with the previous result as ``warm``;
- ``fov`` / ``learned``: one plan of ``configs/lund_door.yaml`` (11,384 points).

Run from the repository root: ``PYTHONPATH=. python benchmarks/plan_split.py
bench|fov|learned``; works on older checkouts too (it patches only names they have);
recorded in benchmarks/kernel_planner.md.
"""

from __future__ import annotations

import collections
import sys
import time

import numpy as np

import nlpplan.planner.planner as pp
import nlpplan.planner.refine as rf
import nlpplan.solvers.base as sb
import nlpplan.solvers.lm as lm
from nlpplan.app.options import planner_options
from nlpplan.app.scene import build_scene
from nlpplan.codegen.kernels import problem as kp
from nlpplan.planner import Planner
from nlpplan.scenes.scene import interest_point

ACC: dict[str, float] = collections.defaultdict(float)


def timed(owner, name: str, key: str) -> None:
    f = getattr(owner, name)

    def g(*a, **k):
        t0 = time.perf_counter()
        try:
            return f(*a, **k)
        finally:
            ACC[key] += time.perf_counter() - t0

    setattr(owner, name, g)


def instrument() -> None:
    timed(pp.Planner, "bounds", "bound")
    timed(pp, "never_worse", "guard")
    timed(rf, "smooth_hard_gap", "continuation gap")
    timed(lm, "levenberg_marquardt", "LM loop")
    timed(sb.Solver, "result", "result (final cost)")
    for n in ("cost", "gradient", "hessian", "evaluate_hard", "constraints"):
        timed(kp._Core, n, "kernel " + n)


def report(tag: str, plan, reps: int) -> None:
    plan()
    ACC.clear()
    ts = []
    for _ in range(reps):
        t0 = time.perf_counter()
        plan()
        ts.append(time.perf_counter() - t0)
    total = sum(ts)
    print(f"--- {tag}: mean {1e3 * total / reps:.2f} ms per plan (min {1e3 * min(ts):.2f})")
    for k in sorted(ACC, key=lambda k: -ACC[k]):
        print(f"  {k}: {1e3 * ACC[k] / reps:.2f} ms ({100 * ACC[k] / total:.0f} %)")


def bench() -> None:
    from nlpplan.app.bench.grid import one_more_image, scene_config

    cfg = scene_config(1000, 12, 0, 60.0).with_overrides(
        {"solver.name": "lm", "solver.hessian": "exact", "solver.kernels": True})
    scene = build_scene(cfg)
    K = 10
    goal, start = np.asarray(cfg.path.goal, float), scene.history[-1]
    X1, prior1 = one_more_image(cfg, scene, 0)
    pl = Planner(planner_options(cfg), scene.n_points)
    pl.problem_and_solver(K)
    data = pl.data(scene.points, scene.prior, start, goal,
                   interest_point("centroid", scene.points))
    warm = pl.data(X1, prior1, start, goal, interest_point("centroid", X1))
    prev = pl.plan(data, n_free=K)
    report("N=1000 M=12 cold plan", lambda: pl.plan(warm, n_free=K), 30)
    report("N=1000 M=12 warm plan (w0: the previous plan)",
           lambda: pl.plan(warm, prev.w.copy(), n_free=K), 30)
    report("N=1000 M=12 warm plan (w0 and the previous result)",
           lambda: pl.plan(warm, prev.w.copy(), n_free=K, warm=prev), 30)


def lund_door(model: str) -> None:
    from nlpplan.app.config import load_config

    cfg = load_config("configs/lund_door.yaml", ["output.figures=false",
                                                 f"visibility.model={model}"])
    scene = build_scene(cfg)
    pl = Planner(planner_options(cfg), scene.n_points)
    pl.problem_and_solver()
    data = pl.data(scene.points, scene.prior, scene.history[-1], cfg.path.goal,
                   interest_point(cfg.path.interest, scene.points),
                   start_rotation=scene.history_rotations[-1], **scene.visibility_data())
    report(f"lund_door {model} plan", lambda: pl.plan(data), 3)


if __name__ == "__main__":
    instrument()
    if sys.argv[1] == "bench":
        bench()
    else:
        lund_door(sys.argv[1])
