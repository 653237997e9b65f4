"""COLMAP reader and scene: a hand-made model with hand-computed values, the real models'
reprojection errors, priors against finite differences of an independent projection, the
config's COLMAP defaults and end-to-end runs."""

from __future__ import annotations

import json
import math
import time
from pathlib import Path

import numpy as np
import pytest

import reference as ref
from nlpplan.app.cli import main
from nlpplan.app.config import ConfigError, config_from_dict, load_config
from nlpplan.app.scene import build_scene
from nlpplan.model.information import matrix_from_sym3
from nlpplan.scenes.colmap import (
    ColmapError,
    estimate_up,
    filter_points,
    planning_camera,
    read_cameras,
    read_model,
    track_prior,
)

ROOT = Path(__file__).resolve().parents[2]
DATA = ROOT / "data"

# ------------------------------------------------------------------------------------------
# A tiny model, every number computed by hand:
#   camera 1 PINHOLE fx 100 fy 120 cx 50 cy 40, 100 x 80;
#   camera 2 SIMPLE_RADIAL f 200 cx 100 cy 80 k 0.1, 200 x 160.
#   image 5 "b.png" (cam 1): identity pose, centre (0, 0, 0);
#   image 3 "a.png" (cam 2): identity rotation, t = (-1, 0, 0), centre (1, 0, 0);
#   image 4 "d.png" (cam 1): no keypoints (empty line);
#   image 9 "c.png" (cam 1): 90 deg about y, q = (sqrt 1/2, 0, sqrt 1/2, 0),
#       R = [[0, 0, 1], [0, 1, 0], [-1, 0, 0]], t = (1, 2, 3), centre -R^T t = (3, -2, -1).
#   point 11 at (0.5, 0.4, 2): in b, m = (0.25, 0.2) -> (75, 64); in a, Y = (-0.5, 0.4, 2),
#       m = (-0.25, 0.2), r^2 = 0.1025, factor 1.01025 -> (49.4875, 120.41).
#   point 7 at (-1, -2, 1): in c, Y = (2, 0, 4), m = (0.5, 0) -> (100, 40), stored twice.
R_C = np.array([[0.0, 0, 1], [0, 1, 0], [-1, 0, 0]])
TINY = {
    "cameras.txt": """# Camera list with one line of data per camera:
#   CAMERA_ID, MODEL, WIDTH, HEIGHT, PARAMS[]
1 PINHOLE 100 80 100 120 50 40
2 SIMPLE_RADIAL 200 160 200 100 80 0.1
""",
    "images.txt": f"""# Image list with two lines of data per image:
#   IMAGE_ID, QW, QX, QY, QZ, TX, TY, TZ, CAMERA_ID, NAME
5 1 0 0 0 0 0 0 1 b.png
10 10 -1 75 64 11
4 1 0 0 0 0 0 5 1 d.png

3 1 0 0 0 -1 0 0 2 a.png
49.4875 120.41 11
9 {math.sqrt(0.5)!r} 0 {math.sqrt(0.5)!r} 0 1 2 3 1 c.png
100 40 7 100 40 7 5 5 -1
""",
    "points3D.txt": """# 3D point list with one line of data per point:
#   POINT3D_ID, X, Y, Z, R, G, B, ERROR, TRACK[] as (IMAGE_ID, POINT2D_IDX)
11 0.5 0.4 2 255 0 0 0.1 5 1 3 0
7 -1 -2 1 0 255 0 0.2 9 0 9 1
""",
}


def write_model(folder: Path, files: dict | None = None, **replace: str) -> Path:
    """Write the tiny model (or ``files``) to ``folder``; ``replace`` swaps whole files."""
    folder.mkdir(parents=True, exist_ok=True)
    for name, text in {**(files or TINY), **{k.replace("_", "."): v for k, v in
                                            replace.items()}}.items():
        (folder / name).write_text(text)
    return folder


