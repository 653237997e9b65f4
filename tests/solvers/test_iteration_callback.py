"""The per-iteration callback: every solver reports each iteration (``IterationInfo``) to
``Solver.on_iteration`` / ``PlanCallbacks.iteration``; True or a KeyboardInterrupt there
stops the solve with the status ``stopped`` and its last iterate."""

from __future__ import annotations

import numpy as np
import pytest

from nlpplan.model.camera import Intrinsics, rotation_numeric
from nlpplan.model.information import information_from_views
from nlpplan.problem import ProblemData, ProblemShape, ViewPathProblem
from nlpplan.solvers import IterationInfo, SolverOptions, SolveStatus, make_solver

INTR = Intrinsics(520.0, 480.0, 310.0, 250.0, 640.0, 480.0)
# (solver name, hessian, owned options): LM, Gauss-Newton (LM without damping), SQP, paper-lm
SOLVERS = [("ipopt", "gauss-newton", {}), ("lm", "gauss-newton", {}),
           ("lm", "gauss-newton", {"damping": "none"}), ("sqp", "gauss-newton", {}),
           ("paper-lm", "gauss-newton", {})]


def _data():
    X = np.random.default_rng(3).uniform([-1, 3, -0.5], [1, 4, 0.5], (12, 3))
    c, up = X.mean(0), np.array([0.0, 0.0, 1.0])
    hist = [np.array([3.0, 0.0, 0.2]), np.array([2.0, 0.0, 0.0])]
    L0 = information_from_views(INTR, X, [rotation_numeric(h, c, up) for h in hist], hist, 1.0)
    return ProblemData(X, L0, hist[-1], [-3.0, 0.2, 0.1], c, alpha=1e-6, q=2.0)


@pytest.fixture(scope="module")
def problem():
    return ViewPathProblem(ProblemShape(12, 2, INTR, edge_inset=0.0))


def _solver(problem, name, hessian, options, **kw):
    return make_solver(name, problem, SolverOptions(name=name, hessian=hessian,
                                                    options=options, **kw))


@pytest.mark.parametrize("name, hessian, options", SOLVERS)
def test_every_solver_reports_each_iteration(problem, name, hessian, options):
    data = _data()
    seen: list[IterationInfo] = []
    solver = _solver(problem, name, hessian, options)
    solver.on_iteration = seen.append  # returns None: never stops
    sol = solver.solve(data)
    assert sol.status.converged, sol.message
    its = [i.iteration for i in seen]
    assert its == list(range(len(seen))) and len(seen) >= 3  # 0 (the start), 1, 2, ...
    assert {i.solver for i in seen} == {name}
    assert seen[-1].iteration == sol.iterations
    assert seen[-1].cost == pytest.approx(sol.cost, rel=1e-9)  # the returned iterate last
    w0 = problem.straight_waypoints(data.start, data.goal)
    p = problem.pack(data)
    assert seen[0].cost == pytest.approx(float(problem.cost(w0, p)[0]), rel=1e-9)
    steps = [i.step_norm for i in seen[1:] if i.step_norm is not None]
    # the path from w0 to the plan is no longer than the steps taken
    assert seen[0].step_norm is None and sum(steps) >= np.linalg.norm(sol.w - w0) * (1 - 1e-9)
    if name in ("lm", "paper-lm"):  # they have the gradient: central differences at w0
        h = 1e-6
        fd = [(float(problem.cost(w0 + h * e, p)[0]) - float(problem.cost(w0 - h * e, p)[0]))
              / (2 * h) for e in np.eye(w0.size)]
        assert seen[0].gradient_norm == pytest.approx(np.max(np.abs(fd)), rel=1e-4)
        costs = [i.cost for i in seen]
        assert all(b <= a * (1 + 1e-12) for a, b in zip(costs, costs[1:], strict=False))
    else:
        assert all(i.gradient_norm is None for i in seen)


@pytest.mark.parametrize("how", ["true", "interrupt"])
@pytest.mark.parametrize("name, hessian, options", SOLVERS)
def test_a_stop_request_ends_the_solve_with_its_status(problem, name, hessian, options, how):
    data = _data()
    seen: list[IterationInfo] = []

    def stop_at_two(info):
        seen.append(info)
        if info.iteration == 2:
            if how == "interrupt":
                raise KeyboardInterrupt
            return True
        return False

    solver = _solver(problem, name, hessian, options)
    solver.on_iteration = stop_at_two
    sol = solver.solve(data)
    assert sol.status == SolveStatus.STOPPED and "iteration callback" in sol.message
    assert [i.iteration for i in seen] == [0, 1, 2]
    assert sol.cost == pytest.approx(seen[-1].cost, rel=1e-9)
    assert np.all(np.isfinite(sol.w))
    solver.on_iteration = None  # the solver is usable again, unfollowed
    assert solver.solve(data).status.converged


def test_the_planner_passes_its_callback_to_every_solve():
    from nlpplan.planner import PlanCallbacks, Planner, PlannerOptions

    data = _data()
    seen: list[IterationInfo] = []
    opts = PlannerOptions(INTR, waypoints=2, continuation=False, inset=0.0,
                          solver=SolverOptions(name="lm", compiled=False))
    planner = Planner(opts, len(data.points), PlanCallbacks(iteration=seen.append))
    sol = planner.plan(data)
    assert sol.improved and seen and seen[0].iteration == 0
    assert [i.iteration for i in seen] == list(range(len(seen)))  # one solve
    assert seen[-1].cost == pytest.approx(sol.cost, rel=1e-9)
    calls: list[IterationInfo] = []

    def stop_after_one(info):
        calls.append(info)
        return info.iteration >= 1

    sharp = PlannerOptions(INTR, waypoints=2, inset=0.0,  # with the continuation
                           solver=SolverOptions(name="lm", compiled=False))
    out = Planner(sharp, len(data.points), PlanCallbacks(iteration=stop_after_one)).plan(data)
    # stopped after one step (and no continuation stage after it), then guarded
    assert [i.iteration for i in calls] == [0, 1]
    assert out.status == SolveStatus.STOPPED and out.iterations == 1
