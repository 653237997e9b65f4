"""A rig's outputs: the config's ``rig:``, result.json's ``rig_views``, the COLMAP model
(one camera per rig camera, one image per camera and waypoint, COLMAP's rig and frames read
back with pycolmap) and the TUM trajectory of the body."""

from __future__ import annotations

import builtins

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from nlpplan.app.config.loader import config_from_dict
from nlpplan.app.options import planner_options
from nlpplan.errors import ConfigError
from nlpplan.model.camera import Intrinsics
from nlpplan.model.rig import RigCamera

INTR = Intrinsics(500.0, 500.0, 320.0, 240.0, 640.0, 480.0)
INTR2 = Intrinsics(400.0, 420.0, 300.0, 250.0, 600.0, 500.0, k1=0.01, k2=0.002)
DOWN = ((1.0, 0.0, 0.0), (0.0, 0.0, -1.0), (0.0, 1.0, 0.0))  # camera z = body y (down)


def test_config_rig_takes_the_camera_keys_it_does_not_give():
    cfg = config_from_dict({"camera": {"fx": 450, "sigma": 0.7},
                            "rig": [{}, {"position": [0.1, 0, 0], "fy": 300, "sigma": 2.0},
                                    {"rotation": [list(r) for r in DOWN]}]})
    rig = planner_options(cfg).rig
    assert [c.intrinsics.fx for c in rig] == [450.0, 450.0, 450.0]
    assert rig[1].intrinsics.fy == 300.0 and rig[0].intrinsics.fy == 500.0
    assert [c.sigma for c in rig] == [0.7, 2.0, 0.7]
    assert rig[1].position == (0.1, 0.0, 0.0) and rig[0].is_body
    np.testing.assert_array_equal(rig[2].rotation_matrix, np.array(DOWN))
    # the first camera is the planning camera
    opts = planner_options(cfg)
    assert opts.sigma == 0.7 and opts.intrinsics == rig[0].intrinsics
    assert config_from_dict(cfg.to_dict()).rig == cfg.rig  # round trip


@pytest.mark.parametrize("rig, word", [
    ([{"fx": -1}], r"rig\[0\]\.fx"),
    ([{}, {"rotation": [[1, 0, 0], [0, 1, 0], [0, 0, 2]]}], r"rig\[1\]\.rotation"),
    ([{"rotation": "eye"}], r"rig\[0\]\.rotation"),
    ([{"pos": [0, 0, 0]}], r"rig\[0\]\.pos"),
    ([{"position": [0, 0]}], r"rig\[0\]\.position"),
    ({"fx": 1}, "rig"),
    ([{"model": "opencv"}], r"rig\[0\]\.distortion"),
])
def test_bad_rig_entries_name_the_key(rig, word):
    with pytest.raises(ConfigError, match=word):
        config_from_dict({"rig": rig})


def body_poses(M=4, seed=3):
    rng = np.random.default_rng(seed)
    R = Rotation.random(M, random_state=seed).as_matrix()
    return R, rng.normal(0, 2, (M, 3))


RIG = (RigCamera(INTR, 1.0, position=(0.05, 0.0, 0.0)),
       RigCamera(INTR2, 1.5, rotation=tuple(np.array(DOWN).ravel()), position=(0.0, 0.2, 0.1)))


def expected_image_poses(R, c):
    """world-to-camera rotation and translation of every (waypoint, camera), composed here."""
    out = {}
    for k in range(len(R)):
        for i, cam in enumerate(RIG):
            Rc = np.array(cam.rotation).reshape(3, 3) @ R[k]
            cc = c[k] + R[k].T @ np.array(cam.position)
            out[f"plan_{k:03d}_cam{i}.png"] = (Rc, -Rc @ cc, i + 1)
    return out


