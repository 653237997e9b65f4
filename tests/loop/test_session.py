"""Online sessions: buckets and masked padding, the map (against truth and COLMAP), horizons,
warm starts, API errors, compile counts of a growing map, the replay and its recording."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from nlpplan.app.cli import main
from nlpplan.app.config import load_config
from nlpplan.app.options import planner_options, session_from_config, session_options
from nlpplan.app.scene import build_scene
from nlpplan.errors import SessionError
from nlpplan.loop.buckets import bucket_size, pad_data
from nlpplan.loop.session import Session, SessionOptions, fly_simulated
from nlpplan.loop.session_map import MapOptions
from nlpplan.loop.sources import SimulatedImages
from nlpplan.model.camera import Intrinsics, look_at_rotations, project_points
from nlpplan.planner import Planner, PlannerOptions
from nlpplan.problem import ProblemShape, ViewPathProblem
from nlpplan.solvers import SolverOptions

ROOT = Path(__file__).resolve().parents[2]
SMALL = ["scene.n_points=30", "path.waypoints=2", "output.figures=false",
         "solver.compiled=false"]


def small_config(*overrides, config="configs/pointcloud.yaml"):
    return load_config(ROOT / config, [*SMALL, *overrides])


# ------------------------------------------------------------------------- buckets
def test_bucket_sizes_are_the_geometric_sequence():
    assert [bucket_size(n) for n in (1, 256, 257, 512, 513, 5000)] == [256, 256, 512, 512,
                                                                        1024, 8192]
    # growth 1.5 from 100: 100, 150, 225, 338 (ceil of 337.5), 507 (ceil of 506.25)
    assert [bucket_size(n, 100, 1.5) for n in (100, 101, 226, 339)] == [100, 150, 338, 507]
    with pytest.raises(SessionError, match="growth"):
        bucket_size(10, 256, 1.0)


def _padding_problem(N=30, B=64, K=2):
    cfg = small_config()
    scene = build_scene(cfg)
    po = planner_options(cfg)
    planner = Planner(po, N)
    data = planner.data(scene.points, scene.prior, scene.history[-1], cfg.path.goal,
                        scene.points.mean(axis=0))

    def shape(n):
        return ProblemShape(n_points=n, n_free=K, intrinsics=po.intrinsics, up=po.up,
                            edge_inset=0.0)

    w = np.random.default_rng(3).normal(0, 1, 3 * K) + ViewPathProblem(
        shape(N)).straight_waypoints(data.start, data.goal)
    small, big = ViewPathProblem(shape(N)), ViewPathProblem(shape(B))
    C, g = (np.asarray(v).ravel() for v in small.gradient(w, small.pack(data)))
    padded = pad_data(data, B)
    Cp, gp = (np.asarray(v).ravel() for v in big.gradient(w, big.pack(padded)))
    return N, B, C, g, Cp, gp, padded


def test_padding_is_exact_with_point_weights():
    N, B, C, g, Cp, gp, _ = _padding_problem()
    assert Cp == pytest.approx(C, rel=1e-12)
    np.testing.assert_allclose(gp, g, rtol=1e-10, atol=1e-14 * np.abs(g).max())


# ------------------------------------------------------------------------- the session
def _pointcloud_session(*overrides):
    cfg = small_config(*overrides)
    scene = build_scene(cfg)
    po = planner_options(cfg)
    source = SimulatedImages(scene.points_true, po.intrinsics, po.sigma, 0)
    return cfg, scene, source, session_from_config(cfg)


def test_simulated_session_flies_to_the_goal_and_maps_the_truth():
    cfg, scene, source, s = _pointcloud_session()
    plans = fly_simulated(s, source, scene.history_rotations, scene.history, trial=1)
    assert [p.n_free for p in plans] == [2, 1, 0]  # shrinking: K, K-1, ..., the segment
    np.testing.assert_allclose(s.map.centres[-1], cfg.path.goal)
    assert all(p.improved and math.isfinite(p.cost) for p in plans)
    for j, p in enumerate(plans):  # the start: the current centre; look-at rotations
        np.testing.assert_allclose(p.path[0], s.map.centres[len(scene.history) - 1 + j])
        np.testing.assert_allclose(p.rotations[1:], look_at_rotations(
            p.path[1:], p.interest, cfg.camera.up))
    # Every point was seen by both history images: all enter; the map is near the truth
    # (1 px noise at ~8 m with f = 500: a few cm) and better after the path's images.
    err = np.linalg.norm(s.map.points - scene.points_true[s.map.ids], axis=1)
    assert s.n_points >= 28 and np.median(err) < 0.1
    first = Session(planner_options(cfg), session_options(cfg))
    for k, (R, p, (o, m)) in enumerate(zip(scene.history_rotations, scene.history,
                                           source.capture_history(scene.history_rotations,
                                                                  scene.history, 1),
                                           strict=True)):
        first.add_image(k, R, p, {int(i): o[i] for i in np.flatnonzero(m)})
    err0 = np.linalg.norm(first.map.points - scene.points_true[first.map.ids], axis=1)
    assert np.mean(err) < np.mean(err0)


def test_prior_is_the_information_of_the_observing_images():
    cfg, scene, source, s = _pointcloud_session()
    fly_simulated(s, source, scene.history_rotations, scene.history, trial=1)
    # independent: J^T J / sigma^2 by central differences of the projection, per image
    # that observed the point
    i = 0
    X = s.map.points[i]
    pid = int(s.map.ids[i])
    L = np.zeros((3, 3))
    intr, h = cfg.camera.intrinsics(), 1e-6
    for k, _, _ in s.map.tracks[pid]:
        R, c = s.map.rotations[k], s.map.centres[k]
        J = np.stack([(project_points(intr, R, c, X + h * e)[0][0]
                       - project_points(intr, R, c, X - h * e)[0][0]) / (2 * h)
                      for e in np.eye(3)], axis=1)
        L += J.T @ J / cfg.camera.sigma ** 2
    got = s.map.prior[i]
    np.testing.assert_allclose(got, [L[0, 0], L[0, 1], L[0, 2], L[1, 1], L[1, 2], L[2, 2]],
                               rtol=1e-5)


def test_fixed_horizon_and_goal_update():
    cfg = small_config("receding.horizon=fixed", "receding.spacing=2.0")
    s = session_from_config(cfg)
    current = np.array([5.0, 0, 0])
    K, target = s.horizon(current)  # goal (-15, 0, 0): 20 away, reach (K + 1) * 2 = 6
    assert K == 2
    np.testing.assert_allclose(target, [-1.0, 0, 0])
    K, target = s.horizon(np.array([-10.0, 0, 0]))  # 5 away: ceil(5 / 2) - 1 = 2
    assert K == 2 and np.allclose(target, cfg.path.goal)
    K, _ = s.horizon(np.array([-11.5, 0, 0]))  # 3.5 away: 1 waypoint
    assert K == 1
    assert s.horizon(np.array([-14.0, 0, 0]))[0] == 0  # within one spacing
    s.set_goal([5.0, 10.0, 0.0])
    K, target = s.horizon(current)
    assert K == 2 and np.allclose(target, [5.0, 6.0, 0.0])


def test_warm_start_resamples_the_previous_path():
    from nlpplan.loop.step import resample, warm_positions

    assert np.allclose(resample(np.array([[0.0, 0, 0], [4.0, 0, 0]]), 3),
                       [1, 0, 0, 2, 0, 0, 3, 0, 0])
    # an L-shaped path of length 2 + 2: 3 points 1 apart along it
    poly = np.array([[0.0, 0, 0], [2.0, 0, 0], [2.0, 2, 0]])
    assert np.allclose(resample(poly, 3), [1, 0, 0, 2, 0, 0, 2, 1, 0])
    # no previous plan: the straight path, equally spaced (both loops' first start)
    assert np.array_equal(warm_positions(None, [0.0, 0, 0], [4.0, 0, 0], 3),
                          [1, 0, 0, 2, 0, 0, 3, 0, 0])


def test_session_errors():
    cfg = small_config()
    s = session_from_config(cfg)
    R, c = np.eye(3), np.zeros(3)
    with pytest.raises(SessionError, match="map is empty"):
        s.plan()
    with pytest.raises(SessionError, match=r"R must be a finite \(3, 3\)"):
        s.add_image(0, np.eye(2), c, {})
    with pytest.raises(SessionError, match="rotation"):
        s.add_image(0, 2 * np.eye(3), c, {})
    with pytest.raises(SessionError, match="center must be 3 finite"):
        s.add_image(0, R, [0, 0], {})
    with pytest.raises(SessionError, match="mapping point id"):
        s.add_image(0, R, c, [(1, 2)])
    with pytest.raises(SessionError, match="point ids must be integers"):
        s.add_image(0, R, c, {"a": (1, 2)})
    with pytest.raises(SessionError, match=r"observations\[3\] must be a finite pixel"):
        s.add_image(0, R, c, {3: (1, np.nan)})
    s.add_image(0, R, c, {1: (1.0, 2.0)})
    with pytest.raises(SessionError, match="already added"):
        s.add_image(0, R, c, {})
    with pytest.raises(SessionError, match="horizon must be one of"):
        SessionOptions(goal=(1, 2, 3), horizon="sliding")
    with pytest.raises(SessionError, match="min_views must be an integer >= 2"):
        MapOptions(min_views=1)
    with pytest.raises(SessionError, match="PlannerOptions first"):
        Session(SessionOptions(goal=(1, 2, 3)), SessionOptions(goal=(1, 2, 3)))


# ------------------------------------------------------------------------- compile counts
def _wall(n, rng):
    """n points on a 40 x 20 wall at y = 20 (before the camera line y = 0)."""
    return np.column_stack([rng.uniform(-20, 20, n), rng.uniform(19, 21, n),
                            rng.uniform(-10, 10, n)])


@pytest.mark.slow
def test_growing_map_builds_one_shape_per_bucket(monkeypatch):
    """200 -> 5,000 points over 30 images: one problem per bucket touched (256 ... 8192),
    counted at the problem's constructor."""
    built = []
    original = ViewPathProblem.__init__

    def counting(self, shape, *a, **kw):
        built.append((shape.n_points, shape.n_free))
        original(self, shape, *a, **kw)

    monkeypatch.setattr(ViewPathProblem, "__init__", counting)
    intr = Intrinsics(fx=200, fy=200, cx=320, cy=240, width=640, height=480)
    po = PlannerOptions(intrinsics=intr, alpha=1e-6, waypoints=1,
                        solver=SolverOptions(name="lm", max_iter=2, compiled=False))
    s = Session(po, SessionOptions(goal=(-30.0, 0.0, 0.0), horizon="fixed", spacing=1.0))
    rng = np.random.default_rng(0)
    truth = _wall(5000, rng)
    counts = np.unique(np.round(np.geomspace(200, 5000, 30)).astype(int))
    buckets = []
    for k, n in enumerate(counts):
        c = np.array([20.0 - k, 0.0, 0.0])
        R = look_at_rotations(c[None], np.array([c[0], 20.0, 0.0]), (0, 0, 1))[0]
        uv, depth = project_points(intr, R, c, truth[:n])
        seen = (depth > 0) & (uv[:, 0] >= 0) & (uv[:, 0] <= 640) & (uv[:, 1] >= 0) & (
            uv[:, 1] <= 480)
        s.add_image(k, R, c, {int(i): uv[i] for i in np.flatnonzero(seen)})
        if s.n_points:
            plan = s.plan()
            buckets.append(plan.bucket)
            assert plan.compiled == (buckets.count(plan.bucket) == 1)
    touched = sorted(set(buckets))
    assert s.n_points > 2048 and len(touched) >= 4
    assert sorted(n for n, _ in built) == touched
    assert [b for b, _, _ in s.builds] == touched


