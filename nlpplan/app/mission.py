"""A plan as an autopilot mission: a QGroundControl plan file and a MAVLink waypoint file.

``write_mission(run_dir, path, rotations, times, frame, speed)`` writes

- ``mission.plan``: QGroundControl's JSON plan (``fileType: "Plan"``, ``version`` 1,
  ``groundStation``, ``mission`` with ``version`` 2, ``firmwareType``, ``vehicleType``,
  ``cruiseSpeed``, ``hoverSpeed``, ``globalPlanAltitudeMode``, ``plannedHomePosition``
  ``[lat, lon, alt]`` and ``items``, empty ``geoFence`` and ``rallyPoints``); every item a
  ``SimpleItem`` (``autoContinue``, ``command``, ``doJumpId``, ``frame``, ``params`` (7),
  navigation items also ``Altitude``, ``AltitudeMode``, ``AMSLAltAboveTerrain``): the
  fields of QGroundControl's plan file format documentation;
- ``mission.waypoints``: the same items as ``QGC WPL 110`` (tab-separated: index, current,
  frame, command, param1-7, autocontinue), item 0 the home position (frame 0, MSL altitude).

Items, start to goal: ``MAV_CMD_DO_CHANGE_SPEED`` (178: ground speed, the trajectory's
speed [m/s]); per camera ``MAV_CMD_NAV_WAYPOINT`` (16, ``MAV_FRAME_GLOBAL_RELATIVE_ALT`` 3:
latitude, longitude [deg], altitude above home [m]; param4 the heading [deg, 0 north,
clockwise]) and ``MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW`` (1000: pitch [deg, negative down],
yaw 0 relative to the vehicle, which faces the camera's heading); at every camera but the
start (its image is taken) ``MAV_CMD_IMAGE_START_CAPTURE`` (2000: one image). The
vehicle flies each segment and stops (``nlpplan.model.trajectory``): ``times`` go to
``result.json``, not into the files (MAVLink missions carry no times).

Placement (``output.frame``): a map point ``X`` is ``enu = scale [e; n; u] (X - origin)``
in the east-north-up tangent plane at home (``nlpplan.model.earth``), home being
``geo = [lat_deg, lon_deg, alt_m]``; heading and pitch are those of the camera's optical
axis in that plane. A camera's roll (``camera.orientation: free``) is not in a mission:
the largest is reported.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

from nlpplan.errors import ConfigError
from nlpplan.model.earth import enu_basis, enu_to_geodetic, map_to_enu

__all__ = ["MISSION_PLAN", "MISSION_WAYPOINTS", "camera_attitudes", "mission_items",
           "write_mission"]

MISSION_PLAN = "mission.plan"
MISSION_WAYPOINTS = "mission.waypoints"
# MAVLink ids (common.xml)
MAV_CMD_NAV_WAYPOINT = 16
MAV_CMD_DO_CHANGE_SPEED = 178
MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW = 1000
MAV_CMD_IMAGE_START_CAPTURE = 2000
MAV_FRAME_GLOBAL = 0
MAV_FRAME_MISSION = 2
MAV_FRAME_GLOBAL_RELATIVE_ALT = 3
MAV_AUTOPILOT_GENERIC = 0
MAV_TYPE_QUADROTOR = 2
QGC_ALTITUDE_RELATIVE = 1  # QGroundControl's AltitudeMode: relative to home


def no_frame_reason() -> str:
    return ("a mission needs the map placed on the earth: set output.frame: {origin: map "
            "point of home, up: map up, north: map north, scale: metres per map unit, geo: "
            "[lat_deg, lon_deg, alt_m] of home}")


def camera_attitudes(rotations, frame) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Heading [deg, 0 north, clockwise, in [0, 360)], pitch [deg, positive up] and roll
    [deg] of each world-to-camera rotation (M, 3, 3) in the east-north-up plane of
    ``frame``."""
    B = enu_basis(frame["up"], frame["north"])
    R = np.asarray(rotations, float).reshape(-1, 3, 3)
    z = R[:, 2] @ B.T  # optical axis, (east, north, up)
    x = R[:, 0] @ B.T  # image x axis
    heading = np.degrees(np.arctan2(z[:, 0], z[:, 1])) % 360.0
    pitch = np.degrees(np.arcsin(np.clip(z[:, 2], -1.0, 1.0)))
    roll = np.degrees(np.arcsin(np.clip(x[:, 2], -1.0, 1.0)))  # 0: image x horizontal
    return heading, pitch, roll


