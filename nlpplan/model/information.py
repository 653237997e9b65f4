"""Fisher information of point observations, visibility weights, closed-form 3x3 traces.

A symmetric 3x3 matrix is stored by its six unique entries in the order
``(a11, a12, a13, a22, a23, a33)`` (``SYM3``), both symbolically and in arrays ``(..., 6)``.
"""

from __future__ import annotations

import functools
import math

import casadi as ca
import numpy as np

from nlpplan.errors import ConfigError, SceneError
from nlpplan.model.camera import Intrinsics, look_at_rotations, project

SYM3 = ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2))
# Positions of the diagonal entries a11, a22, a33 in a SYM3 vector.
SYM3_DIAGONAL = [0, 3, 5]
# A symmetric 3x3 matrix counts as positive definite when its smallest eigenvalue exceeds
# PD_REL_TOL times its largest (PD_FLOOR keeps the test defined for an all-zero matrix).
PD_REL_TOL = 1e-12
PD_FLOOR = 1e-300
# Largest information entry [1 / scene unit^2] the closed-form 3x3 traces handle: their
# determinant is a cubic, and 1e90^3 = 1e270 leaves room below 1.8e308 for its six terms
# and the information the future views add (below 1e88 for SIGMA_MIN and pixel
# derivatives below 1e4 px / scene unit).
INFO_MAX = 1e90
# Smallest pixel noise [px]: one pixel's information 1/sigma^2 is then 1e80.
SIGMA_MIN = 1e-40


def logistic(x):
    """``1 / (1 + exp(-x))`` written as ``0.5 (1 + tanh(x / 2))``: no overflow, finite
    derivatives for any ``x`` (CasADi or numpy)."""
    tanh = np.tanh if isinstance(x, (np.ndarray, float, int)) else ca.tanh
    return 0.5 * (1 + tanh(0.5 * x))


# Logistic units across one ramp: the weight rises from 0.12 to 0.88 over 4 / sharpness
# pixels (logistic(+-2) = 0.88 / 0.12), which is what "ramp width" means below.
RAMP_LOGITS = 4.0


def sharpness_from_edge(intr: Intrinsics, edge: float) -> float:
    """Sharpness [1/px] whose ramp is ``edge`` times the image diagonal.

    Parameters
    ----------
    intr : Intrinsics (``width``, ``height`` [px]).
    edge : ramp width (weight 0.12 to 0.88) as a fraction of the image diagonal [-], > 0.

    Returns
    -------
    float, ``4 / (edge * hypot(width, height))`` [1/px]: the same fraction of the image
    gives the same weights on a 640 px and on a 4056 px camera.
    """
    if not edge > 0:
        raise ConfigError(f"visibility edge must be > 0, got {edge!r}")
    return RAMP_LOGITS / (float(edge) * float(np.hypot(intr.width, intr.height)))


def visibility_weight(intr: Intrinsics, uv, depth, cos, sharpness, inset: float = 0.0):
    """Weight in [0, 1] of an observation.

    Parameters
    ----------
    intr : Intrinsics
    uv : 2-vector, pixel [px].
    depth : scalar, depth along the optical axis [scene units].
    cos : scalar, cosine of the angle between the optical axis and the ray.
    sharpness : scalar [1/px] or None
        Slope of the logistic edges in pixels: each factor rises from 0.12 to 0.88 over
        ``4 / sharpness`` pixels (one ramp width). The in-front factor uses
        ``sharpness * fx * cos`` (``fx cos`` is in pixels, so it scales with the image like
        the border factors). ``None`` gives the hard test (in front and
        ``0 <= u <= width, 0 <= v <= height``), the limit as sharpness grows.
    inset : float [ramp widths], >= 0
        Centre of every logistic this many ramp widths inside the border (``0``: on it;
        the weight there is ``logistic(-4 inset)``). A conservative edge: with
        ``inset = 0.5`` the whole ramp (0.12 to 0.88) lies where the hard test counts the
        point, and outside the image the weight stays below 0.12, so the smooth cost
        cannot buy much information the images will not deliver. Ignored by the hard test.
    """
    u, v = uv[0], uv[1]
    if sharpness is None:
        return (depth > 0) * (u >= 0) * (u <= intr.width) * (v >= 0) * (v <= intr.height)
    s, c = sharpness, RAMP_LOGITS * inset
    return (
        logistic(s * intr.fx * cos - c)
        * logistic(s * u - c)
        * logistic(s * (intr.width - u) - c)
        * logistic(s * v - c)
        * logistic(s * (intr.height - v) - c)
    )


def view_information(intr: Intrinsics, R, p, X, sigma, sharpness, inset: float = 0.0):
    """Information ``w J^T J / sigma^2`` of one view of one point, as its six SYM3 entries.

    Parameters
    ----------
    R, p : rotation (3x3) and centre (3) of the camera.
    X : world point (3) [scene units].
    sigma : pixel noise standard deviation [px].
    sharpness : visibility sharpness [1/px], or None for the hard test.
    inset : logistic centre inside the border [ramp widths] (``visibility_weight``).

    Returns
    -------
    CasADi 6-vector [px^2 / scene unit^2 / px^2 = 1 / scene unit^2].
    """
    uv, depth, cos = project(intr, R, p, X)
    J = ca.jacobian(uv, X)
    w = visibility_weight(intr, uv, depth, cos, sharpness, inset)
    A = ca.mtimes(J.T, J) * (w / sigma**2)
    return ca.vertcat(*[A[i, j] for i, j in SYM3])