def test_tiny_model_hand_values(tmp_path):
    rec = read_model(write_model(tmp_path / "m"))
    assert rec.image_names == ["a.png", "b.png", "c.png", "d.png"]  # name order
    assert rec.image_ids.tolist() == [3, 5, 9, 4]
    assert rec.image_camera_ids.tolist() == [2, 1, 1, 1]
    np.testing.assert_allclose(rec.rotations[0], np.eye(3), atol=1e-15)
    np.testing.assert_allclose(rec.rotations[2], R_C, atol=1e-15)
    np.testing.assert_allclose(rec.centres, [[1, 0, 0], [0, 0, 0], [3, -2, -1], [0, 0, -5]],
                               atol=1e-14)
    assert rec.point_ids.tolist() == [11, 7]
    np.testing.assert_array_equal(rec.points, [[0.5, 0.4, 2], [-1, -2, 1]])
    np.testing.assert_array_equal(rec.colors, [[255, 0, 0], [0, 255, 0]])
    np.testing.assert_array_equal(rec.errors, [0.1, 0.2])
    # tracks: point 11 in b (keypoint 1) and a (keypoint 0); point 7 twice in c
    assert rec.track_point.tolist() == [0, 0, 1, 1]
    assert rec.track_image.tolist() == [1, 0, 2, 2]
    np.testing.assert_array_equal(rec.track_xy, [[75, 64], [49.4875, 120.41], [100, 40],
                                                 [100, 40]])
    assert rec.track_lengths().tolist() == [2, 1]  # distinct images
    # the projection reproduces the hand-computed pixels
    np.testing.assert_allclose(rec.reprojection_errors(), 0.0, atol=1e-10)
    cams = rec.cameras
    assert cams[1].parameters() == {"fx": 100, "fy": 120, "cx": 50, "cy": 40, "k1": 0.0,
                                    "k2": 0.0}
    assert cams[2].intrinsics().k1 == 0.1 and cams[2].intrinsics().fy == 200
    assert cams[2].camera_fields()["distortion"] == (0.1, 0.0)


def test_tiny_prior_and_filters(tmp_path):
    rec = read_model(write_model(tmp_path / "m"))
    with pytest.raises(ColmapError, match=r"point 7 .* fewer than two images.*min_track"):
        track_prior(rec, 1.0)
    kept, notes = filter_points(rec, min_track=2)
    assert kept.point_ids.tolist() == [11] and "dropped 1 of 2" in notes[0]
    assert kept.track_point.tolist() == [0, 0] and kept.track_image.tolist() == [1, 0]
    kept, notes = filter_points(rec, max_error=0.15)
    assert kept.point_ids.tolist() == [11] and "dropped 1 of 2" in notes[0]
    with pytest.raises(ColmapError, match="dropped all 2 points"):
        filter_points(rec, min_track=3)
    # point 11: J of image b at m = (0.25, 0.2), depth 2, fx 100, fy 120:
    # du/dX = fx/z (1, 0, -mx), dv/dX = fy/z (0, 1, -my)
    J_b = np.array([[50.0, 0, -12.5], [0, 60.0, -12.0]])
    L = track_prior(kept, sigma=2.0)
    L_b = J_b.T @ J_b / 4.0
    J_a = ref.jacobian(np.array([[200.0, 0, 100], [0, 200, 80], [0, 0, 1]]), 0.1, 0.0,
                       np.eye(3), np.array([1.0, 0, 0]), kept.points)[0]
    np.testing.assert_allclose(matrix_from_sym3(L)[0], L_b + J_a.T @ J_a / 4.0, rtol=1e-7)
    # regularization makes a one-image point usable
    L = track_prior(rec, 1.0, regularization=1e-3)
    assert np.all(np.linalg.eigvalsh(matrix_from_sym3(L)) > 0)


