"""The session map's structure-only adjustment on flat observations (poses known).

``estimation.bundle_adjust`` takes dense (views x points) arrays and accumulates every
view's contribution to every point's 3 x 3 normal equations; here the observations are flat
arrays (point index, view index, pixel), sorted by view, so the work is proportional to the
observations: each view projects only its observations' points (one call of its
projection per view block), and the per-point normal matrices, gradients and costs are sums
over a point's observations (``np.bincount``). The iteration is ``bundle_adjust``'s: the
same damped Gauss-Newton step per point, the same Levenberg-Marquardt safeguard (a point's
cost never increases), the same stopping rule and tolerance, the same sums in the same
order (view by view), so the points agree with ``bundle_adjust``'s to rounding (bitwise
with the same projection; tests/loop/test_map_adjust.py).

``finish`` evaluates the priors (``J^T J / sigma_k^2`` summed over a point's observations,
each view with its own camera and noise: ``information_from_views`` with the observation
masks) and the worst reprojection error per point (the outlier test) from one projection of
every observation at the final points.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from nlpplan.errors import SceneError
from nlpplan.estimation import (
    PARALLEL_EIG,
    _check_start,
    _first,
    _project,
    _rms,
    damped_update,
)
from nlpplan.model.information import SYM3


@dataclass(frozen=True)
class Observations:
    """Flat observations of ``n`` points in ``k`` views, sorted by view.

    Attributes
    ----------
    point : (M,) intp, the observed point's index (< n).
    view : (M,) intp, the observing view's index (< k), non-decreasing.
    uv : (M, 2) pixels [px].
    starts : (k + 1,) intp, view ``j``'s observations are ``starts[j]:starts[j + 1]``.
    n : number of points.
    """

    point: np.ndarray
    view: np.ndarray
    uv: np.ndarray
    starts: np.ndarray
    n: int

    @classmethod
    def of(cls, point, view, uv, n: int, k: int) -> Observations:
        """Observations from unsorted flat arrays (stable sort by view: the order within a
        view is kept)."""
        point, view = np.asarray(point, np.intp), np.asarray(view, np.intp)
        uv = np.asarray(uv, dtype=float).reshape(-1, 2)
        if not point.shape == view.shape == uv.shape[:1]:
            raise SceneError(f"point, view and uv must have one row per observation, got "
                             f"{point.shape}, {view.shape}, {uv.shape}")
        if point.size and (point.min() < 0 or point.max() >= n or view.min() < 0
                           or view.max() >= k):
            raise SceneError(f"observation indices out of range: points [0, {n}), "
                             f"views [0, {k})")
        if not np.all(np.isfinite(uv)):
            raise SceneError("observed pixels must be finite")
        order = np.argsort(view, kind="stable")
        point, view, uv = point[order], view[order], uv[order]
        starts = np.searchsorted(view, np.arange(k + 1))
        return cls(point, view, uv, starts, int(n))

    def counts(self) -> np.ndarray:
        """(n,) observations per point."""
        return np.bincount(self.point, minlength=self.n)

    def masks(self) -> list[np.ndarray]:
        """Per view, the (n,) bool mask of the points it observed (the dense form)."""
        out = []
        for j in range(self.starts.size - 1):
            m = np.zeros(self.n, dtype=bool)
            m[self.point[self.starts[j]:self.starts[j + 1]]] = True
            out.append(m)
        return out


def _project_obs(fs, Rs, ps, obs: Observations, rows: np.ndarray, Xobs: np.ndarray,
                 jacobian: bool):
    """Pixels (m, 2) and, if asked, Jacobians (m, 2, 3) of the observations ``rows``
    (sorted indices into ``obs``) with their points at ``Xobs`` (m, 3): one call of each
    view's projection on its block."""
    uv = np.empty((rows.size, 2))
    J = np.empty((rows.size, 2, 3)) if jacobian else None
    bounds = np.searchsorted(rows, obs.starts)
    for j, f in enumerate(fs):
        a, b = bounds[j], bounds[j + 1]
        if a == b:
            continue
        uv[a:b], Jj = _project(f, Rs[j], ps[j], Xobs[a:b], jacobian)
        if jacobian:
            J[a:b] = Jj
    return uv, J


def _sums(index: np.ndarray, n: int, *weights) -> list[np.ndarray]:
    """Per ``index`` value (< n), the sum of each of ``weights`` in input order."""
    return [np.bincount(index, weights=w, minlength=n) for w in weights]


def _costs(fs, Rs, ps, obs, rows, local, na, Xs) -> np.ndarray:
    """Squared reprojection error [px^2] of the points (local indices ``local`` of the
    observations ``rows``) placed at ``Xs`` (na, 3)."""
    uv, _ = _project_obs(fs, Rs, ps, obs, rows, Xs[local], jacobian=False)
    r = uv - obs.uv[rows]
    return _sums(local, na, r[:, 0] * r[:, 0] + r[:, 1] * r[:, 1])[0]


