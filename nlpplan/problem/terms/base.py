"""What a cost term gives the assembler, and the symbols it is written in.

A term of ``C = V + alpha D + beta Phi + gamma T`` is one object (``Term``): from the
problem's ``Symbols`` it builds a ``Piece``, every form of its formula from the same
expressions: its weighted value in ``C``, its residual rows (``|r|^2`` is its share of
``C``), their Jacobian, its share of the gradient (and of the cost as the gradient
Function computes it), of the exact Hessian, its constraint rows and their Hessian, and
its hard (reported) evaluation. ``assemble.assemble`` sums the pieces in the order of the
terms (the order is part of the numbers: floating-point sums are not associative).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol

import casadi as ca

from nlpplan.model.visibility_model import GLOBAL_PARAMS, N_POINT_PARAMS
from nlpplan.problem.base import SCALARS, ParamLayout, ProblemShape


@dataclass
class Symbols:
    """The problem's symbols and the shared pieces every term reads.

    ``w`` the variables ``x = [w (3K); theta]`` (MX), ``p`` the parameters (MX,
    ``layout``); ``X`` (3 x N), ``L0`` (6 x N), ``start``, ``goal``, ``c`` (the interest
    point), ``s`` the scalars by name (``SCALARS``), ``rho`` (1 x N) and ``n_eff``; ``Pf``,
    ``Rf``, ``Jpose`` the future poses and their Jacobian in ``x``; ``wp`` the waypoints
    (3K); ``path`` the outputs of the shape's ``path_terms`` (padded to ``x``);
    ``rotations`` the parameters ``start_rotation``, ``goal_rotation``; with the learned
    visibility model ``V`` (7 x N) the points' parameters and ``vg`` the two globals
    (``V`` None and ``vg`` empty otherwise)."""

    shape: ProblemShape
    layout: ParamLayout
    w: ca.MX
    p: ca.MX
    Pf: ca.MX = None
    Rf: ca.MX = None
    Jpose: ca.MX = None
    path: dict = field(default_factory=dict)

    def __post_init__(self):
        lay, N = self.layout.slices, self.shape.n_points
        p = self.p
        self.X = ca.reshape(p[lay["X"]], 3, N)
        self.L0 = ca.reshape(p[lay["L0"]], 6, N)
        self.start, self.goal, self.c = p[lay["start"]], p[lay["goal"]], p[lay["interest"]]
        self.s = {name: p[lay[name]] for name in SCALARS}
        self.rho, self.n_eff = p[lay["rho"]].T, p[lay["n_eff"]]
        self.rotations = (p[lay["start_rotation"]], p[lay["goal_rotation"]])
        K = self.shape.n_free
        self.wp = self.w[: 3 * K] if self.shape.n_theta else self.w
        self.V, self.vg = None, []
        if self.layout.learned:
            self.V = ca.reshape(p[lay["vis"]], N_POINT_PARAMS, N)
            self.vg = [p[lay[g]] for g in GLOBAL_PARAMS]

    def point_args(self) -> tuple:
        """The first inputs of the mapped per-point functions (``known_poses``): ``X, L0``
        per point, then ``Pf, Rf, sigma, sharpness`` shared."""
        return (self.X, self.L0, self.Pf, self.Rf, self.s["sigma"], self.s["sharpness"])

    def detect_args(self) -> tuple:
        """The learned model's inputs those functions take last: ``V`` per point and the
        globals (``views.detection_symbols``); empty for the field-of-view test."""
        return () if self.V is None else (self.V, *self.vg)


@dataclass
class Piece:
    """One term's share of every Function of the problem (MX in ``Symbols.w, p``; None or
    empty where the term has none).

    cost : its weighted value in ``C`` (smooth visibility).
    r, Jr : residual rows and their Jacobian in ``x``.
    grad_cost, grad : its share of ``C`` and of ``dC/dx`` as the gradient Function sums
        them (from the same per-point passes as the gradient).
    hessian : its share of the exact Hessian of ``C``; ``late_hessian`` is added after all
        terms' ``hessian`` (a correction computed apart).
    e, Je : constraint rows (upper bounds from ``Problem.constraint_upper``) and Jacobian;
        ``constraint_hessian(lam)``: the Hessian of ``lam . e``.
    hard : its hard (reported) outputs by name.
    """

    cost: ca.MX = None
    r: list = field(default_factory=list)
    Jr: list = field(default_factory=list)
    grad_cost: ca.MX = None
    grad: ca.MX = None
    hessian: ca.MX = None
    late_hessian: ca.MX = None
    e: list = field(default_factory=list)
    Je: list = field(default_factory=list)
    constraint_hessian: object = None
    hard: dict = field(default_factory=dict)


class Term(Protocol):
    """A cost term: ``name`` and its ``Piece`` of a problem's ``Symbols``."""

    name: str

    def piece(self, sym: Symbols) -> Piece:
        ...
