"""Full bundle adjustment in GTSAM: the points and the poses of the images taken on the path
estimated jointly (``cost.poses: estimated``; needs ``nlpplan[slam]``).

Factor graph: one ``GenericProjectionFactorCal3DS2`` per observation (isotropic pixel noise
``sigma`` [px]); every image taken on the path has a pose variable with a ``PriorFactorPose3``
at its measured pose (``sources.NoisyPoseImages``: rotation ``rotation_sigma`` [rad],
position ``position_sigma`` [scene units], isotropic, so the tangent convention does not
matter); the history cameras are held at their known poses by a prior of
``HISTORY_SIGMA`` (known to double precision for the estimate; gtsam's
``Marginals`` needs a proper Gaussian rather than a hard equality). Levenberg-Marquardt
from the previous estimate (points) and the measured poses.

The prior of the next plan is the marginal point information from the adjustment,
``L0_i = (Sigma_i)^-1`` with ``Sigma_i`` gtsam's ``marginalCovariance`` of point i (the
points' block of the inverse joint information, the pose uncertainty of the images taken
included). The alternative, the known-pose information at the estimated poses, treats the
taken poses as exact and so overstates what is known about the points, the error the
pose-aware planner is built to avoid; the marginal is the same model as the planner's,
applied to the past images (the cross-point correlations are dropped, as in any per-point
prior).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from nlpplan.errors import ConfigError, require_extra
from nlpplan.loop.estimators import BundleAdjustment
from nlpplan.loop.sources import Views
from nlpplan.model.camera import Intrinsics
from nlpplan.model.information import singular_points, sym3_from_matrix

# camera models whose projection gtsam's Cal3DS2 reproduces (not the fisheye)
GTSAM_MODELS = ("radial", "opencv")
HISTORY_SIGMA = 1e-8  # prior standard deviation of the known history poses [rad, units]


def _gtsam():
    return require_extra("gtsam", "slam", "the full bundle adjustment (estimated poses)")


def check_camera(intr: Intrinsics) -> None:
    """``ConfigError`` unless gtsam's ``Cal3DS2`` projects like ``intr`` (``GTSAM_MODELS``)."""
    if intr.model not in GTSAM_MODELS:
        raise ConfigError(f"the full bundle adjustment (estimated poses) supports the "
                          f"camera models {GTSAM_MODELS} (gtsam Cal3DS2), got {intr.model!r}")


def calibration(intr: Intrinsics):
    """gtsam's ``Cal3DS2`` of ``intr`` (radial and OpenCV cameras share its k1, k2, p1, p2
    convention)."""
    check_camera(intr)
    return _gtsam().Cal3DS2(intr.fx, intr.fy, 0.0, intr.cx, intr.cy, intr.k1, intr.k2,
                            intr.p1, intr.p2)


def rotation_angle(Ra: np.ndarray, Rb: np.ndarray) -> float:
    """Angle [rad] of ``Ra Rb^T``."""
    c = (np.trace(np.asarray(Ra) @ np.asarray(Rb).T) - 1) / 2
    return float(np.arccos(np.clip(c, -1.0, 1.0)))