def adjust_points(fs, rotations, centres, obs: Observations, X0, max_iter: int = 20,
                  tol: float = 1e-12) -> tuple[np.ndarray, dict]:
    """``estimation.bundle_adjust`` (``underdetermined="keep"``) on flat observations.

    Parameters
    ----------
    fs : per view, its projection ``(uv, depth, J) = f(X (3, N), R, p)``
        (``camera.projection_function`` or a compiled evaluation of it).
    rotations, centres : per view, (3, 3) world-to-camera rotation and (3,) centre
        [scene units].
    obs : the observations (``Observations``) of the ``obs.n`` points.
    X0 : (n, 3) initial points [scene units].
    max_iter, tol : as ``bundle_adjust``'s.

    Returns
    -------
    X, info : as ``bundle_adjust``'s (points observed fewer than twice kept at ``X0`` and
        listed in ``info["held"]``).
    """
    Rs = [np.asarray(R, dtype=float).reshape(3, 3) for R in rotations]
    ps = [np.asarray(p, dtype=float).reshape(3) for p in centres]
    if not len(fs) == len(Rs) == len(ps) == obs.starts.size - 1:
        raise SceneError(f"projections, rotations and centres must be one per view "
                         f"({obs.starts.size - 1}), got {len(fs)}, {len(Rs)}, {len(ps)}")
    X = _check_start(X0, obs.n, "keep", max_iter)
    counts = obs.counts()
    held = np.flatnonzero(counts < 2)
    estimated = np.flatnonzero(counts >= 2)
    views = (list(fs), Rs, ps, obs)
    n_obs = int(np.sum(counts[estimated]))
    initial_cost = _subset_costs(views, estimated, X[estimated])
    active = estimated.copy()
    mu = np.zeros(active.size)
    it = 0
    while it < max_iter and active.size:
        it += 1
        active, mu = _damped_step(views, X, active, mu, tol)
    final_cost = _subset_costs(views, estimated, X[estimated])
    return X, {"iterations": it, "rms_px": _rms(final_cost, n_obs),
               "initial_rms_px": _rms(initial_cost, n_obs),
               "converged": bool(active.size == 0), "held": held}