# ------------------------------------------------------------------------- replay
@pytest.fixture(scope="module")
def lund_replay(tmp_path_factory):
    out = tmp_path_factory.mktemp("replay")
    rrd = out / "lund.rrd"
    code = main(["replay", str(ROOT / "configs/lund_door.yaml"), "--out", str(out / "run"),
                 "--rerun", str(rrd), "--set", "solver.time_limit=5", "--set",
                 "receding.horizon=fixed", "--set", "path.waypoints=1",
                 "--set", "solver.max_iter=20",
                 # the map and the recording are checked, not the plans: one solve a step
                 "--set", "visibility.continuation=false"])
    assert code == 0
    return json.loads((out / "run" / "result.json").read_text()), out / "run", rrd


@pytest.mark.slow
def test_replay_reproduces_the_colmap_map(lund_replay):
    from nlpplan.scenes.colmap_reader import read_model

    result, folder, _ = lund_replay
    rec = read_model(ROOT / "data/lund_door")
    steps = result["replay"]["steps"]
    assert [s["image"] for s in steps] == sorted(rec.image_names)
    m = np.load(folder / "replay_map.npz")
    ids, X = m["point_ids"], m["points"]
    assert set(ids.tolist()) <= set(rec.point_ids.tolist())
    assert len(ids) > 0.9 * rec.n_points
    # independent: the model's own points3D and its reprojection (Reconstruction's)
    lookup = {int(p): i for i, p in enumerate(rec.point_ids)}
    Xc = rec.points[[lookup[int(p)] for p in ids]]
    err = np.linalg.norm(X - Xc, axis=1)
    final = result["replay"]["final"]
    assert final["median_point_error"] == pytest.approx(np.median(err))
    assert final["median_point_error_relative"] < 1e-3
    sub = rec.subset(np.isin(rec.point_ids, ids))
    # over the distinct (image, point) observations, the first where a track repeats one
    pair = sub.track_image * np.int64(sub.n_points) + sub.track_point
    _, first = np.unique(pair, return_index=True)
    rms_colmap = float(np.sqrt(np.mean(sub.reprojection_errors()[first] ** 2)))
    assert final["reprojection_rms_colmap"] == pytest.approx(rms_colmap, rel=1e-6)
    assert final["reprojection_rms_session"] <= 1.05 * rms_colmap
    assert all(m["prior"].shape == (len(ids), 3, 3) for _ in [0])


