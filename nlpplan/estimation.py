"""Triangulation and structure-only bundle adjustment with known camera poses.

With the poses fixed, each point is an independent 3-parameter least-squares problem on its
reprojection error. Everything here is vectorized over points (batched 3x3 solves); the only
Python loops run over the few views. Projection and its Jacobian come from
``camera.projection_function`` (the one projection formula of the package), evaluated for all
points of a view in one call.

Cameras: ``intr`` is one ``Intrinsics`` for every view, or a sequence of them, one per view
(a sequence taken by several cameras).

Conventions: rotations are world-to-camera (``Y = R (X - p)``), pixels are continuous
coordinates [px], observations of points a view did not see are ignored (they are NaN when
they come from ``simulate_image``).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import casadi as ca
import numpy as np

from nlpplan.errors import ConfigError, SceneError
from nlpplan.model.camera import Intrinsics, project_points, projection_function
from nlpplan.model.information import visibility_weight

# Marquardt damping (relative to diag(H)) that is always present: it keeps the batched solve
# defined for a point whose normal matrix is (numerically) rank deficient, and is far too small
# to slow Gauss-Newton down.
MU_MIN = 1e-12
# Damping after the first rejected step; it grows MU_FACTOR-fold per further rejection and
# shrinks as much per accepted step.
MU_REJECT = 1e-4
MU_FACTOR = 10
UNDERDETERMINED = ("raise", "keep")
# Smallest eigenvalue of the midpoint normal matrix sum_j (I - d_j d_j^T) below which the rays
# of a point are treated as parallel (about 1.4e-6 rad between two rays).
PARALLEL_EIG = 1e-12


def simulate_image(
    intr: Intrinsics,
    R: np.ndarray,
    p: np.ndarray,
    X_true: np.ndarray,
    sigma: float,
    rng: np.random.Generator,
) -> tuple[np.ndarray, np.ndarray]:
    """Simulated image of known points: noisy pixels and the hard visibility mask.

    Parameters
    ----------
    intr : Intrinsics
    R : (3, 3) world-to-camera rotation.
    p : (3,) camera centre [scene units].
    X_true : (N, 3) true points [scene units].
    sigma : float
        Standard deviation of the iid Gaussian pixel noise [px], per coordinate.
    rng : numpy.random.Generator
        Source of the noise; ``2 N`` normals are drawn whatever the visibility, so the noise of
        a point does not depend on which other points are visible.

    Returns
    -------
    observations : (N, 2) pixels [px]; NaN for the points the camera does not see.
    mask : (N,) bool, the hard test on the noise-free pixel: depth > 0 and
        ``0 <= u <= width``, ``0 <= v <= height``.
    """
    if not np.isfinite(sigma) or sigma < 0:
        raise ConfigError(f"sigma must be a finite number >= 0 [px], got {sigma!r}")
    X_true = np.asarray(X_true, dtype=float).reshape(-1, 3)
    uv, depth = project_points(intr, R, p, X_true)
    # The hard test has one definition (information.visibility_weight with sharpness None).
    mask = np.asarray(visibility_weight(intr, uv.T, depth, None, None), dtype=bool)
    obs = uv + sigma * rng.standard_normal(uv.shape)
    obs[~mask] = np.nan
    return obs, mask


def triangulate(
    intr: Intrinsics,
    rotations: Sequence[np.ndarray],
    centres: Sequence[np.ndarray],
    observations: Sequence[np.ndarray],
    masks: Sequence[np.ndarray],
    max_iter: int = 20,
    tol: float = 1e-12,
    projection=None,
) -> np.ndarray:
    """Triangulate points from known views: midpoint initialization, then Gauss-Newton.

    Parameters
    ----------
    intr : Intrinsics
    rotations : sequence of (3, 3) world-to-camera rotations, one per view.
    centres : sequence of (3,) camera centres [scene units].
    observations : sequence of (N, 2) pixels [px], one array per view.
    masks : sequence of (N,) bool: which points each view observed.
    max_iter : int
        Gauss-Newton iterations of the refinement (``bundle_adjust``).
    tol : float
        Relative step / cost-decrease tolerance of the refinement.
    projection : the refinement's projection (``bundle_adjust``); None: CasADi's.

    Returns
    -------
    X : (N, 3) points [scene units] minimizing the reprojection error.

    Raises
    ------
    ValueError
        If a point is observed in fewer than 2 views, or its rays are (nearly) parallel.

    Notes
    -----
    The initialization is the least-squares midpoint of the viewing rays, built from the
    normalized coordinates ``((u - cx)/fx, (v - cy)/fy)`` with the distortion ignored; the
    refinement on the full (distorted) projection removes that approximation.
    """
    Rs, ps, obs, ms, n = _check_views(intr, rotations, centres, observations, masks)
    _require_two_views(ms)
    X0 = _midpoint(_per_view(intr, len(Rs)), Rs, ps, obs, ms, n)
    X, _ = bundle_adjust(intr, Rs, ps, obs, ms, X0, max_iter=max_iter, tol=tol,
                         projection=projection)
    return X


def bundle_adjust(
    intr: Intrinsics,
    rotations: Sequence[np.ndarray],
    centres: Sequence[np.ndarray],
    observations: Sequence[np.ndarray],
    masks: Sequence[np.ndarray],
    X0: np.ndarray,
    max_iter: int = 20,
    tol: float = 1e-12,
    *,
    underdetermined: str = "raise",
    projection=None,
) -> tuple[np.ndarray, dict]:
    """Structure-only bundle adjustment: minimize each point's reprojection error, poses fixed.

    Gauss-Newton on ``c_i(X_i) = sum_j m_ij |x_j(X_i) - x_ij|^2`` for all points at once,
    safeguarded per point by Levenberg-Marquardt damping ``H + mu diag(H)``: a step that would
    increase a point's cost is rejected and retried with more damping, so no point's cost ever
    increases. A point stops when its step is below ``tol`` times its mean distance to the
    cameras, or the cost decrease its step predicts is below ``tol`` times its cost.

    Parameters
    ----------
    intr : Intrinsics
    rotations : sequence of (3, 3) world-to-camera rotations, one per view.
    centres : sequence of (3,) camera centres [scene units].
    observations : sequence of (N, 2) pixels [px], one array per view.
    masks : sequence of (N,) bool: which points each view observed.
    X0 : (N, 3) initial points [scene units].
    max_iter : int
        Maximum number of iterations (each one evaluates every view twice).
    tol : float
        Relative tolerance (dimensionless) on the step and on the predicted cost decrease.
    underdetermined : {"raise", "keep"}
        What to do with points observed in fewer than 2 views: raise a ``ValueError``
        (default), or keep them at ``X0`` and list them in ``info["held"]``.

    Returns
    -------
    X : (N, 3) refined points [scene units].
    info : dict
        ``iterations`` (int, iterations run), ``rms_px`` (float, final RMS reprojection error
        [px]: ``sqrt(sum of |x_j(X_i) - x_ij|^2 / number of observations)``, the RMS of the 2D
        error per observation), ``initial_rms_px`` (the same at ``X0``), ``converged`` (bool,
        every estimated point met the tolerance) and ``held`` ((H,) int indices of the points
        kept at ``X0``).
    projection : callable or None
        ``(uv, depth, J) = projection(X (3, N), R, p)`` as ``projection_function(intr)``
        (that Function when None): a compiled evaluation of it (the session map's).
    """
    Rs, ps, obs, ms, n = _check_views(intr, rotations, centres, observations, masks)
    X = _check_start(X0, n, underdetermined, max_iter)
    if underdetermined == "raise":
        _require_two_views(ms)
    counts = np.sum(ms, axis=0)
    held = np.flatnonzero(counts < 2)
    estimated = np.flatnonzero(counts >= 2)
    views = _Views(_view_projections(projection, intr, len(Rs)), Rs, ps, obs, ms)
    n_obs = int(np.sum(counts[estimated]))
    initial_cost = views.costs(estimated, X[estimated])

    active = estimated.copy()
    mu = np.zeros(active.size)
    it = 0
    while it < max_iter and active.size:
        it += 1
        active, mu = _damped_step(views, X, active, mu, tol)

    final_cost = views.costs(estimated, X[estimated])
    info = {
        "iterations": it,
        "rms_px": _rms(final_cost, n_obs),
        "initial_rms_px": _rms(initial_cost, n_obs),
        "converged": bool(active.size == 0),
        "held": held,
    }
    return X, info


def _check_start(X0, n: int, underdetermined: str, max_iter: int) -> np.ndarray:
    """Validate ``bundle_adjust``'s options and initial points; a float copy of ``X0``."""
    if underdetermined not in UNDERDETERMINED:
        raise ConfigError(
            f"underdetermined must be one of {UNDERDETERMINED}, got {underdetermined!r}"
        )
    if max_iter < 0:
        raise ConfigError(f"max_iter must be >= 0, got {max_iter}")
    X = np.array(X0, dtype=float).reshape(-1, 3)
    if X.shape[0] != n:
        raise SceneError(f"X0 has {X.shape[0]} points but the observations have {n}")
    if not np.all(np.isfinite(X)):
        raise SceneError("X0 contains non-finite coordinates")
    return X


@dataclass(frozen=True)
class _Views:
    """The validated views of a bundle adjustment and their projection functions (one per
    view)."""

    fs: list  # per view: a ca.Function or a callable with its signature (``projection``)
    Rs: list
    ps: list
    obs: list
    ms: list

    def __iter__(self):
        return iter(zip(self.fs, self.Rs, self.ps, self.obs, self.ms, strict=True))

    def costs(self, idx: np.ndarray, Xs: np.ndarray) -> np.ndarray:
        """Squared reprojection error [px^2] of points ``idx`` placed at ``Xs``."""
        c = np.zeros(idx.size)
        for f, R, p, o, m in self:
            sel = np.flatnonzero(m[idx])  # the points this view observed (others add 0)
            if not sel.size:
                continue
            uv, _ = _project(f, R, p, Xs[sel], jacobian=False)
            c[sel] += np.sum((uv - o[idx[sel]]) ** 2, axis=1)
        return c


def _damped_step(views: _Views, X: np.ndarray, active: np.ndarray, mu: np.ndarray,
                 tol: float) -> tuple[np.ndarray, np.ndarray]:
    """One damped Gauss-Newton iteration of the ``active`` points: accepted steps update
    ``X`` in place; returns the points still active and their damping."""
    Xa = X[active]
    H = np.zeros((active.size, 3, 3))
    g = np.zeros((active.size, 3))
    c = np.zeros(active.size)
    scale = np.zeros(active.size)
    for f, R, p, o, m in views:
        scale += np.linalg.norm(Xa - p, axis=1)
        sel = np.flatnonzero(m[active])  # the points this view observed (others add 0)
        if not sel.size:
            continue
        uv, J = _project(f, R, p, Xa[sel], jacobian=True)
        r = uv - o[active[sel]]
        # J^T J and J^T r of the two pixel rows, written out (einsum is slower on these)
        H[sel] += J[:, 0, :, None] * J[:, 0, None, :] + J[:, 1, :, None] * J[:, 1, None, :]
        g[sel] += J[:, 0, :] * r[:, 0, None] + J[:, 1, :] * r[:, 1, None]
        c[sel] += np.sum(r * r, axis=1)
    scale /= len(views.Rs)
    return damped_update(X, active, H, g, c, mu, scale, tol,
                         lambda Xt: views.costs(active, Xt))


def damped_update(X: np.ndarray, active: np.ndarray, H: np.ndarray, g: np.ndarray,
                  c: np.ndarray, mu: np.ndarray, scale: np.ndarray, tol: float,
                  trial_costs) -> tuple[np.ndarray, np.ndarray]:
    """The safeguarded step of ``bundle_adjust`` for the ``active`` points from their normal
    equations: ``H`` (n, 3, 3) ``J^T J``, ``g`` (n, 3) ``J^T r``, ``c`` (n,) costs [px^2],
    ``scale`` (n,) mean distances to the views [scene units]; ``trial_costs(Xt)`` the costs
    at the trial points. A step that increases a point's cost is rejected (more damping);
    accepted steps update ``X`` in place. Returns the points still active and their
    damping (the stopping rule of ``bundle_adjust``)."""
    Xa = X[active]
    d = np.einsum("nii->ni", H)
    Hd = H + (mu + MU_MIN)[:, None, None] * (d[:, :, None] * np.eye(3))
    dx = -np.linalg.solve(Hd, g[..., None])[..., 0]
    Xt = Xa + dx
    ct = trial_costs(Xt)
    # NaN trial costs compare False: rejected like any increase.
    accept = ct <= c
    X[active[accept]] = Xt[accept]
    mu = np.where(accept, mu / MU_FACTOR, np.maximum(MU_FACTOR * mu, MU_REJECT))
    mu[mu < MU_REJECT] = 0.0
    # Decrease predicted by the Gauss-Newton model; below tol * c the step is lost in the
    # rounding of the cost, and rejecting it must not keep the point iterating.
    pred = -(2 * np.einsum("ni,ni->n", g, dx) + np.einsum("ni,nij,nj->n", dx, H, dx))
    small = np.linalg.norm(dx, axis=1) <= tol * scale
    done = small | (pred <= tol * c)
    return active[~done], mu[~done]


def _rms(cost: np.ndarray, n_obs: int) -> float:
    """RMS reprojection error [px] from per-point costs [px^2] and the observation count."""
    return float(np.sqrt(np.sum(cost) / n_obs)) if n_obs else 0.0


def _project(
    f: ca.Function, R: np.ndarray, p: np.ndarray, X: np.ndarray, jacobian: bool
) -> tuple[np.ndarray, np.ndarray | None]:
    """Pixels (N, 2) [px] and, if asked, Jacobians (N, 2, 3) [px / scene unit] of one view."""
    uv, _, J = f(X.T, R, p)
    uv = np.asarray(uv).T
    if not jacobian:
        return uv, None
    # J is d uv / d X flattened column-major (6 = 2 rows x 3 columns) per point.
    return uv, np.asarray(J).T.reshape(-1, 3, 2).transpose(0, 2, 1)


def _per_view(intr, k: int) -> list[Intrinsics]:
    """One ``Intrinsics`` per view, from one or a sequence of ``k`` (checked)."""
    if isinstance(intr, Intrinsics):
        return [intr] * k
    intrs = list(intr) if isinstance(intr, (list, tuple)) else None
    if intrs is None or len(intrs) != k or not all(isinstance(i, Intrinsics) for i in intrs):
        raise TypeError(f"intr must be an Intrinsics or a sequence of {k} (one per view), got "
                        f"{type(intr).__name__}")
    return intrs


def _view_projections(projection, intr, k: int) -> list:
    """The projection of each of ``k`` views: ``projection`` (one callable for every view, or
    a sequence of ``k``), else CasADi's of each view's camera (``_projections``)."""
    if projection is None:
        return _projections(_per_view(intr, k))
    if callable(projection):
        return [projection] * k
    fs = list(projection)
    if len(fs) != k:
        raise TypeError(f"projection must be one callable or {k} (one per view), got {len(fs)}")
    return fs


def _projections(intrs: list[Intrinsics]) -> list[ca.Function]:
    """The projection function of each view (built once per distinct camera)."""
    built: dict[Intrinsics, ca.Function] = {}
    for i in intrs:
        if i not in built:
            built[i] = projection_function(i)
    return [built[i] for i in intrs]


def _midpoint(
    intrs: list[Intrinsics],
    Rs: list[np.ndarray],
    ps: list[np.ndarray],
    obs: list[np.ndarray],
    ms: list[np.ndarray],
    n: int,
) -> np.ndarray:
    """Least-squares midpoint of the viewing rays: ``sum_j P_j (X - p_j) = 0`` with
    ``P_j = I - d_j d_j^T`` the projector orthogonal to the unit ray ``d_j``."""
    A = np.zeros((n, 3, 3))
    b = np.zeros((n, 3))
    eye = np.eye(3)
    for intr, R, p, o, m in zip(intrs, Rs, ps, obs, ms, strict=True):
        ray = np.stack(
            [(o[:, 0] - intr.cx) / intr.fx, (o[:, 1] - intr.cy) / intr.fy, np.ones(n)], axis=1
        )
        ray = ray @ R  # R^T ray: camera to world
        ray /= np.linalg.norm(ray, axis=1, keepdims=True)
        P = np.where(m[:, None, None], eye - ray[:, :, None] * ray[:, None, :], 0.0)
        A += P
        b += P @ p
    lam = np.linalg.eigvalsh(A)[:, 0]
    bad = np.flatnonzero(~(lam > PARALLEL_EIG))
    if bad.size:
        raise SceneError(
            f"{bad.size} point(s) have (nearly) parallel viewing rays, so their depth is "
            f"undetermined (indices {_first(bad)}): the camera baseline is too short"
        )
    return np.linalg.solve(A, b[..., None])[..., 0]


def _first(idx: np.ndarray, k: int = 10) -> str:
    """The first ``k`` indices, for error messages."""
    s = ", ".join(str(int(i)) for i in idx[:k])
    return s + (", ..." if idx.size > k else "")


def _require_two_views(ms: list[np.ndarray]) -> None:
    """Raise ``ValueError`` naming the points observed in fewer than 2 views."""
    counts = np.sum(ms, axis=0)
    bad = np.flatnonzero(counts < 2)
    if bad.size:
        raise SceneError(
            f"{bad.size} point(s) are observed in fewer than 2 views and cannot be "
            f"triangulated (indices {_first(bad)}; view counts "
            f"{', '.join(str(int(c)) for c in counts[bad[:10]])})"
        )


def _check_views(
    intr: Intrinsics,
    rotations: Sequence[np.ndarray],
    centres: Sequence[np.ndarray],
    observations: Sequence[np.ndarray],
    masks: Sequence[np.ndarray],
) -> tuple[list[np.ndarray], list[np.ndarray], list[np.ndarray], list[np.ndarray], int]:
    """Validate and convert the per-view inputs; invisible observations are zeroed so that
    no NaN enters the arithmetic (they are masked out anyway)."""
    k = len(rotations)
    _per_view(intr, k)
    if k == 0 or not (len(centres) == len(observations) == len(masks) == k):
        raise SceneError(
            "rotations, centres, observations and masks must be non-empty and of equal length, "
            f"got {len(rotations)}, {len(centres)}, {len(observations)}, {len(masks)}"
        )
    Rs = [np.asarray(R, dtype=float).reshape(3, 3) for R in rotations]
    ps = [np.asarray(p, dtype=float).reshape(3) for p in centres]
    obs, ms = [], []
    n = None
    for j, (o, m) in enumerate(zip(observations, masks, strict=True)):
        o = np.asarray(o, dtype=float)
        m = np.asarray(m)
        if o.ndim != 2 or o.shape[1] != 2:
            raise SceneError(f"observations[{j}] must have shape (N, 2), got {o.shape}")
        if m.shape != (o.shape[0],) or m.dtype != bool:
            raise SceneError(
                f"masks[{j}] must be a bool array of shape ({o.shape[0]},), got {m.dtype} {m.shape}"
            )
        if n is None:
            n = o.shape[0]
        elif o.shape[0] != n:
            raise SceneError(f"observations[{j}] has {o.shape[0]} points, view 0 has {n}")
        bad = np.flatnonzero(m & ~np.all(np.isfinite(o), axis=1))
        if bad.size:
            raise SceneError(
                f"view {j}: {bad.size} point(s) marked observed have non-finite pixels "
                f"(indices {_first(bad)})"
            )
        obs.append(np.where(m[:, None], o, 0.0))
        ms.append(m)
    return Rs, ps, obs, ms, int(n)