def _local(obs: Observations, idx: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The observations (sorted indices) of the points ``idx`` and their points' positions
    in ``idx``."""
    loc = np.full(obs.n, -1, dtype=np.intp)
    loc[idx] = np.arange(idx.size)
    at = loc[obs.point]
    rows = np.flatnonzero(at >= 0)
    return rows, at[rows]


def _subset_costs(views, idx: np.ndarray, Xs: np.ndarray) -> np.ndarray:
    """Squared reprojection error [px^2] of the points ``idx`` placed at ``Xs``."""
    fs, Rs, ps, obs = views
    rows, local = _local(obs, idx)
    return _costs(fs, Rs, ps, obs, rows, local, idx.size, Xs)


def _damped_step(views, X: np.ndarray, active: np.ndarray, mu: np.ndarray,
                 tol: float) -> tuple[np.ndarray, np.ndarray]:
    """``estimation._damped_step`` on flat observations: accepted steps update ``X`` in
    place; returns the points still active and their damping."""
    fs, Rs, ps, obs = views
    Xa = X[active]
    na = active.size
    rows, local = _local(obs, active)
    uv, J = _project_obs(fs, Rs, ps, obs, rows, Xa[local], jacobian=True)
    r = uv - obs.uv[rows]
    # J^T J, J^T r and r^T r of the two pixel rows per observation, summed per point in
    # the views' order (bundle_adjust's sums, the same rounding)
    h = _sums(local, na, *(J[:, 0, a] * J[:, 0, b] + J[:, 1, a] * J[:, 1, b]
                           for a, b in SYM3))
    g = np.column_stack(_sums(local, na, *(J[:, 0, a] * r[:, 0] + J[:, 1, a] * r[:, 1]
                                           for a in range(3))))
    c = _sums(local, na, r[:, 0] * r[:, 0] + r[:, 1] * r[:, 1])[0]
    H = np.empty((na, 3, 3))
    for e, (a, b) in enumerate(SYM3):
        H[:, a, b] = H[:, b, a] = h[e]
    scale = np.zeros(na)
    for p in ps:  # the mean distance to every view, as bundle_adjust's
        scale += np.linalg.norm(Xa - p, axis=1)
    scale /= len(ps)
    return damped_update(X, active, H, g, c, mu, scale, tol,
                         lambda Xt: _costs(fs, Rs, ps, obs, rows, local, na, Xt))


def finish(fs, rotations, centres, obs: Observations, X, sigmas) -> tuple[np.ndarray,
                                                                         np.ndarray]:
    """Priors and worst reprojection errors of the points ``X`` (obs.n, 3).

    Parameters
    ----------
    fs, rotations, centres, obs : as ``adjust_points``'s.
    X : (n, 3) points [scene units].
    sigmas : per view, its pixel noise [px].

    Returns
    -------
    L : (n, 6) SYM3 information ``sum_k J_k^T J_k / sigma_k^2`` over each point's
        observations [1 / scene unit^2].
    worst : (n,) largest reprojection error [px] over each point's observations (0 for an
        unobserved point).
    """
    Rs = [np.asarray(R, dtype=float).reshape(3, 3) for R in rotations]
    ps = [np.asarray(p, dtype=float).reshape(3) for p in centres]
    rows = np.arange(obs.point.size)
    uv, J = _project_obs(fs, Rs, ps, obs, rows, np.asarray(X, dtype=float)[obs.point],
                         jacobian=True)
    w = 1.0 / np.asarray(sigmas, dtype=float)[obs.view] ** 2
    L = np.column_stack(_sums(obs.point, obs.n,
                              *((J[:, 0, a] * J[:, 0, b] + J[:, 1, a] * J[:, 1, b]) * w
                                for a, b in SYM3)))
    worst = np.zeros(obs.n)
    np.maximum.at(worst, obs.point, np.linalg.norm(uv - obs.uv, axis=1))
    return L, worst


def triangulate_points(cameras, fs, rotations, centres, obs: Observations,
                       max_iter: int = 20, tol: float = 1e-12) -> np.ndarray:
    """``estimation.triangulate`` on flat observations: the rays' least-squares midpoint,
    then ``adjust_points``.

    Parameters
    ----------
    cameras : per view, its ``Intrinsics`` (the midpoint's rays ignore the distortion, as
        ``triangulate``'s).
    fs, rotations, centres, obs, max_iter, tol : as ``adjust_points``'s.

    Returns
    -------
    X : (n, 3) points [scene units].

    Raises
    ------
    SceneError
        A point observed fewer than twice, or with (nearly) parallel rays.
    """
    counts = obs.counts()
    few = np.flatnonzero(counts < 2)
    if few.size:
        raise SceneError(f"{few.size} point(s) are observed in fewer than 2 views and cannot "
                         f"be triangulated (indices {_first(few)})")
    X0 = _midpoint(cameras, rotations, centres, obs)
    X, _ = adjust_points(fs, rotations, centres, obs, X0, max_iter=max_iter, tol=tol)
    return X


def _midpoint(cameras, rotations, centres, obs: Observations) -> np.ndarray:
    """Least-squares midpoint ``sum_j P_j (X - p_j) = 0`` of each point's rays,
    ``P_j = I - d_j d_j^T`` (``estimation._midpoint``'s)."""
    d = np.empty((obs.point.size, 3))
    for j, (c, R) in enumerate(zip(cameras, rotations, strict=True)):
        a, b = obs.starts[j], obs.starts[j + 1]
        uv = obs.uv[a:b]
        ray = np.column_stack([(uv[:, 0] - c.cx) / c.fx, (uv[:, 1] - c.cy) / c.fy,
                               np.ones(b - a)])
        d[a:b] = ray @ np.asarray(R, dtype=float)  # R^T ray: camera to world
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    P = np.eye(3) - d[:, :, None] * d[:, None, :]
    A = np.empty((obs.n, 3, 3))
    for a, b in SYM3:
        A[:, a, b] = A[:, b, a] = np.bincount(obs.point, weights=P[:, a, b], minlength=obs.n)
    Pp = np.empty((obs.point.size, 3))
    for j, c in enumerate(centres):
        a, b = obs.starts[j], obs.starts[j + 1]
        Pp[a:b] = P[a:b] @ np.asarray(c, dtype=float).reshape(3)
    rhs = np.column_stack(_sums(obs.point, obs.n, *Pp.T))
    lam = np.linalg.eigvalsh(A)[:, 0]
    bad = np.flatnonzero(~(lam > PARALLEL_EIG))
    if bad.size:
        raise SceneError(
            f"{bad.size} point(s) have (nearly) parallel viewing rays, so their depth is "
            f"undetermined (indices {_first(bad)}): the camera baseline is too short")
    return np.linalg.solve(A, rhs[..., None])[..., 0]


def depths(rotations, centres, obs: Observations, X) -> np.ndarray:
    """(M,) depth ``z_c . (X - p)`` [scene units] of each observation's point in its view
    (``camera.project``'s)."""
    out = np.empty(obs.point.size)
    X = np.asarray(X, dtype=float)
    for j, (R, c) in enumerate(zip(rotations, centres, strict=True)):
        a, b = obs.starts[j], obs.starts[j + 1]
        out[a:b] = (X[obs.point[a:b]] - np.asarray(c, dtype=float)) @ np.asarray(R)[2]
    return out