@pytest.mark.slow
def test_replay_recording_reads_back(lund_replay):
    from rerun.chunk import RrdReader

    result, _, rrd = lund_replay
    steps = result["replay"]["steps"]
    seen: dict = {}
    for chunk in RrdReader(rrd).stream().collect().stream():
        batch = chunk.to_record_batch()
        for name in batch.schema.names:
            if ":" in name:
                seen.setdefault((chunk.entity_path, name), []).extend(
                    zip(batch.column("step").to_pylist(), batch.column(name).to_pylist(),
                        strict=True) if "step" in batch.schema.names else [])
    assert ("/world/map", "Points3D:positions") in seen
    assert ("/world/ellipsoids", "Ellipsoids3D:half_sizes") in seen
    from nlpplan.scenes.colmap_reader import read_model

    rec = read_model(ROOT / "data/lund_door")
    # the last history camera's pose: translation = centre, mat3x3 = R^T (column-major)
    last = len(rec.image_names) - 1
    tr = dict(seen[(f"/world/history/{last}", "Transform3D:translation")])
    np.testing.assert_allclose(tr[last][0], rec.centres[last], rtol=1e-6)
    mat = dict(seen[(f"/world/history/{last}", "Transform3D:mat3x3")])
    np.testing.assert_allclose(np.reshape(mat[last][0], (3, 3), order="F"),
                               rec.rotations[last].T, atol=1e-6)
    res = dict(seen[(f"/world/history/{last}", "Pinhole:resolution")])
    cam = rec.image_camera(last)
    np.testing.assert_allclose(res[last][0], [cam.width, cam.height])
    # the planned path of the last step
    path = dict(seen[("/world/plan/1", "Transform3D:translation")])
    np.testing.assert_allclose(path[last][0], steps[-1]["path"][1], rtol=1e-6)
    n_map = dict(seen[("/world/map", "Points3D:positions")])
    assert len(n_map[last]) == steps[-1]["n_points"]


