"""Speed of the learned visibility model against the field-of-view model in the planner, at
N = 1000 points, K = 10 waypoints (``benchmarks/learned_speed.md``).

The points, prior and fitted parameters are 1000 points of the crane_mast map (seeded
choice) with its start camera and a goal 5 units away; both problems are compiled (the
default wherever a C compiler is found) and timed side by side in one run, interleaved:
the Functions a solver calls (cost, gradient, residual Jacobian, Gauss-Newton Hessian) at
the straight path, and whole plans (solver lm, Gauss-Newton, no continuation, from the
straight path; and per iteration, as the two problems take different iteration counts),
fov first in odd repetitions, learned first in even ones. Min and median of the
repetitions; absolute times are inflated by the shared machine, the ratios are the result.

    python benchmarks/learned_speed.py [REPS]
"""

from __future__ import annotations

import dataclasses
import sys
import time
from pathlib import Path

import casadi as ca
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from nlpplan.app.config import load_config  # noqa: E402
from nlpplan.app.options import planner_options  # noqa: E402
from nlpplan.app.scene import build_scene  # noqa: E402
from nlpplan.planner import Planner  # noqa: E402

N, K = 1000, 10
FUNCTIONS = ("cost", "gradient", "residual_jac", "gn_hessian")


def setup():
    cfg = load_config(ROOT / "configs/crane_mast.yaml", [
        "visibility.model=learned", "path.waypoints=10", "solver.hessian=gauss-newton",
        "solver.compiled=true", "visibility.continuation=false", "solver.max_iter=100",
        "path.goal=[-10.0, 0.0, 1.1]"])
    scene = build_scene(cfg)
    idx = np.sort(np.random.default_rng(0).choice(scene.n_points, N, replace=False))
    fit = scene.visibility
    fit = dataclasses.replace(fit, params=fit.params[idx])
    scene = dataclasses.replace(scene, points=scene.points[idx], prior=scene.prior[idx],
                                visibility=fit)
    out = {}
    for model in ("fov", "learned"):
        t0 = time.perf_counter()
        planner = Planner(planner_options(cfg, model), N)
        data = planner.data(scene.points, scene.prior, scene.history[-1],
                            np.asarray(cfg.path.goal, float), scene.points.mean(axis=0),
                            start_rotation=scene.history_rotations[-1],
                            **scene.visibility_data())
        problem, _ = planner.problem_and_solver()
        build = time.perf_counter() - t0
        out[model] = (planner, data, problem, build)
    return out


def main(reps: int) -> None:
    runs = setup()
    what = (*FUNCTIONS, "plan", "plan per iteration")
    times = {m: {f: [] for f in what} for m in runs}
    iters = {}
    for m, (_planner, _data, problem, build) in runs.items():
        print(f"{m}: problem ready in {build:.1f} s (compiled: {problem.compiled})", flush=True)
    for rep in range(reps):
        order = list(runs.items()) if rep % 2 == 0 else list(runs.items())[::-1]
        for m, (planner, data, problem, _) in order:
            w0 = problem.straight_waypoints(data.start, data.goal)
            x, p = ca.DM(problem.initial_variables(w0, data)), ca.DM(problem.pack(data))
            for f in FUNCTIONS:
                fn = problem.function(f)
                t0 = time.perf_counter()
                for _ in range(10):
                    fn(x, p)
                times[m][f].append((time.perf_counter() - t0) / 10)
            t0 = time.perf_counter()
            sol = planner.plan(data, w0)
            times[m]["plan"].append(time.perf_counter() - t0)
            times[m]["plan per iteration"].append(times[m]["plan"][-1] / max(sol.iterations, 1))
            iters[m] = (sol.iterations, sol.status.value, planner.evaluate(sol.w, data)["cost"])
    print(f"N = {N}, K = {K}, {reps} repetitions (interleaved); times [ms]")
    print("| what | fov min | fov median | learned min | learned median | ratio min | "
          "ratio median |\n|---|---|---|---|---|---|---|")
    for f in what:
        a, b = np.array(times["fov"][f]) * 1e3, np.array(times["learned"][f]) * 1e3
        print(f"| {f} | {a.min():.3f} | {np.median(a):.3f} | {b.min():.3f} | "
              f"{np.median(b):.3f} | {b.min() / a.min():.3f} | "
              f"{np.median(b) / np.median(a):.3f} |")
    for m, (it, status, cost) in iters.items():
        print(f"{m}: plan {status} in {it} iterations, hard C {cost:.6g}")


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 7)
