"""The path terms: the path length ``alpha D`` (``model.cost.path_cost``, with the
ellipsoid-bound constraints of ``model.constraints``) and the obstacles (soft: ``beta Phi``,
``model.cost.obstacle_residual``; hard: constraints on every segment).

``path_terms`` is the SX Function of the waypoints that computes all of them once (the
protocol's ``path_terms``; the reports and the C export call it too); the path and
obstacle terms read their outputs. The constraint rows (the K ellipsoid sums, then the
hard obstacles) come from one SX expression and are the path term's piece.
"""

from __future__ import annotations

import casadi as ca

from nlpplan.model import constraints as cons
from nlpplan.model import cost as costs
from nlpplan.problem.base import ProblemShape
from nlpplan.problem.terms.base import Piece, Symbols


def _constraint_hessian(shape: ProblemShape) -> ca.Function:
    """``H = f(w, start, goal, lam_g)``: Hessian of ``lam_g . e`` in SX (3K x 3K, dense).
    Differentiating ``e`` inside the MX graph would go through the whole path-term
    function (50x slower to evaluate)."""
    K = shape.n_free
    w = ca.SX.sym("w", 3 * K)
    start, goal = ca.SX.sym("start", 3), ca.SX.sym("goal", 3)
    P = ca.horzcat(start, ca.reshape(w, 3, K), goal)
    hard = [ob for ob in shape.obstacles if ob.hard]
    e = ca.vertcat(cons.ellipsoid_sums(P),
                   cons.obstacle_constraints(P, hard, shape.segment_samples))
    lam = ca.SX.sym("lam_g", e.shape[0])
    return ca.Function("constraint_hessian_sx", [w, start, goal, lam],
                       [ca.densify(ca.hessian(ca.dot(lam, e), w)[0])])


def path_terms(shape: ProblemShape) -> ca.Function:
    """``(D, rD, JD, psi, Jpsi, e, Je) = path_terms(w, start, goal, q, offset)``: path cost,
    path residual and Jacobian, obstacle residual and Jacobian, ellipsoid sums and Jacobian.
    """
    K = shape.n_free
    w = ca.SX.sym("w", 3 * K)
    start = ca.SX.sym("start", 3)
    goal = ca.SX.sym("goal", 3)
    q = ca.SX.sym("q")
    d = ca.SX.sym("offset")
    P = ca.horzcat(start, ca.reshape(w, 3, K), goal)
    D = costs.path_cost(P, q, d)
    rD = costs.path_residual(P, q, d, shape.residual_form)
    soft = [ob for ob in shape.obstacles if not ob.hard]
    hard = [ob for ob in shape.obstacles if ob.hard]
    psi = costs.obstacle_residual(P, soft, shape.segment_samples)
    e = ca.vertcat(cons.ellipsoid_sums(P),
                   cons.obstacle_constraints(P, hard, shape.segment_samples))
    return ca.Function(
        "path_terms", [w, start, goal, q, d],
        [D, rD, ca.jacobian(rD, w), psi, ca.jacobian(psi, w), e, ca.jacobian(e, w),
         ca.hessian(D, w)[0], ca.hessian(ca.sumsqr(psi), w)[0]],
        ["w", "start", "goal", "q", "offset"],
        ["D", "rD", "JD", "psi", "Jpsi", "e", "Je", "HD", "HPhi"],
    )


def _pad_theta(n_theta: int, JD, Jpsi, Je, HD, HPhi):
    """The path terms' Jacobians and Hessians in ``x = [w; theta]``: they do not depend on
    the orientation variables (zero columns and blocks); unchanged without them."""
    if not n_theta:
        return JD, Jpsi, Je, HD, HPhi
    JD, Jpsi, Je = (ca.horzcat(J, ca.MX(J.shape[0], n_theta)) for J in (JD, Jpsi, Je))
    HD, HPhi = (ca.diagcat(Hm, ca.MX(n_theta, n_theta)) for Hm in (HD, HPhi))
    return JD, Jpsi, Je, HD, HPhi


def path_outputs(shape: ProblemShape, sym: Symbols) -> dict:
    """The outputs of ``path_terms`` at the symbols' waypoints, their Jacobians and
    Hessians padded to ``x = [w; theta]`` (zero in the orientation variables)."""
    names = ("D", "rD", "JD", "psi", "Jpsi", "e", "Je", "HD", "HPhi")
    s = sym.s
    out = dict(zip(names, path_terms(shape)(sym.wp, sym.start, sym.goal, s["q"], s["offset"]),
                   strict=True))
    n_theta = shape.n_theta
    if n_theta:
        for k in ("JD", "Jpsi", "Je"):
            J = out[k]
            out[k] = ca.horzcat(J, ca.MX(J.shape[0], n_theta))
        for k in ("HD", "HPhi"):
            out[k] = ca.diagcat(out[k], ca.MX(n_theta, n_theta))
    return out


class PathLength:
    """``alpha D``: value, residual ``sqrt(alpha) r_D``, gradient, Hessian; the path's
    constraint rows (ellipsoid sums, hard obstacles) and their Hessian; hard ``D``."""

    name = "path"

    def piece(self, sym: Symbols) -> Piece:
        shape, out, alpha = sym.shape, sym.path, sym.s["alpha"]
        rD, JD = out["rD"], out["JD"]
        n_theta = shape.n_theta

        def constraint_hessian(lam):
            H = _constraint_hessian(shape)(sym.wp, sym.start, sym.goal, lam)
            return ca.densify(ca.diagcat(H, ca.MX(n_theta, n_theta))) if n_theta else H

        return Piece(cost=alpha * out["D"], r=[ca.sqrt(alpha) * rD], Jr=[ca.sqrt(alpha) * JD],
                     grad_cost=alpha * ca.sumsqr(rD), grad=2 * alpha * ca.mtimes(JD.T, rD),
                     hessian=alpha * out["HD"], e=[out["e"]], Je=[out["Je"]],
                     constraint_hessian=constraint_hessian, hard={"D": out["D"]})


class Obstacles:
    """``beta Phi`` of the soft obstacles, ``Phi = |psi|^2``: value, residual
    ``sqrt(beta) psi``, gradient, Hessian; hard ``Phi`` (the same potential)."""

    name = "obstacles"

    def piece(self, sym: Symbols) -> Piece:
        out, beta = sym.path, sym.s["beta"]
        psi, Jpsi = out["psi"], out["Jpsi"]
        Phi = ca.sumsqr(psi)
        return Piece(cost=beta * Phi, r=[ca.sqrt(beta) * psi], Jr=[ca.sqrt(beta) * Jpsi],
                     grad_cost=beta * Phi, grad=2 * beta * ca.mtimes(Jpsi.T, psi),
                     hessian=beta * out["HPhi"], hard={"Phi": Phi})