def trace_inv_sym3(a11, a12, a13, a22, a23, a33):
    """``trace(A^-1)`` of a symmetric 3x3 matrix from its unique entries (closed form).

    ``(A11 A22 - A12^2 + A11 A33 - A13^2 + A22 A33 - A23^2) / det(A)``; works on CasADi
    expressions and on numpy arrays (elementwise).
    """
    minors = a11 * a22 - a12 * a12 + a11 * a33 - a13 * a13 + a22 * a33 - a23 * a23
    return minors / det_sym3(a11, a12, a13, a22, a23, a33)


def det_sym3(a11, a12, a13, a22, a23, a33):
    """``det(A)`` of a symmetric 3x3 matrix from its unique entries (cofactors of the first
    row); CasADi expressions or numpy arrays (elementwise)."""
    return (
        a11 * (a22 * a33 - a23 * a23)
        - a12 * (a12 * a33 - a23 * a13)
        + a13 * (a12 * a23 - a22 * a13)
    )


def logdet_sym3(a11, a12, a13, a22, a23, a33):
    """``log det(A)`` of a symmetric positive definite 3x3 matrix from its unique entries
    (closed form, ``log`` of ``det_sym3``); CasADi expressions or numpy arrays. For an
    information matrix ``L`` [1 / unit^2], ``-logdet_sym3(L) = log det(L^-1)`` [log unit^6].
    """
    log = np.log if isinstance(a11, (np.ndarray, float, int)) else ca.log
    return log(det_sym3(a11, a12, a13, a22, a23, a33))


def trace_inv_sym3_array(A: np.ndarray) -> np.ndarray:
    """``trace(A^-1)`` for an array of symmetric matrices, (..., 3, 3) or (..., 6)."""
    A = np.asarray(A, dtype=float)
    if A.shape[-2:] == (3, 3):
        A = sym3_from_matrix(A)
    return trace_inv_sym3(*(A[..., k] for k in range(6)))


def sym3_from_matrix(A: np.ndarray) -> np.ndarray:
    """(..., 3, 3) symmetric matrices -> (..., 6) unique entries (upper triangle used)."""
    A = np.asarray(A, dtype=float)
    return np.stack([A[..., i, j] for i, j in SYM3], axis=-1)


def matrix_from_sym3(a: np.ndarray) -> np.ndarray:
    """(..., 6) unique entries -> (..., 3, 3) symmetric matrices."""
    a = np.asarray(a, dtype=float)
    A = np.empty(a.shape[:-1] + (3, 3))
    for k, (i, j) in enumerate(SYM3):
        A[..., i, j] = a[..., k]
        A[..., j, i] = a[..., k]
    return A


VISIBILITY_MODES = ("soft", "hard", "all")


@functools.lru_cache(maxsize=32)
def view_information_function(intr: Intrinsics, visibility: str,
                              inset: float = 0.0) -> ca.Function:
    """``L6 = info(X, R, p, sigma, sharpness)`` for one point and one camera.

    Numeric callers pass ``X`` as 3xN to evaluate all points at once. ``visibility`` is
    ``"soft"`` (logistic weight with the given sharpness), ``"hard"`` (the hard test; the
    sharpness input is ignored) or ``"all"`` (weight 1: the caller knows what was observed);
    ``inset`` [ramp widths] as in ``visibility_weight``.
    """
    if visibility not in VISIBILITY_MODES:
        raise ConfigError(f"visibility must be one of {VISIBILITY_MODES}, got {visibility!r}")
    X = ca.SX.sym("X", 3)
    R = ca.SX.sym("R", 3, 3)
    p = ca.SX.sym("p", 3)
    sigma = ca.SX.sym("sigma")
    sharp = ca.SX.sym("sharpness")
    if visibility == "all":
        uv, _, _ = project(intr, R, p, X)
        J = ca.jacobian(uv, X)
        A = ca.mtimes(J.T, J) / sigma**2
        L = ca.vertcat(*[A[i, j] for i, j in SYM3])
    else:
        L = view_information(intr, R, p, X, sigma, None if visibility == "hard" else sharp,
                             inset)
    return ca.Function(
        "view_info", [X, R, p, sigma, sharp], [L], ["X", "R", "p", "sigma", "sharpness"], ["L"]
    )