def _recorded(rrd) -> dict:
    """(entity, column) -> {step: value} of a rerun recording, read with rerun's reader."""
    from rerun.chunk import RrdReader

    out: dict = {}
    for chunk in RrdReader(rrd).stream().collect().stream():
        batch = chunk.to_record_batch()
        if "step" not in batch.schema.names:
            continue
        steps = batch.column("step").to_pylist()
        for name in batch.schema.names:
            if ":" in name:
                out.setdefault((chunk.entity_path, name), {}).update(
                    zip(steps, batch.column(name).to_pylist(), strict=True))
    return out


def test_run_recording_reads_back(tmp_path):
    pytest.importorskip("rerun")
    rrd = tmp_path / "run.rrd"
    cfg_args = ["run", str(ROOT / "configs/pointcloud.yaml"), "--out", str(tmp_path / "r"),
                "--rerun", str(rrd)] + [a for o in SMALL for a in ("--set", o)]
    assert main(cfg_args) == 0
    result = json.loads((tmp_path / "r" / "result.json").read_text())
    got = _recorded(rrd)
    steps = result["receding"]["optimized"]["steps"]
    assert sorted(got[("/world/map", "Points3D:positions")]) == list(range(len(steps)))
    for k, step in enumerate(steps):  # the plan of step k, camera 1 (the next waypoint)
        np.testing.assert_allclose(got[("/world/plan/1", "Transform3D:translation")][k][0],
                                   step["plan"][1], rtol=1e-6)
    scene = np.load(tmp_path / "r" / "scene.npz")
    np.testing.assert_allclose(got[("/world/history/0", "Transform3D:translation")][0][0],
                               scene["history"][0], rtol=1e-6)
    res = got[("/world/history/0", "Pinhole:resolution")][0][0]
    np.testing.assert_allclose(res, [640, 480])


def test_replay_needs_a_colmap_scene(capsys):
    assert main(["replay", str(ROOT / "configs/pointcloud.yaml"), "--out", "/nonexistent/x"]) == 2
    assert "scene.kind must be 'colmap'" in capsys.readouterr().err


def test_run_refuses_the_fixed_horizon(capsys):
    code = main(["run", str(ROOT / "configs/pointcloud.yaml"), "--out", "/nonexistent/x",
                 "--set", "receding.horizon=fixed"] + [a for o in SMALL for a in ("--set", o)])
    assert code == 2
    assert "receding.horizon: 'fixed' is used by online sessions" in capsys.readouterr().err
