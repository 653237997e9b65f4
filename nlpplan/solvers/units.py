"""The solvers' unit-free variables: waypoints measured from the start in units of the
straight path's waypoint spacing.

A reconstruction's unit is arbitrary (COLMAP's is the first baseline; an aerial model's
may be metres over a kilometre, or a georeferenced offset), while a solver's tolerances
are absolute numbers. In scene units the gradient of the (already unit-free) scaled cost
is ``1 / length`` and its Hessian ``1 / length^2``, so IPOPT's ``tol``, its bound pushes
and its constraint tolerance, and LM's first-order test mean something else on every
map: on an aerial model in centimetres IPOPT ran into ``max_iter`` and returned the
straight path, on the same model in metres it converged (experiments/convergence.md).
Measured from the start in ``length = |goal - start| / (K + 1)`` (the spacing of the K
waypoints on the straight path), every solver sees the same numbers whatever the unit and
wherever the origin: the plan of a scene scaled by ``s`` is ``s`` times the plan, with the
same iterations. (The whole distance ``|goal - start|`` made the tests K + 1 times stricter
and put IPOPT's ``tol = 1e-8`` below the rounding of the gradient on a small cloud with an
active bound: 300 iterations instead of 50.)

``x = (w - offset) / unit`` with ``offset`` the start for every waypoint (0 for the
orientation variables) and ``unit`` the length for the positions (1 for the angles, which
have no unit); constraint rows that are lengths (the ellipsoid sums, the hard obstacles)
are divided by the length, the turn rows (an angle measure) are not.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

# The length is at least this [scene units] (the goal is farther from the start anyway).
MIN_LENGTH = 1e-12


@dataclass(frozen=True)
class Units:
    """Numeric units of one solve: ``w = offset + unit * x``; constraint row ``i`` of the
    unit-free problem is ``g_scale[i]`` times the problem's. ``length`` [scene units]."""

    length: float
    offset: np.ndarray
    unit: np.ndarray
    g_scale: np.ndarray

    def to_x(self, w) -> np.ndarray:
        """Unit-free variables of the problem's ``w``."""
        return (np.asarray(w, float).reshape(-1) - self.offset) / self.unit

    def to_w(self, x) -> np.ndarray:
        """The problem's variables of unit-free ``x``."""
        return self.offset + self.unit * np.asarray(x, float).reshape(-1)


def _pattern(problem) -> tuple[int, int, np.ndarray]:
    """``(3K, n_theta, length rows)``: the positions, the angles and which constraint rows
    are lengths (``Problem.constraint_is_length``)."""
    sh = problem.shape
    return 3 * sh.n_free, sh.n_theta, np.asarray(problem.constraint_is_length(), bool)


def numeric_units(problem, start, goal) -> Units:
    """The ``Units`` of a solve from ``start`` to ``goal`` (3,) [scene units]."""
    n_w, n_t, rows = _pattern(problem)
    start = np.asarray(start, float).reshape(3)
    length = max(float(np.linalg.norm(np.asarray(goal, float).reshape(3) - start))
                 / (n_w // 3 + 1), MIN_LENGTH)
    offset = np.concatenate([np.tile(start, n_w // 3), np.zeros(n_t)])
    unit = np.concatenate([np.full(n_w, length), np.ones(n_t)])
    return Units(length, offset, unit, np.where(rows, 1.0 / length, 1.0))


def symbolic_units(problem, p: ca.MX) -> tuple[ca.MX, ca.MX, ca.MX]:
    """``(offset, unit, g_scale)`` as expressions of the parameter symbol ``p``, the same
    formulas as ``numeric_units`` (an nlpsol built once serves every start and goal)."""
    n_w, n_t, rows = _pattern(problem)
    sl = problem.layout.slices
    start, goal = p[sl["start"]], p[sl["goal"]]
    length = ca.fmax(ca.norm_2(goal - start) / (n_w // 3 + 1), MIN_LENGTH)
    offset = ca.vertcat(ca.repmat(start, n_w // 3, 1), ca.MX.zeros(n_t, 1))
    unit = ca.vertcat(length * ca.MX.ones(n_w, 1), ca.MX.ones(n_t, 1))
    mask = ca.DM(rows.astype(float))
    return offset, unit, mask / length + (1.0 - mask)
