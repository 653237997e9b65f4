"""Solve time of a two-camera rig against the one camera at N = 1000 points, K = 10 free
waypoints, side by side in one run.

Scene: ``configs/pointcloud.yaml`` with ``scene.n_points=1000``, ``path.waypoints=10``, the
configured visibility (with continuation), look-at. ``mono``: the one camera; ``stereo``:
``rig:`` of two cameras with the camera's intrinsics and noise 0.12 apart on the body's x
axis. Solvers: LM (Gauss-Newton, the look-at default) and IPOPT (exact Hessian), compiled
(``solver.compiled: true``).

Printed (markdown): per solver and camera set the build time (problem and compile), the
solve time (min and median of ``REPEATS`` solves after a warm-up, the two interleaved), its
ratio to mono, iterations, time per iteration and its ratio, the hard-evaluated U/U0; then
one call of each problem Function (median of ``CALLS``, interleaved) and its ratio.

Run from the repository root: ``PYTHONPATH=. python benchmarks/rig_speed.py
[solver:hessian ...]`` (default ``lm:gauss-newton ipopt:exact``; ``paper-lm:gauss-newton``
plans with its own numpy residuals, so its rows have no Function table); recorded in
benchmarks/rig_speed.md.
"""

from __future__ import annotations

import statistics
import sys
import time
from pathlib import Path

import numpy as np

from nlpplan.app.config import load_config
from nlpplan.app.options import planner_options
from nlpplan.app.scene import build_scene
from nlpplan.planner import Planner
from nlpplan.scenes.scene import interest_point

ROOT = Path(__file__).resolve().parents[1]
RIGS = {"mono": [], "stereo": ["rig=[{position: [0, 0, 0]}, {position: [0.12, 0, 0]}]"]}
SOLVERS = (("lm", "gauss-newton"), ("ipopt", "exact"))
REPEATS = 5
CALLS = 9
FUNCTIONS = ("cost", "gradient", "residual_jac", "gn_hessian", "hessian")


def setup(rig: str, solver: str, hessian: str) -> dict:
    sets = ["scene.n_points=1000", "path.waypoints=10", "receding.enabled=false",
            "output.figures=false", f"solver.name={solver}", f"solver.hessian={hessian}",
            "solver.compiled=true", *RIGS[rig]]
    cfg = load_config(ROOT / "configs" / "pointcloud.yaml", sets)
    scene = build_scene(cfg)
    planner = Planner(planner_options(cfg), scene.n_points)
    data = planner.data(scene.points, scene.prior, scene.history[-1], cfg.path.goal,
                        interest_point(cfg.path.interest, scene.points))
    t0 = time.perf_counter()
    problem, _ = planner.problem_and_solver()
    return {"planner": planner, "data": data, "problem": problem,
            "build": time.perf_counter() - t0, "times": []}


def solve_table(solver: str, hessian: str) -> list[str]:
    rows = {r: setup(r, solver, hessian) for r in RIGS}
    for r in rows.values():
        r["sol"] = r["planner"].plan(r["data"])  # warm-up
    for _ in range(REPEATS):
        for r in rows.values():
            t0 = time.perf_counter()
            r["sol"] = r["planner"].plan(r["data"])
            r["times"].append(time.perf_counter() - t0)
    base = rows["mono"]
    out = [f"### {solver} ({hessian}), compiled", "",
           "| cameras | build [s] | solve min [s] | solve median [s] | median / mono | "
           "iterations | s / iteration | / mono | U/U0 | status |",
           "|---|---|---|---|---|---|---|---|---|---|"]
    per_it = {}
    for name, r in rows.items():
        med = statistics.median(r["times"])
        per_it[name] = med / max(r["sol"].iterations, 1)
    for name, r in rows.items():
        med = statistics.median(r["times"])
        rep = r["planner"].evaluate(r["sol"].w, r["data"])
        out.append(f"| {name} | {r['build']:.1f} | {min(r['times']):.3f} | {med:.3f} | "
                   f"{med / statistics.median(base['times']):.2f} | {r['sol'].iterations} | "
                   f"{per_it[name]:.4f} | {per_it[name] / per_it['mono']:.2f} | "
                   f"{rep['relative_uncertainty']:.4g} | {r['sol'].status.value} |")
    out += ["", function_table(rows), ""] if solver != "paper-lm" else [""]
    return out


def function_table(rows: dict) -> str:
    times = {name: {f: [] for f in FUNCTIONS} for name in rows}
    args = {}
    for name, r in rows.items():
        pr, data = r["problem"], r["data"]
        x = pr.initial_variables(pr.straight_waypoints(data.start, data.goal), data)
        args[name] = (x, pr.pack(data))
    for _ in range(CALLS):
        for f in FUNCTIONS:
            for name, r in rows.items():
                fn = getattr(r["problem"], f)
                t0 = time.perf_counter()
                fn(*args[name])
                times[name][f].append(time.perf_counter() - t0)
    lines = ["| function | mono [ms] | stereo [ms] | stereo / mono |", "|---|---|---|---|"]
    for f in FUNCTIONS:
        a, b = (statistics.median(times[n][f]) * 1e3 for n in ("mono", "stereo"))
        lines.append(f"| {f} | {a:.2f} | {b:.2f} | {b / a:.2f} |")
    return "\n".join(lines)


def main() -> None:
    solvers = [tuple(a.split(":")) for a in sys.argv[1:]] or SOLVERS
    print("# Two-camera rig vs one camera (N = 1000, K = 10)\n")
    for solver, hessian in solvers:
        print("\n".join(solve_table(solver, hessian)), flush=True)
    np.set_printoptions(precision=4)


if __name__ == "__main__":
    sys.exit(main())
