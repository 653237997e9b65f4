"""The planner's pipeline: typed nested options (the flat keywords too), one default of
the visibility inset, callbacks instead of subclassing, and the one report whose cost is
``V + alpha D + beta Phi + gamma T`` (checked against numpy: path lengths, rotation angles)."""

from __future__ import annotations

import numpy as np
import pytest

import reference as ref
from nlpplan.model.camera import Intrinsics
from nlpplan.model.information import look_at_information
from nlpplan.planner import (
    CostOptions,
    OrientationOptions,
    PlanCallbacks,
    Planner,
    PlannerOptions,
    PlanReport,
    PoseOptions,
    VisibilityOptions,
)
from nlpplan.problem import ProblemShape
from nlpplan.solvers import SolverOptions

INTR = Intrinsics(500.0, 500.0, 320.0, 240.0, 640.0, 480.0)
N, K = 12, 3


def _scene(seed=1):
    rng = np.random.default_rng(seed)
    X = rng.uniform([-6.0, 4.0, -1.0], [3.0, 8.0, 1.0], (N, 3))
    c = X.mean(0)
    L0 = look_at_information(INTR, X, np.array([[3.0, 0.0, 0.0], [1.5, 0.0, 0.0]]), c,
                             (0.0, 0.0, 1.0), 1.0, "hard") + 1e-3 * np.array([1, 0, 0, 1, 0, 1.0])
    return X, L0, c


def test_flat_keywords_and_groups_give_the_same_options():
    flat = PlannerOptions(INTR, alpha=2e-6, q=3.0, inset=0.25, sharpness=0.2,
                          orientation="yaw", pitch=0.1, gamma=0.01, poses="estimated",
                          pose_prior_sigma=(0.01, 0.3), waypoints=K)
    nested = PlannerOptions(INTR, cost=CostOptions(alpha=2e-6, q=3.0, gamma=0.01),
                            visibility=VisibilityOptions(inset=0.25, sharpness=0.2),
                            orientation=OrientationOptions(mode="yaw", pitch=0.1),
                            poses=PoseOptions(mode="estimated", prior_sigma=(0.01, 0.3)),
                            waypoints=K)
    assert flat == nested
    assert flat.cost.alpha == 2e-6 and flat.orientation.mode == "yaw" and flat.poses.estimated
    with pytest.raises(TypeError, match="alpa"):
        PlannerOptions(INTR, alpa=1.0)


def test_the_visibility_inset_has_one_default():
    shape = ProblemShape(N, K, INTR)
    planner = Planner(PlannerOptions(INTR, waypoints=K), N)
    assert shape.edge_inset == VisibilityOptions().inset == planner.shape(K).edge_inset
    assert shape.visibility.inset == shape.edge_inset


def _planner(callbacks=None, **kw):
    opts = PlannerOptions(INTR, alpha=1e-4, waypoints=K, continuation=False,
                          solver=SolverOptions(name="lm", compiled=False), **kw)
    return Planner(opts, N, callbacks)


def test_callbacks_follow_and_stop_the_solves():
    X, L0, c = _scene()
    seen = []
    planner = _planner(PlanCallbacks(solved=seen.append))
    data = planner.data(X, L0, [1.0, 0, 0], [-5.0, 0, 0], c)
    sol = planner.plan(data)
    assert seen == [sol]

    class Stop(Exception):
        pass

    def interrupt():
        raise Stop

    stopping = _planner(PlanCallbacks(interrupt=interrupt))
    with pytest.raises(Stop):
        stopping.plan(data)


def _angle(Ra, Rb):
    return np.arccos(np.clip((np.trace(Ra.T @ Rb) - 1) / 2, -1, 1))


def test_the_report_composes_the_cost_of_its_terms():
    X, L0, c = _scene(2)
    planner = _planner(orientation="yaw", gamma=0.02)
    data = planner.data(X, L0, [1.0, 0, 0], [-5.0, 0, 0], c)
    problem, _ = planner.problem_and_solver()
    w = problem.straight_waypoints(data.start, data.goal) + np.tile([0.0, -0.6, 0.1], K)
    x = problem.initial_variables(w, data)
    x[3 * K:] += np.random.default_rng(3).normal(0, 0.3, x.size - 3 * K)
    rep = planner.report(x, data)
    assert isinstance(rep, PlanReport)
    M = K + 2
    assert rep.path_cost == pytest.approx(ref.path_cost(rep.path, data.q, data.offset),
                                          rel=1e-12)
    angles = [_angle(rep.rotations[j], rep.rotations[j + 1]) for j in range(M - 1)]
    np.testing.assert_allclose(rep.turns, angles, atol=1e-9)
    T = (M - 1) * np.sum(4 * np.sin(np.array(angles) / 2) ** 2)
    assert rep.turning_cost == pytest.approx(T, rel=1e-9)
    assert rep.cost == pytest.approx(rep.criterion_value + data.alpha * rep.path_cost
                                     + data.beta * rep.obstacle_cost + data.gamma * T,
                                     rel=1e-12)
    assert rep.uncertainty == pytest.approx(np.mean(rep.traces), rel=1e-12)
    assert rep.violation is not None and rep.violation == -np.inf  # no hard constraints
    d = rep.to_dict()
    assert d["cost"] == rep.cost and d["turns"] == rep.turns and "traces" not in d
