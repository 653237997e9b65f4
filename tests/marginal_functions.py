"""CasADi functions of the pose-aware marginal criterion used by the tests only: the whole
marginal U as one MX Function (all criteria, d-opt's per-point covariances included) and
the pixel derivatives of one observation. Built from ``nlpplan.model.marginal``'s pieces."""

from __future__ import annotations

import casadi as ca

from nlpplan.errors import ConfigError
from nlpplan.model.camera import Intrinsics
from nlpplan.model.information import SYM3, trace_inv_sym3
from nlpplan.model.marginal import (
    POSE_DOF,
    _check_visibility,
    _coupling_symbols,
    _point_blocks,
    _point_symbols,
    coupling_function,
    pose_jacobian_function,
)

CRITERIA = ("a", "relative-a", "d-opt")


def criterion_weights(L0, n_points: int, criterion: str):
    """Per-point weights ``rho`` (1 x N, CasADi) of a criterion linear in ``Sigma_i``:
    ``1/N`` ("a") or ``1 / (N tr(L0_i^-1))`` ("relative-a"; needs invertible priors)."""
    if criterion == "a":
        return ca.DM.ones(1, n_points) / n_points
    l6 = ca.SX.sym("L0", 6)
    tr0 = ca.Function("prior_trace", [l6], [trace_inv_sym3(*ca.vertsplit(l6))])
    return 1 / (n_points * tr0.map(n_points)(L0))


def pose_jacobians(intr: Intrinsics, R, p, X):
    """Pixel derivatives of one observation in the point and in the camera pose.

    Parameters
    ----------
    intr : Intrinsics
    R : 3x3 world-to-camera rotation (CasADi SX/MX or numeric).
    p : 3-vector, camera centre [scene units].
    X : 3-vector, world point [scene units].

    Returns
    -------
    Jx : 2x3, ``d uv / d X`` [px / scene unit].
    Jp : 2x6, ``d uv / d(omega, dc)`` for the perturbed pose ``R exp([omega]x)``,
        ``p + dc``, at zero perturbation; columns ``omega`` [px / rad] then ``dc``
        [px / scene unit]. Exact (distortion included); same CasADi type as the inputs.
    """
    _, _, _, Jx, Jp = pose_jacobian_function(intr)(X, R, p)
    return Jx, Jp


# ----------------------------------------------------------------------------- CasADi


def point_covariance_function(intr: Intrinsics, n_future: int, visibility: str = "soft",
                              inset: float = 0.0) -> ca.Function:
    """``(Sigma, logdet) = f(X, L0, Pf, Rf, sigma, sharpness, Sinv)`` for one point.

    ``Sigma`` (6, SYM3) is the marginal covariance ``A^-1 + W S^-1 W^T`` [scene unit^2],
    ``logdet`` its log determinant; ``Sinv`` (6F x 6F) the inverse Schur complement
    (shared when mapped: ``f.map("cov", "serial", N, [2, 3, 4, 5, 6], [])``).
    """
    _check_visibility(visibility)
    F = int(n_future)
    names, (X, L0, Pf, Rf, sigma, sharp) = _point_symbols(F)
    Sinv = ca.SX.sym("Sinv", POSE_DOF * F, POSE_DOF * F)
    Ainv, B, _ = _point_blocks(intr, F, X, L0, Pf, Rf, sigma, sharp, visibility, inset)
    W = ca.mtimes(Ainv, B)
    Sig = Ainv + ca.mtimes(W, ca.mtimes(Sinv, W.T))
    Sig6 = ca.vertcat(*[0.5 * (Sig[r, c] + Sig[c, r]) for r, c in SYM3])
    return ca.Function("marginal_point_covariance", [X, L0, Pf, Rf, sigma, sharp, Sinv],
                       [Sig6, ca.log(ca.det(Sig))], names + ["Sinv"], ["Sigma", "logdet"])


def marginal_uncertainty_function(intr: Intrinsics, n_points: int, n_future: int,
                                  visibility: str = "soft", criterion: str = "a",
                                  parallelization: str = "serial",
                                  linear_solver: str = "qr", inset: float = 0.0
                                  ) -> ca.Function:
    """The whole marginal criterion as one MX Function (the pattern for a parametric NLP).

    ``(U, S) = f(X, L0, Pf, Rf, sigma, sharpness, rotation_sigma, position_sigma)`` with
    ``X`` (3, N), ``L0`` (6, N) SYM3, ``Pf`` (3, F), ``Rf`` (9, F) column-major rotations.
    ``criterion``: "a" (mean tr Sigma_i [scene unit^2]), "relative-a"
    (mean tr Sigma_i / tr L0_i^-1) or "d-opt" (mean log det Sigma_i; a second map over the
    points with ``S^-1``). ``inset``: the smooth visibility's edge inset [ramp widths].
    ``U`` is an exact CasADi expression of ``Pf`` and ``Rf``.
    """
    if criterion not in CRITERIA:
        raise ConfigError(f"criterion must be one of {CRITERIA}, got {criterion!r}")
    N, F = int(n_points), int(n_future)
    names, syms = _coupling_symbols(N, F)
    X, L0, Pf, Rf, sigma, sharp, rs, ps, _ = syms
    rho = criterion_weights(L0, N, "a" if criterion == "d-opt" else criterion)
    V, S, t = coupling_function(intr, N, F, visibility, inset, parallelization,
                                linear_solver)(*syms[:-1], rho)
    U = ca.sum2(rho * t) + V
    if criterion == "d-opt":
        cov = point_covariance_function(intr, F, visibility, inset).map(
            "marginal_point_covariance_map", parallelization, N, [2, 3, 4, 5, 6], [])
        _, logdet = cov(X, L0, Pf, Rf, sigma, sharp, ca.inv(S))
        U = ca.sum2(logdet) / N
    return ca.Function("marginal_uncertainty", syms[:-1], [U, S], names[:-1], ["U", "S"])


# ----------------------------------------------------------------------------- numpy
