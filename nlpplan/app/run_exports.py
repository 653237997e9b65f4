"""The exports of a run (``result.json["exports"]``, ``output.exports``): the COLMAP model
and TUM trajectories (``plan_export``), the mission (``mission``) and the ROS 2 bag
(``ros2_bag``), with the times of ``cfg.trajectory``."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from nlpplan.app.plan_export import (
    PLAN_FOLDER,
    STRAIGHT_TUM_FILE,
    TUM_FILE,
    write_colmap_plan,
    write_tum,
)
from nlpplan.errors import ConfigError

__all__ = ["DEFAULT_EXPORTS", "check_exports", "plan_times", "write_run_exports"]


DEFAULT_EXPORTS = ("colmap", "tum", "mission", "ros2_bag")


def check_exports(cfg) -> None:
    """Refuse, before anything is solved, an ``output.exports`` entry that cannot be
    written: ``mission`` without ``output.frame``, ``ros2_bag`` without ``rosbags``."""
    from nlpplan.app import ros2_bag
    from nlpplan.app.mission import no_frame_reason

    asked = cfg.output.exports or ()
    if "mission" in asked and cfg.output.frame is None:
        raise ConfigError(f"output.exports: mission: {no_frame_reason()}")
    if "ros2_bag" in asked and not ros2_bag.available():
        ros2_bag._rosbags()  # raises the error that names the extra


def plan_times(cfg, report: dict) -> np.ndarray:
    """Times [s] of the cameras of a plan's ``report`` (``path``, ``rotations``) under
    ``cfg.trajectory`` (``nlpplan.model.trajectory.waypoint_times``; lengths in metres
    through ``output.frame.scale``, else map units)."""
    from nlpplan.model.trajectory import waypoint_times

    tr, frame = cfg.trajectory, cfg.output.frame
    return waypoint_times(report["path"], tr.speed, tr.acceleration, tr.yaw_rate,
                          report.get("rotations"), cfg.camera.up,
                          1.0 if frame is None else frame["scale"])


def write_run_exports(cfg, camera, result: dict, points, gain, uncertainty,
                      folder: Path) -> dict:
    """Write the exports of ``cfg.output.exports`` (None: every one that can be written)
    of a run's ``result`` (``optimized`` and ``straight`` with ``path``, ``rotations`` and
    ``times``) into ``folder``; returns ``result.json["exports"]``: the file names, and
    for an export left out of the defaults why (``skipped``)."""
    from nlpplan.app import ros2_bag
    from nlpplan.app.mission import no_frame_reason, write_mission

    asked = cfg.output.exports
    kinds = DEFAULT_EXPORTS if asked is None else asked
    plan, straight = result["optimized"], result["straight"]
    R = np.asarray(plan["rotations"], float)
    out: dict = {}
    if "colmap" in kinds:
        write_colmap_plan(folder / PLAN_FOLDER, camera, R, plan["path"], points)
        out["colmap_plan"] = PLAN_FOLDER
    if "tum" in kinds:
        write_tum(folder / TUM_FILE, R, plan["path"], plan["times"])
        write_tum(folder / STRAIGHT_TUM_FILE, straight["rotations"], straight["path"],
                  straight["times"])
        out["trajectory_tum"], out["straight_tum"] = TUM_FILE, STRAIGHT_TUM_FILE
    if "mission" in kinds:
        if cfg.output.frame is None:  # only the defaults get here (check_exports)
            out["mission"] = {"skipped": no_frame_reason()}
        else:
            out["mission"] = write_mission(folder, plan["path"], R, cfg.output.frame,
                                           cfg.trajectory.speed)
    if "ros2_bag" in kinds:
        if not ros2_bag.available():
            out["ros2_bag"] = {"skipped": "rosbags is not installed: pip install "
                                          "'nlpplan[ros]'"}
        else:
            out["ros2_bag"] = ros2_bag.write_plan_bag(folder / ros2_bag.BAG_FOLDER,
                                                      cfg.camera.intrinsics(),
                                                      plan, straight, points, uncertainty,
                                                      gain)
    return out
