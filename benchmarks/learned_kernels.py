"""The point kernels with the learned visibility model, side by side in one run.

Scene: the shipped crane mast map (``configs/crane_mast.yaml``: COLMAP, the points' fitted
detection parameters), planned on its 1000 most uncertain points (``cost.subset=1000``)
with M = 12 cameras (``path.waypoints=10``: K = 10 free waypoints, F = 11 future cameras).

1. Evaluations at a perturbed straight path: cost + gradient and the exact Hessian of the
   field-of-view kernels, the learned kernels and CasADi's generated code of the learned
   problem (``BufferedFunction``), interleaved (``app.bench.kernels._interleaved``: CPU
   time of the calling thread per call; min and median over the repetitions).
2. One whole plan (``Planner.plan``: bound, solve, continuation, guard; lm with the exact
   Hessian, the config's solver) with the learned model on the kernels and on CasADi's
   code, interleaved rep by rep after both are built (build times apart); the hard cost of
   both plans and their largest waypoint difference.

Run from the repository root: ``PYTHONPATH=. python benchmarks/learned_kernels.py [reps]``;
recorded in benchmarks/learned_kernels.md.
"""

from __future__ import annotations

import statistics
import sys
import time

import numpy as np

from nlpplan.app.bench.kernels import _dense, _interleaved
from nlpplan.app.config import load_config
from nlpplan.app.options import planner_options
from nlpplan.app.scene import build_scene
from nlpplan.planner import Planner
from nlpplan.problem import BufferedFunction
from nlpplan.scenes.scene import interest_point

OVERRIDES = ["output.figures=false", "cost.subset=1000", "path.waypoints=10"]


def stats(ts) -> str:
    return f"min {min(ts) * 1e3:.3f} ms, median {statistics.median(ts) * 1e3:.3f} ms"


def planners(cfg, scene):
    """``{tag: (planner, problem, data)}`` for fov / learned on kernels and learned on
    CasADi's code (built here; the build times printed)."""
    out = {}
    for tag, model, kernels in (("fov-kernels", "fov", True),
                                ("learned-kernels", "learned", True),
                                ("learned-casadi", "learned", False)):
        c = cfg.with_overrides({"visibility.model": model, "solver.kernels": kernels})
        t0 = time.perf_counter()
        pl = Planner(planner_options(c), scene.n_points)
        problem, _ = pl.problem_and_solver()
        print(f"{tag}: built in {time.perf_counter() - t0:.1f} s (compile "
              f"{problem.compile_time_s:.1f} s)", flush=True)
        data = pl.data(scene.points, scene.prior, scene.history[-1], c.path.goal,
                       interest_point(c.path.interest, scene.points),
                       start_rotation=scene.history_rotations[-1], **scene.visibility_data())
        out[tag] = (pl, problem, data)
    return out


def evaluations(built, reps: int) -> None:
    for name, label in (("gradient", "cost + gradient"), ("hessian", "exact Hessian")):
        calls, values = [], {}
        for tag, (pl, problem, data) in built.items():
            sub = pl.planning_data(data)
            fn = problem.function(name)
            # CasADi's code as nlpplan bench times it (sparse outputs too)
            f = problem.buffered(name) if tag.endswith("kernels") else BufferedFunction(fn)
            f.p[:] = problem.pack(sub)
            w = problem.straight_waypoints(sub.start, sub.goal)
            w = w + 0.05 * np.random.default_rng(0).normal(size=w.size)
            values[tag] = [np.array(o) if tag.endswith("kernels") else
                           _dense(o, fn.sparsity_out(i)) for i, o in enumerate(f(w))]
            calls.append(lambda f=f, w=w: f(w))
        a, b = values["learned-kernels"], values["learned-casadi"]
        diff = max(float(np.max(np.abs(x - y)) / np.max(np.abs(y))) for x, y in zip(a, b,
                                                                                   strict=True))
        cpu, _ = _interleaved(calls, reps)
        times = dict(zip(built, cpu, strict=True))
        for tag, ts in times.items():
            print(f"{label} {tag}: {stats(ts)}")
        for x, y in (("learned-kernels", "fov-kernels"), ("learned-casadi", "learned-kernels")):
            r = [p / q for p, q in zip(times[x], times[y], strict=True)]
            print(f"  {label} {x} / {y}: min {min(r):.2f}, median {statistics.median(r):.2f}")
        print(f"  {label} learned kernels vs CasADi's code: max rel. diff {diff:.1e}",
              flush=True)


def plans(built, reps: int) -> None:
    tags = ("learned-kernels", "learned-casadi")
    times = {tag: [] for tag in tags}
    sols = {}
    for _ in range(reps):
        for tag in tags:
            pl, _, data = built[tag]
            t0 = time.perf_counter()
            sols[tag] = pl.plan(data)
            times[tag].append(time.perf_counter() - t0)
    for tag in tags:
        pl, _, data = built[tag]
        s = sols[tag]
        print(f"plan {tag}: min {min(times[tag]):.3f} s, median "
              f"{statistics.median(times[tag]):.3f} s; {s.iterations} iterations, status "
              f"{s.status.value}, hard C {pl.report(s.w, data).cost:.12e}")
    r = [c / k for c, k in zip(times["learned-casadi"], times["learned-kernels"], strict=True)]
    dw = np.max(np.abs(sols["learned-kernels"].w - sols["learned-casadi"].w))
    print(f"plan casadi / kernels per rep: min {min(r):.2f}, median {statistics.median(r):.2f};"
          f" max |dw| {dw:.2e}", flush=True)


if __name__ == "__main__":
    reps = int(sys.argv[1]) if len(sys.argv) > 1 else 3
    cfg = load_config("configs/crane_mast.yaml", OVERRIDES)
    built = planners(cfg, build_scene(cfg))
    evaluations(built, max(5, 3 * reps))
    plans(built, reps)
