"""Cost terms: uncertainty ``U``, path cost ``D``, obstacle cost ``Phi``, and their residuals.

``C = U + alpha D + beta Phi`` and the residual ``r`` with ``|r|^2 = C`` (see
``docs/architecture.md``). All functions take CasADi expressions; the path is a 3xM matrix
of camera positions (start, free waypoints, goal).
"""

from __future__ import annotations

import casadi as ca

from nlpplan.model.camera import GUARD_EPS, guarded_norm

RESIDUAL_FORMS = ("vector", "scalar")


def segment_vectors(P):
    """Differences ``P_{j+1} - P_j`` of a 3xM path, as a 3x(M-1) matrix."""
    return P[:, 1:] - P[:, :-1]


def segment_lengths(P):
    """Guarded lengths of the M-1 segments (list of scalars) [scene units]."""
    S = segment_vectors(P)
    return [guarded_norm(S[:, j]) for j in range(S.shape[1])]


def _offset_gap(length, offset):
    """Guarded ``|length - offset|``: smooth at ``length = offset``."""
    return ca.sqrt((length - offset) ** 2 + GUARD_EPS**2)


def path_coefficient(n_segments: int, q):
    """Normalization ``(M-1)^(q-1)`` of equation (7)."""
    return float(n_segments) ** (q - 1)


def path_cost(P, q, offset):
    """``D = (M-1)^(q-1) sum_j | |P_{j+1} - P_j| - d |^q`` (equation (7) with offset).

    Parameters
    ----------
    P : 3xM path [scene units].
    q : exponent >= 1.
    offset : d >= 0 [scene units].

    Returns
    -------
    D [scene units^q].
    """
    lengths = segment_lengths(P)
    coef = path_coefficient(len(lengths), q)
    return coef * sum(_offset_gap(length, offset) ** q for length in lengths)


def path_residual(P, q, offset, form: str = "vector"):
    """Residual of the path cost, ``|r_D|^2 = D``.

    ``form="vector"`` (default): one 4-vector per segment,
    ``sqrt(c) |l_j - d|^(q/2) (s_j, eps) / l_j`` with ``s_j`` the segment and
    ``l_j = sqrt(|s_j|^2 + eps^2)`` its guarded length: its Gauss-Newton matrix is regular
    across the segments. The fourth entry is negligible except at a zero-length segment,
    where it keeps ``|r_j|^2 = c |l_j - d|^q`` exactly (the direction of ``s_j`` is undefined
    there, and with an offset ``d > 0`` the cost is not zero). ``form="scalar"``: the paper's
    ``sqrt(c) |l_j - d|^(q/2)``, one entry per segment, whose Gauss-Newton matrix is
    singular along the segments (kept to show the difference).
    """
    if form not in RESIDUAL_FORMS:
        raise ValueError(f"residual form must be one of {RESIDUAL_FORMS}, got {form!r}")
    S = segment_vectors(P)
    n = S.shape[1]
    root = ca.sqrt(path_coefficient(n, q))
    parts = []
    for j in range(n):
        length = guarded_norm(S[:, j])
        mag = root * _offset_gap(length, offset) ** (q / 2)
        if form == "vector":
            parts.append(mag * ca.vertcat(S[:, j], GUARD_EPS) / length)
        else:
            parts.append(mag)
    return ca.vertcat(*parts)


def sample_points(P, samples_per_segment: int):
    """Points where the obstacle potential is evaluated: every path vertex and
    ``samples_per_segment`` interior points of every segment, as a 3xS matrix."""
    cols = []
    n = P.shape[1] - 1
    for j in range(n):
        for k in range(samples_per_segment + 1):
            t = k / (samples_per_segment + 1)
            cols.append((1 - t) * P[:, j] + t * P[:, j + 1])
    cols.append(P[:, n])
    return ca.horzcat(*cols)


def obstacle_residual(P, obstacles, samples_per_segment: int):
    """Obstacle residuals ``psi_k`` with ``phi_k = psi_k^2``: one entry per obstacle and
    sample point. Each obstacle supplies ``psi(x)`` (its own weight included as a factor
    ``sqrt(weight)``), smooth and zero outside its margin, so that
    ``sqrt(beta phi_k) = sqrt(beta) psi_k`` stays differentiable.

    Returns an empty 0x1 expression when there are no obstacles.
    """
    if not obstacles:
        return ca.MX(0, 1) if isinstance(P, ca.MX) else ca.SX(0, 1)
    S = sample_points(P, samples_per_segment)
    return ca.vertcat(
        *[ob.psi(S[:, k]) for ob in obstacles for k in range(S.shape[1])]
    )
