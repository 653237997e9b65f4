"""Cost terms: uncertainty ``U``, path cost ``D``, obstacle cost ``Phi``, and their residuals.

``C = U + alpha D + beta Phi`` and the residual ``r`` with ``|r|^2 = C`` (see
``docs/architecture.md``). All functions take CasADi expressions; the path is a 3xM matrix
of camera positions (start, free waypoints, goal).
"""

from __future__ import annotations

import math

import casadi as ca

from nlpplan.errors import ConfigError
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
        raise ConfigError(f"residual form must be one of {RESIDUAL_FORMS}, got {form!r}")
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


# ---------------------------------------------------------------- turning cost
def turn_measures(Rs):
    """Per segment ``phi_j = 3 - trace(R_{j+1}^T R_j) = 4 sin^2(theta_j / 2)`` of the
    rotations ``Rs`` (a list of M 3 x 3, start to goal): ``theta_j`` the angle of the
    rotation between consecutive cameras [rad]; ``phi_j = theta_j^2 - theta_j^4/12 + ...``,
    a polynomial in the rotations' entries (smooth everywhere, unlike ``theta^2``), and
    ``phi_j = |R_{j+1} - R_j|_F^2 / 2``. (M-1 vector.)"""
    return ca.vertcat(*[0.5 * ca.sumsqr(Rs[j + 1] - Rs[j]) for j in range(len(Rs) - 1)])


def turning_cost(Rs):
    """``T = (M-1) sum_j phi_j`` (``turn_measures``): with phi ~ theta^2 this is the
    squared-angle analogue of ``path_cost``'s ``(M-1)^(q-1)`` normalization for q = 2, so by
    Cauchy-Schwarz ``T >= (total turn)^2`` (about) whatever M, and a turn spread evenly
    over the path costs the same for every M. T >= 0. [rad^2]"""
    return (len(Rs) - 1) * ca.sum1(turn_measures(Rs))


def turning_residual(Rs):
    """``r`` with ``|r|^2 = turning_cost``: ``sqrt((M-1)/2) vec(R_{j+1} - R_j)`` per
    segment (9 (M-1) entries)."""
    k = ca.sqrt((len(Rs) - 1) / 2.0)
    return ca.vertcat(*[k * ca.vec(Rs[j + 1] - Rs[j]) for j in range(len(Rs) - 1)])


def turn_measure_of_angle(angle: float) -> float:
    """``phi`` of a turn by ``angle`` [rad]: ``4 sin^2(angle / 2)`` (``camera.max_turn``
    as a bound on ``turn_measures``; increasing on [0, pi])."""
    return 4.0 * math.sin(0.5 * float(angle)) ** 2


def total_cost(V, D, Phi, T, alpha, beta, gamma):
    """``C = V + alpha D + beta Phi + gamma T`` (``T`` None: no turning term), numbers or
    CasADi expressions alike: the one composition of the reported (hard) cost, for the
    planner's report and guard, the session and the C export's check."""
    C = V + alpha * D + beta * Phi
    return C if T is None else C + gamma * T