def check_model(folder, R, c, rigs: bool):
    import pycolmap

    rec = pycolmap.Reconstruction(str(folder))
    assert rec.num_cameras() == 2 and rec.num_images() == 2 * len(R)
    assert rec.cameras[2].width == 600 and rec.cameras[2].params[0] == 400.0
    expected = expected_image_poses(R, c)
    for im in rec.images.values():
        Rc, t, cid = expected[im.name]
        pose = im.cam_from_world()
        np.testing.assert_allclose(pose.rotation.matrix(), Rc, atol=1e-12)
        np.testing.assert_allclose(pose.translation, t, atol=1e-12)
        assert im.camera_id == cid
    if rigs:  # one rig of both cameras; a frame per waypoint holding its two images
        assert rec.num_rigs() == 1 and rec.num_frames() == len(R)
        assert all(len(list(f.data_ids)) == 2 for f in rec.frames.values())


def test_rig_colmap_model_and_body_tum(tmp_path):
    pytest.importorskip("pycolmap")
    from nlpplan.app.rig_export import export_rig_plan

    R, c = body_poses()
    X = np.random.default_rng(0).normal(0, 1, (7, 3))
    names = export_rig_plan(tmp_path, RIG, c, R, X)
    check_model(tmp_path / names["colmap_plan"], R, c, rigs=True)
    rows = np.loadtxt(tmp_path / names["trajectory_tum"])  # the body's poses
    np.testing.assert_allclose(rows[:, 1:4], c, atol=1e-12)
    q = rows[:, [4, 5, 6, 7]]  # qx qy qz qw, camera (body) to world
    np.testing.assert_allclose(Rotation.from_quat(q).as_matrix(), np.swapaxes(R, 1, 2),
                               atol=1e-12)


def test_rig_colmap_model_without_pycolmap_is_the_same_text_model(tmp_path, monkeypatch):
    pytest.importorskip("pycolmap")
    from nlpplan.app.rig_export import write_rig_colmap_plan

    real = builtins.__import__

    def no_pycolmap(name, *args, **kw):
        if name == "pycolmap":
            raise ImportError(name)
        return real(name, *args, **kw)

    R, c = body_poses(3)
    monkeypatch.setattr(builtins, "__import__", no_pycolmap)
    write_rig_colmap_plan(tmp_path, RIG, R, c, np.zeros((2, 3)))
    monkeypatch.undo()
    assert not (tmp_path / "rigs.txt").exists()
    check_model(tmp_path, R, c, rigs=False)


def test_plan_report_rig_views_compose_the_body_and_the_extrinsics():
    from nlpplan.planner import Planner, PlannerOptions
    from nlpplan.solvers import SolverOptions

    rng = np.random.default_rng(1)
    X = rng.uniform([-1, 3, -0.5], [1, 5, 0.5], (20, 3))
    from nlpplan.model.camera import rotation_numeric
    from nlpplan.model.information import information_from_views

    hist = [np.array([2.0, 0, 0]), np.array([1.5, 0, 0.1])]
    L0 = information_from_views(INTR, X, [rotation_numeric(h, X.mean(0), (0, 0, 1))
                                          for h in hist], hist, 1.0)
    planner = Planner(PlannerOptions(INTR, rig=RIG, orientation="yaw", waypoints=2,
                                     solver=SolverOptions(name="lm", compiled=False)), 20)
    data = planner.data(X, L0, hist[-1], np.array([-1.5, 0, 0.2]), X.mean(0))
    problem, _ = planner.problem_and_solver()
    x = problem.initial_variables(problem.straight_waypoints(data.start, data.goal), data)
    rep = planner.evaluate(x, data)
    R, P = np.array(rep["rotations"]), np.array(rep["path"])
    views = rep["rig_views"]
    assert len(views) == len(P) and all(len(v) == 2 for v in views)
    for k in range(len(P)):
        for i, cam in enumerate(RIG):
            Rc = np.array(cam.rotation).reshape(3, 3) @ R[k]
            np.testing.assert_allclose(views[k][i]["rotation"], Rc, atol=1e-14)
            np.testing.assert_allclose(views[k][i]["centre"],
                                       P[k] + R[k].T @ np.array(cam.position), atol=1e-14)


