"""The simulated receding loop with a rig (``nlpplan run`` with ``receding.enabled`` and
``rig:``): each step takes one image per rig camera at the pose composed from the body's,
and the information after every step equals a numpy reference of those views."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import reference as ref
import reference_marginal as refm
from nlpplan.app.config import load_config
from nlpplan.app.options import planner_options, receding_result
from nlpplan.app.scene import build_scene
from nlpplan.errors import ConfigError
from nlpplan.model.information import matrix_from_sym3
from nlpplan.planner import Planner

ROOT = Path(__file__).resolve().parents[2]
# a second camera of its own noise, pitched down 0.2 rad, so both the composition and the
# per-camera sigma show in the numbers
RIG = ("rig=[{rotation: identity, position: [0, 0, 0]}, {rotation: [[1, 0, 0], "
       "[0, 0.9800665778, 0.1986693308], [0, -0.1986693308, 0.9800665778]], "
       "position: [0.12, 0, 0], sigma: 1.7}]")
SETS = ["path.waypoints=2", "output.figures=false", "solver.compiled=false",
        "solver.name=lm", "receding.enabled=true", "receding.trials=1"]


def information(cam, R, c, X, sigma, truth):
    """(N, 3, 3) information at ``X`` of the points the camera at ``(R, c)`` sees (hard
    test on the true points), numpy central differences of the projection."""
    K = cam.matrix()
    seen = refm.weights_hard(K, cam.k1, cam.k2, cam.width, cam.height, R, c, truth)
    J = ref.jacobian(K, cam.k1, cam.k2, R, c, X)
    return seen[:, None, None] * np.einsum("nai,naj->nij", J, J) / sigma ** 2


def reference_prior(cfg, scene, po, flown, interests, X):
    """History images (the scene's camera) plus every rig camera at every body pose flown
    (look-at rotations of the body at the interest point of its plan), composed here."""
    intr = cfg.camera.intrinsics()
    L = sum(information(intr, R, c, X, cfg.camera.sigma, scene.points_true)
            for R, c in zip(scene.history_rotations, scene.history, strict=True))
    for p, c in zip(flown, interests, strict=True):
        R_body = ref.look_at(p, c, np.asarray(po.up))
        for cam in po.rig:
            Rc = np.array(cam.rotation).reshape(3, 3) @ R_body
            pc = p + R_body.T @ np.array(cam.position)
            L = L + information(cam.intrinsics, Rc, pc, X, cam.sigma, scene.points_true)
    return L


@pytest.mark.slow
def test_receding_stereo_run_takes_every_rig_cameras_image():
    cfg = load_config(ROOT / "configs/stereo.yaml", [*SETS, RIG])
    scene = build_scene(cfg)
    po = planner_options(cfg)
    frames: list = []
    rec = receding_result(cfg, scene, Planner(po, scene.n_points), frames)
    for mode in ("optimized", "straight"):
        run = rec[mode]
        assert len(run["steps"]) == cfg.path.waypoints + 1
        np.testing.assert_allclose(run["path"][-1], cfg.path.goal)
        assert run["reconstruction_error"] < run["initial_reconstruction_error"]
    run = rec["optimized"]
    flown = np.asarray(run["path"])[1:]
    interests = [f["interest"] for f in frames]
    estimates = [f["points"] for f in frames[1:]] + [np.asarray(run["final_estimate"])]
    for k, (step, X) in enumerate(zip(run["steps"], estimates, strict=True)):
        L = reference_prior(cfg, scene, po, flown[:k + 1], interests[:k + 1], X)
        U = float(np.mean(np.trace(np.linalg.inv(L), axis1=1, axis2=2)))
        assert step["uncertainty"] == pytest.approx(U, rel=1e-6), k
        if k + 1 < len(frames):
            np.testing.assert_allclose(matrix_from_sym3(frames[k + 1]["prior"]), L,
                                       rtol=1e-6, atol=1e-9 * np.abs(L).max())
        seen = 0
        for cam in po.rig:
            i = cam.intrinsics
            seen += int(refm.weights_hard(i.matrix(), i.k1, i.k2, i.width, i.height,
                                          *_pose(cam, flown[k], interests[k], po),
                                          scene.points_true).sum())
        assert step["n_observed"] == seen


def _pose(cam, p, c, po):
    R_body = ref.look_at(p, c, np.asarray(po.up))
    return (np.array(cam.rotation).reshape(3, 3) @ R_body,
            p + R_body.T @ np.array(cam.position))


def test_receding_rig_refuses_estimated_poses():
    cfg = load_config(ROOT / "configs/stereo.yaml", [*SETS, "cost.poses=estimated"])
    scene = build_scene(cfg)
    with pytest.raises(ConfigError, match="estimated"):
        receding_result(cfg, scene)
