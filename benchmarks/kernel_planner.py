"""The planner on the point kernels against CasADi's generated code, side by side in one run.

1. The shipped 11,383-point map (``configs/lund_door.yaml``: lm, exact Hessian, K = 4):
   one whole plan (``Planner.plan``: bound, solve, continuation, guard) per backend,
   interleaved, after both are built (build and compile times reported apart); the hard
   cost of both plans and their largest waypoint difference.
2. The bench scene at N = 1000, M = 12 (``app.bench.grid.scene_config``): the cold solve
   (from the straight path, ``solver.solve`` as ``nlpplan bench`` times it) of lm-exact on
   the kernels, on CasADi's code and of paper-lm (the paper's LM in numpy); the warm
   re-solve after one more image on the kernels and on CasADi's code.

3. Warm re-plans on the kernels at N = 1000, M = 12 (``Planner.plan``: bound, solve,
   continuation, guard), each against the cold plan of the same data (from the straight
   path): after one more image (the same start, the previous plan's waypoints) and with the
   start moved to the previous plan's first waypoint (same map, same K, the previous path
   resampled: ``loop.step.warm_positions``), each as a session plans today (``w0`` only)
   and with the previous ``SolveResult`` as ``warm`` too (LM's damping and last Hessian).
4. The same three on the shipped map (the config's learned model), the start moved to the
   first plan's first waypoint.
5. ``reuse`` (not in the default parts): one plan of the shipped map per LM
   ``hessian_reuse`` factor (0.1, the default; 0.3; 1.0), fov and learned, interleaved.

Run from the repository root: ``PYTHONPATH=. python benchmarks/kernel_planner.py [reps]
[parts]`` (parts: a subset of ``bench,warm,lund,lundwarm``, default all); recorded in
benchmarks/kernel_planner.md.
"""

from __future__ import annotations

import statistics
import sys
import time

import numpy as np

from nlpplan.app.bench.grid import one_more_image, scene_config
from nlpplan.app.config import load_config
from nlpplan.app.options import planner_options, solver_options
from nlpplan.app.scene import build_scene
from nlpplan.loop.step import Previous, warm_positions
from nlpplan.planner import Planner
from nlpplan.scenes.scene import interest_point
from nlpplan.solvers.paper_lm import PaperLMSolver


def stats(ts) -> str:
    return f"min {min(ts):.4f} s, median {statistics.median(ts):.4f} s"


def lund_door(reps: int) -> None:
    cfg = load_config("configs/lund_door.yaml", ["output.figures=false"])
    scene = build_scene(cfg)
    planners, data = {}, None
    for tag, kernels in (("kernels", True), ("casadi", False)):
        t0 = time.perf_counter()
        pl = Planner(planner_options(cfg.with_overrides({"solver.kernels": kernels})),
                     scene.n_points)
        problem, _ = pl.problem_and_solver()
        print(f"lund_door {tag}: built in {time.perf_counter() - t0:.2f} s (compile "
              f"{problem.compile_time_s:.2f} s)", flush=True)
        planners[tag] = pl
        data = pl.data(scene.points, scene.prior, scene.history[-1], cfg.path.goal,
                       interest_point(cfg.path.interest, scene.points),
                       start_rotation=scene.history_rotations[-1])
    times = {tag: [] for tag in planners}
    sols = {}
    for _ in range(reps):
        for tag, pl in planners.items():
            t0 = time.perf_counter()
            sols[tag] = pl.plan(data)
            times[tag].append(time.perf_counter() - t0)
    hard = {tag: planners[tag].report(sols[tag].w, data).cost for tag in planners}
    for tag in planners:
        s = sols[tag]
        print(f"lund_door plan {tag}: {stats(times[tag])}; {s.iterations} iterations, "
              f"status {s.status.value}, hard C {hard[tag]:.12e}")
    r = [c / k for c, k in zip(times["casadi"], times["kernels"], strict=True)]
    print(f"lund_door casadi / kernels per rep: min {min(r):.2f}, median "
          f"{statistics.median(r):.2f}; max |dw| "
          f"{np.max(np.abs(sols['kernels'].w - sols['casadi'].w)):.2e}", flush=True)


