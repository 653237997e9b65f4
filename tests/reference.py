"""Independent numpy reference of the cost, written from DESIGN.md section 1 without the
package's code: pinhole projection with radial distortion, its Jacobian by central
differences, logistic or hard visibility, traces by ``numpy.linalg.inv``."""

from __future__ import annotations

import numpy as np


def look_at(p, c, up):
    z = (c - p) / np.linalg.norm(c - p)
    x = np.cross(z, up)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    return np.vstack([x, y, z])


def project(K, k1, k2, R, p, X):
    """Pixels (N, 2) and depths (N,) of points X (N, 3)."""
    Y = (X - p) @ R.T
    m = Y[:, :2] / Y[:, 2:3]
    r2 = (m**2).sum(1, keepdims=True)
    md = m * (1 + k1 * r2 + k2 * r2**2)
    uv = np.column_stack([K[0, 0] * md[:, 0] + K[0, 2], K[1, 1] * md[:, 1] + K[1, 2]])
    return uv, Y[:, 2]


def jacobian(K, k1, k2, R, p, X, h=1e-6):
    """d uv / d X (N, 2, 3) by central differences."""
    J = np.empty((len(X), 2, 3))
    for a in range(3):
        e = np.zeros(3)
        e[a] = h
        plus, minus = project(K, k1, k2, R, p, X + e)[0], project(K, k1, k2, R, p, X - e)[0]
        J[:, :, a] = (plus - minus) / (2 * h)
    return J


def weights(uv, depth, Y_cos, fx, width, height, sharpness, inset=0.0):
    """Product of logistic factors of slope ``sharpness`` [1/px], each centred ``inset``
    ramp widths (a ramp: 0.12 to 0.88, 4 / sharpness px) inside its edge; None: hard."""
    if sharpness is None:
        return ((depth > 0) & (uv[:, 0] >= 0) & (uv[:, 0] <= width) & (uv[:, 1] >= 0)
                & (uv[:, 1] <= height)).astype(float)
    sig = lambda x: 1.0 / (1.0 + np.exp(-np.clip(x, -700, 700)))  # noqa: E731
    s, m = sharpness, 4.0 / sharpness * inset  # centre shift [px]
    return (sig(s * (fx * Y_cos - m)) * sig(s * (uv[:, 0] - m))
            * sig(s * (width - uv[:, 0] - m)) * sig(s * (uv[:, 1] - m))
            * sig(s * (height - uv[:, 1] - m)))


def hard_cost(intr, points, prior, path, interest, up, sigma, alpha, q, d=0.0):
    """``C = U + alpha D`` of a path (M, 3) with the hard test; ``intr`` an object with
    ``fx, fy, cx, cy, width, height, k1, k2``; ``prior`` (N, 3, 3); the future cameras are
    ``path[1:]``, looking at ``interest``."""
    K = np.array([[intr.fx, 0, intr.cx], [0, intr.fy, intr.cy], [0, 0, 1.0]])
    Ls = [information(K, intr.k1, intr.k2, intr.width, intr.height,
                      look_at(cam, interest, up), cam, points, sigma, None) for cam in path[1:]]
    return uncertainty(prior, Ls) + alpha * path_cost(path, q, d)


def information(K, k1, k2, width, height, R, p, X, sigma, sharpness, inset=0.0):
    """Per-point information (N, 3, 3) of one camera."""
    uv, depth = project(K, k1, k2, R, p, X)
    Y = (X - p) @ R.T
    cos = Y[:, 2] / np.linalg.norm(Y, axis=1)
    w = weights(uv, depth, cos, K[0, 0], width, height, sharpness, inset)
    J = jacobian(K, k1, k2, R, p, X)
    return w[:, None, None] * np.einsum("nai,naj->nij", J, J) / sigma**2


def detection_probability(X, c, R, params, far_coef, axis_coef):
    """(N,) the learned visibility model's probability, its formula written out (angles and
    distances by numpy): ``z = b - a (1 - cos(ray, n)) - s (l - m)^2 + g (l - m)
    - h (1 - cos(axis, X - c))``, ``p = 1 / (1 + exp(-z))``."""
    ray = c[None, :] - X
    dist = np.linalg.norm(ray, axis=1)
    cos_n = np.einsum("ij,ij->i", ray, params[:, :3]) / dist
    cos_axis = (X - c[None, :]) @ R[2] / dist
    dl = np.log(dist) - params[:, 5]
    z = (params[:, 3] - params[:, 4] * (1 - cos_n) - params[:, 6] * dl**2 + far_coef * dl
         - axis_coef * (1 - cos_axis))
    return 1 / (1 + np.exp(-z))


