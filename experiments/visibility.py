"""Compare smooth-visibility methods: bias (smooth-vs-hard gap) and local minima.

For each shipped scene and each method (a set of ``visibility`` overrides), plan from the
straight path and from ``STARTS`` random initial paths inside the tight ellipsoid bound, and
report for the plan from the straight path: the gap ``|C_smooth - C_hard| / C_hard`` (the
smooth cost at the sharpness the plan was returned at), its hard cost against the straight
path's, iterations and solve time; and the number of distinct local minima over all starts
(hard costs 1e-4 relative apart). Every plan is the optimizer's own (``Planner.plan``),
every cost the planner's hard-visibility evaluation.

Run from the repository root: python experiments/visibility.py > experiments/visibility.md
(``python experiments/visibility.py SCENE ...`` runs some scenes only).
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # this checkout's nlpplan, not an installed one

from nlpplan.app.config import load_config  # noqa: E402
from nlpplan.app.options import planner_options  # noqa: E402
from nlpplan.app.scene import build_scene  # noqa: E402
from nlpplan.planner import Planner  # noqa: E402
from nlpplan.scenes.scene import interest_point  # noqa: E402

SCENES = ("pointcloud", "doorway", "obstacles", "lund_door", "crane_mast")
EDGE = ["visibility.sharpness=null", "visibility.edge=0.05"]
CENTRED, HALF, ONE = (["visibility.inset=0"], ["visibility.inset=0.5"],
                      ["visibility.inset=1"])
FIXED, CONT = ["visibility.continuation=false"], ["visibility.continuation=true"]
METHODS = {
    "sharpness 0.1/px": ["visibility.sharpness=0.1"] + CENTRED + FIXED,
    "edge 0.05": EDGE + CENTRED + FIXED,
    "edge 0.05, inset 0.5": EDGE + HALF + FIXED,
    "edge 0.05, inset 1": EDGE + ONE + FIXED,
    "edge 0.05 + cont.": EDGE + CENTRED + CONT,
    "edge 0.05, inset 0.5 + cont.": EDGE + HALF + CONT,
    "edge 0.05, inset 1 + cont.": EDGE + ONE + CONT,
}
STARTS = 3


def sample_inside(rng, start, goal, L, K):
    """Random waypoints inside |w - start| + |w - goal| <= L (rejection from the box)."""
    c, a = (start + goal) / 2, L / 2
    out = []
    while len(out) < K:
        w = c + rng.uniform(-a, a, 3)
        if np.linalg.norm(w - start) + np.linalg.norm(w - goal) <= L:
            out.append(w)
    return np.concatenate(out)


def setup(name: str, overrides: list[str], scenes: dict):
    """Config, scene (cached per scene), planner and data of one case."""
    cfg = load_config(ROOT / "configs" / f"{name}.yaml", ["bound=tight", *overrides])
    if name not in scenes:
        scenes[name] = build_scene(cfg)
    scene = scenes[name]
    planner = Planner(planner_options(cfg), scene.n_points)
    goal = np.asarray(cfg.path.goal, float)
    data = planner.data(scene.points, scene.prior, scene.history[-1], goal,
                        interest_point(cfg.path.interest, scene.points))
    return cfg, planner, data


def measure(planner: Planner, data, w0=None) -> dict:
    """One plan: hard C of plan and straight, the gap, iterations, solve time."""
    sol = planner.plan(data, w0)
    problem, _ = planner.problem_and_solver()
    hard = planner.evaluate(sol.w, data)["cost"]
    straight = planner.evaluate(problem.straight_waypoints(data.start, data.goal),
                                data)["cost"]
    stages = sol.extra.get("continuation", [])
    return {"w": sol.w, "hard": hard, "straight": straight,
            "gap": abs(sol.cost - hard) / hard, "iterations": sol.iterations,
            "time": sol.solve_time_s, "stages": len(stages) or 1,
            "converged": sol.status.converged}


def distinct(costs: list[float]) -> int:
    out: list[float] = []
    for c in sorted(costs):
        if not out or abs(c - out[-1]) > 1e-4 * c:
            out.append(c)
    return len(out)


def main(names) -> None:
    print("| scene | method | gap | hard C plan | hard C straight | plan/straight - 1 | "
          "local minima | iterations | stages | solve time [s] |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    scenes: dict = {}
    for name in names:
        for label, overrides in METHODS.items():
            cfg, planner, data = setup(name, overrides, scenes)
            m = measure(planner, data)
            L = planner.bounds(data)["L"]
            rng = np.random.default_rng(0)
            costs = [m["hard"]]
            for _ in range(STARTS):
                w0 = sample_inside(rng, data.start, data.goal, L, cfg.path.waypoints)
                r = measure(planner, data, w0)
                if r["converged"]:
                    costs.append(r["hard"])
            print(f"| {name} | {label} | {m['gap']:.2e} | {m['hard']:.6g} | "
                  f"{m['straight']:.6g} | {m['hard'] / m['straight'] - 1:+.3e} | "
                  f"{distinct(costs)} | {m['iterations']} | {m['stages']} | "
                  f"{m['time']:.2f} |")
            sys.stdout.flush()


if __name__ == "__main__":
    main(sys.argv[1:] or SCENES)
