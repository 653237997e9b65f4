"""Online sessions with estimated poses (``cost.poses: estimated``): the map's full bundle
adjustment against the truth of a noise-free simulation and the dense inverse of the joint
information (tests/reference_marginal.py), pose errors against the measurements, errors."""

from __future__ import annotations

import numpy as np
import pytest

from nlpplan.errors import ConfigError, SessionError
from nlpplan.loop.session import Session, SessionOptions, _keypoints, fly_simulated
from nlpplan.loop.session_map import MapOptions, PointMap
from nlpplan.loop.sources import NoisyPoseImages
from nlpplan.model.camera import Intrinsics, rotation_numeric
from nlpplan.planner import PlannerOptions
from nlpplan.solvers import SolverOptions
from reference_marginal import joint_information, point_marginals

pytest.importorskip("gtsam")

INTR = Intrinsics(500.0, 500.0, 320.0, 240.0, 640.0, 480.0, k1=-0.05, k2=0.01)
UP = (0.0, 0.0, 1.0)
RS, PS = 0.02, 0.2


def _scene(n=25, seed=5):
    rng = np.random.default_rng(seed)
    X = rng.uniform([-3, 5, -1], [1, 8, 1], (n, 3))
    history = np.array([[3.0, 0, 0], [1.0, 0, 0]])
    path = np.array([[-1.0, -0.5, 0.3], [-3.0, -0.8, 0.0], [-5.0, 0, 0]])
    return X, X.mean(0), history, path


def _fill(pmap, src, X, c, history, path, trial=0):
    """History images known, path images with their measured poses; returns the true
    rotations of the path cameras."""
    truth = []
    for j, p in enumerate(np.vstack([history, path])):
        R = rotation_numeric(p, c, UP)
        obs, mask = src.capture(R, p, trial, j + 1)
        if j < len(history):
            pmap.add(("h", j), R, p, _keypoints(obs, mask), known=True)
        else:
            Rm, cm = src.pose_measurement(R, p, trial, j + 1)
            pmap.add(("p", j), Rm, cm, _keypoints(obs, mask), known=False)
            truth.append(R)
    return truth


def test_noise_free_map_recovers_truth_and_its_priors_are_the_joint_marginals():
    X, c, history, path = _scene()
    # pixels and pose measurements exact: the adjustment must return the truth
    src = NoisyPoseImages(X, INTR, 1e-12, 0, rotation_sigma=1e-12, position_sigma=1e-12)
    pmap = PointMap(INTR, 1.0, MapOptions(min_parallax_deg=0.0), (RS, PS))
    truth_R = _fill(pmap, src, X, c, history, path)
    assert pmap.n_points == len(X)  # every point seen by the two history images
    Xm = np.empty_like(X)
    Xm[pmap.ids] = pmap.points
    np.testing.assert_allclose(Xm, X, atol=1e-6)
    for j, R in enumerate(truth_R):
        np.testing.assert_allclose(pmap.rotations[2 + j], R, atol=1e-8)
        np.testing.assert_allclose(pmap.centres[2 + j], path[j], atol=1e-6)
    # dense joint information at the truth: history known (its information in L0), path
    # cameras estimated with the isotropic prior; the hard masks of the images taken
    masks = [np.zeros(len(X)) for _ in range(len(history) + len(path))]
    for pid, track in pmap.tracks.items():
        for k, _, _ in track:
            masks[k][pid] = 1.0
    K = INTR.matrix()
    from reference_marginal import jacobians

    L0 = np.zeros((len(X), 3, 3))
    for j, p in enumerate(history):
        Jx, _ = jacobians(K, INTR.k1, INTR.k2, rotation_numeric(p, c, UP), p, X)
        L0 += masks[j][:, None, None] * np.einsum("nai,naj->nij", Jx, Jx)
    H = joint_information(K, INTR.k1, INTR.k2, X, L0, truth_R, list(path),
                          masks[len(history):], 1.0, RS, PS)
    Sigma = point_marginals(H, len(X))
    from nlpplan.model.information import matrix_from_sym3

    prior = np.empty((len(X), 3, 3))
    prior[pmap.ids] = matrix_from_sym3(pmap.prior)
    np.testing.assert_allclose(prior, np.linalg.inv(Sigma), rtol=1e-4,
                               atol=1e-6 * np.abs(prior).max())


