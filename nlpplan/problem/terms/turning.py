"""The turning term ``gamma T`` (``model.cost.turning_cost``) over the M cameras, and the
``max_turn`` constraints (the turn measures of consecutive cameras).

Present when ``shape.turning``; the start's rotation is the parameter ``start_rotation``,
the others those of ``poses.future_poses``.
"""

from __future__ import annotations

import casadi as ca

from nlpplan.model import cost as costs
from nlpplan.problem.base import ProblemShape
from nlpplan.problem.poses import camera_rotations
from nlpplan.problem.terms.base import Piece, Symbols


def turning_pieces(shape: ProblemShape, x, start, goal, c, rotations, gamma):
    """The turning term (``cost.turning_cost``) over the M cameras (the start's rotation
    the parameter ``start_rotation``, the others as ``_future_poses``; ``rotations`` the
    MX parameters ``(start_rotation, goal_rotation)``, 9 each) as MX pieces in ``x``: ``T``, the
    residual ``r = sqrt(gamma) r_T`` and its Jacobian ``Jr``, the gradient ``g`` of
    ``gamma T``, the Hessian ``H`` of ``T``; with ``shape.max_turn`` the turn measures
    ``tau`` (M - 1 constraints) with ``Jtau`` and ``Htau`` (an SX Function of
    ``(x, start, goal, c, start_R, goal_R, lam)``: the Hessian of ``lam . tau``). None
    without ``turning``."""
    if not shape.turning:
        return None
    xs = ca.SX.sym("w", shape.n_variables)
    ss, gs, cs = ca.SX.sym("start", 3), ca.SX.sym("goal", 3), ca.SX.sym("c", 3)
    R0s, RGs = ca.SX.sym("start_R", 9), ca.SX.sym("goal_R", 9)
    Rs = camera_rotations(shape, xs, ss, gs, cs, R0s, RGs)
    T, rT = costs.turning_cost(Rs), costs.turning_residual(Rs)
    tau = costs.turn_measures(Rs) if shape.max_turn != float("inf") else ca.SX(0, 1)
    lam = ca.SX.sym("lam", tau.shape[0])
    args = [xs, ss, gs, cs, R0s, RGs]
    f = ca.Function("turning_terms", args, [T, rT, ca.jacobian(rT, xs), ca.hessian(T, xs)[0],
                                            tau, ca.jacobian(tau, xs)])
    Htau = ca.Function("turn_constraint_hessian", args + [lam],
                       [ca.densify(ca.hessian(ca.dot(lam, tau), xs)[0])])
    T, rT, JT, HT, tau, Jtau = f(x, start, goal, c, *rotations)
    k = ca.sqrt(gamma)
    return {"T": T, "r": k * rT, "Jr": k * JT, "g": 2 * gamma * ca.mtimes(JT.T, rT), "H": HT,
            "tau": tau, "Jtau": Jtau, "Htau": Htau}


class Turning:
    """``gamma T``: its value, residual ``sqrt(gamma) r_T``, gradient and Hessian; with
    ``shape.max_turn`` the M - 1 turn constraints (``tau``) and their Hessian."""

    name = "turning"

    def piece(self, sym: Symbols) -> Piece:
        gamma = sym.s["gamma"]
        turn = turning_pieces(sym.shape, sym.w, sym.start, sym.goal, sym.c, sym.rotations,
                              gamma)
        n_tau = int(turn["tau"].shape[0])

        def constraint_hessian(lam):
            return turn["Htau"](sym.w, sym.start, sym.goal, sym.c, *sym.rotations, lam)

        # gamma T = |r_T|^2 (r_T carries sqrt(gamma))
        return Piece(cost=gamma * turn["T"], r=[turn["r"]], Jr=[turn["Jr"]],
                     grad_cost=ca.sumsqr(turn["r"]), grad=turn["g"], hessian=gamma * turn["H"],
                     e=[turn["tau"]] if n_tau else [], Je=[turn["Jtau"]] if n_tau else [],
                     constraint_hessian=constraint_hessian if n_tau else None)
