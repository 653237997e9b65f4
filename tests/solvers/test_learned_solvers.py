"""Every solver on a small learned-visibility scene: each plan's hard cost against IPOPT's
minimum with the exact Hessian (another solver), the plan at a stationary point of the
learned cost (central differences of the cost), the multistart and the staged (oriented)
plans carrying the model's data, the never-worse guard comparing under the learned model,
and paper-lm's own bookkeeping of the learned information."""

from __future__ import annotations

import numpy as np
import pytest

from nlpplan.model.camera import Intrinsics
from nlpplan.model.information import look_at_information
from nlpplan.planner import Planner, PlannerOptions
from nlpplan.solvers import SolverOptions

UP = (0.0, 0.0, 1.0)
INTR = Intrinsics(520.0, 480.0, 310.0, 250.0, 640.0, 480.0)
START, GOAL = np.array([1.0, 0.0, 0.0]), np.array([-5.0, 0.0, 0.0])
N, K = 12, 2


def _scene(seed=3):
    rng = np.random.default_rng(seed)
    X = rng.uniform([-6.0, 4.0, -1.0], [3.0, 8.0, 1.0], (N, 3))
    c = X.mean(0)
    L0 = look_at_information(INTR, X, np.array([[3.0, 0.0, 0.0], [1.5, 0.0, 0.0]]), c, UP,
                             1.0, "hard") + 0.5 * np.array([1, 0, 0, 1, 0, 1.0])
    # seen from the -y side (the path's): directions towards it, a wide range of intercepts
    d = rng.normal(size=(N, 3)) + [0.0, -2.5, 0.0]
    params = np.column_stack([d / np.linalg.norm(d, axis=1)[:, None], rng.uniform(-1, 2, N),
                              rng.uniform(0.5, 3, N), np.log(rng.uniform(4, 8, N)),
                              rng.uniform(0.1, 1, N)])
    return X, L0, c, params


def _planner(name, hessian="gauss-newton", model="learned", multistart=0, **kw):
    opts = PlannerOptions(intrinsics=INTR, alpha=1e-4, q=2.0, waypoints=K, bound="tight",
                          continuation=False, sharpness=0.1, inset=0.0, visibility_model=model,
                          solver=SolverOptions(name=name, hessian=hessian, max_iter=300,
                                               tol=1e-10, compiled=False,
                                               multistart=multistart), **kw)
    return Planner(opts, N)


def _data(planner):
    X, L0, c, params = _scene()
    return planner.data(X, L0, START, GOAL, c, visibility_params=params,
                        visibility_globals=(0.4, 1.5))


def _plan(planner, w0=None):
    data = _data(planner)
    problem, _ = planner.problem_and_solver()
    if w0 is None:  # off the straight line (a stationary point of lm's exact Hessian)
        w0 = problem.straight_waypoints(START, GOAL) + np.tile([0.0, -0.5, 0.1], K)
    sol = planner.plan(data, w0)
    return sol, planner.evaluate(sol.w, data), data


@pytest.fixture(scope="module")
def reference():
    sol, rep, _ = _plan(_planner("ipopt", "exact"))
    return sol, rep


@pytest.mark.parametrize("name,hessian", [("ipopt", "gauss-newton"), ("lm", "exact"),
                                          ("lm", "gauss-newton"), ("sqp", "gauss-newton"),
                                          ("paper-lm", "gauss-newton")])
def test_every_solver_reaches_ipopts_minimum(reference, name, hessian):
    ref_sol, ref = reference
    sol, rep, _ = _plan(_planner(name, hessian))
    assert sol.improved
    assert rep["cost"] == pytest.approx(ref["cost"], rel=2e-4)
    np.testing.assert_allclose(rep["path"], ref["path"], atol=2e-2)


