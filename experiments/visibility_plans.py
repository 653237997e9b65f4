"""Plans made with the field-of-view model and with the learned one on the shipped real maps,
each evaluated under both models (``experiments/visibility_model.md``, "Plans under both
models").

For every shipped COLMAP config the scene is built with its learned fit, the plan is made
once with ``visibility.model: fov`` and once with ``learned`` (the config's solver, from
the straight path, staged and guarded as ``nlpplan run`` plans), and the plan and the
straight path are evaluated by both planners' reports: the hard C and U/U0 under fov
(the field-of-view test) and under learned (expected information, ``p`` times the test).

    python experiments/visibility_plans.py [CONFIG ...]    # default: the COLMAP configs
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from nlpplan.app.config import load_config  # noqa: E402
from nlpplan.app.options import planner_options  # noqa: E402
from nlpplan.app.scene import build_scene  # noqa: E402
from nlpplan.planner import Planner  # noqa: E402
from nlpplan.scenes.scene import interest_point  # noqa: E402

CONFIGS = ("crane_mast", "crane_mast_relative", "lund_door")
MODELS = ("fov", "learned")


def planners(cfg, scene):
    """A planner and its data per model (the same scene, the same fit)."""
    out = {}
    start, goal = scene.history[-1], np.asarray(cfg.path.goal, float)
    interest = interest_point(cfg.path.interest, scene.points)
    for model in MODELS:
        planner = Planner(planner_options(cfg, model), scene.n_points)
        data = planner.data(scene.points, scene.prior, start, goal, interest,
                            start_rotation=scene.history_rotations[-1],
                            **scene.visibility_data())
        out[model] = (planner, data)
    return out


def study(name: str) -> dict:
    cfg = load_config(ROOT / "configs" / f"{name}.yaml",
                      ["visibility.model=learned", "output.figures=false"])
    scene = build_scene(cfg)
    pl = planners(cfg, scene)
    problem = pl["fov"][0].problem_and_solver()[0]
    w_line = problem.straight_waypoints(pl["fov"][1].start, pl["fov"][1].goal)
    rows = {}
    paths = {"straight": (w_line, None)}
    for model in MODELS:
        planner, data = pl[model]
        t0 = time.perf_counter()
        sol = planner.plan(data, w_line, bound=planner.bounds(data)["L"])
        paths[f"plan ({model})"] = (np.asarray(sol.w), {
            "status": sol.status.value, "improved": bool(sol.improved),
            "iterations": sol.iterations, "time_s": time.perf_counter() - t0})
    for label, (w, info) in paths.items():
        row = dict(info or {})
        for model in MODELS:
            planner, data = pl[model]
            rep = planner.evaluate(w, data)
            row[f"C_{model}"] = rep["cost"]
            row[f"U/U0_{model}"] = rep["relative_uncertainty"]
        rows[label] = row
    return {"config": name, "n_points": scene.n_points, "fit": scene.visibility_summary(
        "learned")["fit"], "rows": rows}


def table(results) -> str:
    head = ("| map | path | C under fov | U/U0 under fov | C under learned | "
            "U/U0 under learned |\n|---|---|---|---|---|---|")
    lines = [head]
    for r in results:
        for label, row in r["rows"].items():
            lines.append(f"| {r['config']} (N = {r['n_points']}) | {label} | "
                         f"{row['C_fov']:.6g} | {row['U/U0_fov']:.4f} | "
                         f"{row['C_learned']:.6g} | {row['U/U0_learned']:.4f} |")
    return "\n".join(lines)


if __name__ == "__main__":
    names = sys.argv[1:] or CONFIGS
    results = []
    for n in names:
        print(f"{n} ...", flush=True)
        results.append(study(n))
        print(json.dumps(results[-1], indent=1, default=float), flush=True)
    print(table(results))
