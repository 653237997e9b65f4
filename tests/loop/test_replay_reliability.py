"""Replay and Session on the models that went wrong: several cameras, empty maps, ids beyond
float precision and int64, natural name order, binary models, duplicate names, the
config's camera against the model's, closed pipes and --quiet.

Each model is synthetic (``colmap_synth``: exact pixels of a numpy pinhole projection), so
the map a replay builds is checked against the true points.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from colmap_synth import replay_config, to_binary, write_model

from nlpplan.app.cli import main
from nlpplan.app.config import load_config
from nlpplan.app.options import session_from_config
from nlpplan.errors import SessionError
from nlpplan.scenes.colmap_reader import natural_key, read_model

ROOT = Path(__file__).resolve().parents[2]
NAMES6 = [f"im_{k}" for k in range(6)]
BIG = 2**53  # 2^53 and 2^53 + 1 are one float64


def _replay(tmp_path, capsys, model, *args, lines=()):
    cfg = replay_config(tmp_path, model, *lines)
    out = tmp_path / "out"
    code = main(["replay", str(cfg), "--out", str(out), *args])
    cap = capsys.readouterr()
    return code, cap.out, cap.err, out


def _left(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir() if p.name.startswith("."))


def _map_error(out: Path, truth: dict) -> np.ndarray:
    m = np.load(out / "replay_map.npz")
    lookup = {pid: i for i, pid in enumerate(truth["point_ids"])}
    X = truth["X"][[lookup[int(p)] for p in m["point_ids"]]]
    return np.linalg.norm(m["points"] - X, axis=1)


def test_each_image_is_triangulated_with_its_own_camera(tmp_path, capsys):
    truth = write_model(tmp_path / "m", NAMES6, [1, 2, 1, 2, 1, 2])
    code, out, err, folder = _replay(tmp_path, capsys, tmp_path / "m")
    assert code == 0, err
    final = json.loads((folder / "result.json").read_text())["replay"]["final"]
    assert final["n_points"] == len(truth["X"]) and final["status"] == "ok"
    # exact pixels: the map is the truth (with one camera for all, it collapsed to 0 points)
    assert np.max(_map_error(folder, truth)) < 1e-9
    assert final["reprojection_rms_session"] < 1e-9
    assert f"synth: {len(truth['X'])} map points" in out


def test_config_camera_that_differs_from_the_model_warns_and_is_used(tmp_path, capsys):
    truth = write_model(tmp_path / "m", NAMES6, [1, 2, 1, 2, 1, 2])
    lines = ["camera: {fx: 500, fy: 500, cx: 320, cy: 240, width: 640, height: 480, "
             "sigma: 1.0, up: [0, -1, 0]}",
             f"scene: {{kind: colmap, intrinsics: config, path: {tmp_path / 'm'}}}"]
    cfg = replay_config(tmp_path, tmp_path / "m", *lines)
    out = tmp_path / "out"
    code = main(["replay", str(cfg), "--out", str(out), "--quiet"])
    err = capsys.readouterr().err
    assert code in (0, 3)
    warned = [line for line in err.splitlines() if line.startswith("nlpplan: warning:")]
    assert warned == [
        "nlpplan: warning: scene.intrinsics: config: the config's camera (radial, fx 500, fy "
        "500, cx 320, cy 240, 640 x 480 px) differs from the model's camera 2 (radial, fx "
        "820, fy 800, cx 410, cy 290, 800 x 600 px) that took 3 of 6 images; the replay "
        "projects every image with the config's camera (scene.intrinsics: model uses each "
        "image's own)"]
    assert truth  # camera 1 equals the config's: no warning for it


def test_an_empty_map_exits_3_with_the_folder_and_no_nan(tmp_path, capsys):
    write_model(tmp_path / "m", NAMES6, [1] * 6)
    code, out, err, folder = _replay(tmp_path, capsys, tmp_path / "m",
                                     lines=["session: {min_parallax_deg: 170}"])
    assert code == 3
    assert err.strip().splitlines()[-1] == (
        "nlpplan: failed: synth: the map is empty after 6 image(s) (0 point(s) dropped): a "
        "point enters once 2 images see it with 170 deg of parallax (session.min_views, "
        "session.min_parallax_deg); result.json records the steps")
    text = (folder / "result.json").read_text()
    assert "NaN" not in text
    final = json.loads(text)["replay"]["final"]
    assert final["status"] == "map empty" and final["n_points"] == 0
    assert final["median_point_error"] is None and final["reprojection_rms_session"] is None
    steps = json.loads(text)["replay"]["steps"]
    assert all(st["ba_rms_px"] is None and st["status"] == "map empty" for st in steps)
    assert np.load(folder / "replay_map.npz")["points"].shape == (0, 3)


def test_the_session_of_an_empty_map_refuses_to_plan():
    cfg = load_config(ROOT / "configs/pointcloud.yaml", ["scene.n_points=30"])
    s = session_from_config(cfg)
    s.add_image("a", np.eye(3), [0, 0, 0], {1: (10.0, 10.0)})
    with pytest.raises(SessionError, match=r"plan\(\): the map is empty \(1 image\(s\)"):
        s.plan()


def test_natural_name_order(tmp_path, capsys):
    names = [f"frame_{k}" for k in (10, 2, 1, 0, 11, 3)]  # image ids in this order
    write_model(tmp_path / "m", names, [1] * 6)
    expected = sorted(names, key=lambda n: int(n.split("_")[1]))
    assert read_model(tmp_path / "m").image_names == expected
    code, out, err, folder = _replay(tmp_path, capsys, tmp_path / "m")
    assert code == 0, err
    steps = json.loads((folder / "result.json").read_text())["replay"]["steps"]
    assert [s["image"] for s in steps] == expected
    assert [line.split(":")[0].strip() for line in out.splitlines()[:6]] == expected
    assert sorted(["a10", "a9", "a09", "b1"], key=natural_key) == ["a09", "a9", "a10", "b1"]


@pytest.mark.parametrize("binary", [False, True])
def test_ids_beyond_float_precision_stay_exact(tmp_path, capsys, binary):
    ids = [BIG + k for k in range(40)]  # through float64, BIG + 1 == BIG
    truth = write_model(tmp_path / "m", NAMES6, [1, 2, 1, 2, 1, 2], point_ids=ids)
    model = tmp_path / "m"
    if binary:
        pytest.importorskip("pycolmap")
        model = to_binary(model, tmp_path / "bin")
        assert not list(model.glob("*.txt"))
    code, out, err, folder = _replay(tmp_path, capsys, model)
    assert code == 0, err
    m = np.load(folder / "replay_map.npz")
    assert m["point_ids"].dtype == np.int64
    assert sorted(int(p) for p in m["point_ids"]) == ids
    assert np.max(_map_error(folder, truth)) < 1e-9


def test_a_binary_model_replays_like_its_text(tmp_path, capsys):
    pytest.importorskip("pycolmap")
    write_model(tmp_path / "m", NAMES6, [1, 2, 1, 2, 1, 2])
    code, _, err, folder = _replay(tmp_path, capsys, tmp_path / "m")
    assert code == 0, err
    text_map = np.load(folder / "replay_map.npz")
    model = to_binary(tmp_path / "m", tmp_path / "bin")
    cfg = replay_config(tmp_path, model)
    assert main(["replay", str(cfg), "--out", str(tmp_path / "out-bin"), "--quiet"]) == 0
    bin_map = np.load(tmp_path / "out-bin" / "replay_map.npz")
    np.testing.assert_array_equal(np.sort(bin_map["point_ids"]), np.sort(text_map["point_ids"]))
    np.testing.assert_allclose(bin_map["points"][np.argsort(bin_map["point_ids"])],
                               text_map["points"][np.argsort(text_map["point_ids"])],
                               atol=1e-9)


def test_an_id_outside_int64_is_refused_naming_the_line(tmp_path, capsys):
    write_model(tmp_path / "m", NAMES6, [1] * 6, point_ids=[2**63 + k for k in range(40)])
    code, out, err, folder = _replay(tmp_path, capsys, tmp_path / "m")
    assert code == 2
    assert err.strip() == (
        f"nlpplan: error: {tmp_path / 'm' / 'images.txt'}, line 3: expected X Y POINT3D_ID "
        "triples of numbers (the ids integers in the 64-bit range) for image 1")
    assert not folder.exists() and _left(tmp_path) == []


def test_duplicate_image_names_are_refused(tmp_path, capsys):
    write_model(tmp_path / "m", ["a", "b", "a", "c", "d", "e"], [1] * 6)
    code, out, err, folder = _replay(tmp_path, capsys, tmp_path / "m")
    assert code == 2
    assert err.strip() == (f"nlpplan: error: {tmp_path / 'm' / 'images.txt'}, line 6: "
                           "duplicate image NAME 'a' (also on line 2); every image needs its "
                           "own name")
    assert not folder.exists()


def test_quiet_silences_every_step_line(tmp_path, capsys):
    write_model(tmp_path / "m", NAMES6, [1, 2, 1, 2, 1, 2])
    code, out, err, folder = _replay(tmp_path, capsys, tmp_path / "m", "--quiet")
    assert code == 0
    assert err == ""
    assert out.splitlines() == [out.splitlines()[0]] and out.startswith("synth: 40 map")
    assert (folder / "result.json").is_file()


def test_a_closed_pipe_ends_quietly_and_keeps_the_run(tmp_path):
    write_model(tmp_path / "m", NAMES6, [1, 2, 1, 2, 1, 2])
    cfg = replay_config(tmp_path, tmp_path / "m")
    out = tmp_path / "out"
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get(
        "PYTHONPATH", "")])}
    proc = subprocess.Popen([sys.executable, "-m", "nlpplan", "replay", str(cfg), "--out",
                             str(out)], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            env=env, cwd=tmp_path)
    first = proc.stdout.readline()  # `| head -1`
    proc.stdout.close()
    err = proc.stderr.read().decode()
    assert proc.wait(timeout=300) == 0, err
    assert first.decode().startswith("  im_0: N = 0")
    assert "Broken pipe" not in err and "Traceback" not in err and "Exception" not in err
    assert json.loads((out / "result.json").read_text())["replay"]["final"]["n_points"] == 40


# ------------------------------------------------------------------------- Session ids
def _session():
    cfg = load_config(ROOT / "configs/pointcloud.yaml", ["scene.n_points=30"])
    return session_from_config(cfg), cfg


@pytest.mark.parametrize("pid", [2**63, -(2**63) - 1, np.uint64(2**63)])
def test_a_point_id_outside_int64_is_refused_before_anything_is_recorded(pid):
    s, _ = _session()
    s.add_image("a", np.eye(3), [0, 0, 0], {5: (100.0, 100.0)})
    with pytest.raises(SessionError, match=r"point id -?\d+ is outside the 64-bit signed "
                                           r"range \[-2\^63, 2\^63 - 1\]"):
        s.add_image("b", np.eye(3), [1, 0, 0], {5: (90.0, 100.0), pid: (1.0, 1.0)})
    assert s.n_images == 1 and s.map.image_ids == ["a"] and list(s.map.tracks) == [5]
    s.add_image("b", np.eye(3), [1, 0, 0], {5: (90.0, 100.0)})  # the session goes on
    assert s.n_images == 2


def test_point_ids_beyond_float_precision_enter_the_map_exactly():
    from colmap_synth import CAMERAS, project, wall_points

    s, cfg = _session()
    X = wall_points(12)
    ids = [BIG + k for k in range(12)]
    w, h, fx, fy, cx, cy = CAMERAS[1]
    from nlpplan.model.camera import Intrinsics

    cam = Intrinsics(fx, fy, cx, cy, w, h)
    for k in range(3):
        c = np.array([0.5 * k, 0.0, 0.0])
        uv, inside = project(CAMERAS[1], np.eye(3), c, X)
        s.add_image(k, np.eye(3), c, {ids[i]: uv[i] for i in np.flatnonzero(inside)},
                    camera=cam)
    assert sorted(s.map.ids.tolist()) == ids
    assert all(type(p) is int for p in s.map.ids.tolist())


def test_unhashable_image_ids_and_a_failed_add_leave_the_session_as_it_was(monkeypatch):
    s, _ = _session()
    with pytest.raises(SessionError, match="image_id must be hashable"):
        s.add_image(np.arange(3), np.eye(3), [0, 0, 0], {})
    s.add_image("a", np.eye(3), [0, 0, 0], {1: (10.0, 10.0)})

    def boom(*a, **k):
        raise RuntimeError("adjustment failed")

    monkeypatch.setattr(s.map, "_enter_new", boom)
    with pytest.raises(RuntimeError):
        s.add_image("b", np.eye(3), [1, 0, 0], {1: (5.0, 10.0), 2: (3.0, 3.0)})
    assert s.map.image_ids == ["a"] and len(s.map.cameras) == 1
    assert s.map.tracks == {1: [(0, 10.0, 10.0)]}


def test_estimated_poses_take_one_camera():
    pytest.importorskip("gtsam")
    cfg = load_config(ROOT / "configs/localization.yaml", ["receding.enabled=false"])
    s = session_from_config(cfg)
    other = cfg.camera.intrinsics().__class__(800.0, 800.0, 400.0, 300.0, 800.0, 600.0)
    with pytest.raises(SessionError, match="PoseOptions.mode estimated adjusts every image "
                                           "with one camera"):
        s.add_image("a", np.eye(3), [0, 0, 0], {1: (10.0, 10.0)}, camera=other)
    assert s.n_images == 0
    with pytest.raises(SessionError, match="camera must be an Intrinsics"):
        s.add_image("a", np.eye(3), [0, 0, 0], {}, camera=(500, 500))