def uncertainty(prior, L_list):
    """U = mean trace(inv(prior + sum L))."""
    L = prior + sum(L_list)
    return float(np.mean(np.trace(np.linalg.inv(L), axis1=1, axis2=2)))


def path_cost(P, q, d):
    l = np.linalg.norm(np.diff(P, axis=0), axis=1)
    return (len(l)) ** (q - 1) * np.sum(np.abs(l - d) ** q)


def dense_clearance(path, obstacles, samples: int = 2000) -> list[float]:
    """Smallest exact signed distance of each obstacle over ``samples`` points per segment
    of the polyline ``path`` (M, 3), vertices included (``obstacle.distance``: the numpy
    point distance, independent of the segment formulas). Chunked: 1e5 samples per segment
    stay small in memory."""
    P = np.asarray(path, dtype=float).reshape(-1, 3)
    out = []
    for ob in obstacles:
        best = np.inf
        for a, b in zip(P[:-1], P[1:], strict=True):
            for t in np.array_split(np.linspace(0.0, 1.0, samples + 2), max(1, samples // 20000)):
                best = min(best, float(ob.distance(a + t[:, None] * (b - a)).min()))
        out.append(best)
    return out


def criterion(prior, L_list, kind, weights=None, n_eff=None):
    """The criterion of ``nlpplan.model.criteria`` from its definition, with
    ``numpy.linalg.inv`` and ``slogdet``: ``(1/n_eff) sum_i w_i c_i`` with ``c_i`` the trace
    of the covariance (``a-opt``), that trace over the prior covariance's (``relative-a``)
    or the log det of the covariance (``d-opt``); ``weights`` None: 1, ``n_eff`` None: N."""
    L = prior + sum(L_list)
    if kind == "d-opt":
        sign, logdet = np.linalg.slogdet(L)
        assert np.all(sign > 0)
        c = -logdet
    else:
        c = np.trace(np.linalg.inv(L), axis1=1, axis2=2)
        if kind == "relative-a":
            c = c / np.trace(np.linalg.inv(prior), axis1=1, axis2=2)
    w = np.ones(len(c)) if weights is None else np.asarray(weights, float)
    return float(np.sum(w * c) / (len(c) if n_eff is None else n_eff))


def check_derivatives(pr, p, x, h=1e-6, hess_rtol=1e-4, hess_atol=1e-5):
    """Assert a problem's gradient, exact Hessian and residual Jacobian at ``x`` against
    central differences of its cost, gradient and residual (step ``h``), and that the
    residual's squared norm is the cost. ``hess_rtol``, ``hess_atol`` (relative to the
    largest difference entry): the Hessian's tolerances."""
    cost = lambda v: float(pr.cost(v, p)[0])  # noqa: E731
    grad = lambda v: np.asarray(pr.gradient(v, p)[1]).ravel()  # noqa: E731
    E = np.eye(x.size)
    g_fd = np.array([(cost(x + h * e) - cost(x - h * e)) / (2 * h) for e in E])
    g = grad(x)
    np.testing.assert_allclose(g, g_fd, rtol=1e-4, atol=1e-6 * np.abs(g_fd).max())
    H = np.asarray(pr.hessian(x, p))
    H_fd = np.column_stack([(grad(x + h * e) - grad(x - h * e)) / (2 * h) for e in E])
    np.testing.assert_allclose(H, H_fd, rtol=hess_rtol, atol=hess_atol * np.abs(H_fd).max())
    r, J = (np.asarray(v) for v in pr.residual_jac(x, p))
    J_fd = np.column_stack([(np.asarray(pr.residual(x + h * e, p)).ravel()
                             - np.asarray(pr.residual(x - h * e, p)).ravel()) / (2 * h)
                            for e in E])
    np.testing.assert_allclose(J, J_fd, rtol=1e-4, atol=1e-6 * np.abs(J_fd).max())
    np.testing.assert_allclose(np.sum(r ** 2), cost(x), rtol=1e-10)
