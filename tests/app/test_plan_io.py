"""Real maps in and plans out, end to end: a binary COLMAP model plans like its text twin,
and every run folder holds the plan as a COLMAP model and a TUM trajectory that read back
(pycolmap, scipy) to the poses of result.json's path and the look-at rotations."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

import reference as ref
from nlpplan.app.cli import main

pycolmap = pytest.importorskip("pycolmap")
Rotation = pytest.importorskip("scipy.spatial.transform").Rotation

ROOT = Path(__file__).resolve().parents[2]
FAST = ["output.figures=false", "solver.max_iter=30"]
LUND = ["scene.min_track=12"]  # 1,154 of the 11,384 points


def run(config, out, *sets):
    args = ["run", str(config), "--out", str(out)]
    for s in (*FAST, *sets):
        args += ["--set", s]
    assert main(args) == 0
    return json.loads((out / "result.json").read_text())


@pytest.fixture(scope="module")
def lund_runs(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("lund")
    binary = tmp / "lund_bin"
    binary.mkdir()
    pycolmap.Reconstruction(str(ROOT / "data/lund_door")).write_binary(str(binary))
    assert not (binary / "cameras.txt").exists()
    text = run(ROOT / "configs/lund_door.yaml", tmp / "text", *LUND)
    binr = run(ROOT / "configs/lund_door.yaml", tmp / "bin", *LUND, f"scene.path={binary}")
    return tmp, text, binr


def test_binary_model_plans_like_the_text_model(lund_runs):
    _, text, binr = lund_runs
    assert binr["config"]["camera"] == text["config"]["camera"]  # the model's camera, read
    assert binr["scene"]["n_points"] == text["scene"]["n_points"] == 1154
    for which in ("optimized", "straight"):
        np.testing.assert_allclose(binr[which]["path"], text[which]["path"], rtol=0, atol=1e-9)
        assert binr[which]["cost"] == pytest.approx(text[which]["cost"], rel=1e-9)


def check_exports(folder: Path, result: dict, camera_model=None):
    cfg = result["config"]
    P = np.array(result["optimized"]["path"])
    scene = np.load(folder / "scene.npz")
    c, up = scene["interest"], np.array(cfg["camera"]["up"], float)
    R_ref = np.array([ref.look_at(p, c, up) for p in P])  # world to camera
    R_ref[0] = scene["history_rotations"][-1]  # the start: the current camera as it is
    assert {k: result["exports"][k] for k in ("colmap_plan", "trajectory_tum")} == {
        "colmap_plan": "colmap_plan", "trajectory_tum": "trajectory_tum.txt"}

    rec = pycolmap.Reconstruction(str(folder / "colmap_plan"))
    assert rec.num_images() == len(P) and rec.num_points3D() == len(scene["points"])
    for k, img in sorted(rec.images.items()):
        pose = img.cam_from_world()
        R = pose.rotation.matrix()
        np.testing.assert_allclose(R, R_ref[k - 1], atol=1e-9)
        np.testing.assert_allclose(-R.T @ pose.translation, P[k - 1], atol=1e-9)
    cam = next(iter(rec.cameras.values()))
    if camera_model is not None:
        assert cam.model.name == camera_model.model
        np.testing.assert_allclose(cam.params, camera_model.params, rtol=1e-15)
    pts = np.array([p.xyz for _, p in sorted(rec.points3D.items())])
    np.testing.assert_allclose(pts, scene["points"], rtol=1e-15)

    rows = [line.split() for line in (folder / "trajectory_tum.txt").read_text().splitlines()
            if not line.startswith("#")]
    tum = np.array(rows, dtype=float)
    np.testing.assert_array_equal(tum[:, 0], result["optimized"]["times"])  # trajectory times
    np.testing.assert_allclose(tum[:, 1:4], P, atol=1e-12)
    R_c2w = Rotation.from_quat(tum[:, 4:8]).as_matrix()  # scipy: x, y, z, w
    np.testing.assert_allclose(R_c2w, np.transpose(R_ref, (0, 2, 1)), atol=1e-9)


def test_colmap_run_exports_plan_with_the_model_camera(lund_runs):
    from nlpplan.scenes.colmap import planning_camera

    tmp, text, _ = lund_runs
    check_exports(tmp / "text", text, planning_camera(ROOT / "data/lund_door"))


def test_simulated_run_exports_plan(tmp_path):
    result = run(ROOT / "configs/pointcloud.yaml", tmp_path / "pc", "scene.n_points=40",
                 "path.waypoints=3")
    check_exports(tmp_path / "pc", result)


def test_an_opencv_model_camera_resolves_into_the_config(tmp_path):
    import shutil

    from nlpplan.app.config import config_from_dict
    from nlpplan.errors import ConfigError

    folder = tmp_path / "m"
    shutil.copytree(ROOT / "data/lund_door", folder)
    (folder / "cameras.txt").write_text(
        "1 OPENCV 1296 1936 2435.38 2440.1 648 968 -0.0336422 0.002 0.0005 -0.0003\n")
    base = {"name": "t", "scene": {"kind": "colmap", "path": str(folder)},
            "camera": {"up": [0, -1, 0]}, "path": {"goal": [1.0, 0.0, 8.0]}}
    cfg = config_from_dict(base)
    intr = cfg.camera.intrinsics()
    assert cfg.camera.model == "opencv" and intr.model == "opencv"
    assert (intr.fx, intr.fy, *intr.distortion) == (2435.38, 2440.1, -0.0336422, 0.002,
                                                    0.0005, -0.0003)
    with pytest.raises(ConfigError, match=r"camera.model: 'radial' differs from the COLMAP "
                                          r"model's camera \('opencv'\)"):
        config_from_dict({**base, "camera": {"up": [0, -1, 0], "model": "radial"}})