@pytest.mark.parametrize(("files", "fragment"), [
    ({"cameras.txt": "1 FULL_OPENCV 100 80 100 100 50 40 0 0 0 0 0 0 0 0\n"},
     "camera model 'FULL_OPENCV' is not supported; supported models: SIMPLE_PINHOLE, "
     "PINHOLE, SIMPLE_RADIAL, RADIAL, OPENCV, OPENCV_FISHEYE"),
    ({"cameras.txt": "1 PINHOLE 100 80 100 50 40\n"},
     "a PINHOLE camera has 4 parameters (fx, fy, cx, cy), got 3"),
    ({"cameras.txt": "1 PINHOLE 100 80 -100 120 50 40\n"}, "focal length fx must be > 0"),
    ({"cameras.txt": "# nothing\n"}, "no camera"),
    ({"points3D.txt": "11 0.5 0.4 2 255 0 0 0.1 5 1 8 0\n"},
     "IMAGE_ID 8 in the track is not in images.txt"),
    ({"points3D.txt": "11 0.5 0.4 2 255 0 0 0.1 5 7 3 0\n"},
     "POINT2D_IDX 7 is out of range for image 5"),
    ({"points3D.txt": "11 0.5 0.4 2 255 0 0 0.1 5\n"}, "line 1: expected POINT3D_ID X Y Z"),
    ({"points3D.txt": "11 0.5 x 2 255 0 0 0.1 5 1 3 0\n"}, "line 1: every entry must be"),
    ({"points3D.txt": "11.5 0.5 0.4 2 255 0 0 0.1 5 1 3 0\n"}, "must be integers"),
    ({"points3D.txt": "11 0.5 0.4 2 255 0 0 0.1 5 1 3 0\n11 0 0 1 0 0 0 0 5 1 3 0\n"},
     "duplicate POINT3D_ID 11"),
    ({"images.txt": "5 1 0 0 0 0 0 0 7 b.png\n\n"}, "CAMERA_ID 7 is not in cameras.txt"),
    ({"images.txt": "5 1 0 0 0 0 0 0 1 b.png\n1 2\n"}, "line 2: expected X Y POINT3D_ID"),
    ({"images.txt": "5 0 0 0 0 0 0 0 1 b.png\n\n"}, "the quaternion is zero"),
    ({"images.txt": "5 1 0 0 0 0 0 1 b.png\n\n"}, "line 1: expected IMAGE_ID QW"),
])
def test_malformed_models_name_file_and_problem(tmp_path, files, fragment):
    folder = write_model(tmp_path / "m", {**TINY, **files})
    with pytest.raises(ColmapError) as info:
        read_model(folder)
    assert fragment in str(info.value)
    assert str(folder) in str(info.value)  # names the file


def test_inconsistent_point_ids_are_a_note(tmp_path):
    folder = write_model(tmp_path / "m",
                         points3D_txt="11 0.5 0.4 2 255 0 0 0.1 5 0 3 0\n")
    rec = read_model(folder)
    assert rec.track_xy.tolist() == [[10, 10], [49.4875, 120.41]]  # keypoint 0 of b
    assert len(rec.notes) == 1 and rec.notes[0].startswith("1 of 2 track entries of "
                                                           "points3D.txt disagree")
    assert "keypoint 0 of image 5 belongs to point -1 there, not to 11" in rec.notes[0]


def test_missing_files(tmp_path):
    folder = tmp_path / "m"
    folder.mkdir()
    with pytest.raises(ColmapError, match="cameras.txt: not found"):
        read_model(folder)
    with pytest.raises(ColmapError, match="not a folder"):
        read_model(tmp_path / "nope")


def test_all_supported_models(tmp_path):
    lines = {"SIMPLE_PINHOLE": "1 SIMPLE_PINHOLE 100 80 90 50 40",
             "PINHOLE": "1 PINHOLE 100 80 90 95 50 40",
             "SIMPLE_RADIAL": "1 SIMPLE_RADIAL 100 80 90 50 40 -0.1",
             "RADIAL": "1 RADIAL 100 80 90 50 40 -0.1 0.02",
             "OPENCV": "1 OPENCV 100 80 90 95 50 40 -0.1 0.02 0.001 -0.002",
             "OPENCV_FISHEYE": "1 OPENCV_FISHEYE 100 80 90 95 50 40 0.1 -0.02 0.003 -0.004"}
    expect = {"SIMPLE_PINHOLE": (90, 90, 0, 0), "PINHOLE": (90, 95, 0, 0),
              "SIMPLE_RADIAL": (90, 90, -0.1, 0), "RADIAL": (90, 90, -0.1, 0.02),
              "OPENCV": (90, 95, -0.1, 0.02, 0.001, -0.002),
              "OPENCV_FISHEYE": (90, 95, 0.1, -0.02, 0.003, -0.004)}
    for model, line in lines.items():
        (tmp_path / "cameras.txt").write_text(line + "\n")
        intr = read_cameras(tmp_path / "cameras.txt")[1].intrinsics()
        assert (intr.fx, intr.fy, *intr.distortion) == expect[model] if intr.distorted else \
            (intr.fx, intr.fy, intr.k1, intr.k2) == expect[model]
        assert (intr.cx, intr.cy, intr.width, intr.height) == (50, 40, 100, 80)


