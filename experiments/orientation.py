"""Camera orientation as a decision: look-at, yaw, yaw-pitch and free cameras compared.

For ``configs/two_sides.yaml`` (two point clusters on opposite sides of the path: a camera
aimed at their centroid looks along the path and sees neither) and the two real maps
(``configs/lund_door.yaml``, ``configs/crane_mast.yaml``), plan with every
``camera.orientation`` (the goal's orientation free too where the mode has variables) from
the straight path and report, hard-evaluated: U/U0, C, the solve time and iterations. Then
the cost of orientation in solve time on a cloud of N = 1000 points with K = 10 waypoints
(median of ``REPEATS`` solves after a warm-up, the virtual machine and compiled).

Run: PYTHONPATH=. python experiments/orientation.py > experiments/orientation.md
(``--make-scene`` first writes ``data/two_sides/two_sides.npz``, seeded.)
"""

from __future__ import annotations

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
MODES = ("look-at", "yaw", "yaw-pitch", "free")
CONFIGS = ("two_sides", "lund_door", "crane_mast")
REPEATS = 3


def make_scene(path: Path, seed: int = 0) -> None:
    """Two 100-point clusters 8 m either side of the x axis (the path), x in [-9, -1];
    the estimate is the truth plus 5 cm noise and every point's prior information is
    isotropic, 1 / (0.2 m)^2 (as from earlier, distant images)."""
    rng = np.random.default_rng(seed)
    a = rng.uniform([-9.0, 7.0, -1.5], [-1.0, 9.0, 1.5], (100, 3))
    b = rng.uniform([-9.0, -9.0, -1.5], [-1.0, -7.0, 1.5], (100, 3))
    truth = np.vstack([a, b])
    points = truth + rng.normal(0, 0.05, truth.shape)
    prior = np.repeat((np.eye(3) / 0.2**2)[None], len(points), axis=0)
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez(path, points=points, points_true=truth, prior=prior)


def plan(cfg_name: str, sets: list[str]) -> dict:
    cfg = load_config(ROOT / "configs" / f"{cfg_name}.yaml", sets)
    scene = build_scene(cfg)
    planner = Planner(planner_options(cfg), scene.n_points)
    data = planner.data(scene.points, scene.prior, scene.history[-1], cfg.path.goal,
                        interest_point(cfg.path.interest, scene.points))
    problem, _ = planner.problem_and_solver()
    planner.plan(data)  # warm-up (first calls allocate)
    times, sol = [], None
    for _ in range(REPEATS):
        sol = planner.plan(data)
        times.append(sol.solve_time_s)
    rep = planner.evaluate(sol.w, data)
    straight = planner.evaluate(problem.straight_waypoints(data.start, data.goal), data)
    return {"U/U0": rep["relative_uncertainty"], "C": rep["cost"],
            "C0": straight["cost"], "V/V0": rep["relative_criterion"],
            "time": float(np.median(times)), "iters": sol.iterations,
            "status": sol.status.value, "n_var": problem.n_variables,
            "solver": f"{cfg.solver.name} ({cfg.solver.hessian or 'default'})"}


def mode_sets(mode: str) -> list[str]:
    goal = "look-at" if mode == "look-at" else "free"
    return [f"camera.orientation={mode}", f"path.goal_orientation={goal}",
            "receding.enabled=false", "output.figures=false"]


def comparison() -> None:
    print("## Plans per orientation mode\n")
    print("Hard-evaluated; the straight path's C0 is the look-at straight path's (the start "
          "of every solve; yaw: the look-at heading at the fixed pitch 0). Solve time: "
          f"median of {REPEATS} solves after a warm-up.\n")
    for name in CONFIGS:
        rows = [(m, plan(name, mode_sets(m))) for m in MODES]
        print(f"### {name} ({rows[0][1]['solver']})\n")
        print("| orientation | variables | U/U0 | V/V0 | C | C / C(straight) | solve [s] | "
              "iterations | status |")
        print("|---|---|---|---|---|---|---|---|---|")
        for m, r in rows:
            print(f"| {m} | {r['n_var']} | {r['U/U0']:.4g} | {r['V/V0']:.4g} | {r['C']:.4g} "
                  f"| {r['C'] / r['C0']:.4f} | {r['time']:.3f} | {r['iters']} | "
                  f"{r['status']} |")
        print()
        sys.stdout.flush()


def speed() -> None:
    print("## Cost of orientation in solve time (N = 1000, K = 10)\n")
    base = ["scene.n_points=1000", "path.waypoints=10", "receding.enabled=false",
            "output.figures=false"]
    for solver in (["solver.name=ipopt", "solver.hessian=exact"],
                   ["solver.name=lm", "solver.hessian=exact"]):
        rows = [(m, plan("pointcloud", base + solver + mode_sets(m))) for m in MODES]
        t0 = rows[0][1]["time"]
        print(f"### pointcloud, {rows[0][1]['solver']}, compiled where a compiler is found\n")
        print("| orientation | variables | solve [s] | / look-at | iterations | s / iteration "
              "| / look-at | C / C(look-at) |")
        print("|---|---|---|---|---|---|---|---|")
        it0 = t0 / max(rows[0][1]["iters"], 1)
        for m, r in rows:
            per = r["time"] / max(r["iters"], 1)
            print(f"| {m} | {r['n_var']} | {r['time']:.3f} | {r['time'] / t0:.2f} | "
                  f"{r['iters']} | {per:.4f} | {per / it0:.2f} | "
                  f"{r['C'] / rows[0][1]['C']:.4f} |")
        print()
        sys.stdout.flush()


def multistart(starts: int = 8) -> None:
    print(f"## two_sides with solver.multistart: {starts} (headings sampled too)\n")
    print("| orientation | U/U0 | C | C / C(straight) | solve [s] (all starts) |")
    print("|---|---|---|---|---|")
    for m in MODES:
        r = plan("two_sides", mode_sets(m) + [f"solver.multistart={starts}"])
        print(f"| {m} | {r['U/U0']:.4g} | {r['C']:.4g} | {r['C'] / r['C0']:.4f} | "
              f"{r['time']:.2f} |")
    print()


def main() -> None:
    if "--make-scene" in sys.argv:
        make_scene(ROOT / "data" / "two_sides" / "two_sides.npz")
        return
    if "--multistart" in sys.argv:  # the multistart section alone
        multistart()
        return
    print("# Camera orientation as a decision\n")
    print("Recorded by `PYTHONPATH=. python experiments/orientation.py` "
          f"({time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}). The cost of orientation "
          "in solve time side by side (IPOPT exact and Gauss-Newton, LM; compiled and VM; "
          "anytime): benchmarks/orientation_speed.md.\n")
    comparison()
    multistart()
    speed()


if __name__ == "__main__":
    main()
