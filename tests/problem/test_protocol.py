"""The problem protocol: a compiled problem is its base problem for every solver.

Every solver, with compiled functions on and off, with known and with estimated poses,
plans the same path as with the virtual machine's problem (the compiled problem exposes
exactly the protocol of the problem it compiles: a solver that switched on an attribute
the compiled problem lacked would minimize another cost there), and the estimated-pose
plans are not the known-pose ones (the two costs differ on this scene).
"""

from __future__ import annotations

import numpy as np
import pytest

from nlpplan.model.camera import Intrinsics
from nlpplan.model.information import look_at_information
from nlpplan.planner import Planner, PlannerOptions
from nlpplan.problem import Problem, ProblemShape, ViewPathProblem
from nlpplan.problem.marginal import MarginalViewPathProblem
from nlpplan.solvers import SolverOptions

UP = np.array([0.0, 0.0, 1.0])
INTR = Intrinsics(520.0, 480.0, 310.0, 250.0, 640.0, 480.0, k1=-0.05, k2=0.01)
START, GOAL = np.array([1.0, 0.0, 0.0]), np.array([-5.0, 0.0, 0.0])
N, K = 10, 2
SOLVES = [("ipopt", "exact"), ("ipopt", "gauss-newton"), ("lm", "exact"),
          ("lm", "gauss-newton"), ("sqp", "gauss-newton"), ("paper-lm", "gauss-newton")]


@pytest.fixture(scope="module")
def compiler(tmp_path_factory):
    from nlpplan.codegen import build

    found = build.find_compiler()
    if found is None:
        pytest.skip("no C compiler")
    mp = pytest.MonkeyPatch()
    mp.setenv("NLPPLAN_CACHE", str(tmp_path_factory.mktemp("cache")))
    yield found
    mp.undo()


def _scene(seed=3):
    rng = np.random.default_rng(seed)
    X = rng.uniform([-6.0, 4.0, -1.0], [3.0, 8.0, 1.0], (N, 3))
    c = X.mean(0)
    L0 = look_at_information(INTR, X, np.array([[3.0, 0.0, 0.0], [1.5, 0.0, 0.0]]), c,
                             tuple(UP), 1.0, "hard") + 1e-3 * np.array([1, 0, 0, 1, 0, 1.0])
    return X, L0, c


def _plan(name, hessian, compiled, poses):
    opts = PlannerOptions(intrinsics=INTR, alpha=1e-4, q=2.0, waypoints=K, bound="tight",
                          poses=poses, continuation=False, sharpness=0.1, inset=0.0,
                          solver=SolverOptions(name=name, hessian=hessian, max_iter=200,
                                               tol=1e-10, compiled=compiled))
    planner = Planner(opts, N)
    X, L0, c = _scene()
    data = planner.data(X, L0, START, GOAL, c)
    problem, _ = planner.problem_and_solver()
    assert problem.compiled is compiled and problem.pose_aware is (poses == "estimated")
    # from off the straight line (lm with the exact Hessian stays on it: a stationary point)
    w0 = problem.straight_waypoints(START, GOAL) + np.tile([0.0, -0.5, 0.1], K)
    sol = planner.plan(data, w0)
    return np.asarray(sol.w), {**planner.evaluate(sol.w, data), "improved": sol.improved}


@pytest.mark.compiler
@pytest.mark.parametrize("kind", [ViewPathProblem, MarginalViewPathProblem])
def test_the_compiled_problem_exposes_its_base_protocol(compiler, kind):
    from nlpplan.codegen.compiled import CompiledProblem

    shape = ProblemShape(N, K, INTR, edge_inset=0.0)
    # CasADi's products: the numpy coupling's callbacks do not code-generate
    base = kind(shape) if kind is ViewPathProblem else kind(shape, coupling="casadi")
    cp = CompiledProblem(base, compiler)
    for name in Problem.ATTRIBUTES:
        assert getattr(cp, name) is getattr(base, name) or \
            getattr(cp, name) == getattr(base, name), name
    assert cp.pose_aware is (kind is MarginalViewPathProblem)
    assert cp.compiled and not base.compiled


@pytest.mark.compiler
@pytest.mark.slow
@pytest.mark.parametrize("name,hessian", SOLVES)
def test_every_solver_plans_the_same_compiled_and_in_the_virtual_machine(compiler, name,
                                                                        hessian):
    plans = {(poses, compiled): _plan(name, hessian, compiled, poses)
             for poses in ("known", "estimated") for compiled in (False, True)}
    for poses in ("known", "estimated"):
        (w_vm, rep_vm), (w_c, rep_c) = plans[(poses, False)], plans[(poses, True)]
        assert rep_c["cost"] == pytest.approx(rep_vm["cost"], rel=1e-7), (poses, rep_c, rep_vm)
        np.testing.assert_allclose(w_c, w_vm, atol=1e-5, err_msg=poses)
        assert rep_c["improved"] == rep_vm["improved"]
    # the estimated-pose cost is not the known-pose one: the plans differ (where the solver
    # moved at all: lm with the exact Hessian returns the start on this scene)
    (w_k, rep_k), (w_e, rep_e) = plans[("known", True)], plans[("estimated", True)]
    if rep_k["improved"] and rep_e["improved"]:
        assert np.max(np.abs(w_k - w_e)) > 1e-3
    assert rep_e["uncertainty"] > rep_e["uncertainty_known_poses"]
