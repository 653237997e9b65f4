"""Constraints: the ellipsoid bound of Theorem 1 and its tight variant.

Every point ``w`` of the optimal path satisfies ``|w - p_start| + |w - p_goal| <= L``
(DESIGN.md section 1). ``L`` is computed before solving from the initial path ``P0``.
"""

from __future__ import annotations

import casadi as ca

from nlpplan.model.camera import guarded_norm


def paper_bound(n_cameras: int, q: float, alpha: float, offset: float, u_prior: float,
                d_initial: float, beta_phi_initial: float = 0.0) -> float:
    """Paper's bound ``L = (M-1)^(1-q) ((U_0 + beta Phi(P0))/alpha + D(P0)) + M - 1``.

    Parameters
    ----------
    n_cameras : M, cameras on the path including start and goal.
    u_prior : U_0, the uncertainty with the prior alone [scene units^2].
    d_initial : D(P0) [scene units^q].
    beta_phi_initial : beta Phi(P0), the obstacle cost of the initial path.

    Notes
    -----
    With an offset ``d`` the same argument bounds ``sum |l_j - d|``; the length is at most
    that plus ``(M-1) d``, which is added here (the paper has no offset in Theorem 1).
    """
    n = n_cameras - 1
    return n ** (1 - q) * ((u_prior + beta_phi_initial) / alpha + d_initial) + n + n * offset


def tight_bound(n_cameras: int, q: float, alpha: float, offset: float, u_initial: float,
                d_initial: float, beta_phi_initial: float = 0.0) -> float:
    """Hoelder bound ``L = ((U(P0) + beta Phi(P0))/alpha + D(P0))^(1/q) + (M-1) d``.

    ``alpha D(P*) <= C(P0)`` and ``sum_j |l_j - d| <= D^(1/q)`` (Hoelder with the
    normalization ``(M-1)^(q-1)``), so the length is at most this ``L``. Never larger than
    ``paper_bound`` because ``U(P0) <= U_0`` (Proposition 1) and ``x^(1/q) <= n^(1-q) x + n``.
    """
    n = n_cameras - 1
    return ((u_initial + beta_phi_initial) / alpha + d_initial) ** (1.0 / q) + n * offset


def ellipsoid_sums(P):
    """``|w_k - p_start| + |w_k - p_goal|`` for the free waypoints of a 3xM path (K-vector)."""
    start, goal = P[:, 0], P[:, -1]
    return ca.vertcat(
        *[guarded_norm(P[:, k] - start) + guarded_norm(P[:, k] - goal)
          for k in range(1, P.shape[1] - 1)]
    )


def obstacle_constraints(P, obstacles, samples_per_segment: int):
    """Hard obstacle constraints ``violation(x) <= 0`` of every obstacle at every sample
    point of the 3xM path (``cost.sample_points``); 0x1 without hard obstacles."""
    from nlpplan.model.cost import sample_points

    if not obstacles:
        return ca.SX(0, 1) if isinstance(P, ca.SX) else ca.MX(0, 1)
    S = sample_points(P, samples_per_segment)
    return ca.vertcat(*[ob.violation(S[:, k]) for ob in obstacles for k in range(S.shape[1])])
