"""Measure the effect of the visibility sharpness on the plans (DESIGN.md section 1).

For each shipped scene and sharpness s [1/px], solve from the straight path and from
``STARTS`` random initial paths inside the tight ellipsoid bound, evaluate every local
minimum with the hard visibility test, and report: distinct local minima (by hard cost,
1e-4 relative), the best hard cost found, the hard cost of the plan from the straight
start, and that plan's smooth-vs-hard cost gap (the bias of the smoothing).

Run: python experiments/visibility_sharpness.py > experiments/visibility_sharpness.md
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from nlpplan.app.config import load_config
from nlpplan.app.options import planner_options
from nlpplan.app.scene import build_scene
from nlpplan.planner import Planner
from nlpplan.scenes.scene import interest_point

ROOT = Path(__file__).resolve().parents[1]
SHARPNESS = [0.01, 0.03, 0.1, 0.3, 1.0]
STARTS = 12


def sample_inside(rng, start, goal, L, K):
    """Random waypoints inside |w - start| + |w - goal| <= L (rejection from the box)."""
    c, a = (start + goal) / 2, L / 2
    out = []
    while len(out) < K:
        w = c + rng.uniform(-a, a, 3)
        if np.linalg.norm(w - start) + np.linalg.norm(w - goal) <= L:
            out.append(w)
    return np.concatenate(out)


def main() -> None:
    print("| scene | sharpness [1/px] | local minima | best hard C | hard C from straight "
          "| smooth C - hard C (rel) |")
    print("|---|---|---|---|---|---|")
    for name in ("pointcloud", "doorway"):
        for s in SHARPNESS:
            cfg = load_config(ROOT / "configs" / f"{name}.yaml",
                              [f"visibility.sharpness={s}", "bound=tight"])
            scene = build_scene(cfg)
            planner = Planner(planner_options(cfg), scene.n_points)
            start, goal = scene.history[-1], np.asarray(cfg.path.goal, float)
            data = planner.data(scene.points, scene.prior, start, goal,
                                interest_point(cfg.path.interest, scene.points))
            L = planner.bounds(data)["L"]
            rng = np.random.default_rng(0)
            sol = planner.plan(data, bound=L)
            first = planner.evaluate(sol.w, data)["cost"]
            gap = (sol.cost - first) / first
            costs = [first]
            for _ in range(STARTS):
                w0 = sample_inside(rng, start, goal, L, cfg.path.waypoints)
                r = planner.plan(data, w0, bound=L)
                if r.status.converged:
                    costs.append(planner.evaluate(r.w, data)["cost"])
            distinct = []
            for c in sorted(costs):
                if not distinct or abs(c - distinct[-1]) > 1e-4 * c:
                    distinct.append(c)
            print(f"| {name} | {s:g} | {len(distinct)} | {min(costs):.5g} | {first:.5g} "
                  f"| {gap:+.2e} |")
            sys.stdout.flush()


if __name__ == "__main__":
    main()
