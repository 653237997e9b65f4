"""Your own data in a Session: ``nlpplan.sessions.from_colmap`` against a session fed by
hand from pycolmap's reading of the same model, and ``nlpplan replay --bag`` from a ROS 2
bag of camera poses and keypoints written here (read back by rosbags)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

import nlpplan
from nlpplan.app.cli import main

ROOT = Path(__file__).resolve().parents[2]
LUND = ROOT / "data/lund_door"
pycolmap = pytest.importorskip("pycolmap")
DUPLICATES: dict = {}  # image name -> point ids with two keypoints in it


def _pycolmap_frames(images: int, keep=lambda pid: True):
    """(name, R, centre, keypoints) of the first images in name order, read by pycolmap."""
    rec = pycolmap.Reconstruction(str(LUND))
    frames = []
    DUPLICATES.clear()
    for img in sorted(rec.images.values(), key=lambda im: im.name)[:images]:
        pose = img.cam_from_world()
        R = pose.rotation.matrix()
        kps: dict = {}
        DUPLICATES[img.name] = set()
        for p in img.points2D:
            if p.has_point3D() and keep(p.point3D_id):
                if int(p.point3D_id) in kps:
                    DUPLICATES[img.name].add(int(p.point3D_id))
                kps.setdefault(int(p.point3D_id), np.array(p.xy, float))
        frames.append((img.name, R, -R.T @ pose.translation, kps))
    return rec, frames


@pytest.mark.slow
def test_from_colmap_equals_a_session_fed_by_hand():
    session = nlpplan.sessions.from_colmap(LUND, (2.0, 0.0, 9.0), images=3, waypoints=3)
    rec, frames = _pycolmap_frames(3)
    cam = next(iter(rec.cameras.values()))
    intr = session.planner_options.intrinsics
    assert cam.model.name == "SIMPLE_RADIAL" and intr.k2 == 0 and intr.fx == intr.fy
    assert (intr.fx, intr.cx, intr.cy, intr.k1) == pytest.approx(tuple(cam.params), rel=1e-15)
    from nlpplan.loop.sessions import model_frames
    from nlpplan.scenes.colmap_reader import read_model

    # what the session was fed: pycolmap's poses and track keypoints of the same images
    fed = list(model_frames(read_model(LUND), 3))
    for (n0, R0, c0, k0), (n1, R1, c1, k1, _) in zip(frames, fed, strict=True):
        assert n0 == n1 and sorted(k0) == sorted(k1)
        # pycolmap keeps its own normalization of the text file's quaternions
        np.testing.assert_allclose(R1, R0, atol=1e-6)
        np.testing.assert_allclose(c1, c0, atol=1e-5)
        differ = [p for p in k0 if not np.allclose(k0[p], k1[p], rtol=0, atol=1e-9)]
        assert set(differ) <= DUPLICATES[n0]  # a point seen twice in one image: either pixel
    np.testing.assert_allclose(session.map.centres, [f[2] for f in fed], atol=1e-12)
    hand = nlpplan.Session(session.planner_options, nlpplan.SessionOptions(goal=(2, 0, 9)))
    for name, R, c, kps in frames:
        hand.add_image(name, R, c, kps)
    assert session.n_images == 3 and session.n_points > 0
    a, b = np.argsort(session.map.ids), np.argsort(hand.map.ids)  # entry order may differ
    np.testing.assert_array_equal(session.map.ids[a], hand.map.ids[b])
    # the adjustment ends at its tolerance: the same map to well below the points' noise
    err = np.linalg.norm(session.map.points[a] - hand.map.points[b], axis=1)
    assert np.median(err) < 1e-3 * np.median(np.linalg.norm(session.map.points, axis=1))
    # the model's up: minus the mean image-y axis, with y down in every image
    y = np.array([f[1][1] for f in _pycolmap_frames(len(rec.images))[1]])
    up = -y.mean(0) / np.linalg.norm(y.mean(0))
    np.testing.assert_allclose(session.planner_options.up, up, atol=1e-7)  # -y: the door stands


def test_dir_lists_the_public_api():
    names = dir(nlpplan)
    assert {"Session", "Planner", "run", "load_config", "sessions"} <= set(names)


@pytest.mark.slow
def test_replay_a_ros2_bag_of_poses_and_keypoints(tmp_path):
    pytest.importorskip("rosbags")
    from nlpplan.app.config import load_config
    from nlpplan.app.replay import replay_session
    from nlpplan.app.ros2_bag import read_observation_bag, write_observation_bag

    rng = np.random.default_rng(0)
    rec, frames = _pycolmap_frames(4)
    chosen = set(rng.choice(sorted({p for f in frames for p in f[3]}), 300, replace=False))
    frames = [(n, R, c, {p: uv for p, uv in k.items() if p in chosen}) for n, R, c, k in frames]
    bag = write_observation_bag(tmp_path / "bag", [f[0] for f in frames],
                                [f[1] for f in frames], [f[2] for f in frames],
                                [f[3] for f in frames], times=0.5 * np.arange(4))
    back = read_observation_bag(bag)
    for (n0, R0, c0, k0), (n1, R1, c1, k1) in zip(frames, back, strict=True):
        assert n0 == n1 and sorted(k0) == sorted(k1)
        # a quaternion holds a rotation: pycolmap's matrices are orthonormal to ~1e-8
        np.testing.assert_allclose(R1, R0, atol=1e-7)
        np.testing.assert_array_equal(c1, c0)
        assert all(np.array_equal(k0[p], k1[p]) for p in k0)
    sets = ["path.waypoints=2", "solver.max_iter=20", "output.figures=false"]
    args = ["replay", str(ROOT / "configs/lund_door.yaml"), "--bag", str(bag), "--out",
            str(tmp_path / "out")]
    for s in sets:
        args += ["--set", s]
    assert main(args) == 0
    res = json.loads((tmp_path / "out" / "result.json").read_text())
    cfg = load_config(ROOT / "configs/lund_door.yaml", sets)
    session, steps = replay_session(cfg, None, frames=back)
    assert [s["n_points"] for s in res["replay"]["steps"]] == [s["n_points"] for s in steps]
    saved = np.load(tmp_path / "out" / "replay_map.npz")
    np.testing.assert_array_equal(saved["point_ids"], session.map.ids)  # the same feed
    np.testing.assert_array_equal(saved["points"], session.map.points)
    assert res["replay"]["final"]["n_images"] == 4


def test_replay_refuses_a_folder_that_is_not_a_bag(tmp_path, capsys):
    pytest.importorskip("rosbags")
    (tmp_path / "nobag").mkdir()
    args = ["replay", str(ROOT / "configs/lund_door.yaml"), "--bag", str(tmp_path / "nobag"),
            "--out", str(tmp_path / "o")]
    assert main(args) == 2
    assert "metadata.yaml" in capsys.readouterr().err and not (tmp_path / "o").exists()