def bench_scene(reps: int, N: int = 1000, M: int = 12) -> None:
    cfg = scene_config(N, M, 0, 60.0)
    scene = build_scene(cfg)
    K = M - 2
    goal, start = np.asarray(cfg.path.goal, float), scene.history[-1]
    X1, prior1 = one_more_image(cfg, scene, 0)
    runs = {}
    for tag, kernels in (("kernels", True), ("casadi", False)):
        c = cfg.with_overrides({"solver.name": "lm", "solver.hessian": "exact",
                                "solver.kernels": kernels})
        pl = Planner(planner_options(c), scene.n_points)
        problem, solver = pl.problem_and_solver(K)
        data = pl.data(scene.points, scene.prior, start, goal,
                       interest_point("centroid", scene.points))
        warm = pl.data(X1, prior1, start, goal, interest_point("centroid", X1))
        runs[tag] = (pl, problem, solver, data, warm, pl.bounds(data, K)["L"],
                     pl.bounds(warm, K)["L"])
    base_cfg = cfg.with_overrides({"solver.name": "paper-lm", "solver.hessian": None,
                                   "solver.compiled": False})
    base_pl = Planner(planner_options(base_cfg), scene.n_points)
    base, _ = base_pl.problem_and_solver(K)
    plm = PaperLMSolver(base, solver_options(base_cfg))
    times = {"kernels": [], "casadi": [], "paper-lm": [], "kernels-warm": [],
             "casadi-warm": []}
    out = {}
    for _ in range(reps):
        for tag, (_, _, solver, data, warm, L, Lw) in runs.items():
            t0 = time.perf_counter()
            cold = solver.solve(data, None, L)
            times[tag].append(time.perf_counter() - t0)
            t0 = time.perf_counter()
            hot = solver.solve(warm, cold.w, Lw, warm=cold)
            times[f"{tag}-warm"].append(time.perf_counter() - t0)
            out[tag], out[f"{tag}-warm"] = cold, hot
        data, L = runs["kernels"][3], runs["kernels"][5]
        t0 = time.perf_counter()
        out["paper-lm"] = plm.solve(data, None, L)
        times["paper-lm"].append(time.perf_counter() - t0)
    for tag, ts in times.items():
        s = out[tag]
        print(f"N={N} M={M} {tag}: {stats(ts)}; {s.iterations} iterations, smooth C "
              f"{s.cost:.10e}")
    for a, b in (("paper-lm", "kernels"), ("paper-lm", "casadi"), ("casadi", "kernels"),
                 ("kernels", "kernels-warm"), ("casadi-warm", "kernels-warm")):
        r = [x / y for x, y in zip(times[a], times[b], strict=True)]
        print(f"  {a} / {b}: min {min(r):.1f}, median {statistics.median(r):.1f}")


def _ratios(times, a, b) -> str:
    r = [x / y for x, y in zip(times[a], times[b], strict=True)]
    return f"{a} / {b}: min {min(r):.2f}, median {statistics.median(r):.2f}"


def warm_plans(reps: int, N: int = 1000, M: int = 12) -> None:
    cfg = scene_config(N, M, 0, 60.0).with_overrides({"solver.name": "lm",
                                                      "solver.hessian": "exact",
                                                      "solver.kernels": True})
    scene = build_scene(cfg)
    K = M - 2
    goal, start = np.asarray(cfg.path.goal, float), scene.history[-1]
    pl = Planner(planner_options(cfg), scene.n_points)
    pl.problem_and_solver(K)
    first = pl.data(scene.points, scene.prior, start, goal,
                    interest_point("centroid", scene.points))
    prev = pl.plan(first, n_free=K)
    X1, prior1 = one_more_image(cfg, scene, 0)
    moved = prev.path[1]
    changes = {
        "one more image": (pl.data(X1, prior1, start, goal, interest_point("centroid", X1)),
                           start),
        "start moved a step": (pl.data(scene.points, scene.prior, moved, goal,
                                       interest_point("centroid", scene.points)), moved)}
    for change, (data, current) in changes.items():
        w0 = warm_positions(Previous(prev.path, None, K, goal), current, goal, K)
        runs = {"cold": lambda d=data: pl.plan(d, n_free=K),
                "warm": lambda d=data, w=w0: pl.plan(d, w.copy(), n_free=K),
                "warm+result": lambda d=data, w=w0: pl.plan(d, w.copy(), n_free=K, warm=prev)}
        times, out = {tag: [] for tag in runs}, {}
        for _ in range(reps):
            for tag, run in runs.items():
                t0 = time.perf_counter()
                out[tag] = run()
                times[tag].append(time.perf_counter() - t0)
        for tag, ts in times.items():
            s = out[tag]
            stages = "+".join(str(c["iterations"]) for c in s.extra["continuation"])
            print(f"N={N} M={M} {change}, {tag}: {stats(ts)}; {s.iterations} iterations "
                  f"({stages}), {s.extra.get('hessians')} Hessians, status "
                  f"{s.status.value}, hard C {s.extra['hard_cost']:.12e}")
        print(f"  {_ratios(times, 'cold', 'warm')}; {_ratios(times, 'cold', 'warm+result')}",
              flush=True)