def test_a_rig_read_from_a_colmap_model_is_the_rig_written(tmp_path):
    pytest.importorskip("pycolmap")
    from nlpplan.app.rig_export import write_rig_colmap_plan
    from nlpplan.scenes.colmap_rig import model_rig

    R, c = body_poses(3)
    # a body whose first camera is off the body: COLMAP's rig frame is that camera's
    rig = (RigCamera(INTR, 1.0, rotation=tuple(Rotation.from_rotvec([0, 0.2, 0])
                                              .as_matrix().ravel()), position=(0.1, 0, 0)),
           *RIG)
    write_rig_colmap_plan(tmp_path, rig, R, c)
    got, camera_of = model_rig(tmp_path, 0.8)
    assert len(got) == 3 and all(cam.sigma == 0.8 for cam in got) and got[0].is_body
    assert camera_of == {f"plan_{k:03d}_cam{i}.png": i for k in range(3) for i in range(3)}
    # the same cameras at every waypoint: each body pose of the model (the first camera's)
    # composed with the rig read gives the poses the plan's rig gives
    from nlpplan.model.rig import camera_pose, rig_poses

    want = rig_poses(rig, R, c)
    for k in range(3):
        Rb, pb = want[k][0]  # the first camera's pose is the model's rig frame
        for i, cam in enumerate(got):
            Rc, cc = camera_pose(cam, Rb, pb)
            np.testing.assert_allclose(Rc, want[k][i][0], atol=1e-12)
            np.testing.assert_allclose(cc, want[k][i][1], atol=1e-12)
    # fx != fy with radial distortion is COLMAP's OPENCV with p1 = p2 = 0: the same camera
    a = got[2].intrinsics
    assert (a.model, a.p1, a.p2) == ("opencv", 0.0, 0.0)
    assert [getattr(a, k) for k in ("fx", "fy", "cx", "cy", "width", "height", "k1", "k2")] \
        == [getattr(INTR2, k) for k in ("fx", "fy", "cx", "cy", "width", "height", "k1", "k2")]


def test_rig_model_needs_a_colmap_scene():
    with pytest.raises(ConfigError, match="rig: model"):
        config_from_dict({"rig": "model"})


@pytest.mark.slow
def test_a_stereo_run_writes_the_rig_views_model_and_reports_their_uncertainty(tmp_path):
    import json
    from pathlib import Path

    import reference as ref
    from nlpplan.app.cli import main
    from nlpplan.model.information import matrix_from_sym3

    root = Path(__file__).resolve().parents[2]
    out = tmp_path / "run"
    assert main(["run", str(root / "configs/stereo.yaml"), "--out", str(out), "--quiet",
                 "--set", "solver.compiled=false", "--set", "output.figures=false"]) == 0
    o = json.loads((out / "result.json").read_text())["optimized"]
    R, P = np.array(o["rotations"]), np.array(o["path"])
    for Rb, p, views in zip(R, P, o["rig_views"], strict=True):
        np.testing.assert_allclose(views[0]["centre"], p, atol=1e-14)
        np.testing.assert_allclose(views[1]["centre"], p + Rb.T @ [0.12, 0, 0], atol=1e-14)
        np.testing.assert_allclose(views[1]["rotation"], Rb, atol=1e-14)
    # U from the cameras' poses of result.json, in numpy
    scene = np.load(out / "scene.npz")
    K = np.array([[500.0, 0, 320], [0, 500, 240], [0, 0, 1]])
    Ls = [ref.information(K, 0.0, 0.0, 640, 480, np.array(v["rotation"]),
                          np.array(v["centre"]), scene["points"], 1.0, None)
          for views in o["rig_views"][1:] for v in views]
    prior = scene["prior"] if scene["prior"].ndim == 3 else matrix_from_sym3(scene["prior"])
    np.testing.assert_allclose(o["uncertainty"], ref.uncertainty(prior, Ls), rtol=1e-6)
    pycolmap = pytest.importorskip("pycolmap")
    rec = pycolmap.Reconstruction(str(out / "colmap_plan"))
    assert rec.num_cameras() == 2 and rec.num_images() == 2 * len(P)
    assert rec.num_rigs() == 1 and rec.num_frames() == len(P)
