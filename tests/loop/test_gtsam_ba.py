"""The full bundle adjustment (``loop.gtsam_ba``) against the truth of a noise-free
simulation and the marginal model (``model.marginal``, an independent computation), and the
receding horizon with ``cost.poses: estimated``."""

from __future__ import annotations

import numpy as np
import pytest

from nlpplan.loop.sources import NoisyPoseImages, Views
from nlpplan.model.camera import Intrinsics, rotation_numeric
from nlpplan.model.information import look_at_information, matrix_from_sym3
from nlpplan.model.marginal import marginal_uncertainty

pytest.importorskip("gtsam")
from nlpplan.loop.gtsam_ba import FullBundleAdjustment  # noqa: E402

INTR = Intrinsics(500.0, 500.0, 320.0, 240.0, 640.0, 480.0)
UP = (0.0, 0.0, 1.0)


def test_recovers_truth_and_its_marginals_match_the_model():
    rng = np.random.default_rng(5)
    X = rng.uniform([-3, 5, -1], [1, 8, 1], (20, 3))
    c = X.mean(0)
    history = np.array([[3.0, 0, 0], [1.0, 0, 0]])
    path = np.array([[-1.0, -0.5, 0.3], [-3.0, -0.8, 0.0], [-5.0, 0, 0]])
    rs, ps = 0.02, 0.2
    src = NoisyPoseImages(X, INTR, 1e-12, 0, rotation_sigma=1e-12, position_sigma=1e-12)
    views = Views()
    for j, p in enumerate(np.vstack([history, path])):
        R = rotation_numeric(p, c, UP)
        obs, mask = src.capture(R, p, 0, j + 1)
        views.add(R, p, obs, mask, None if j < 2 else src.pose_measurement(R, p, 0, j + 1))
    ba = FullBundleAdjustment(INTR, 1.0, rs, ps)
    X0 = X + rng.normal(0, 0.05, X.shape)
    Xe, info = ba.refine(views, X0)
    np.testing.assert_allclose(Xe, X, atol=1e-6)
    assert info["position_error"] < 1e-6 and info["rotation_error"] < 1e-6
    # marginal covariances at the truth: history known (its information is L0), the path
    # cameras estimated with their priors
    L0 = look_at_information(INTR, X, history, c, UP, 1.0, "hard")
    model = marginal_uncertainty(INTR, X, L0, [rotation_numeric(p, c, UP) for p in path],
                                 list(path), 1.0, rs, ps, visibility="hard")
    np.testing.assert_allclose(ba.last["covariance"], model["Sigma"], rtol=1e-5,
                               atol=1e-7 * np.abs(model["Sigma"]).max())
    L, bad = ba.prior(Xe, views, L0)
    assert bad == 0
    np.testing.assert_allclose(matrix_from_sym3(L), np.linalg.inv(model["Sigma"]), rtol=1e-4)


def test_receding_horizon_with_estimated_poses():
    from nlpplan.app.config.loader import config_from_dict
    from nlpplan.app.options import planner_options, receding_options
    from nlpplan.app.scene import build_scene
    from nlpplan.loop.receding import RecedingHorizon
    from nlpplan.planner import Planner

    cfg = config_from_dict({
        "scene": {"kind": "cloud", "n_points": 25, "center": [-3, 6, 0], "extent": [3, 2, 2]},
        "path": {"history": [[3, 0, 0], [1, 0, 0]], "goal": [-7, 0, 0], "waypoints": 2},
        "cost": {"alpha": 1e-5, "poses": "estimated", "pose_prior_sigma": [0.02, 0.2]},
        "solver": {"name": "ipopt", "hessian": "gauss-newton", "compiled": False},
        "receding": {"enabled": True, "trials": 2}})
    scene = build_scene(cfg)
    loop = RecedingHorizon(receding_options(cfg), Planner(planner_options(cfg), 25), scene)
    assert isinstance(loop.estimator, FullBundleAdjustment)
    rep = loop.run()
    for mode in ("optimized", "straight"):
        run = rep.runs[mode]
        assert run.reconstruction_error < run.initial_reconstruction_error
        assert 0 < run.position_error < 1.0 and 0 < run.rotation_error < 0.1
        assert len(run.stats.trials["position_error"]) == 2
    assert rep.runs["optimized"].steps[0].status in ("success", "acceptable")
