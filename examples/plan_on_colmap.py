"""Plan on your COLMAP map: a view path from the model's last camera to a goal, with the
plan exported for other tools (COLMAP model, TUM trajectories, a ROS 2 bag and, with the
map placed on the earth, an autopilot mission).

    python examples/plan_on_colmap.py [MODEL_DIR] [OUT_DIR]

MODEL_DIR is a COLMAP model folder (``cameras``, ``images``, ``points3D`` as ``.txt`` or
``.bin``; default: the shipped data/lund_door); OUT_DIR the run folder (default
runs/my_colmap_plan). The goal is 3 model units ahead of the last camera along its
optical axis; change ``goal`` for yours.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

import nlpplan

ROOT = Path(__file__).resolve().parents[1]


def main(model: Path, out: Path) -> dict:
    rec = nlpplan.read_model(model) if (model / "images.txt").is_file() else None
    if rec is None:  # a binary model: pycolmap reads it (extra nlpplan[colmap])
        from nlpplan.scenes.colmap_pycolmap import read_any_model

        rec = read_any_model(model)
    R, c = rec.rotations[-1], rec.centres[-1]  # the last image in name order: the start
    goal = c + 3.0 * R[2]  # 3 units along its optical axis (row 3 of world-to-camera R)
    up = -rec.rotations[:, 1, :].mean(axis=0)  # image y points down in upright photos
    cfg = nlpplan.config_from_dict({
        "name": "my_colmap_plan",
        "camera": {"up": [float(v) for v in up / np.linalg.norm(up)]},
        "scene": {"kind": "colmap", "path": str(model), "min_track": 12},
        "path": {"goal": [float(v) for v in goal], "waypoints": 3},
        "cost": {"alpha": 1e-5},
        "solver": {"name": "lm", "hessian": "exact", "max_iter": 100},
        "trajectory": {"speed": 1.0, "acceleration": 0.5},
        # placing the map on the earth also writes mission.plan and mission.waypoints:
        # "output": {"frame": {"origin": [0, 0, 0], "up": [0, -1, 0], "north": [0, 0, 1],
        #                      "scale": 0.1, "geo": [55.7, 13.2, 20.0]}},
    })
    result = nlpplan.run(cfg, out, force=True)
    o, s = result["optimized"], result["straight"]
    print(f"{result['scene']['n_points']} points; plan U/U0 {o['relative_uncertainty']:.3g} "
          f"(straight {s['relative_uncertainty']:.3g}), flown in {o['duration_s']:.1f} s; "
          f"exports: {sorted(result['exports'])}; written to {out}")
    return result


if __name__ == "__main__":
    args = sys.argv[1:]
    main(Path(args[0]) if args else ROOT / "data" / "lund_door",
         Path(args[1]) if len(args) > 1 else Path("runs") / "my_colmap_plan")
