"""Regression table on the shipped real maps (configs/lund_door.yaml, configs/crane_mast.yaml).

For each map, four goals built from the model's own cameras (``goals``: ahead along the
last camera motion, far ahead, half way toward the structure, back and to the side away
from it) and three path weights around ``alpha*`` (``alpha* D(straight) = U_0 / 10``:
alpha* / 10, alpha*, 10 alpha*), plan with each solver of ``SOLVERS`` and report the hard
cost of the optimizer's plan against the straight path's, the smooth-vs-hard gap at the
returned plan, iterations, solve time and status. Everything else is the config's (the
default visibility included). Costs are the planner's hard-visibility evaluation.

Run from the repository root: python experiments/real_maps.py > experiments/real_maps.md
(``python experiments/real_maps.py MAP ...`` runs some maps only).
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # this checkout's nlpplan, not an installed one

from nlpplan.app.config import load_config  # noqa: E402
from nlpplan.app.options import planner_options  # noqa: E402
from nlpplan.app.scene import build_scene, visibility_model  # noqa: E402
from nlpplan.planner import Planner, prior_uncertainty  # noqa: E402
from nlpplan.scenes.scene import interest_point  # noqa: E402

MAPS = ("lund_door", "crane_mast")
SOLVERS = {
    "ipopt exact": ["solver.name=ipopt", "solver.hessian=exact"],
    "lm exact": ["solver.name=lm", "solver.hessian=exact"],
    "lm gauss-newton": ["solver.name=lm", "solver.hessian=gauss-newton"],
    "sqp": ["solver.name=sqp", "solver.hessian=gauss-newton"],
}
ALPHA_FACTORS = (0.1, 1.0, 10.0)


def goals(scene, up) -> dict[str, np.ndarray]:
    """Goals from the history cameras [scene units]: h is their mean spacing, t the unit
    direction of the last motion, n the horizontal unit normal to t away from the structure
    (the median point)."""
    H = np.asarray(scene.history, float)
    s, up = H[-1], np.asarray(up, float) / np.linalg.norm(up)
    h = float(np.mean(np.linalg.norm(np.diff(H, axis=0), axis=1)))
    t = (H[-1] - H[-2]) / np.linalg.norm(H[-1] - H[-2])
    to = np.median(scene.points, axis=0) - s
    n = np.cross(t, up)
    n = -np.sign(n @ to) * n / np.linalg.norm(n)
    return {"ahead": s + 3 * h * t, "far ahead": s + 8 * h * t,
            "toward structure": s + 0.5 * to, "back and side": s - 2 * h * t + 3 * h * n}


def cases(name: str):
    """``(goal label, goal, alpha)`` of one map, with its scene and config."""
    cfg = load_config(ROOT / "configs" / f"{name}.yaml")
    scene = build_scene(cfg)
    planner = _planner(cfg, scene)
    out = []
    for label, goal in goals(scene, cfg.camera.up).items():
        data = _data(planner, cfg, scene, goal)
        problem, _ = planner.problem_and_solver()
        D = planner.evaluate(problem.straight_waypoints(data.start, goal), data)["path_cost"]
        a_star = prior_uncertainty(data.prior6) / (10 * D)
        out += [(label, goal, f * a_star) for f in ALPHA_FACTORS]
    return cfg, scene, out


def _planner(cfg, scene) -> Planner:
    """The run's planner, with the visibility model ``nlpplan run`` uses on this scene."""
    return Planner(planner_options(cfg, visibility_model=visibility_model(cfg, scene)),
                   scene.n_points)


def _data(planner: Planner, cfg, scene, goal):
    """The planning data of ``nlpplan run``: the start image's rotation, the scene's
    learned visibility parameters (when the model is learned)."""
    return planner.data(scene.points, scene.prior, scene.history[-1], goal,
                        interest_point(cfg.path.interest, scene.points),
                        start_rotation=scene.history_rotations[-1],
                        **scene.visibility_data())


def run_case(name: str, scene, goal, alpha: float, overrides: list[str]) -> dict:
    """One plan of one solver: hard C of plan and straight, gap, iterations, time."""
    cfg = load_config(ROOT / "configs" / f"{name}.yaml",
                      [f"cost.alpha={alpha!r}", "solver.max_iter=200", *overrides])
    planner = _planner(cfg, scene)
    data = _data(planner, cfg, scene, goal)
    sol = planner.plan(data)
    problem, _ = planner.problem_and_solver()
    hard = planner.evaluate(sol.w, data)["cost"]
    straight = planner.evaluate(problem.straight_waypoints(data.start, goal), data)["cost"]
    return {"hard": hard, "straight": straight, "gap": abs(sol.cost - hard) / hard,
            "iterations": sol.iterations, "time": sol.solve_time_s,
            "status": sol.status.value}


def main(names) -> None:
    print("| map | goal | alpha | solver | hard C plan | hard C straight | plan/straight - 1 "
          "| gap | iterations | solve time [s] | status |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for name in names:
        _, scene, grid = cases(name)
        for label, goal, alpha in grid:
            for solver, overrides in SOLVERS.items():
                r = run_case(name, scene, goal, alpha, overrides)
                print(f"| {name} | {label} | {alpha:.3g} | {solver} | {r['hard']:.6g} | "
                      f"{r['straight']:.6g} | {r['hard'] / r['straight'] - 1:+.3e} | "
                      f"{r['gap']:.2e} | {r['iterations']} | {r['time']:.2f} | "
                      f"{r['status']} |")
                sys.stdout.flush()


if __name__ == "__main__":
    main(sys.argv[1:] or MAPS)
