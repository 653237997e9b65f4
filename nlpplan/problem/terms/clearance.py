"""The interest clearance: a barrier that keeps every free waypoint a margin away from the
interest point, where the look-at rotation degenerates.

A camera whose rotation is built from ``camera.look_at`` (orientation ``look-at`` and
``free``) has no rotation on the interest point: the guarded norms there give a matrix
that is no rotation (its determinant falls towards 0), and its shrunken rows magnify the
projection, so the smooth cost credits information no image delivers: a trap the
optimizer can fall into. The term

    B = sum_j s_j^4,   s_j = max(0, m^2 / (|p_j - c|^2 + eps^2) - 1)

(residual ``r_j = s_j^2``) over the free waypoints ``p_j`` is exactly zero at and beyond
the margin ``m = shape.interest_margin |goal - start|`` (so a path that keeps it has
every number it had without the term, bit for bit), C3 at the margin, and grows as
``(m / d)^8`` towards the interest point (``eps`` = ``camera.GUARD_EPS``: finite there). It
is a barrier of the solve only: the reported (hard) cost leaves it out.
"""

from __future__ import annotations

import casadi as ca

from nlpplan.model.camera import GUARD_EPS
from nlpplan.problem.base import ProblemShape
from nlpplan.problem.terms.base import Piece, Symbols

# The orientation modes whose rotations depend on the direction to the interest point.
LOOK_AT_MODES = ("look-at", "free")


def has_clearance(shape: ProblemShape) -> bool:
    """Whether ``shape``'s cost has the interest clearance (a look-at mode and a margin)."""
    return shape.orientation in LOOK_AT_MODES and shape.interest_margin > 0


def clearance_function(shape: ProblemShape) -> ca.Function:
    """``(r, Jr, H) = clearance(x, start, goal, c)``: the residual ``r`` (K) of the module
    notes, its Jacobian in the variables ``x`` and the Hessian of ``B = |r|^2`` (SX)."""
    K = shape.n_free
    x = ca.SX.sym("w", shape.n_variables)
    start, goal, c = ca.SX.sym("start", 3), ca.SX.sym("goal", 3), ca.SX.sym("c", 3)
    m2 = shape.interest_margin ** 2 * ca.sumsqr(goal - start)
    P = ca.reshape(x[: 3 * K], 3, K)
    rows = []
    for j in range(K):
        s = ca.fmax(0, m2 / (ca.sumsqr(P[:, j] - c) + GUARD_EPS ** 2) - 1)
        rows.append(s * s)
    r = ca.vertcat(*rows)
    return ca.Function("interest_clearance", [x, start, goal, c],
                       [r, ca.jacobian(r, x), ca.densify(ca.hessian(ca.sumsqr(r), x)[0])],
                       ["w", "start", "goal", "c"], ["r", "Jr", "H"])


class InterestClearance:
    """``B`` of the module notes: its value, residual, gradient and Hessian (no hard
    output: the reports leave it out)."""

    name = "interest_clearance"

    def piece(self, sym: Symbols) -> Piece:
        r, Jr, H = clearance_function(sym.shape)(sym.w, sym.start, sym.goal, sym.c)
        B = ca.sumsqr(r)
        return Piece(cost=B, r=[r], Jr=[Jr], grad_cost=B, grad=2 * ca.mtimes(Jr.T, r),
                     hessian=H)
