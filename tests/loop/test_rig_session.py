"""A rig in an online session: images added per camera (``camera=k``), the session plans
from the body pose of the last image, the plan's ``rig_views`` compose the body and the
extrinsics; a stereo pair maps points a lone camera at the same poses would need a second
pose for."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from nlpplan.app.config import load_config
from nlpplan.app.options import planner_options, session_from_config
from nlpplan.app.scene import build_scene
from nlpplan.errors import SessionError
from nlpplan.loop.sources import SimulatedImages
from nlpplan.model.camera import look_at_rotations
from nlpplan.model.information import matrix_from_sym3

ROOT = Path(__file__).resolve().parents[2]
SETS = ["scene.n_points=30", "path.waypoints=2", "output.figures=false",
        "solver.compiled=false", "solver.name=lm",
        "rig=[{position: [0, 0, 0]}, {position: [0.5, 0, 0]}]"]


def _session():
    cfg = load_config(ROOT / "configs/pointcloud.yaml", SETS)
    scene = build_scene(cfg)
    po = planner_options(cfg)
    return cfg, scene, po, session_from_config(cfg)


def _add_body(session, po, source, scene, k, R_body, p):
    """The images of every rig camera at body pose ``(R_body, p)``, composed here."""
    for i, cam in enumerate(po.rig):
        Rc = np.array(cam.rotation).reshape(3, 3) @ R_body
        cc = p + R_body.T @ np.array(cam.position)
        obs, mask = source.capture(Rc, cc, 0, k + 1)
        session.add_image((k, i), Rc, cc, {int(j): obs[j] for j in np.flatnonzero(mask)},
                          camera=i)


def test_session_plans_from_the_body_pose_of_the_last_image():
    cfg, scene, po, session = _session()
    source = SimulatedImages(scene.points_true, po.intrinsics, po.sigma, 0)
    centres = np.asarray(scene.history, float)
    Rs = look_at_rotations(centres, scene.points.mean(0), po.up)
    for k, (R, p) in enumerate(zip(Rs, centres, strict=True)):
        _add_body(session, po, source, scene, k, R, p)
    assert session.n_images == 2 * len(centres)
    plan = session.plan()
    np.testing.assert_allclose(plan.path[0], centres[-1], atol=1e-12)  # the body, not cam 1
    np.testing.assert_allclose(plan.rotations[0], Rs[-1], atol=1e-12)
    assert len(plan.rig_views) == len(plan.path)
    for R, p, views in zip(plan.rotations, plan.path, plan.rig_views, strict=True):
        np.testing.assert_allclose(views[1][0], R, atol=1e-14)
        np.testing.assert_allclose(views[1][1], p + R.T @ np.array([0.5, 0, 0]), atol=1e-14)
    assert plan.to_dict()["rig_views"][0][1]["centre"] == list(plan.rig_views[0][1][1])


def test_a_stereo_pair_maps_points_from_one_body_pose():
    cfg, scene, po, session = _session()
    source = SimulatedImages(scene.points_true, po.intrinsics, po.sigma, 0)
    c = np.asarray(scene.history[-1], float)
    R = look_at_rotations(c[None], scene.points.mean(0), po.up)[0]
    _add_body(session, po, source, scene, 0, R, c)
    assert session.n_points > 0  # triangulated from the pair's baseline alone


def test_the_map_priors_take_each_rig_cameras_sigma():
    import reference as ref

    sets = SETS[:-1] + ["rig=[{position: [0, 0, 0]}, {position: [0.5, 0, 0], sigma: 2.5}]"]
    cfg = load_config(ROOT / "configs/pointcloud.yaml", sets)
    scene, po, session = build_scene(cfg), planner_options(cfg), session_from_config(cfg)
    source = SimulatedImages(scene.points_true, po.intrinsics, po.sigma, 0)
    centres = np.asarray(scene.history, float)
    Rs = look_at_rotations(centres, scene.points.mean(0), po.up)
    for k, (R, p) in enumerate(zip(Rs, centres, strict=True)):
        _add_body(session, po, source, scene, k, R, p)
    m = session.map
    assert m.n_points > 0 and m.sigmas == [po.rig[k % 2].sigma for k in range(len(m.sigmas))]
    # the prior of every map point: J^T J / sigma_k^2 of the images that observed it, each
    # with its camera's noise (numpy central differences of the projection)
    L = np.zeros((m.n_points, 3, 3))
    for i, pid in enumerate(m.ids):
        for k, _, _ in m.tracks[int(pid)]:
            cam = po.rig[k % 2].intrinsics
            J = ref.jacobian(cam.matrix(), cam.k1, cam.k2, m.rotations[k], m.centres[k],
                             m.points[i:i + 1])[0]
            L[i] += J.T @ J / po.rig[k % 2].sigma ** 2
    np.testing.assert_allclose(matrix_from_sym3(m.prior), L, rtol=1e-6)
    # with estimated poses (one noise in gtsam's adjustment) another noise is refused
    sets_e = sets + ["cost.poses=estimated"]
    session_e = session_from_config(load_config(ROOT / "configs/pointcloud.yaml", sets_e))
    with pytest.raises(SessionError, match="one pixel noise"):
        session_e.add_image("b", Rs[0], centres[0], {}, camera=1)
    assert session_e.n_images == 0


def test_a_rig_session_names_the_camera_index():
    cfg, scene, po, session = _session()
    R = np.eye(3)
    for bad in (None, 2, -1, True, "0"):
        with pytest.raises(SessionError, match="index of the rig's camera"):
            session.add_image("a", R, [0, 0, 0], {}, camera=bad)
    assert session.n_images == 0


def _rig_model(folder: Path):
    """The synthetic model of tests/colmap_synth.py (6 images, cameras 1 and 2 alternating,
    0.5 apart) restructured with pycolmap into one rig of both cameras (camera 2 at x = 0.5
    of camera 1) and three frames, each holding one image of each camera."""
    import pycolmap
    from colmap_synth import write_model

    names = [f"im_{k}" for k in range(6)]
    truth = write_model(folder / "text", names, [1, 2, 1, 2, 1, 2])
    rec = pycolmap.Reconstruction(str(folder / "text"))
    rig = pycolmap.Rig(rig_id=1)
    rig.add_ref_sensor(rec.cameras[1].sensor_id)
    rig.add_sensor(rec.cameras[2].sensor_id,
                   pycolmap.Rigid3d(pycolmap.Rotation3d(np.eye(3)), np.array([-0.5, 0, 0])))
    byname = {im.name: im for im in rec.images.values()}
    frames = []
    for f in range(3):
        frame = pycolmap.Frame(frame_id=f + 1, rig_id=1)
        frame.rig_from_world = pycolmap.Rigid3d(pycolmap.Rotation3d(np.eye(3)),
                                                -truth["centres"][2 * f])
        for k in (2 * f, 2 * f + 1):
            frame.add_data_id(byname[names[k]].data_id)
            byname[names[k]].reset_frame_ptr()
            byname[names[k]].frame_id = f + 1
        frames.append(frame)
    rec.set_rigs_and_frames([rig], frames)
    (folder / "rig").mkdir()
    rec.write_text(str(folder / "rig"))
    return folder / "rig", truth


def test_replay_of_a_colmap_rig_plans_the_body(tmp_path, capsys):
    pytest.importorskip("pycolmap")
    import json

    from colmap_synth import replay_config

    from nlpplan.app.cli import main
    from nlpplan.app.config.rig import rig_cameras

    model, truth = _rig_model(tmp_path)
    cfg_path = replay_config(tmp_path, model, "rig: model")
    cfg = load_config(cfg_path)
    rig = rig_cameras(cfg)
    assert len(rig) == 2 and rig[1].position == (0.5, 0.0, 0.0) and rig[0].is_body
    out = tmp_path / "out"
    code = main(["replay", str(cfg_path), "--out", str(out)])
    err = capsys.readouterr().err
    assert code == 0, err
    result = json.loads((out / "result.json").read_text())["replay"]
    assert result["final"]["n_points"] == len(truth["X"])
    # the plans start from the body (camera 1's centre of the last frame), not camera 2's
    last = result["steps"][-1]
    assert last["image"] == "im_5" and last["path"] is not None
    np.testing.assert_allclose(last["path"][0], truth["centres"][4], atol=1e-9)
    np.testing.assert_allclose(last["rig_views"][0][1]["centre"], truth["centres"][5],
                               atol=1e-9)