def information_from_views(
    intr: Intrinsics,
    X: np.ndarray,
    rotations,
    centres,
    sigma: float,
    visibility: str = "hard",
    sharpness: float = 0.0,
    observed=None,
    information=None,
) -> np.ndarray:
    """Summed information of the given views of each point at its estimate.

    Parameters
    ----------
    X : (N, 3) points [scene units].
    rotations : sequence of (3, 3) world-to-camera rotations.
    centres : sequence of (3,) camera centres [scene units].
    sigma : pixel noise [px].
    visibility : "hard" (default: what a real image delivers), "soft" or "all".
    sharpness : visibility sharpness [1/px], for "soft".
    observed : optional sequence of (N,) boolean masks, one per view: which points that
        view really observed (a reconstruction's tracks); implies ``visibility="all"``.
    information : optional callable ``L (6, N) = information(X (3, N), R, p, sigma,
        sharpness)`` evaluating ``view_information_function(intr, visibility)`` (a compiled
        one: the session map's); None: that Function.

    Returns
    -------
    (N, 6) SYM3 entries [1 / scene unit^2].
    """
    sigma = check_sigma(sigma)
    if observed is not None:
        visibility = "all"
    f = information or view_information_function(intr, visibility)
    XT = np.asarray(X, dtype=float).reshape(-1, 3).T
    total = np.zeros((XT.shape[1], 6))
    for k, (R, p) in enumerate(zip(rotations, centres, strict=False)):
        L = np.asarray(f(XT, np.asarray(R, dtype=float), np.asarray(p, dtype=float), sigma,
                         sharpness)).T
        if observed is not None:
            L = np.where(np.asarray(observed[k], dtype=bool)[:, None], L, 0.0)
        total += L
    return total


def add_regularization(info6: np.ndarray, regularization: float) -> np.ndarray:
    """``info6 + regularization * I`` for SYM3 arrays (..., 6): a new array."""
    out = np.array(info6, dtype=float)
    out[..., SYM3_DIAGONAL] += regularization
    return out


def singular_points(info6: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Indices of the (N, 6) SYM3 matrices that are not positive definite (the one test of
    the package: smallest eigenvalue ``<= PD_REL_TOL`` times the largest) and the (N, 3)
    eigenvalues of all. A matrix with a non-finite entry (an information that overflowed)
    is not positive definite; its eigenvalues are NaN (LAPACK does not converge on it)."""
    info6 = np.asarray(info6, dtype=float)
    finite = np.all(np.isfinite(info6), axis=-1)
    ev = np.full(info6.shape[:-1] + (3,), np.nan)
    if finite.any():
        ev[finite] = np.linalg.eigvalsh(matrix_from_sym3(info6[finite]))
    with np.errstate(invalid="ignore"):  # NaN compares false: a bad row
        bad = np.flatnonzero(~(ev[:, 0] > PD_REL_TOL * np.maximum(ev[:, -1], PD_FLOOR)))
    return bad, ev


def check_information_range(prior6: np.ndarray) -> None:
    """Raise ``SceneError`` if a prior (N, 6) has an entry that is not finite or exceeds
    ``INFO_MAX`` in magnitude (the 3x3 traces would overflow to NaN), naming the first
    point."""
    prior6 = np.asarray(prior6, dtype=float)
    with np.errstate(invalid="ignore"):
        out = np.flatnonzero(~np.all(np.abs(prior6) <= INFO_MAX, axis=-1))  # NaN: out
    if out.size:
        i = int(out[0])
        raise SceneError(
            f"prior information of point {i} (and {out.size - 1} more) is not finite or "
            f"beyond {INFO_MAX:g} ({prior6[i].tolist()}): an information J^T J / sigma^2 "
            f"overflowed (the pixel noise sigma far too small; >= {SIGMA_MIN:g} px is "
            "accepted) or a given prior holds inf/NaN or absurdly large values", key="sigma")


def check_sigma(sigma) -> float:
    """``sigma`` [px] as a float; ``SceneError`` unless finite and >= ``SIGMA_MIN``."""
    value = float(sigma)
    if not (SIGMA_MIN <= value < math.inf):
        raise SceneError(f"pixel noise sigma must be a finite number >= {SIGMA_MIN:g} px "
                         f"(smaller overflows the information 1/sigma^2), got {sigma!r}")
    return value


def check_positive_definite(prior6: np.ndarray) -> None:
    """Raise ``SceneError`` if a prior (N, 6) is not finite, too large
    (``check_information_range``) or not positive definite, naming the first point
    (``singular_points`` is the test)."""
    check_information_range(prior6)
    bad, ev = singular_points(prior6)
    if bad.size:
        i = int(bad[0])
        raise SceneError(
            f"prior information of point {i} (and {bad.size - 1} more) is singular or not "
            f"positive definite (eigenvalues {ev[i].tolist()}): the point is seen by fewer "
            "than two history cameras; add history cameras, drop the point, or set a "
            "regularization > 0", key="regularization")


def look_at_information(intr: Intrinsics, X: np.ndarray, cameras, interest, up, sigma: float,
                        visibility: str = "hard", check: bool = True) -> np.ndarray:
    """Information (N, 6) of look-at cameras at ``cameras`` (H, 3) towards ``interest`` (the
    rotations of ``camera.look_at_rotations``, validated unless ``check`` is false)."""
    rotations = look_at_rotations(cameras, interest, up, check=check)
    return information_from_views(intr, X, rotations, cameras, sigma, visibility)
