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


def uncertainty(prior, L_list):
    """U = mean trace(inv(prior + sum L))."""
    L = prior + sum(L_list)
    return float(np.mean(np.trace(np.linalg.inv(L), axis1=1, axis2=2)))


def path_cost(P, q, d):
    l = np.linalg.norm(np.diff(P, axis=0), axis=1)
    return (len(l)) ** (q - 1) * np.sum(np.abs(l - d) ** q)
