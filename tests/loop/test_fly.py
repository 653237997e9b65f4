"""Flying the plan: times from the trajectory limits, the autopilot mission (read back with
pymavlink's mission loader and as QGroundControl's documented JSON), the ROS 2 bag (read
back with rosbags), against result.json and independent numpy computations (WGS84 forward
formula, hard-visibility information of tests/reference.py)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

import reference as ref
from nlpplan.app.cli import main

ROOT = Path(__file__).resolve().parents[2]
FRAME = {"origin": [1.0, -2.0, 0.5], "up": [0.0, 0.0, 1.0], "north": [1.0, 1.0, 0.3],
         "scale": 2.5, "geo": [55.7117, 13.2105, 31.0]}
TRAJ = {"speed": 1.5, "acceleration": 0.8, "yaw_rate": 0.4}
SETS = ["scene.n_points=40", "path.waypoints=3", "receding.enabled=false",
        "output.figures=false", "solver.max_iter=30", f"output.frame={json.dumps(FRAME)}",
        f"trajectory={json.dumps(TRAJ)}"]
# QGroundControl's plan file format (docs.qgroundcontrol.com, file_formats/plan): the keys
PLAN_KEYS = {"fileType", "version", "groundStation", "mission", "geoFence", "rallyPoints"}
MISSION_KEYS = {"version", "firmwareType", "vehicleType", "cruiseSpeed", "hoverSpeed", "items",
                "plannedHomePosition", "globalPlanAltitudeMode"}
ITEM_KEYS = {"type", "autoContinue", "command", "doJumpId", "frame", "params", "Altitude",
             "AltitudeMode", "AMSLAltAboveTerrain"}


def _run(out: Path, *sets) -> dict:
    args = ["run", str(ROOT / "configs/pointcloud.yaml"), "--out", str(out)]
    for s in (*SETS, *sets):
        args += ["--set", s]
    assert main(args) == 0
    return json.loads((out / "result.json").read_text())


@pytest.fixture(scope="module")
def flown(tmp_path_factory):
    out = tmp_path_factory.mktemp("fly") / "run"
    return out, _run(out)


def _ecef(lat, lon, h):
    """WGS84 geodetic -> ECEF, the closed forward formula (the export inverts it)."""
    a, f = 6378137.0, 1 / 298.257223563
    e2 = f * (2 - f)
    la, lo = np.radians(lat), np.radians(lon)
    N = a / np.sqrt(1 - e2 * np.sin(la) ** 2)
    return np.stack([(N + h) * np.cos(la) * np.cos(lo), (N + h) * np.cos(la) * np.sin(lo),
                     (N * (1 - e2) + h) * np.sin(la)], -1)


def _enu_of_geo(geo, home):
    la, lo = np.radians(home[0]), np.radians(home[1])
    e = np.array([-np.sin(lo), np.cos(lo), 0])
    n = np.array([-np.sin(la) * np.cos(lo), -np.sin(la) * np.sin(lo), np.cos(la)])
    u = np.array([np.cos(la) * np.cos(lo), np.cos(la) * np.sin(lo), np.sin(la)])
    d = _ecef(*np.asarray(geo).T) - _ecef(*home)
    return np.stack([d @ e, d @ n, d @ u], -1)


def _map_basis():
    u = np.array(FRAME["up"]) / np.linalg.norm(FRAME["up"])
    n = np.array(FRAME["north"]) - np.dot(FRAME["north"], u) * u
    n /= np.linalg.norm(n)
    return np.cross(n, u), n, u


def _rest_to_rest_distance(T, v, a):
    """Largest distance a rest-to-rest motion covers in time T under v and a."""
    return np.where(T >= 2 * v / a, v * (T - v / a), a * T**2 / 4)


def test_times_are_time_optimal_rest_to_rest(flown):
    _, res = flown
    for key in ("optimized", "straight"):
        P, t = np.array(res[key]["path"]), np.array(res[key]["times"])
        assert t[0] == 0 and res[key]["duration_s"] == pytest.approx(t[-1])
        L = FRAME["scale"] * np.linalg.norm(np.diff(P, axis=0), axis=1)
        dt = np.diff(t)
        covered = _rest_to_rest_distance(dt, TRAJ["speed"], TRAJ["acceleration"])
        # each segment: just long enough for its length, or for its heading change
        R = np.array(res[key]["rotations"])
        z = R[:, 2]
        psi = np.arctan2(z[:, 1], z[:, 0])  # up = z: heading about z
        turn = np.abs((np.diff(psi) + np.pi) % (2 * np.pi) - np.pi)
        by_turn = turn / TRAJ["yaw_rate"]
        assert np.all(covered >= L * (1 - 1e-9))
        tight = np.isclose(covered, L, rtol=1e-9) | np.isclose(dt, by_turn, rtol=1e-9)
        assert np.all(tight)
        tum = np.loadtxt(flown[0] / ("trajectory_tum.txt" if key == "optimized"
                                     else "straight_tum.txt"))
        np.testing.assert_array_equal(tum[:, 0], t)
        np.testing.assert_array_equal(tum[:, 1:4], P)


def test_mission_waypoints_read_back_with_pymavlink(flown):
    mavwp = pytest.importorskip("pymavlink.mavwp")
    out, res = flown
    loader = mavwp.MAVWPLoader()
    n = loader.load(str(out / "mission.waypoints"))
    items = [loader.wp(i) for i in range(n)]
    home = items[0]
    assert (home.x, home.y, home.z) == tuple(FRAME["geo"]) and home.frame == 0
    nav = [w for w in items[1:] if w.command == 16]
    gimbal = [w for w in items if w.command == 1000]
    shots = [w for w in items if w.command == 2000]
    speed = [w for w in items if w.command == 178]
    P = np.array(res["optimized"]["path"])
    R = np.array(res["optimized"]["rotations"])
    assert len(nav) == len(gimbal) == len(P) and len(shots) == len(P) - 1
    assert speed[0].param2 == TRAJ["speed"]
    assert all(w.frame == 3 for w in nav)  # MAV_FRAME_GLOBAL_RELATIVE_ALT
    e, nn, u = _map_basis()
    enu_ref = FRAME["scale"] * (P - FRAME["origin"]) @ np.array([e, nn, u]).T
    geo = np.array([[w.x, w.y, w.z + FRAME["geo"][2]] for w in nav])
    enu = _enu_of_geo(geo, FRAME["geo"])
    # tangent plane vs ellipsoidal height: the curvature drop d^2 / 2R is below 1e-5 m here
    np.testing.assert_allclose(enu[:, :2], enu_ref[:, :2], atol=1e-6)
    np.testing.assert_allclose(enu[:, 2], enu_ref[:, 2], atol=1e-5)
    axis = R[:, 2] @ np.array([e, nn, u]).T
    heading = np.degrees(np.arctan2(axis[:, 0], axis[:, 1])) % 360
    np.testing.assert_allclose([w.param4 for w in nav], heading, atol=1e-9)
    np.testing.assert_allclose([w.param1 for w in gimbal],
                               np.degrees(np.arcsin(axis[:, 2])), atol=1e-9)


def test_mission_plan_is_qgroundcontrol_json(flown):
    out, res = flown
    plan = json.loads((out / "mission.plan").read_text())
    assert set(plan) == PLAN_KEYS and plan["fileType"] == "Plan" and plan["version"] == 1
    m = plan["mission"]
    assert set(m) == MISSION_KEYS and m["version"] == 2
    assert m["plannedHomePosition"] == FRAME["geo"]
    assert all(set(it) <= ITEM_KEYS and it["type"] == "SimpleItem" and len(it["params"]) == 7
               for it in m["items"])
    assert [it["doJumpId"] for it in m["items"]] == list(range(1, len(m["items"]) + 1))
    text = (out / "mission.waypoints").read_text().splitlines()[2:]  # after home
    rows = [line.split("\t") for line in text]
    for it, row in zip(m["items"], rows, strict=True):  # the same mission in both files
        assert it["command"] == int(row[3]) and it["frame"] == int(row[2])
        vals = [float("nan") if p is None else p for p in it["params"]]
        np.testing.assert_array_equal(vals, [float(v) for v in row[4:11]])


def test_ros2_bag_reads_back_with_rosbags(flown):
    pytest.importorskip("rosbags")
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_typestore

    from nlpplan.app.ros2_bag import cloud_columns
    from nlpplan.scenes.colmap_reader import quaternion_rotation

    out, res = flown
    ts = get_typestore(Stores.ROS2_HUMBLE)
    msgs: dict = {}
    import yaml

    meta = yaml.safe_load((out / "ros2_bag" / "metadata.yaml").read_text())
    assert meta["rosbag2_bagfile_information"]["storage_identifier"] == "mcap"
    with Reader(out / "ros2_bag") as r:
        for conn, _, raw in r.messages():
            msgs.setdefault(conn.topic, []).append(ts.deserialize_cdr(raw, conn.msgtype))
    assert set(msgs) == {"/nlpplan/plan", "/nlpplan/straight", "/nlpplan/cameras",
                         "/nlpplan/map", "/nlpplan/camera_info", "/tf"}
    for topic, key in (("/nlpplan/plan", "optimized"), ("/nlpplan/straight", "straight")):
        poses = msgs[topic][0].poses
        P = np.array([[p.pose.position.x, p.pose.position.y, p.pose.position.z] for p in poses])
        q = np.array([[p.pose.orientation.w, p.pose.orientation.x, p.pose.orientation.y,
                       p.pose.orientation.z] for p in poses])
        t = np.array([p.header.stamp.sec + 1e-9 * p.header.stamp.nanosec for p in poses])
        np.testing.assert_array_equal(P, res[key]["path"])
        np.testing.assert_allclose(quaternion_rotation(q),
                                   np.transpose(res[key]["rotations"], (0, 2, 1)), atol=1e-12)
        np.testing.assert_allclose(t, res[key]["times"], atol=1e-9)
    tf = [m.transforms[0] for m in msgs["/tf"]]
    np.testing.assert_array_equal([[x.transform.translation.x, x.transform.translation.y,
                                    x.transform.translation.z] for x in tf],
                                  res["optimized"]["path"])
    info = msgs["/nlpplan/camera_info"][0]
    cam = res["config"]["camera"]
    np.testing.assert_array_equal(info.k.reshape(3, 3)[[0, 1, 0, 1], [0, 1, 2, 2]],
                                  [cam["fx"], cam["fy"], cam["cx"], cam["cy"]])
    cloud = cloud_columns(msgs["/nlpplan/map"][0])
    scene = np.load(out / "scene.npz")
    X, prior = scene["points"], scene["prior"]
    np.testing.assert_array_equal(np.column_stack([cloud["x"], cloud["y"], cloud["z"]]), X)
    np.testing.assert_allclose(cloud["uncertainty"],
                               np.trace(np.linalg.inv(prior), axis1=1, axis2=2), rtol=1e-9)
    K = np.array([[cam["fx"], 0, cam["cx"]], [0, cam["fy"], cam["cy"]], [0, 0, 1.0]])

    def post(key):
        Ls = [ref.information(K, *cam["distortion"], cam["width"], cam["height"], R, p, X,
                              cam["sigma"], None)
              for R, p in zip(np.array(res[key]["rotations"])[1:],
                              np.array(res[key]["path"])[1:], strict=True)]
        return np.trace(np.linalg.inv(prior + sum(Ls)), axis1=1, axis2=2)

    np.testing.assert_allclose(cloud["gain"], post("optimized") / post("straight"), rtol=1e-6)


def test_exports_off_and_refusals_before_solving(tmp_path, monkeypatch, capsys):
    res = _run(tmp_path / "tum", 'output.exports=["tum"]')
    assert set(res["exports"]) == {"trajectory_tum", "straight_tum"}
    assert not (tmp_path / "tum" / "ros2_bag").exists()
    import nlpplan.app.experiment as experiment

    def no_scene(cfg):
        raise AssertionError("the scene was built before the exports were checked")

    monkeypatch.setattr(experiment, "build_scene", no_scene)
    args = ["run", str(ROOT / "configs/pointcloud.yaml"), "--out", str(tmp_path / "x"),
            "--set", 'output.exports=["mission"]']
    assert main(args) == 2
    assert "output.frame" in capsys.readouterr().err and not (tmp_path / "x").exists()


def test_default_run_without_frame_skips_the_mission_and_says_why(tmp_path):
    sets = [s for s in SETS if not s.startswith("output.frame")]
    args = ["run", str(ROOT / "configs/pointcloud.yaml"), "--out", str(tmp_path / "r")]
    for s in sets:
        args += ["--set", s]
    assert main(args) == 0
    res = json.loads((tmp_path / "r" / "result.json").read_text())
    assert "output.frame" in res["exports"]["mission"]["skipped"]
    assert not (tmp_path / "r" / "mission.plan").exists()


def test_frame_and_trajectory_are_validated():
    from nlpplan.app.config import config_from_dict
    from nlpplan.errors import ConfigError

    bad = [({"output": {"frame": {**FRAME, "north": [0, 0, 2]}}}, "parallel"),
           ({"output": {"frame": {**FRAME, "geo": [95, 0, 0]}}}, "lat_deg"),
           ({"output": {"frame": {"origin": [0, 0, 0]}}}, "missing"),
           ({"output": {"exports": ["kml"]}}, "output.exports"),
           ({"trajectory": {"speed": 0}}, "trajectory.speed")]
    for data, words in bad:
        with pytest.raises(ConfigError, match=words):
            config_from_dict(data)


def test_a_missing_extra_is_refused_before_any_solve(tmp_path, monkeypatch, capsys):
    import sys

    import nlpplan.app.experiment as experiment

    monkeypatch.setitem(sys.modules, "gtsam", None)  # import gtsam now fails

    def no_scene(cfg):
        raise AssertionError("the scene was built before the extras were checked")

    monkeypatch.setattr(experiment, "build_scene", no_scene)
    args = ["run", str(ROOT / "configs/localization.yaml"), "--out", str(tmp_path / "loc")]
    assert main(args) == 2
    err = capsys.readouterr().err
    assert "nlpplan[slam]" in err and not (tmp_path / "loc").exists()
    monkeypatch.setitem(sys.modules, "rosbags", None)
    args = ["run", str(ROOT / "configs/pointcloud.yaml"), "--out", str(tmp_path / "b"),
            "--set", 'output.exports=["ros2_bag"]']
    assert main(args) == 2
    assert "nlpplan[ros]" in capsys.readouterr().err


def test_segment_times_triangular_trapezoidal_and_turn_limited():
    from nlpplan.model.trajectory import waypoint_times

    v, a, w = 2.0, 1.0, 0.25
    # segments of 1 m (shorter than v^2/a = 4 m: triangular) and 10 m (trapezoidal)
    P = np.array([[0.0, 0, 0], [1.0, 0, 0], [11.0, 0, 0], [11.0, 0.5, 0]])
    t = waypoint_times(P, v, a)
    for dt, L in zip(np.diff(t), [1.0, 10.0, 0.5], strict=True):
        assert _rest_to_rest_distance(dt, v, a) == pytest.approx(L, rel=1e-12)
    # a quarter turn of the heading on the last segment at 0.25 rad/s takes 2 pi s
    R = np.array([[[0, -1, 0], [0, 0, -1], [1, 0, 0.0]]] * 3 + [[[1, 0, 0], [0, 0, -1],
                                                                 [0, 1, 0.0]]])
    t2 = waypoint_times(P, v, a, w, R, up=(0, 0, 1))
    np.testing.assert_allclose(np.diff(t2)[:2], np.diff(t)[:2], rtol=1e-12)
    assert t2[-1] - t2[-2] == pytest.approx(0.5 * np.pi / w, rel=1e-12)
    # lengths in metres: scale 2 doubles every length
    t3 = waypoint_times(P, v, a, scale=2.0)
    for dt, L in zip(np.diff(t3), [2.0, 20.0, 1.0], strict=True):
        assert _rest_to_rest_distance(dt, v, a) == pytest.approx(L, rel=1e-12)


def test_enu_to_geodetic_inverts_the_forward_formula():
    from nlpplan.model.earth import enu_to_geodetic, map_to_enu

    home = [78.2, 15.6, 450.0]  # high latitude, high altitude
    enu = np.array([[0.0, 0, 0], [1500.0, -800.0, 120.0], [-20000.0, 35000.0, -300.0]])
    geo = enu_to_geodetic(enu, home)
    np.testing.assert_allclose(_enu_of_geo(geo, home), enu, atol=1e-6)
    # one metre east at the equator is 1 / a rad of longitude
    g = enu_to_geodetic([[1.0, 0, 0]], [0.0, 0.0, 0.0])[0]
    assert g[1] == pytest.approx(np.degrees(1 / 6378137.0), rel=1e-9) and abs(g[0]) < 1e-12
    # the map frame: north made horizontal, east = north x up
    e = map_to_enu([[1.0, 0, 0], [0, 1.0, 0], [0, 0, 1.0]], [0, 0, 0], [0, -1, 0], [0, 0, 1], 1)
    np.testing.assert_allclose(e, [[1, 0, 0], [0, 0, -1], [0, 1, 0]], atol=1e-15)  # e x n = u
