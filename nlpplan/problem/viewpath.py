"""The parametric view-path NLP, built once per shape from a list of cost terms.

Variables: ``x = [w (3K); theta]``, the K free waypoints and the orientation variables.
Parameters: one flat vector ``p`` whose layout is the uncertainty term's (``ParamLayout``,
or ``MarginalParamLayout`` with the pose prior sigmas): structure estimate, prior
information, start, goal, interest point and the scalar weights. A re-solve with other
parameter values rebuilds nothing.

The cost ``C = V + alpha D + beta Phi + gamma T`` is the sum of the terms' pieces
(``terms``): the uncertainty ``V`` with known poses (``terms.known_poses``) or with the
future poses estimated (``terms.estimated_poses``), the path length, the obstacles and,
with ``shape.turning``, the turning term. ``assemble`` composes every Function of the
protocol from the pieces, in the terms' order; it is the only place the terms are summed.

``ViewPathProblem`` implements the ``base.Problem`` protocol with CasADi Functions run by
CasADi's virtual machine (``nlpplan.codegen.CompiledProblem`` compiles the same Functions).
This module imports no solver.
"""

from __future__ import annotations

import time

import casadi as ca

from nlpplan.errors import ConfigError
from nlpplan.problem.base import ProblemShape, SymbolicProblem
from nlpplan.problem.poses import camera_rotations, future_poses, initial_function
from nlpplan.problem.terms.base import Piece, Symbols
from nlpplan.problem.terms.clearance import InterestClearance, has_clearance
from nlpplan.problem.terms.estimated_poses import EstimatedPoses
from nlpplan.problem.terms.known_poses import HESSIAN_CHUNK, KnownPoses
from nlpplan.problem.terms.path import Obstacles, PathLength, path_outputs, path_terms
from nlpplan.problem.terms.turning import Turning

__all__ = ["HESSIAN_CHUNK", "POSES", "ViewPathProblem", "assemble", "camera_rotations",
           "default_terms"]

POSES = ("known", "estimated")  # the uncertainty terms, by how the future poses are known


def default_terms(shape: ProblemShape, poses: str = "known", coupling: str = "numpy",
                  leaves: dict | None = None) -> list:
    """The terms of the view-path cost, in the order they are summed: the uncertainty
    (``poses`` ``known`` or ``estimated``), the path length, the obstacles, the interest
    clearance of the look-at modes (``terms.clearance``: exact zeros away from the
    interest point, so the sums are those without it) and the turning term with
    ``shape.turning`` (its residual rows last)."""
    if poses not in POSES:
        raise ConfigError(f"poses must be one of {POSES}, got {poses!r}")
    uncertainty = KnownPoses() if poses == "known" else EstimatedPoses(coupling, leaves)
    return ([uncertainty, PathLength(), Obstacles()]
            + ([InterestClearance()] if has_clearance(shape) else [])
            + ([Turning()] if shape.turning else []))


def single_camera(shape: ProblemShape) -> bool:
    """Whether every waypoint has the one planning camera (no rig, or the body itself)."""
    rig = shape.rig
    return not rig or (len(rig) == 1 and rig[0].is_body
                       and rig[0].intrinsics == shape.intrinsics)


def _sum(values):
    """``v0 + v1 + ...`` left to right (the order of the terms), skipping None."""
    total = None
    for v in values:
        if v is not None:
            total = v if total is None else total + v
    return total