def test_ipopts_plan_is_a_stationary_point_of_the_learned_cost(reference):
    """Central differences of the smooth learned cost (the problem's Function) vanish at the
    plan, relative to the gradient at the start; the fov cost's do not: another cost."""
    sol, _ = reference
    for model, small in (("learned", True), ("fov", False)):
        planner = _planner("ipopt", "exact", model=model)
        data = _data(planner)
        problem, _ = planner.problem_and_solver()
        p = problem.pack(planner.planning_data(data))

        def cost(w, problem=problem, p=p):
            return float(problem.cost(w, p)[0])

        def fd(w, cost=cost):
            return np.array([(cost(w + 1e-6 * e) - cost(w - 1e-6 * e)) / 2e-6
                             for e in np.eye(w.size)])

        w = np.asarray(sol.w)
        g0 = np.abs(fd(problem.straight_waypoints(START, GOAL)
                       + np.tile([0.0, -0.5, 0.1], K))).max()
        ratio = np.abs(fd(w)).max() / g0
        assert (ratio < 1e-3) if small else (ratio > 1e-2), (model, ratio)


def test_multistart_passes_the_learned_data(reference):
    _, ref = reference
    planner = _planner("lm", "exact", multistart=3)
    sol, rep, data = _plan(planner)
    assert len(sol.multistart) >= 3
    assert rep["cost"] <= ref["cost"] * (1 + 2e-4)
    # every run minimized the learned cost (its smooth cost is the learned hard cost of its
    # path within the smooth-vs-hard gap, 5e-5 here; not the field-of-view one, 7e-4 lower)
    fov = _planner("lm", "exact", model="fov")
    fov_data = _data(fov)
    for run in sol.multistart:
        w = np.asarray(run["path"])[1:-1].ravel()
        assert run["cost"] == pytest.approx(planner.hard_cost(w, data), rel=1e-4)
        assert abs(run["cost"] - fov.hard_cost(w, fov_data)) > 4e-4 * run["cost"]


def test_staged_orientation_and_the_guard_use_the_learned_model():
    planner = _planner("lm", "exact", orientation="yaw")
    sol, rep, data = _plan(planner, w0=None)
    simpler = planner.simpler()
    assert simpler.options.visibility.model == "learned"
    assert simpler.shape(K).learned and planner.shape(K).learned
    # the guard compares under the learned model: the plan is not worse than the staged
    # start (the look-at plan) evaluated by the learned yaw problem
    assert rep["cost"] <= planner.hard_cost(np.asarray(sol.w), data) + 1e-12
    fov = _planner("lm", "exact", model="fov", orientation="yaw")
    fov_data = _data(fov)
    assert fov.hard_cost(np.asarray(sol.w), fov_data) < rep["cost"]  # fov sees more


def test_paper_lm_bookkeeps_the_learned_information():
    """paper-lm's own residual (its O(MN) information bookkeeping, with the learned
    probabilities) against the problem's residual (the terms' one formula), at a path off
    the straight line, in look-at and yaw."""
    import casadi as ca

    for orientation in ("look-at", "yaw"):
        planner = _planner("paper-lm", orientation=orientation)
        problem, solver = planner.problem_and_solver()
        data = planner.planning_data(_data(planner))
        x = problem.initial_variables(problem.straight_waypoints(START, GOAL)
                                      + np.tile([0.3, -0.5, 0.1], K), data)
        x = x + 0.05 * np.random.default_rng(0).normal(size=x.size)
        ctx = solver._setup(data)
        mine = solver._residual(x, ctx)
        ref = np.asarray(problem.residual(ca.DM(x), ca.DM(problem.pack(data)))).ravel()
        # (the problem's interest-clearance rows are exact zeros here; paper-lm has none)
        np.testing.assert_allclose(np.sort(mine[mine != 0]), np.sort(ref[ref != 0]),
                                   rtol=1e-9, atol=1e-13)
        fov = _planner("paper-lm", model="fov", orientation=orientation)
        fov_solver = fov.problem_and_solver()[1]
        r_fov = fov_solver._residual(x, fov_solver._setup(fov.planning_data(_data(fov))))
        assert abs(r_fov @ r_fov - mine @ mine) > 1e-4 * (mine @ mine)  # another cost


def test_estimated_poses_plan_with_the_learned_model():
    # the marginal problem weighs its views by the detection probability too (its values:
    # tests/problem/test_learned_problem.py); LM's plan is never worse than the straight path
    planner = _planner("lm", poses="estimated")
    problem, _ = planner.problem_and_solver()
    assert problem.pose_aware and problem.shape.learned
    data = _data(planner)
    w0 = problem.straight_waypoints(data.start, data.goal)
    sol = planner.plan(data, w0)
    assert planner.hard_cost(sol.w, data) <= planner.hard_cost(w0, data)
