"""The pose-aware problem (``problem.marginal``) against the dense inverse of the joint
information (``reference_marginal``), central differences, the known-pose problem and the
other solvers; the planner and config with ``cost.poses: estimated``."""

from __future__ import annotations

import numpy as np
import pytest

import reference as ref
import reference_marginal as refm
from nlpplan.errors import ConfigError
from nlpplan.model.camera import Intrinsics
from nlpplan.model.information import look_at_information
from nlpplan.planner import Planner, PlannerOptions
from nlpplan.problem import ProblemData, ProblemShape, ViewPathProblem
from nlpplan.problem.marginal import MarginalProblemData, MarginalViewPathProblem
from nlpplan.solvers import SolverOptions

UP = np.array([0.0, 0.0, 1.0])
INTR = Intrinsics(520.0, 480.0, 310.0, 250.0, 640.0, 480.0, k1=-0.05, k2=0.01)
START, GOAL = np.array([1.0, 0.0, 0.0]), np.array([-5.0, 0.0, 0.0])


def make_data(n_points, seed=0, rs=0.02, ps=0.2, alpha=1e-4):
    rng = np.random.default_rng(seed)
    X = rng.uniform([-6.0, 4.0, -1.0], [3.0, 8.0, 1.0], (n_points, 3))
    c = X.mean(0)
    L0 = look_at_information(INTR, X, np.array([[3.0, 0.0, 0.0], [1.5, 0.0, 0.0]]), c,
                             tuple(UP), 1.0, "hard") + 1e-3 * np.array([1, 0, 0, 1, 0, 1.0])
    return MarginalProblemData(points=X, prior=L0, start=START, goal=GOAL, interest=c,
                               alpha=alpha, q=2.0, rotation_sigma=rs, position_sigma=ps)


@pytest.fixture(scope="module")
def problem():
    return MarginalViewPathProblem(ProblemShape(25, 3, INTR, edge_inset=0.0))


def waypoints(problem, data, seed=1):
    rng = np.random.default_rng(seed)
    w = problem.straight_waypoints(data.start, data.goal).reshape(-1, 3)
    return (w + rng.normal(0, 0.4, w.shape) + [0, -1.0, 0]).reshape(-1)


def reference_sigma(data, w, problem, weights=None):
    """Point covariances by a dense inverse of the joint information (reference module)."""
    cams = problem.path(w, data.start, data.goal)[1:]
    rotations = [ref.look_at(p, data.interest, UP) for p in cams]
    K = INTR.matrix()
    if weights is None:
        weights = np.array([refm.weights_hard(K, INTR.k1, INTR.k2, INTR.width, INTR.height,
                                              R, p, data.points)
                            for R, p in zip(rotations, cams, strict=True)])
    L0 = np.zeros((len(data.points), 3, 3))  # SYM3 order 11 12 13 22 23 33
    for k, (i, j) in enumerate([(0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2)]):
        L0[:, i, j] = L0[:, j, i] = data.prior6[:, k]
    H = refm.joint_information(K, INTR.k1, INTR.k2, data.points, L0, rotations, list(cams),
                               weights, data.sigma, data.rotation_sigma, data.position_sigma)
    return refm.point_marginals(H, len(data.points)), weights


def test_hard_U_matches_the_dense_inverse(problem):
    data = make_data(25)
    w = waypoints(problem, data)
    U, traces, D, _, _, _ = problem.evaluate_hard(w, problem.pack(data))
    Sigma, weights = reference_sigma(data, w, problem)
    assert 0 < weights.mean() < 1, "some points should fall outside some images"
    tr = np.trace(Sigma, axis1=1, axis2=2)
    assert float(U) == pytest.approx(tr.mean(), rel=1e-9)
    np.testing.assert_allclose(np.asarray(traces).ravel(), tr, rtol=1e-9)
    path = problem.path(w, data.start, data.goal)
    assert float(D) == pytest.approx(ref.path_cost(path, data.q, data.offset), rel=1e-12)