# ------------------------------------------------------------------------------------------
# The real models


@pytest.fixture(scope="module")
def lund():
    # CPU seconds, not wall: a loaded machine (a parallel test run) stretches the wall time
    t0 = time.process_time()
    rec = read_model(DATA / "lund_door")
    return rec, time.process_time() - t0


def test_real_models_load_fast_and_whole(lund):
    rec, seconds = lund
    assert seconds < 3.0  # ~0.2 s here; vectorized parsing
    assert (rec.n_points, rec.n_images) == (11384, 12)
    assert rec.track_point.size == 73327
    crane = read_model(DATA / "crane_mast")
    assert (crane.n_points, crane.n_images) == (2122, 8)


@pytest.mark.parametrize("name", ["lund_door", "crane_mast"])
def test_reprojection_of_stored_observations(name, lund):
    rec = lund[0] if name == "lund_door" else read_model(DATA / name)
    err = rec.reprojection_errors()
    assert np.median(err) < 1.0
    # consistent with COLMAP's own per-point mean errors
    assert abs(np.median(err) - np.median(rec.errors)) < 0.15
    if name == "lund_door":  # no half-pixel shift: shifting the principal point is worse
        import dataclasses

        shifted = dataclasses.replace(rec.cameras[1], params=(2435.38, 647.5, 967.5,
                                                              -0.0336422))
        rec2 = dataclasses.replace(rec, cameras={1: shifted})
        assert np.median(rec2.reprojection_errors()) > np.median(err) + 0.1


def test_prior_of_real_points_against_finite_differences(lund):
    """L_i = sum over the images of the track of J^T J / sigma^2, with J from central
    differences of an independent numpy projection at the image's real pose."""
    rec = lund[0]
    sigma = 0.7
    L = matrix_from_sym3(track_prior(rec, sigma))
    rng = np.random.default_rng(3)
    cam = rec.cameras[1].parameters()
    K = np.array([[cam["fx"], 0, cam["cx"]], [0, cam["fy"], cam["cy"]], [0, 0, 1.0]])
    for i in rng.choice(rec.n_points, 6, replace=False):
        images = np.unique(rec.track_image[rec.track_point == i])
        expect = np.zeros((3, 3))
        for k in images:
            J = ref.jacobian(K, cam["k1"], cam["k2"], rec.rotations[k], rec.centres[k],
                             rec.points[i:i + 1], h=1e-5)[0]
            expect += J.T @ J / sigma**2
        np.testing.assert_allclose(L[i], expect, rtol=1e-5, atol=1e-8 * np.abs(expect).max())


def test_crane_mast_filters_say_how_many():
    rec = read_model(DATA / "crane_mast")
    kept, notes = filter_points(rec, min_track=3, max_error=2.0, box_percentile=1.0)
    assert len(notes) == 3
    dropped = [int(n.split("dropped ")[1].split(" ")[0]) for n in notes]
    assert sum(dropped) == rec.n_points - kept.n_points > 0
    assert dropped[0] == int((rec.track_lengths() < 3).sum())
    assert kept.points[:, 2].max() < rec.points[:, 2].max()  # the far outliers are gone


def test_estimate_up():
    up = estimate_up(read_model(DATA / "lund_door"))
    assert up @ np.array([0.0, -1.0, 0.0]) > 0.99


# ------------------------------------------------------------------------------------------
# Config and scene


