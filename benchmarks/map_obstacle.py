"""Plan time with and without a hard map obstacle (IPOPT, exact Hessian), side by side in one
run, on the shipped crane mast map.

Cases (``configs/crane_mast.yaml`` with ``solver.name: ipopt``, ``solver.compiled: false``,
the virtual machine for both variants):

- ``full map, culled``: all 2,003 points (box_percentile 1), the config's goal; the map
  obstacle ``{kind: map, margin: 2.0, hard: true}``: the straight path keeps it (clearance
  3.77), so the run's ellipsoid bound holds and the problem holds the points near it;
- ``80 points, straight path breaks it``: ``scene.min_track: 5`` (80 points), goal
  ``[-2, 1, 7]`` behind the mast, margin 3.2 (the straight path passes 2.47 from the map):
  no bound applies, the problem holds every point.

Each repetition runs ``nlpplan run``'s ``plan_scene`` once per variant, interleaved (a fresh
planner each time: the problem's build is timed too). Printed (markdown): per case and
variant the build time (``build_time_s``: the culling bound's planner, the problem and the
bounds), the solve time (``optimized.solve_time_s``, with the continuation), min and median
of ``REPEATS``, the ratios with/without, the iterations, the points the problem held and the
plan's exact clearance from the map.

Run from the repository root: ``PYTHONPATH=. python benchmarks/map_obstacle.py``; recorded
in benchmarks/map_obstacle.md.
"""

from __future__ import annotations

import statistics
from pathlib import Path

import numpy as np

from nlpplan.app.config import load_config
from nlpplan.app.runs import plan_scene
from nlpplan.app.scene import build_scene
from nlpplan.model.map_obstacle import map_segment_clearance

ROOT = Path(__file__).resolve().parents[1]
REPEATS = 3
BASE = ["solver.name=ipopt", "solver.compiled=false", "output.figures=false"]
CASES = {
    "full map, culled": ([], 2.0),
    "80 points, straight path breaks it": (["scene.min_track=5", "path.goal=[-2.0,1.0,7.0]"],
                                           3.2),
}


def one(cfg, scene) -> dict:
    res = plan_scene(cfg, scene)
    P = np.asarray(res["optimized"]["path"])
    clear = float(map_segment_clearance(P[:-1], P[1:], scene.points)[0].min())
    held = [e.get("planned_points") for e in res["optimized"].get("segment_clearance", [])]
    return {"build": res["build_time_s"], "solve": res["optimized"]["solve_time_s"],
            "iterations": res["optimized"]["iterations"], "clearance": clear,
            "held": held[0] if held else 0, "status": res["optimized"]["status"]}


def main() -> None:
    print("| case | variant | build min / median [s] | solve min / median [s] | solve ratio "
          "(min, median) | iterations | points held | plan clearance | status |")
    print("|---|---|---|---|---|---|---|---|---|")
    for case, (sets, margin) in CASES.items():
        free = load_config(ROOT / "configs/crane_mast.yaml", BASE + sets)
        hard = free.with_overrides({"obstacles": [{"kind": "map", "margin": margin,
                                                   "hard": True}]})
        scene = build_scene(free)
        runs = {"without": [], "with": []}
        for _ in range(REPEATS):
            runs["without"].append(one(free, scene))
            runs["with"].append(one(hard, scene))
        base = [r["solve"] for r in runs["without"]]
        for variant, rs in runs.items():
            b = [r["build"] for r in rs]
            s = [r["solve"] for r in rs]
            ratio = (f"{min(s) / min(base):.2f}, "
                     f"{statistics.median(s) / statistics.median(base):.2f}")
            label = variant if variant == "without" else f"with (margin {margin})"
            print(f"| {case} ({scene.n_points} points) | {label} | "
                  f"{min(b):.2f} / {statistics.median(b):.2f} | "
                  f"{min(s):.2f} / {statistics.median(s):.2f} | {ratio} | "
                  f"{rs[0]['iterations']} | {rs[0]['held']} | {rs[0]['clearance']:.3f} | "
                  f"{rs[0]['status']} |")


if __name__ == "__main__":
    main()