@dataclass
class FullBundleAdjustment:
    """The ``Estimator`` of the receding horizon with estimated poses (module notes).

    Attributes
    ----------
    intrinsics, sigma : the camera and its pixel noise [px].
    rotation_sigma, position_sigma : the pose prior of every image taken on the path [rad],
        [scene units].
    regularization : ``lambda`` [1 / scene unit^2]: a ``lambda I`` prior factor on every
        point at its previous estimate (so points seen once stay determined), also added to
        the prior of the next plan.
    max_iterations : Levenberg-Marquardt iterations.
    last : what the last ``refine`` found: ``poses`` (estimated (R, c) per image),
        ``information`` (N, 6) marginal point information.
    """

    intrinsics: Intrinsics
    sigma: float
    rotation_sigma: float
    position_sigma: float
    regularization: float = 0.0
    max_iterations: int = 100
    last: dict = field(default_factory=dict)

    def __post_init__(self):
        check_camera(self.intrinsics)

    def _known(self) -> BundleAdjustment:
        return BundleAdjustment(self.intrinsics, self.sigma, self.regularization)

    def initial(self, views: Views):
        """Triangulation and prior from the history images (known poses)."""
        return self._known().initial(views)

    def _graph(self, views: Views, X: np.ndarray):
        gtsam = _gtsam()
        cal = calibration(self.intrinsics)
        graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
        pixel = gtsam.noiseModel.Isotropic.Sigma(2, self.sigma)
        fixed = gtsam.noiseModel.Isotropic.Sigma(6, HISTORY_SIGMA)
        prior = gtsam.noiseModel.Diagonal.Sigmas(
            np.array([self.rotation_sigma] * 3 + [self.position_sigma] * 3))
        seen = np.zeros(len(X), dtype=bool)
        for j in range(len(views)):
            measured = views.pose_priors[j] if j < len(views.pose_priors) else None
            R, c = measured if measured is not None else (views.rotations[j], views.centres[j])
            pose = gtsam.Pose3(gtsam.Rot3(np.asarray(R).T), gtsam.Point3(*np.asarray(c)))
            key = gtsam.symbol("x", j)
            values.insert(key, pose)
            graph.add(gtsam.PriorFactorPose3(key, pose, fixed if measured is None else prior))
            obs, mask = views.observations[j], views.masks[j]
            for i in np.flatnonzero(mask):
                graph.add(gtsam.GenericProjectionFactorCal3DS2(
                    gtsam.Point2(*obs[i]), pixel, key, gtsam.symbol("l", i), cal))
            seen |= np.asarray(mask, dtype=bool)
        weak = None
        if self.regularization > 0:  # lambda I at the previous estimate: points seen once
            weak = gtsam.noiseModel.Isotropic.Sigma(3, self.regularization ** -0.5)
        for i in range(len(X)):
            values.insert(gtsam.symbol("l", i), gtsam.Point3(*X[i]))
            if weak is not None:
                graph.add(gtsam.PriorFactorPoint3(gtsam.symbol("l", i), gtsam.Point3(*X[i]),
                                                  weak))
        return graph, values, seen

    def refine(self, views: Views, X: np.ndarray):
        """Joint estimate of the points and the path images' poses; info with ``rms_px``,
        ``position_error`` [scene units] and ``rotation_error`` [rad] (means over the path
        images, against ``views.rotations``/``centres``, the poses actually flown)."""
        gtsam = _gtsam()
        graph, values, _ = self._graph(views, np.asarray(X, dtype=float))
        params = gtsam.LevenbergMarquardtParams()
        params.setMaxIterations(int(self.max_iterations))
        result = gtsam.LevenbergMarquardtOptimizer(graph, values, params).optimize()
        N = len(X)
        Xe = np.array([result.atPoint3(gtsam.symbol("l", i)) for i in range(N)])
        poses = []
        for j in range(len(views)):
            pose = result.atPose3(gtsam.symbol("x", j))
            poses.append((pose.rotation().matrix().T, np.asarray(pose.translation())))
        marginals = gtsam.Marginals(graph, result)
        cov = np.array([marginals.marginalCovariance(gtsam.symbol("l", i)) for i in range(N)])
        n_obs = sum(int(np.sum(m)) for m in views.masks)
        path = [j for j in range(len(views)) if j < len(views.pose_priors)
                and views.pose_priors[j] is not None]
        pos_err = [float(np.linalg.norm(poses[j][1] - views.centres[j])) for j in path]
        rot_err = [rotation_angle(poses[j][0], views.rotations[j]) for j in path]
        self.last = {"poses": poses, "covariance": cov,
                     "information": sym3_from_matrix(np.linalg.inv(cov))}
        info = {"rms_px": float(np.sqrt(2 * graph.error(result) * self.sigma**2
                                        / max(2 * n_obs, 1))),
                "position_error": float(np.mean(pos_err)) if path else 0.0,
                "rotation_error": float(np.mean(rot_err)) if path else 0.0}
        return Xe, info

    def information(self, X: np.ndarray, views: Views) -> np.ndarray:
        """Known-pose information of ``views`` at ``X`` (their own poses)."""
        return self._known().information(X, views)

    def prior(self, X: np.ndarray, views: Views, fallback: np.ndarray):
        """The marginal point information of the last ``refine`` (the module notes say
        why); singular points keep ``fallback``."""
        L = self.last["information"].copy()  # the lambda I factor is already in it
        bad, _ = singular_points(L)
        L[bad] = fallback[bad]
        return L, int(bad.size)