def assemble(sym: Symbols, pieces: list[Piece]):
    """Every Function of the protocol (``Problem.FUNCTIONS``) from the terms' pieces: the
    cost, residual and Jacobian, gradient, Gauss-Newton and exact Hessians, constraints and
    their Hessian, and the hard evaluation ``(U, traces, D, Phi, criterion, values)``;
    returns ``(functions by name, C, e, number of residuals)``."""
    w, p = sym.w, sym.p
    C = _sum(pc.cost for pc in pieces)
    r = ca.vertcat(*[row for pc in pieces for row in pc.r])
    Jr = ca.vertcat(*[J for pc in pieces for J in pc.Jr])
    Cr, g = _sum(pc.grad_cost for pc in pieces), _sum(pc.grad for pc in pieces)
    H = ca.densify(_sum(pc.hessian for pc in pieces))
    late = _sum(pc.late_hessian for pc in pieces)
    H = H if late is None else ca.densify(H + late)
    e = ca.vertcat(*[row for pc in pieces for row in pc.e])
    Je = ca.vertcat(*[J for pc in pieces for J in pc.Je])
    lam = ca.MX.sym("lam_g", e.shape[0])
    parts, k = [], 0
    for pc in pieces:
        n = sum(int(row.shape[0]) for row in pc.e)
        if pc.constraint_hessian is not None:
            parts.append(pc.constraint_hessian(lam[k:k + n]))
        k += n
    hard = {name: v for pc in pieces for name, v in pc.hard.items()}
    io = (["w", "p"],)
    functions = {
        "cost": ca.Function("cost", [w, p], [C, pieces[0].cost, hard["D"], hard["Phi"]], *io,
                            ["C", "U", "D", "Phi"]),
        "residual": ca.Function("residual", [w, p], [r], *io, ["r"]),
        "residual_jac": ca.Function("residual_jac", [w, p], [r, Jr], *io, ["r", "Jr"]),
        "gradient": ca.Function("gradient", [w, p], [Cr, g], *io, ["C", "g"]),
        "gn_hessian": ca.Function("gn_hessian", [w, p], [2 * ca.mtimes(Jr.T, Jr)], *io, ["H"]),
        "hessian": ca.Function("cost_hessian", [w, p], [H], *io, ["H"]),
        "constraint_hessian": ca.Function("constraint_hessian", [w, p, lam], [_sum(parts)],
                                          ["w", "p", "lam_g"], ["H"]),
        "constraints": ca.Function("constraints", [w, p], [e, Je], *io, ["e", "Je"]),
        "evaluate_hard": ca.Function(
            "evaluate_hard", [w, p], [hard[k] for k in HARD_OUTPUTS], *io, list(HARD_OUTPUTS)),
    }
    return functions, C, e, int(r.shape[0])


HARD_OUTPUTS = ("U", "traces", "D", "Phi", "criterion", "values")


class ViewPathProblem(SymbolicProblem):
    """The view-path NLP of one shape, as CasADi Functions of ``(w, p)`` (the ``Problem``
    protocol; see ``assemble`` for the Functions and ``terms`` for the formulas).

    Parameters
    ----------
    shape : the structure.
    poses : ``"known"`` (the uncertainty of ``terms.known_poses``) or ``"estimated"``
        (``terms.estimated_poses``: the marginal U, ``pose_aware``, the parameters of
        ``MarginalParamLayout``).
    coupling : estimated poses: ``"numpy"`` (default: the pose coupling's dense products in
        numpy, ``model.marginal_blas``; not code-generated) or ``"casadi"`` (CasADi's
        products: the C export's).
    leaves : estimated poses, numpy coupling: replacements (compiled twins) of the mapped
        per-point Functions by name; ``leaves`` (attribute) has the ones the Functions call.

    ``w_sym``, ``p_sym`` and the expressions ``C_expr``, ``e_expr`` give solvers the
    symbolic NLP (for exact Hessians). ``build_time_s``: seconds the construction took.
    """

    def __init__(self, shape: ProblemShape, poses: str = "known", coupling: str = "numpy",
                 leaves: dict | None = None):
        t0 = time.perf_counter()
        terms = default_terms(shape, poses, coupling, leaves)
        uncertainty = terms[0]
        self.shape, self.terms = shape, terms
        self.layout = uncertainty.layout(shape.n_points, shape.learned)
        self.pose_aware = uncertainty.pose_aware
        self._cache_key = uncertainty.cache_key(shape)
        w = ca.MX.sym("w", shape.n_variables)  # x = [w (3K); theta]: w itself for look-at
        p = ca.MX.sym("p", self.layout.size)
        sym = Symbols(shape, self.layout, w, p)
        self.path_terms = path_terms(shape)  # SX: (w, start, goal, q, offset)
        self.future_poses, self.initial_function = future_poses(shape), initial_function(shape)
        sym.Pf, sym.Rf, sym.Jpose = self.future_poses(w, sym.start, sym.goal, sym.c,
                                                      sym.rotations[1])
        sym.path = path_outputs(shape, sym)
        pieces = [term.piece(sym) for term in terms]
        functions, C, e, n_r = assemble(sym, pieces)
        self._functions = {name: functions[name] for name in self.FUNCTIONS}
        self.w_sym, self.p_sym = w, p
        self.C_expr, self.e_expr = C, e
        self.n_residuals, self.n_constraints = n_r, int(e.shape[0])
        self.leaves = dict(uncertainty.leaves.used) if poses == "estimated" else {}
        self._nlpsol_options = dict(uncertainty.nlpsol_options) if poses == "estimated" else {}
        self.build_time_s = time.perf_counter() - t0

    @property
    def nlpsol_options(self) -> dict:
        """``{}``, or with the numpy coupling (no derivatives of its callbacks) nlpsol's
        ``no_nlp_grad`` (the solvers supply every derivative)."""
        return dict(self._nlpsol_options)

    @property
    def cache_key(self) -> str:
        """The uncertainty term's key of the shape (the pose-aware problem has its own)."""
        return self._cache_key