def lund_door_warm(reps: int) -> None:
    """The shipped map's re-plan with the start moved to the plan's first waypoint (same
    K), cold / warm / warm+result as in ``warm_plans``."""
    cfg = load_config("configs/lund_door.yaml", ["output.figures=false"])
    scene = build_scene(cfg)
    pl = Planner(planner_options(cfg), scene.n_points)
    pl.problem_and_solver()
    K, goal = cfg.path.waypoints, np.asarray(cfg.path.goal, float)
    interest = interest_point(cfg.path.interest, scene.points)

    def data_from(start):
        return pl.data(scene.points, scene.prior, start, goal, interest,
                       start_rotation=scene.history_rotations[-1], **scene.visibility_data())

    prev = pl.plan(data_from(scene.history[-1]))
    moved = prev.path[1]
    data = data_from(moved)
    w0 = warm_positions(Previous(prev.path, None, K, goal), moved, goal, K)
    runs = {"cold": lambda: pl.plan(data), "warm": lambda: pl.plan(data, w0.copy()),
            "warm+result": lambda: pl.plan(data, w0.copy(), warm=prev)}
    times, out = {tag: [] for tag in runs}, {}
    for _ in range(reps):
        for tag, run in runs.items():
            t0 = time.perf_counter()
            out[tag] = run()
            times[tag].append(time.perf_counter() - t0)
    for tag, ts in times.items():
        s = out[tag]
        stages = "+".join(str(c["iterations"]) for c in s.extra["continuation"])
        print(f"lund_door start moved a step, {tag}: {stats(ts)}; {s.iterations} iterations "
              f"({stages}), status {s.status.value}, hard C {s.extra['hard_cost']:.12e}")
    print(f"  {_ratios(times, 'cold', 'warm')}; {_ratios(times, 'cold', 'warm+result')}",
          flush=True)


def hessian_reuse(reps: int, factors=(0.1, 0.3, 1.0)) -> None:
    """One plan of the shipped map per ``solver.options.hessian_reuse`` factor (0.1 the
    default) and visibility model, interleaved: Hessians and gradients per plan summed over
    the continuation's solves, iterations, hard C."""
    base = load_config("configs/lund_door.yaml", ["output.figures=false"])
    scene = build_scene(base)
    for model in ("fov", "learned"):
        cfg0 = base.with_overrides({"visibility.model": model})
        planners, counts = {}, {}
        for r in factors:
            pl = Planner(planner_options(cfg0.with_overrides(
                {"solver.options": {"hessian_reuse": float(r)}})), scene.n_points)
            _, solver = pl.problem_and_solver()
            counts[r] = [0, 0]

            def counted(*a, _solve=solver.solve, _c=counts[r], **k):
                res = _solve(*a, **k)
                _c[0] += res.extra.get("hessians", 0)
                _c[1] += res.extra.get("jacobians", 0)
                return res

            solver.solve = counted
            planners[r] = pl
        data = pl.data(scene.points, scene.prior, scene.history[-1], cfg0.path.goal,
                       interest_point(cfg0.path.interest, scene.points),
                       start_rotation=scene.history_rotations[-1], **scene.visibility_data())
        times, out = {r: [] for r in factors}, {}
        for _ in range(reps):
            for r, pl in planners.items():
                t0 = time.perf_counter()
                out[r] = pl.plan(data)
                times[r].append(time.perf_counter() - t0)
        for r in factors:
            s = out[r]
            stages = "+".join(str(c["iterations"]) for c in s.extra["continuation"])
            print(f"lund_door {model} hessian_reuse {r}: {stats(times[r])}; "
                  f"{counts[r][0] / reps:.0f} Hessians, {counts[r][1] / reps:.0f} gradients, "
                  f"{s.iterations} iterations ({stages}), hard C {s.extra['hard_cost']:.12e}")
        for r in factors[1:]:
            print(f"  {_ratios(times, factors[0], r)}", flush=True)


if __name__ == "__main__":
    reps = int(sys.argv[1]) if len(sys.argv) > 1 else 3
    parts = (sys.argv[2].split(",") if len(sys.argv) > 2
             else ["bench", "warm", "lund", "lundwarm"])
    if "bench" in parts:
        bench_scene(reps)
    if "warm" in parts:
        warm_plans(max(reps, 5))
    if "lund" in parts:
        lund_door(reps)
    if "lundwarm" in parts:
        lund_door_warm(reps)
    if "reuse" in parts:
        hessian_reuse(reps)
