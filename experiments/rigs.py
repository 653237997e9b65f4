"""Mono vs stereo vs a forward + downward pair, planned as one body, on the shipped scenes
and a real map.

Cameras (``rig:``, body frame x right, y down, z forward; the camera section's intrinsics
and noise for every camera):

- ``mono``: the one camera (no ``rig:``);
- ``stereo``: two cameras looking forward, ``BASELINE`` apart on the body's x axis;
- ``fwd+down``: the forward camera and one looking down (its z axis the body's y axis),
  ``DOWN_OFFSET`` below it.

Scenes: ``configs/doorway.yaml``, ``pointcloud.yaml``, ``two_sides.yaml`` (yaw, free goal)
and the real map ``lund_door.yaml`` (data/lund_door, 11,384 points; planned on the 500 most
uncertain points, ``cost.subset``, reported on all). Every config as shipped but
``receding.enabled: false``, figures off and the virtual machine (``solver.compiled:
false``: one compile per shape would dominate a shared 2-core machine; the compiled speed
is benchmarks/rig_speed.md). Baselines are in the map's units (metres for the shipped
scenes; the Lund map's units: its images are about 1.3 apart).

Printed (markdown): per scene and camera set the hard-evaluated U/U0 and C of the plan
and of the straight path, the path length, the largest distance of a waypoint from the
straight line, the middle waypoint, the solve time, iterations and status.

``--extra``: ``EXTRA_RIGS`` on ``EXTRA_SCENES`` (the second camera pitched 30 degrees down;
the forward + downward pair with the body free to pitch; ``C / C(mono)`` there is against
the first row, the tilted pair in look-at).

Run from the repository root: ``PYTHONPATH=. python experiments/rigs.py [--extra]``;
recorded in experiments/rigs.md.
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
BASELINE = 0.12
DOWN_OFFSET = 0.05
RIGS = {
    "mono": [],
    "stereo": [f"rig=[{{position: [0, 0, 0]}}, {{position: [{BASELINE}, 0, 0]}}]"],
    "fwd+down": ["rig=[{position: [0, 0, 0]}, {rotation: [[1, 0, 0], [0, 0, -1], [0, 1, 0]],"
                 f" position: [0, {DOWN_OFFSET}, 0]}}]"],
}
SCENES = {"doorway": [], "pointcloud": [], "two_sides": [], "lund_door": ["cost.subset=500"]}
# --extra: a second camera pitched 30 degrees down instead of 90, and the forward + downward
# pair with the body free to pitch (camera.orientation: yaw-pitch)
TILT = ("rig=[{position: [0, 0, 0]}, {rotation: [[1, 0, 0], [0, 0.8660254037844387, -0.5],"
        f" [0, 0.5, 0.8660254037844387]], position: [0, {DOWN_OFFSET}, 0]}}]")
EXTRA_RIGS = {"fwd+30deg down": [TILT],
              "mono, yaw-pitch": ["camera.orientation=yaw-pitch"],
              "fwd+down, yaw-pitch": [*RIGS["fwd+down"], "camera.orientation=yaw-pitch"]}
EXTRA_SCENES = ("doorway", "pointcloud", "lund_door")
COMMON = ["receding.enabled=false", "output.figures=false", "solver.compiled=false"]


def plan(scene_name: str, rig: str, sets: list) -> dict:
    cfg = load_config(ROOT / "configs" / f"{scene_name}.yaml",
                      [*COMMON, *SCENES[scene_name], *sets])
    scene = build_scene(cfg)
    planner = Planner(planner_options(cfg), scene.n_points)
    data = planner.data(scene.points, scene.prior, scene.history[-1],
                        np.asarray(cfg.path.goal, float),
                        interest_point(cfg.path.interest, scene.points),
                        start_rotation=scene.history_rotations[-1])
    problem, _ = planner.problem_and_solver()
    t0 = time.perf_counter()
    sol = planner.plan(data)
    seconds = time.perf_counter() - t0
    rep = planner.evaluate(sol.w, data)
    straight = planner.evaluate(problem.straight_waypoints(data.start, data.goal), data)
    P = np.asarray(rep["path"])
    a, b = P[0], P[-1]
    d = (b - a) / np.linalg.norm(b - a)
    off = P - a - np.outer((P - a) @ d, d)
    return {"U": rep["relative_uncertainty"], "C": rep["cost"],
            "U_line": straight["relative_uncertainty"], "C_line": straight["cost"],
            "length": float(np.sum(np.linalg.norm(np.diff(P, axis=0), axis=1))),
            "offset": float(np.linalg.norm(off, axis=1).max()), "mid": P[len(P) // 2],
            "seconds": seconds, "iterations": sol.iterations, "status": sol.status.value,
            "n": scene.n_points}


def main() -> None:
    rigs, scenes = (EXTRA_RIGS, EXTRA_SCENES) if "--extra" in sys.argv else (RIGS, SCENES)
    print("| scene | cameras | U/U0 plan | U/U0 straight | C plan | C straight | C / C(mono) |"
          " path length | largest offset from the line | middle waypoint | solve [s] |"
          " iterations | status |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    for scene_name in scenes:
        base = None
        for rig in rigs:
            r = plan(scene_name, rig, rigs[rig])
            base = r["C"] if base is None else base
            mid = ", ".join(f"{v:.2f}" for v in r["mid"])
            print(f"| {scene_name} (N = {r['n']}) | {rig} | {r['U']:.4g} | {r['U_line']:.4g} |"
                  f" {r['C']:.4g} | {r['C_line']:.4g} | {r['C'] / base:.3f} |"
                  f" {r['length']:.2f} | {r['offset']:.2f} | ({mid}) | {r['seconds']:.2f} |"
                  f" {r['iterations']} | {r['status']} |", flush=True)


if __name__ == "__main__":
    sys.exit(main())