def test_estimated_poses_are_closer_to_the_truth_than_the_measurements():
    X, c, history, path = _scene(n=40, seed=2)
    errs_meas, errs_est = [], []
    for trial in range(4):
        src = NoisyPoseImages(X, INTR, 1.0, 11, rotation_sigma=RS, position_sigma=PS)
        pmap = PointMap(INTR, 1.0, MapOptions(min_parallax_deg=0.0), (RS, PS))
        _fill(pmap, src, X, c, history, path, trial)
        for j, p in enumerate(path):
            errs_meas.append(np.linalg.norm(pmap.measured[2 + j][1] - p))
            errs_est.append(np.linalg.norm(pmap.centres[2 + j] - p))
    # 40 points at 1 px localize a camera to well under the 0.2-unit prior
    assert np.mean(errs_est) < 0.5 * np.mean(errs_meas)


def test_measured_pose_needs_the_estimated_mode_and_a_gtsam_camera():
    pmap = PointMap(INTR, 1.0)
    with pytest.raises(SessionError, match="pose_prior_sigma"):
        pmap.add(0, np.eye(3), np.zeros(3), {}, known=False)
    fisheye = Intrinsics.of("opencv_fisheye", 500, 500, 320, 240, 640, 480, (0.1, 0, 0, 0))
    with pytest.raises(ConfigError, match="radial"):
        PointMap(fisheye, 1.0, MapOptions(), (RS, PS))


def test_gtsam_calibration_projects_like_the_opencv_camera():
    import gtsam

    from nlpplan.loop.gtsam_ba import calibration
    from nlpplan.model.camera import project_points

    intr = Intrinsics.of("opencv", 500, 480, 320, 240, 640, 480, (-0.1, 0.02, 1e-3, -2e-3))
    rng = np.random.default_rng(0)
    X = rng.uniform([-1, -1, 3], [1, 1, 6], (20, 3))
    uv, _ = project_points(intr, np.eye(3), np.zeros(3), X)
    cam = gtsam.PinholeCameraCal3DS2(gtsam.Pose3(), calibration(intr))
    ref = np.array([cam.project(gtsam.Point3(*x)) for x in X])
    np.testing.assert_allclose(uv, ref, atol=1e-8)


@pytest.mark.slow
def test_session_flies_pose_aware_plans_with_the_full_adjustment():
    X, c, history, path = _scene(n=30, seed=3)
    po = PlannerOptions(intrinsics=INTR, alpha=2e-6, q=3.0, waypoints=2, up=UP,
                        poses="estimated", pose_prior_sigma=(RS, PS),
                        solver=SolverOptions(name="lm", compiled=False, max_iter=60))
    so = SessionOptions(goal=tuple(path[-1]), interest=tuple(c),
                        map=MapOptions(min_parallax_deg=0.0))
    session = Session(po, so)
    src = NoisyPoseImages(X, INTR, 1.0, 4, rotation_sigma=RS, position_sigma=PS)
    Rh = [rotation_numeric(p, c, UP) for p in history]
    plans = fly_simulated(session, src, Rh, list(history))
    assert [p.n_free for p in plans] == [2, 1, 0]
    assert all(p.improved or p.status == "goal" for p in plans)
    assert all(np.isfinite(p.uncertainty) and p.uncertainty > 0 for p in plans)
    # each plan starts at the session's estimate of the last image's pose
    assert session.n_images == len(history) + 3
    assert all(m is not None for m in session.map.measured[len(history):])