def test_smooth_U_matches_the_dense_inverse_with_soft_weights(problem):
    from nlpplan.model.marginal import marginal_uncertainty

    data = make_data(25)
    w = waypoints(problem, data)
    C, U, D, Phi = (float(v) for v in problem.cost(w, problem.pack(data)))
    soft = marginal_uncertainty(INTR, data.points, data.prior6,
                                [ref.look_at(p, data.interest, UP)
                                 for p in problem.path(w, data.start, data.goal)[1:]],
                                list(problem.path(w, data.start, data.goal)[1:]), data.sigma,
                                data.rotation_sigma, data.position_sigma, visibility="soft",
                                sharpness=data.sharpness)
    Sigma, _ = reference_sigma(data, w, problem, soft["weights"])
    assert U == pytest.approx(np.trace(Sigma, axis1=1, axis2=2).mean(), rel=1e-9)
    assert C == pytest.approx(U + data.alpha * D + data.beta * Phi, rel=1e-12)


def test_residual_squares_to_the_cost(problem):
    data = make_data(25)
    w = waypoints(problem, data)
    p = problem.pack(data)
    r = np.asarray(problem.residual(w, p)).ravel()
    assert r.size == problem.n_residuals == ViewPathProblem(problem.shape).n_residuals + 1
    assert r @ r == pytest.approx(float(problem.cost(w, p)[0]), rel=1e-12)


def _central(f, w, h=1e-6):
    return np.array([(f(w + h * e) - f(w - h * e)) / (2 * h) for e in np.eye(w.size)])


def test_derivatives_against_central_differences(problem):
    data = make_data(25)
    w = waypoints(problem, data)
    p = problem.pack(data)
    C, g = problem.gradient(w, p)
    g = np.asarray(g).ravel()
    g_fd = _central(lambda x: float(problem.cost(x, p)[0]), w)
    np.testing.assert_allclose(g, g_fd, rtol=1e-5, atol=1e-6 * np.abs(g).max())
    _, J = problem.residual_jac(w, p)
    J = np.asarray(J)
    J_fd = _central(lambda x: np.asarray(problem.residual(x, p)).ravel(), w).T
    np.testing.assert_allclose(J, J_fd, rtol=1e-5, atol=1e-6 * np.abs(J).max())
    np.testing.assert_allclose(np.asarray(problem.gn_hessian(w, p)), 2 * J.T @ J, rtol=1e-12,
                               atol=1e-14)
    H = np.asarray(problem.hessian(w, p))
    H_fd = _central(lambda x: np.asarray(problem.gradient(x, p)[1]).ravel(), w)
    np.testing.assert_allclose(H, 0.5 * (H_fd + H_fd.T), rtol=1e-4,
                               atol=1e-5 * np.abs(H).max())


def test_marginal_at_least_known_and_tends_to_it_as_the_prior_sharpens(problem):
    data = make_data(25)
    w = waypoints(problem, data)
    known = ViewPathProblem(problem.shape)
    U_known = float(known.evaluate_hard(w, known.pack(data))[0])
    U = float(problem.evaluate_hard(w, problem.pack(data))[0])
    assert U > U_known
    tight = make_data(25, rs=1e-7, ps=1e-6)
    U_tight = float(problem.evaluate_hard(w, problem.pack(tight))[0])
    assert U_tight == pytest.approx(U_known, rel=1e-6)
    assert U_tight < U


def test_rejects_data_without_or_with_bad_pose_sigmas(problem):
    data = make_data(25)
    plain = ProblemData(points=data.points, prior=data.prior6, start=START, goal=GOAL,
                        interest=data.interest, alpha=1e-4)
    with pytest.raises(ConfigError, match="pose"):
        problem.pack(plain)
    with pytest.raises(ConfigError, match="rotation_sigma and position_sigma"):
        problem.pack(make_data(25, rs=0.0))


def _planner(name, hessian, n_points, **kw):
    # one smooth problem for every solver: the visibility the test was written for (0.1/px
    # at the border, no continuation); with the default edge inset ipopt-exact ends in
    # another local minimum 6 % higher on this scene
    for key, value in (("continuation", False), ("sharpness", 0.1), ("inset", 0.0)):
        kw.setdefault(key, value)
    opts = PlannerOptions(intrinsics=INTR, alpha=1e-4, q=2.0, waypoints=2, bound="tight",
                          poses="estimated", pose_prior_sigma=(0.02, 0.2),
                          solver=SolverOptions(name=name, hessian=hessian, max_iter=200,
                                               tol=1e-10, compiled=False), **kw)
    return Planner(opts, n_points)


