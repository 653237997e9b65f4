"""Independent numpy reference of the marginal point covariance with estimated future poses.

Written without the package's code: its own pinhole projection with radial distortion,
its own hand-derived projection Jacobian (checked against central differences of the
projection with an exact Rodrigues rotation), the full dense joint information ``H`` of
points and poses (3N + 6F square) and its dense inverse, whose point blocks are the
marginal covariances. Pose perturbation: ``R exp([omega]x)``, centre ``c + dc``.
"""

from __future__ import annotations

import numpy as np


def skew(v):
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def rodrigues(w):
    """exp([w]x) by Rodrigues' formula."""
    th = np.linalg.norm(w)
    if th < 1e-300:
        return np.eye(3)
    k = skew(w / th)
    return np.eye(3) + np.sin(th) * k + (1 - np.cos(th)) * k @ k


def project(K, k1, k2, R, c, X):
    """Pixels (N, 2) and camera coordinates (N, 3) of points X (N, 3)."""
    Y = (X - c) @ R.T
    m = Y[:, :2] / Y[:, 2:3]
    r2 = (m**2).sum(1, keepdims=True)
    md = m * (1 + k1 * r2 + k2 * r2**2)
    uv = np.column_stack([K[0, 0] * md[:, 0] + K[0, 2], K[1, 1] * md[:, 1] + K[1, 2]])
    return uv, Y


def weights_hard(K, k1, k2, width, height, R, c, X):
    """Hard visibility of the (distorted) projection (N,)."""
    uv, Y = project(K, k1, k2, R, c, X)
    return ((Y[:, 2] > 0) & (uv[:, 0] >= 0) & (uv[:, 0] <= width) & (uv[:, 1] >= 0)
            & (uv[:, 1] <= height)).astype(float)


def jacobians(K, k1, k2, R, c, X):
    """Hand-derived ``d uv / d X`` (N, 2, 3) and ``d uv / d(omega, dc)`` (N, 2, 6)."""
    Y = (X - c) @ R.T
    y1, y2, y3 = Y[:, 0], Y[:, 1], Y[:, 2]
    m = np.column_stack([y1 / y3, y2 / y3])
    r2 = (m**2).sum(1)
    s = 1 + k1 * r2 + k2 * r2**2
    ds = k1 + 2 * k2 * r2
    # d m_d / d m = s I + 2 ds m m^T
    Dd = s[:, None, None] * np.eye(2) + 2 * ds[:, None, None] * m[:, :, None] * m[:, None, :]
    Dm = np.zeros((len(X), 2, 3))
    Dm[:, 0, 0] = 1 / y3
    Dm[:, 1, 1] = 1 / y3
    Dm[:, 0, 2] = -y1 / y3**2
    Dm[:, 1, 2] = -y2 / y3**2
    duv_dY = np.diag([K[0, 0], K[1, 1]]) @ Dd @ Dm
    Jx = duv_dY @ R
    # Y(omega, dc) = R exp([omega]x) (X - c - dc): dY/domega = -R [X - c]x, dY/ddc = -R
    Jp = np.empty((len(X), 2, 6))
    for n in range(len(X)):
        Jp[n, :, :3] = -duv_dY[n] @ R @ skew(X[n] - c)
        Jp[n, :, 3:] = -duv_dY[n] @ R
    return Jx, Jp


def jacobians_fd(K, k1, k2, R, c, X, h=1e-6):
    """The same Jacobians by central differences (rotation perturbed exactly)."""
    Jx = np.empty((len(X), 2, 3))
    Jp = np.empty((len(X), 2, 6))
    for a in range(3):
        e = np.zeros(3)
        e[a] = h
        Jx[:, :, a] = (project(K, k1, k2, R, c, X + e)[0]
                       - project(K, k1, k2, R, c, X - e)[0]) / (2 * h)
        Jp[:, :, a] = (project(K, k1, k2, R @ rodrigues(e), c, X)[0]
                       - project(K, k1, k2, R @ rodrigues(-e), c, X)[0]) / (2 * h)
        Jp[:, :, 3 + a] = (project(K, k1, k2, R, c + e, X)[0]
                           - project(K, k1, k2, R, c - e, X)[0]) / (2 * h)
    return Jx, Jp


def joint_information(K, k1, k2, X, L0, rotations, centres, weights, sigma,
                      rotation_sigma, position_sigma):
    """Dense H (3N + 6F square): points first (3 per point), then cameras (omega, dc)."""
    N, F = len(X), len(rotations)
    n = 3 * N + 6 * F
    H = np.zeros((n, n))
    for i in range(N):
        H[3 * i:3 * i + 3, 3 * i:3 * i + 3] += L0[i]
    prior = np.diag([rotation_sigma**-2] * 3 + [position_sigma**-2] * 3)
    for j, (R, c) in enumerate(zip(rotations, centres, strict=True)):
        k = 3 * N + 6 * j
        H[k:k + 6, k:k + 6] += prior
        Jx, Jp = jacobians(K, k1, k2, R, c, X)
        for i in range(N):
            J = np.zeros((2, n))
            J[:, 3 * i:3 * i + 3] = Jx[i]
            J[:, k:k + 6] = Jp[i]
            H += weights[j][i] * J.T @ J / sigma**2
    return H


def point_marginals(H, N):
    """Point blocks (N, 3, 3) of the dense inverse of H."""
    Hinv = np.linalg.inv(H)
    return np.array([Hinv[3 * i:3 * i + 3, 3 * i:3 * i + 3] for i in range(N)])


def known_pose_covariances(K, k1, k2, X, L0, rotations, centres, weights, sigma):
    """(L0_i + sum_j w_ij Jx^T Jx / sigma^2)^-1, (N, 3, 3)."""
    A = np.array(L0, dtype=float)
    for j, (R, c) in enumerate(zip(rotations, centres, strict=True)):
        Jx, _ = jacobians(K, k1, k2, R, c, X)
        A += weights[j][:, None, None] * np.einsum("nai,naj->nij", Jx, Jx) / sigma**2
    return np.linalg.inv(A)