def mission_items(path, rotations, frame, speed: float) -> tuple[list[dict], list[float]]:
    """The mission's items (``command``, ``frame``, ``params`` (7)) and home
    ``[lat, lon, alt]``; see the module notes."""
    geo = enu_to_geodetic(map_to_enu(path, frame["origin"], frame["up"], frame["north"],
                                     frame["scale"]), frame["geo"])
    heading, pitch, _ = camera_attitudes(rotations, frame)
    items = [{"command": MAV_CMD_DO_CHANGE_SPEED, "frame": MAV_FRAME_MISSION,
              "params": [1.0, float(speed), -1.0, 0.0, 0.0, 0.0, 0.0]}]
    home_alt = float(frame["geo"][2])
    for k, (lat, lon, alt) in enumerate(geo):
        items.append({"command": MAV_CMD_NAV_WAYPOINT, "frame": MAV_FRAME_GLOBAL_RELATIVE_ALT,
                      "params": [0.0, 0.0, 0.0, float(heading[k]), float(lat), float(lon),
                                 float(alt - home_alt)]})
        items.append({"command": MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW,
                      "frame": MAV_FRAME_MISSION,
                      "params": [float(pitch[k]), 0.0, float("nan"), float("nan"), 0.0, 0.0,
                                 0.0]})
        if k > 0:
            items.append({"command": MAV_CMD_IMAGE_START_CAPTURE, "frame": MAV_FRAME_MISSION,
                          "params": [0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0]})
    return items, [float(v) for v in frame["geo"]]


def _plan_json(items: list[dict], home: list[float], speed: float) -> dict:
    out = []
    for j, it in enumerate(items):
        entry = {"type": "SimpleItem", "autoContinue": True, "command": it["command"],
                 "doJumpId": j + 1, "frame": it["frame"],
                 # QGroundControl writes a NaN parameter as null
                 "params": [None if np.isnan(p) else p for p in it["params"]]}
        if it["command"] == MAV_CMD_NAV_WAYPOINT:
            entry.update(Altitude=it["params"][6], AltitudeMode=QGC_ALTITUDE_RELATIVE,
                         AMSLAltAboveTerrain=None)
        out.append(entry)
    return {"fileType": "Plan", "version": 1, "groundStation": "QGroundControl",
            "mission": {"version": 2, "firmwareType": MAV_AUTOPILOT_GENERIC,
                        "vehicleType": MAV_TYPE_QUADROTOR, "cruiseSpeed": speed,
                        "hoverSpeed": speed, "globalPlanAltitudeMode": QGC_ALTITUDE_RELATIVE,
                        "plannedHomePosition": home, "items": out},
            "geoFence": {"circles": [], "polygons": [], "version": 2},
            "rallyPoints": {"points": [], "version": 2}}


def _wpl(items: list[dict], home: list[float]) -> str:
    rows = [[0, 1, MAV_FRAME_GLOBAL, MAV_CMD_NAV_WAYPOINT, 0.0, 0.0, 0.0, 0.0, *home, 1]]
    rows += [[j + 1, 0, it["frame"], it["command"], *it["params"], 1]
             for j, it in enumerate(items)]
    fmt = [lambda v: str(int(v))] * 4 + [lambda v: repr(float(v))] * 7 + [lambda v: str(v)]
    return "QGC WPL 110\n" + "".join(
        "\t".join(f(v) for f, v in zip(fmt, r, strict=True)) + "\n" for r in rows)


def write_mission(run_dir: str | os.PathLike, path, rotations, frame, speed: float) -> dict:
    """Write ``mission.plan`` and ``mission.waypoints`` into ``run_dir``; returns their
    names and the largest camera roll [deg] the mission leaves out. ``frame`` is the
    validated ``output.frame`` mapping; ``speed`` [m/s]."""
    if frame is None:
        raise ConfigError(f"output.exports: mission: {no_frame_reason()}")
    items, home = mission_items(path, rotations, frame, speed)
    run_dir = Path(run_dir)
    with open(run_dir / MISSION_PLAN, "w") as f:
        json.dump(_plan_json(items, home, float(speed)), f, indent=2, allow_nan=False)
    (run_dir / MISSION_WAYPOINTS).write_text(_wpl(items, home))
    _, _, roll = camera_attitudes(rotations, frame)
    return {"plan": MISSION_PLAN, "waypoints": MISSION_WAYPOINTS,
            "max_roll_deg": float(np.abs(roll).max(initial=0.0))}