@pytest.mark.slow
def test_solvers_agree_on_a_small_pose_aware_problem():
    data = make_data(15, seed=3)
    costs, paths = {}, {}
    for name, hessian in [("ipopt", "exact"), ("ipopt", "gauss-newton"), ("lm", None),
                          ("sqp", None), ("paper-lm", None)]:
        planner = _planner(name, hessian, 15)
        d = planner.data(data.points, data.prior6, START, GOAL, data.interest)
        sol = planner.plan(d)
        costs[(name, hessian)] = planner.evaluate(sol.w, d)
        paths[(name, hessian)] = sol.w
        assert sol.cost < float(planner.problem_and_solver()[0].cost(
            planner.problem_and_solver()[0].straight_waypoints(START, GOAL),
            planner.problem_and_solver()[0].pack(d))[0])
    best = min(c["cost"] for c in costs.values())
    for key, c in costs.items():
        assert c["cost"] == pytest.approx(best, rel=2e-3), key
        np.testing.assert_allclose(paths[key], paths[("ipopt", "exact")], atol=5e-2)


def test_planner_reports_marginal_and_known_uncertainty():
    planner = _planner("ipopt", "gauss-newton", 15)
    data = make_data(15, seed=4)
    d = planner.data(data.points, data.prior6, START, GOAL, data.interest)
    assert isinstance(d, MarginalProblemData)
    w = planner.problem_and_solver()[0].straight_waypoints(START, GOAL)
    rep = planner.evaluate(w, d)
    assert rep["uncertainty"] > rep["uncertainty_known_poses"] > 0
    known = Planner(PlannerOptions(intrinsics=INTR, alpha=1e-4, waypoints=2), 15)
    kd = known.data(data.points, data.prior6, START, GOAL, data.interest)
    assert rep["uncertainty_known_poses"] == pytest.approx(
        known.evaluate(w, kd)["uncertainty"], rel=1e-9)
    # a subset planner evaluates over all points with the numpy marginal: same numbers
    sub = _planner("ipopt", "gauss-newton", 15, subset=8)
    rep_sub = sub.evaluate(w, sub.data(data.points, data.prior6, START, GOAL, data.interest))
    assert rep_sub["uncertainty"] == pytest.approx(rep["uncertainty"], rel=1e-9)


def test_config_poses_and_pose_prior_sigma():
    from nlpplan.app.config.loader import config_from_dict as load_config
    from nlpplan.app.options import planner_options

    cfg = load_config({"cost": {"poses": "estimated", "pose_prior_sigma": [0.01, 0.5]}})
    po = planner_options(cfg)
    assert po.poses.mode == "estimated" and po.poses.prior_sigma == (0.01, 0.5)
    assert planner_options(load_config({})).poses.mode == "known"
    with pytest.raises(ConfigError, match="poses"):
        load_config({"cost": {"poses": "guessed"}})
    with pytest.raises(ConfigError, match="pose_prior_sigma"):
        load_config({"cost": {"pose_prior_sigma": [0.0, 0.1]}})


@pytest.mark.compiler
@pytest.mark.slow
def test_compiled_pose_aware_functions_agree_with_the_virtual_machine(tmp_path, monkeypatch):
    from nlpplan.codegen import build
    from nlpplan.codegen.compiled import CompiledProblem

    compiler = build.find_compiler()
    if compiler is None:
        pytest.skip("no C compiler")
    monkeypatch.setenv("NLPPLAN_CACHE", str(tmp_path))
    vm = MarginalViewPathProblem(ProblemShape(12, 2, INTR, edge_inset=0.0), coupling="casadi")
    cp = CompiledProblem(vm, compiler)
    known = CompiledProblem(ViewPathProblem(ProblemShape(12, 2, INTR, edge_inset=0.0)), compiler)
    assert cp.records[0].key != known.records[0].key  # its own cache entry
    data = make_data(12)
    w = waypoints(vm, data)
    p = vm.pack(data)
    for name in ("cost", "residual_jac", "gradient", "gn_hessian", "evaluate_hard"):
        for a, b in zip(vm.function(name).call([w, p]), cp.function(name).call([w, p]),
                        strict=True):
            np.testing.assert_allclose(np.asarray(b), np.asarray(a), rtol=1e-10, atol=1e-14)
