"""A plan does not depend on the scene's unit: an aerial-type scene (a ground field with
relief, cameras at 80 m looking down at it obliquely) planned in metres, in units of
1/128 m and of 64 m gives the same plan up to the unit, with the same iterations in every
continuation stage and the hard cost times the unit squared (U and the q = 2 path term are
both quadratic in the lengths, so C(s x) = s^2 C(x) at a fixed alpha). The reference is the
metre plan, checked independently against the straight path's hard cost (numpy)."""

from __future__ import annotations

import numpy as np
import pytest

from nlpplan.model.camera import Intrinsics, look_at_rotations
from nlpplan.model.information import information_from_views, matrix_from_sym3
from nlpplan.planner import Planner, PlannerOptions, prior_uncertainty
from nlpplan.solvers import SolverOptions

INTR = Intrinsics(725.0, 725.0, 500.0, 375.0, 1000.0, 750.0)
K = 3
# Powers of two: the scaled scene is the metre scene to the last bit, but for rounding in
# the cost's square roots and logarithms.
UNITS = (1.0 / 128.0, 64.0)


def _aerial(n: int = 300, seed: int = 3):
    """Ground points over 320 x 200 m with 10 m of relief, world z up, and the prior of
    seven cameras at 80 m along a strip, looking at the ground 60 m ahead; the start is
    the last camera, the goal 60 m further on and 40 m across."""
    rng = np.random.default_rng(seed)
    x, y = rng.uniform(-160, 160, n), rng.uniform(-100, 100, n)
    z = 8.0 * np.exp(-((x - 40) ** 2 + (y + 20) ** 2) / 7200.0) + 2.0 * np.sin(x / 17.0)
    X = np.column_stack([x, y, z])
    C = np.column_stack([np.linspace(-150, -30, 7), np.full(7, -20.0), np.full(7, 80.0)])
    R = np.concatenate([look_at_rotations(c[None], c + [60.0, 20.0, -80.0], (0.0, 0.0, 1.0))
                        for c in C])
    L0 = information_from_views(INTR, X, R, C, 1.0)
    lam = np.linalg.eigvalsh(matrix_from_sym3(L0))
    seen = lam[:, 0] > 1e-6 * lam[:, -1]  # triangulated: seen by two cameras at least
    return X[seen], L0[seen], C[-1], C[-1] + np.array([60.0, -40.0, 0.0])


def _plan(solver: str, unit: float, alpha: float):
    X, L0, start, goal = _aerial()
    s = 1.0 / unit  # lengths in the new unit
    # information is 1 / length^2: in the new unit it is unit^2 times the metre one
    opts = PlannerOptions(INTR, alpha=alpha, waypoints=K, up=(0.0, 0.0, 1.0),
                          solver=SolverOptions(name=solver, hessian="exact", max_iter=300))
    planner = Planner(opts, len(X))
    data = planner.data(s * X, L0 * unit ** 2, s * start, s * goal, s * X.mean(0))
    sol = planner.plan(data)
    stages = [st["iterations"] for st in sol.extra["continuation"]]
    return sol, stages, planner.hard_cost(sol.w, data), planner, data


@pytest.mark.parametrize("solver", ["ipopt", "lm", "trust-region"])
def test_a_plan_scales_with_the_unit(solver):
    X, L0, start, goal = _aerial()
    D = float(np.sum(np.diff(np.linspace(start, goal, K + 2), axis=0) ** 2))
    alpha = prior_uncertainty(L0) / (100 * D)  # alpha D(straight) = U_0 / 100, in metres
    ref, ref_stages, ref_hard, planner, data = _plan(solver, 1.0, alpha)
    straight = planner.hard_cost(np.linspace(start, goal, K + 2)[1:-1].ravel(), data)
    assert ref.status.value == "success"
    assert ref_hard < straight * (1 - 1e-3)  # the metre plan leaves the straight line
    for unit in UNITS:
        sol, stages, hard, _, _ = _plan(solver, unit, alpha)
        assert sol.status == ref.status, unit
        assert stages == ref_stages, unit
        np.testing.assert_allclose(np.asarray(sol.w) * unit, ref.w, rtol=0,
                                   atol=1e-6 * np.linalg.norm(goal - start))
        assert hard * unit ** 2 == pytest.approx(ref_hard, rel=1e-9), unit