def test_config_takes_the_model_camera_unless_told_otherwise(tmp_path):
    base = {"scene": {"kind": "colmap", "path": str(DATA / "lund_door")},
            "path": {"goal": [1, 0, 8]}}
    cfg = config_from_dict(base)
    assert (cfg.camera.fx, cfg.camera.cx, cfg.camera.height) == (2435.38, 648.0, 1936.0)
    assert cfg.camera.distortion == (-0.0336422, 0.0)
    assert cfg.path.history is None
    # the resolved config round-trips (the camera fields now agree with the model)
    again = config_from_dict(json.loads(json.dumps(cfg.to_dict())))
    assert again == cfg
    assert cfg.with_overrides({"cost.alpha": 2e-5}).camera == cfg.camera
    with pytest.raises(ConfigError, match=r"^camera\.fx: 500 differs from the COLMAP model's "
                                          r"camera \(2435\.38\).*scene\.intrinsics: config"):
        config_from_dict({**base, "camera": {"fx": 500}})
    own = config_from_dict({**base, "camera": {"fx": 500},
                            "scene": {**base["scene"], "intrinsics": "config"}})
    assert own.camera.fx == 500 and own.camera.width == 640
    # a model with several cameras: the camera of the last image by name
    write_model(tmp_path / "m")
    assert planning_camera(tmp_path / "m").camera_id == 1  # d.png is camera 1
    cfg = config_from_dict({"scene": {"kind": "colmap", "path": str(tmp_path / "m")}})
    assert cfg.camera.fx == 100 and cfg.camera.fy == 120


@pytest.mark.parametrize(("data", "fragment"), [
    ({"scene": {"kind": "cloud", "min_track": 2}},
     "scene.min_track: only used when scene.kind is 'colmap'"),
    ({"scene": {"kind": "colmap", "path": "M", "min_track": 0}},
     "scene.min_track: expected an integer >= 1 or null, got 0"),
    ({"scene": {"kind": "colmap", "path": "M", "max_error": -1}},
     "scene.max_error: expected a number > 0 or null, got -1"),
    ({"scene": {"kind": "colmap", "path": "M", "box_percentile": 50}},
     "scene.box_percentile: expected a number in [0, 50) or null, got 50"),
    ({"scene": {"kind": "colmap", "path": "M", "intrinsics": "camera"}},
     "scene.intrinsics: expected one of 'model', 'config', got 'camera'"),
    ({"scene": {"kind": "colmap", "path": "M"}, "camera": {"distortion": [0.1, 0]}},
     "camera.distortion: [0.1, 0] differs from the COLMAP model's camera"),
])
def test_colmap_config_errors(tmp_path, data, fragment):
    write_model(tmp_path / "M")
    with pytest.raises(ConfigError) as info:
        config_from_dict(data, tmp_path)
    assert str(info.value).startswith(fragment)


def test_malformed_model_camera_is_a_config_error(tmp_path):
    write_model(tmp_path / "M", cameras_txt="1 FISHEYE 10 10 1 1 1\n")
    with pytest.raises(ConfigError, match=r"^scene\.path: .*'FISHEYE' is not supported"):
        config_from_dict({"scene": {"kind": "colmap", "path": "M"}}, tmp_path)


def test_scene_history_from_model_or_config():
    base = {"scene": {"kind": "colmap", "path": str(DATA / "crane_mast")},
            "path": {"goal": [-7, 0, 2]}, "camera": {"up": [0, -1, 0]}}
    scene = build_scene(config_from_dict(base))
    rec = read_model(DATA / "crane_mast")
    np.testing.assert_allclose(scene.history, rec.centres)
    np.testing.assert_allclose(scene.history_rotations, rec.rotations)
    assert scene.n_points == 2122 and scene.points_true is None
    assert rec.track_lengths().sum() == len(set(zip(rec.track_image, rec.track_point,
                                                   strict=True)))
    assert any("crane_mast_8.jpg (the start)" in n for n in scene.notes)
    given = config_from_dict({**base, "path": {**base["path"],
                                                "history": [[6, 0, 0], [5, 0, 0]]}})
    scene2 = build_scene(given)
    np.testing.assert_allclose(scene2.history, [[6, 0, 0], [5, 0, 0]])
    np.testing.assert_allclose(scene2.prior, scene.prior)  # the tracks' information still
    start = rec.centres[-1].tolist()
    with pytest.raises(ValueError, match="path.goal: expected a position different"):
        build_scene(config_from_dict({**base, "path": {"goal": start}}))


