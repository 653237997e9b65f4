"""Learned visibility: the probability that a camera detects a map point, from the map's
own evidence (``docs/visibility.md`` describes the model and the evidence for each term).

Per point ``i`` seven numbers (``POINT_PARAMS``) and, per map, three global ones
(``GLOBAL_PARAMS``) give the detection logit of a camera with centre ``c`` and world-to-camera
rotation ``R`` (rows ``x_c, y_c, z_c``)::

    d = (c - X) / |c - X|           unit ray from the point to the camera
    l = log |c - X|                 log distance (scale)
    z = b_i - a_i (1 - d . n_i) - s_i (l - m_i)^2 + g (l - m_i) - h (1 - cos_axis)
    p = logistic(z)

with ``n_i`` the point's mean observing direction (unit), ``b_i`` its intercept (its own
detection rate among the images that had it in view), ``a_i`` its angular fall-off (wider
for a point seen from a wide cone of directions), ``m_i`` the mean log distance of its
observing images and ``s_i`` its scale fall-off; ``g`` (farther or nearer than usual),
``h`` (off the optical axis: ``cos_axis = z_c . (X - c) / |X - c|``) are global. ``p``
excludes the field of view: the hard weight of an observation is ``p`` times the hard
field-of-view test, the smooth one ``p`` times the smooth weight
(``information.visibility_weight``).

One implementation serves numpy and CasADi: the functions index their inputs by component
(``X[k]``, ``R[2, k]``, ``params[k]``), so numeric callers pass column-stacked arrays
(``X`` (3, N), ``params`` (7, N)) and get (N,) results, symbolic callers pass a 3-vector,
a 3x3 matrix and a 7-vector (SX, MX or DM) and get a scalar expression.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from nlpplan.errors import SceneError
from nlpplan.model.camera import GUARD_EPS, Intrinsics, project_points
from nlpplan.model.information import SYM3, logistic, view_information_function

# Per-point parameters, in the order of a params row / column.
POINT_PARAMS = ("nx", "ny", "nz", "intercept", "angle_coef", "log_dist_mean", "scale_coef")
# Global parameters (``VisibilityGlobals``).
GLOBAL_PARAMS = ("far_coef", "axis_coef")
N_POINT_PARAMS = len(POINT_PARAMS)


def _lib(*values):
    """``ca`` when any input is a CasADi type, else ``np``."""
    symbolic = (ca.SX, ca.MX, ca.DM)
    return ca if any(isinstance(v, symbolic) for v in values) else np


def detection_logit(X, c, R, params, far_coef, axis_coef):
    """Detection logit ``z`` of a camera at ``(c, R)`` for point(s) ``X`` (module docstring).

    Parameters
    ----------
    X : (3, N) array or CasADi 3-vector, the point(s) [scene units].
    c : (3,) array or CasADi 3-vector, camera centre [scene units].
    R : (3, 3) array or CasADi 3x3, world-to-camera rotation.
    params : (7, N) array or CasADi 7-vector, ``POINT_PARAMS``.
    far_coef, axis_coef : float (or symbols), the global coefficients ``g`` and ``h``.

    Returns
    -------
    (N,) array or CasADi scalar [logit units]. Smooth in ``c`` and ``R``: the distance is
    guarded (``GUARD_EPS``), so a camera on the point gives finite derivatives.
    """
    lib = _lib(X, c, R, params)
    v = [c[k] - X[k] for k in range(3)]
    dist = lib.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2] + GUARD_EPS**2)
    cos_normal = (v[0] * params[0] + v[1] * params[1] + v[2] * params[2]) / dist
    # The optical axis z_c points from the camera into the scene, the ray here the other way.
    cos_axis = -(R[2, 0] * v[0] + R[2, 1] * v[1] + R[2, 2] * v[2]) / dist
    dl = lib.log(dist) - params[5]
    return (params[3] - params[4] * (1 - cos_normal) - params[6] * dl * dl + far_coef * dl
            - axis_coef * (1 - cos_axis))


def detection_probability(X, c, R, params, far_coef, axis_coef):
    """``logistic(detection_logit(...))`` in [0, 1]: the probability that the camera detects
    the point when it lies in the image (same inputs as ``detection_logit``)."""
    return logistic(detection_logit(X, c, R, params, far_coef, axis_coef))


def check_params(params, n_points: int | None = None) -> np.ndarray:
    """``params`` as a finite (N, 7) float array with unit directions; ``SceneError`` naming
    the first bad row otherwise."""
    a = np.asarray(params, dtype=float)
    if a.ndim != 2 or a.shape[1] != N_POINT_PARAMS:
        raise SceneError(f"visibility parameters: expected an (N, {N_POINT_PARAMS}) array "
                         f"({', '.join(POINT_PARAMS)}), got shape {a.shape}")
    if n_points is not None and a.shape[0] != n_points:
        raise SceneError(f"visibility parameters: {a.shape[0]} rows for {n_points} points")
    bad = np.flatnonzero(~np.all(np.isfinite(a), axis=1)
                         | (np.abs(np.linalg.norm(a[:, :3], axis=1) - 1) > 1e-6))
    if bad.size:
        raise SceneError(f"visibility parameters of point {int(bad[0])} (and {bad.size - 1} "
                         f"more) are not finite or their direction is not a unit vector: "
                         f"{a[bad[0]].tolist()}")
    return a


def point_probabilities(X, c, R, params, far_coef: float, axis_coef: float) -> np.ndarray:
    """(N,) detection probabilities of the (N, 3) points ``X`` for one camera (numpy; no
    field of view)."""
    X = np.asarray(X, dtype=float).reshape(-1, 3)
    return detection_probability(X.T, np.asarray(c, dtype=float), np.asarray(R, dtype=float),
                                 np.asarray(params, dtype=float).T, far_coef, axis_coef)


def hard_field_of_view(intr: Intrinsics, R, c, X) -> np.ndarray:
    """(N,) 0/1: the hard field-of-view test (positive depth, pixel inside the image), the
    same test as ``information.visibility_weight`` with ``sharpness=None``."""
    return in_image(intr, *project_points(intr, R, c, X))


def in_image(intr: Intrinsics, uv, depth) -> np.ndarray:
    """(N,) 0/1: ``hard_field_of_view`` of points already projected: pixels (N, 2) [px] and
    depths (N,) [scene units]."""
    uv, depth = np.asarray(uv, dtype=float).reshape(-1, 2), np.asarray(depth).reshape(-1)
    inside = ((depth > 0) & (uv[:, 0] >= 0) & (uv[:, 0] <= intr.width) & (uv[:, 1] >= 0)
              & (uv[:, 1] <= intr.height))
    return inside.astype(float)


def hard_probabilities(intr: Intrinsics, X, c, R, params, far_coef: float,
                       axis_coef: float) -> np.ndarray:
    """(N,) ``p_i`` times the hard field-of-view test: the weight the reported (hard)
    numbers use, 0 outside the image."""
    return (hard_field_of_view(intr, R, c, X)
            * point_probabilities(X, c, R, params, far_coef, axis_coef))


def expected_information(intr: Intrinsics, X, rotations, centres, sigma: float, params,
                         far_coef: float, axis_coef: float) -> np.ndarray:
    """Expected information ``sum_j p_ij w_ij J_ij^T J_ij / sigma^2`` (N, 6) SYM3 of the
    given views, ``w`` the hard field-of-view test (``information.view_information_function``
    in its ``"hard"`` mode gives ``w J^T J / sigma^2``) [1 / scene unit^2]."""
    f = view_information_function(intr, "hard")
    X = np.asarray(X, dtype=float).reshape(-1, 3)
    total = np.zeros((X.shape[0], len(SYM3)))
    for R, c in zip(rotations, centres, strict=True):
        L = np.asarray(f(X.T, np.asarray(R, dtype=float), np.asarray(c, dtype=float), sigma,
                         0.0)).T
        total += point_probabilities(X, c, R, params, far_coef, axis_coef)[:, None] * L
    return total


def learned_information(intr: Intrinsics, X, rotations, centres, sigma: float, params,
                        far_coef: float, axis_coef: float, rig=()) -> np.ndarray:
    """``expected_information`` of the cameras at ``rotations``, ``centres`` (M poses), or
    with a ``rig`` (``model.rig``) of every rig camera at those body poses (camera ``k``
    with its intrinsics and the noise ``sigma * rig[k].sigma / rig[0].sigma`` [px], as
    ``rig.rig_information``) [1 / scene unit^2]."""
    if not rig:
        return expected_information(intr, X, list(rotations), list(centres), sigma, params,
                                    far_coef, axis_coef)
    from nlpplan.model.rig import rig_poses

    poses = rig_poses(rig, rotations, centres)
    total = np.zeros((np.asarray(X).reshape(-1, 3).shape[0], len(SYM3)))
    for k, cam in enumerate(rig):
        total += expected_information(cam.intrinsics, X, [v[k][0] for v in poses],
                                      [v[k][1] for v in poses],
                                      sigma * (cam.sigma / rig[0].sigma), params, far_coef,
                                      axis_coef)
    return total


def symbolic_probability_function() -> ca.Function:
    """``p = visibility_p(X, c, R, params, far_coef, axis_coef)`` for one point (SX), the
    form a cost term or the C export embeds."""
    X, c = ca.SX.sym("X", 3), ca.SX.sym("c", 3)
    R, prm = ca.SX.sym("R", 3, 3), ca.SX.sym("params", N_POINT_PARAMS)
    g, h = ca.SX.sym("far_coef"), ca.SX.sym("axis_coef")
    p = detection_probability(X, c, R, prm, g, h)
    return ca.Function("visibility_p", [X, c, R, prm, g, h], [p],
                       ["X", "c", "R", "params", "far_coef", "axis_coef"], ["p"])