def _recompute_u(result, scene):
    """U of the reported paths with the independent numpy reference (hard visibility)."""
    cam = result["config"]["camera"]
    K = np.array([[cam["fx"], 0, cam["cx"]], [0, cam["fy"], cam["cy"]], [0, 0, 1.0]])
    k1, k2 = cam["distortion"]
    up, c = np.array(cam["up"], float), scene["interest"]
    out = {}
    learned = result["visibility"]["model"] == "learned"  # expected information: p_ij times
    for which in ("optimized", "straight"):
        P = np.array(result[which]["path"])
        Ls = []
        for p in P[1:]:
            R = ref.look_at(p, c, up)
            L = ref.information(K, k1, k2, cam["width"], cam["height"], R, p, scene["points"],
                                cam["sigma"], None)
            if learned:
                L = L * ref.detection_probability(scene["points"], p, R,
                                                  scene["visibility_params"],
                                                  *scene["visibility_globals"])[:, None, None]
            Ls.append(L)
        out[which] = ref.uncertainty(scene["prior"], Ls)
    return out


def test_run_on_crane_mast_end_to_end(tmp_path, capsys):
    out = tmp_path / "crane"
    code = main(["run", str(ROOT / "configs/lund_door.yaml"), "--out", str(out),
                 "--set", "scene.path=../data/crane_mast", "--set", "path.goal=[-7, 0, 2]",
                 "--set", "scene.box_percentile=1", "--set", "output.figures=false"])
    assert code == 0, capsys.readouterr().err
    result = json.loads((out / "result.json").read_text())
    scene = dict(np.load(out / "scene.npz"))
    assert result["config"]["camera"]["fx"] == 2332.47  # planned with the model's camera
    assert result["scene"]["n_points"] == scene["points"].shape[0] == 2003
    assert any("box_percentile" in n for n in result["scene"]["notes"])
    assert result["optimized"]["status"] in ("success", "acceptable")
    for which, U in _recompute_u(result, scene).items():
        assert result[which]["uncertainty"] == pytest.approx(U, rel=1e-6)
    assert result["optimized"]["cost"] <= result["straight"]["cost"]
    assert result["visibility"]["model"] == "learned"  # the default on a COLMAP map
    assert scene["visibility_params"].shape == (2003, 7)


@pytest.mark.slow
def test_lund_door_full_size(tmp_path):
    """All 11,384 points (~10-20 s)."""
    out = tmp_path / "lund"
    assert main(["run", str(ROOT / "configs/lund_door.yaml"), "--out", str(out),
                 "--set", "output.figures=false"]) == 0
    result = json.loads((out / "result.json").read_text())
    assert result["scene"]["n_points"] == 11384
    assert result["optimized"]["status"] in ("success", "acceptable")
    assert result["optimized"]["relative_uncertainty"] < result["straight"][
        "relative_uncertainty"]


def test_shipped_config_loads():
    cfg = load_config(ROOT / "configs/lund_door.yaml")
    assert Path(cfg.scene.path) == DATA / "lund_door"
    assert (DATA / "lund_door" / "LICENSE.gtsfm").is_file()
    assert (DATA / "crane_mast" / "LICENSE.gtsfm").is_file()


def test_turning_cost_starts_from_the_models_start_image(tmp_path, capsys):
    """The turning cost's first camera is the COLMAP start image's rotation (not its look-at
    one): the reported T is numpy's over that rotation and the plan's cameras."""
    out = tmp_path / "crane"
    code = main(["run", str(ROOT / "configs/lund_door.yaml"), "--out", str(out),
                 "--set", "scene.path=../data/crane_mast", "--set", "path.goal=[-7, 0, 2]",
                 "--set", "scene.box_percentile=1", "--set", "output.figures=false",
                 "--set", "cost.gamma=1e-5", "--set", "camera.orientation=yaw",
                 # the start rotation is checked: the virtual machine (a compile costs more)
                 "--set", "solver.compiled=false"])
    assert code == 0, capsys.readouterr().err
    result = json.loads((out / "result.json").read_text())
    rec = read_model(DATA / "crane_mast")
    for which in ("optimized", "straight"):
        Rs = np.array(result[which]["rotations"])
        np.testing.assert_allclose(Rs[0], rec.rotations[-1], rtol=0, atol=1e-15)
        T = (len(Rs) - 1) * sum(3 - np.trace(Rs[j + 1].T @ Rs[j]) for j in range(len(Rs) - 1))
        assert result[which]["turning_cost"] == pytest.approx(T, rel=1e-10)
    look = ref.look_at(rec.centres[-1], np.load(out / "scene.npz")["interest"],
                       np.array(result["config"]["camera"]["up"], float))
    assert np.abs(look - rec.rotations[-1]).max() > 1e-3  # the start image is no look-at
