"""The pose-aware problem (``cost.poses: estimated``) with orientation variables, a free goal
orientation, the turning cost and ``camera.max_turn``: the reported marginal U against the
dense inverse of the joint information with rotations computed in numpy/scipy
(``reference_marginal``, ``test_orientation.ref_rotations``), derivatives against central
differences, the solvers against each other, free against look-at."""

from __future__ import annotations

import numpy as np
import pytest
from test_orientation import INTR, ref_rotations, ref_turning, scene

import reference_marginal as refm
from nlpplan.model.information import matrix_from_sym3
from nlpplan.planner import Planner, PlannerOptions
from nlpplan.problem import ProblemShape
from nlpplan.problem.marginal import MarginalProblemData, MarginalViewPathProblem
from nlpplan.solvers import SolverOptions

MODES = [("yaw", "look-at"), ("yaw-pitch", "look-at"), ("free", "look-at"), ("free", "free")]
GOAL = np.array([-2.0, 0.0, 0.3])
SIGMAS = (0.02, 0.2)
N_POINTS, K = 20, 3


def dense_marginal_U(data, P, Rs):
    """Mean trace of the points' blocks of the dense inverse of the joint information of
    points and the future poses (cameras at the rows of ``P`` with rotations ``Rs``), hard
    visibility."""
    Km = INTR.matrix()
    weights = np.array([refm.weights_hard(Km, INTR.k1, INTR.k2, INTR.width, INTR.height, R,
                                          p, data.points) for R, p in zip(Rs, P, strict=True)])
    H = refm.joint_information(Km, INTR.k1, INTR.k2, data.points,
                               matrix_from_sym3(data.prior6), list(Rs), list(P), weights,
                               data.sigma, *SIGMAS)
    Sigma = refm.point_marginals(H, len(data.points))
    return np.trace(Sigma, axis1=1, axis2=2), weights


@pytest.fixture(scope="module", params=[*MODES, ("free", "turning")],
                ids=lambda v: f"{v[0]}-{v[1]}")
def case(request):
    mode, goal = request.param
    turning = goal == "turning"
    rng = np.random.default_rng(11)
    X, c, hist, L0 = scene(rng, N_POINTS)
    shape = ProblemShape(N_POINTS, K, INTR, orientation=mode, pitch=0.1,
                         pitch_limits=(-0.6, 0.6),
                         goal_orientation="free" if turning else goal, turning=turning,
                         max_turn=0.5 if turning else float("inf"), edge_inset=0.0)
    pr = MarginalViewPathProblem(shape)
    data = MarginalProblemData(X, L0, hist[-1], GOAL, c, alpha=3e-6, q=3.0, offset=0.2,
                               sharpness=0.08, sigma=1.3, gamma=2e-3 if turning else 0.0,
                               rotation_sigma=SIGMAS[0], position_sigma=SIGMAS[1])
    w = pr.straight_waypoints(data.start, data.goal) + rng.normal(0, 0.3, 3 * K)
    x = pr.initial_variables(w, data)
    x[3 * K:] += rng.normal(0, 0.4, shape.n_theta)  # some points leave some images
    return pr, data, x


def test_hard_marginal_U_with_the_rotations_matches_the_dense_inverse(case):
    pr, data, x = case
    sh = pr.shape
    P, Rs = ref_rotations(sh.orientation, x, K, data.start, data.goal, data.interest,
                          sh.pitch, sh.goal_orientation == "free")
    np.testing.assert_allclose(pr.rotations(x, data)[1:], np.array(Rs), atol=1e-12)
    tr, weights = dense_marginal_U(data, P, Rs)
    assert 0 < weights.mean() < 1, "some points should fall outside some images"
    U, traces = (np.asarray(v).ravel() for v in pr.evaluate_hard(x, pr.pack(data))[:2])
    np.testing.assert_allclose(U, tr.mean(), rtol=1e-9)
    np.testing.assert_allclose(traces, tr, rtol=1e-9)


def test_cost_is_the_sum_of_its_terms_and_the_residual_squares_to_it(case):
    pr, data, x = case
    p = pr.pack(data)
    C, U, D, Phi = (float(v) for v in pr.cost(x, p))
    T = ref_turning(pr.rotations(x, data))[0] if pr.shape.turning else 0.0
    np.testing.assert_allclose(C, U + data.alpha * D + data.beta * Phi + data.gamma * T,
                               rtol=1e-12)
    r = np.asarray(pr.residual(x, p)).ravel()
    assert r.size == pr.n_residuals
    np.testing.assert_allclose(r @ r, C, rtol=1e-11)


def _central(f, x, h=1e-6):
    return np.column_stack([(f(x + h * e) - f(x - h * e)) / (2 * h) for e in np.eye(x.size)])


def test_derivatives_match_central_differences_over_all_variables(case):
    pr, data, x = case
    p = pr.pack(data)
    assert x.size == pr.n_variables > 3 * K
    cost = lambda v: np.array([float(pr.cost(v, p)[0])])  # noqa: E731
    grad = lambda v: np.asarray(pr.gradient(v, p)[1]).ravel()  # noqa: E731
    g, g_fd = grad(x), _central(cost, x).ravel()
    np.testing.assert_allclose(g, g_fd, rtol=1e-5, atol=1e-6 * np.abs(g_fd).max())
    J = np.asarray(pr.residual_jac(x, p)[1])
    J_fd = _central(lambda v: np.asarray(pr.residual(v, p)).ravel(), x)
    np.testing.assert_allclose(J, J_fd, rtol=1e-5, atol=1e-6 * np.abs(J_fd).max())
    np.testing.assert_allclose(np.asarray(pr.gn_hessian(x, p)), 2 * J.T @ J, rtol=1e-12,
                               atol=1e-14 * np.abs(J).max() ** 2)
    H, H_fd = np.asarray(pr.hessian(x, p)), _central(grad, x)
    np.testing.assert_allclose(H, 0.5 * (H_fd + H_fd.T), rtol=1e-4,
                               atol=1e-5 * np.abs(H_fd).max())
    if pr.shape.turning:  # the max_turn rows: their Jacobian too
        Je = np.asarray(pr.constraints(x, p)[1])
        Je_fd = _central(lambda v: np.asarray(pr.constraints(v, p)[0]).ravel(), x)
        np.testing.assert_allclose(Je, Je_fd, rtol=1e-5, atol=1e-7)


# ------------------------------------------------------------------ solvers and planner
def planner(mode, goal, solver, hessian=None, gamma=0.0, max_turn=None, n=N_POINTS):
    rng = np.random.default_rng(5)
    X, c, hist, L0 = scene(rng, n)
    opts = PlannerOptions(intrinsics=INTR, alpha=1e-6, waypoints=K, bound="tight",
                          poses="estimated", pose_prior_sigma=SIGMAS, orientation=mode,
                          goal_orientation=goal, gamma=gamma, max_turn=max_turn,
                          continuation=False, sharpness=0.1, inset=0.0,
                          solver=SolverOptions(name=solver, hessian=hessian, max_iter=300,
                                               tol=1e-10, compiled=False))
    pl = Planner(opts, n)
    return pl, pl.data(X, L0, hist[-1], GOAL, c)


@pytest.mark.parametrize("mode, goal", MODES)
def test_planned_rotations_report_the_dense_marginal_U(mode, goal):
    pl, data = planner(mode, goal, "ipopt", "gauss-newton")
    problem, _ = pl.problem_and_solver()
    assert problem.pose_aware
    # from the straight path (a given start: one solve, not the staged starts of
    # test_staged): the reported U of the planned rotations is checked
    straight = problem.straight_waypoints(data.start, data.goal)
    sol = pl.plan(data, straight)
    rep = pl.evaluate(sol.w, data)
    start = pl.evaluate(straight, data)
    assert rep["cost"] < start["cost"]
    P, Rs = ref_rotations(mode, sol.w, K, data.start, data.goal, data.interest,
                          problem.shape.pitch, goal == "free")
    np.testing.assert_allclose(np.array(rep["rotations"])[1:], np.array(Rs), atol=1e-12)
    tr, _ = dense_marginal_U(data, P, Rs)
    np.testing.assert_allclose(rep["uncertainty"], tr.mean(), rtol=1e-9)
    assert rep["uncertainty"] > rep["uncertainty_known_poses"]
    np.testing.assert_allclose(rep["cost"], tr.mean() + data.alpha * rep["path_cost"]
                               + data.beta * rep["obstacle_cost"], rtol=1e-12)


def test_turning_cost_and_max_turn_in_the_pose_aware_plan():
    pl, data = planner("free", "free", "ipopt", "gauss-newton", gamma=1e-5, max_turn=0.15)
    rep = pl.evaluate(pl.plan(data).w, data)
    T, th = ref_turning(np.array(rep["rotations"]))
    assert np.all(th <= 0.15 + 1e-6)
    np.testing.assert_allclose(rep["turning_cost"], T, rtol=1e-9)
    np.testing.assert_allclose(rep["cost"], rep["uncertainty"] + data.alpha * rep["path_cost"]
                               + data.beta * rep["obstacle_cost"] + data.gamma * T, rtol=1e-12)


SOLVERS = [("ipopt", "exact"), ("ipopt", "gauss-newton"), ("lm", None), ("lm", "exact"),
           ("sqp", None), ("paper-lm", None)]


def _agreement_planner(mode, goal, name, hessian):
    """test_pose_aware's scene (alpha 1e-4, q 2: one clear local minimum near the start)."""
    from test_pose_aware import GOAL as G
    from test_pose_aware import START, make_data

    d0 = make_data(15, seed=3)
    opts = PlannerOptions(intrinsics=INTR, alpha=1e-4, q=2.0, waypoints=2, bound="tight",
                          poses="estimated", pose_prior_sigma=SIGMAS, orientation=mode,
                          goal_orientation=goal, continuation=False, sharpness=0.1, inset=0.0,
                          solver=SolverOptions(name=name, hessian=hessian, max_iter=500,
                                               tol=1e-10, compiled=False))
    pl = Planner(opts, 15)
    return pl, pl.data(d0.points, d0.prior6, START, G, d0.interest)


@pytest.mark.slow
@pytest.mark.parametrize("mode, goal", [("yaw", "look-at"), ("free", "free")])
def test_solvers_agree_on_the_oriented_pose_aware_plan(mode, goal):
    """Every solver, started near the local minimum SQP finds, ends at the same minimum:
    the exact-Hessian ones to 1e-8 in C (rotations 1e-6), the Gauss-Newton ones and paper-lm
    (rank-one curvature of V, linear convergence) to 2e-3."""
    pl, data = _agreement_planner(mode, goal, "sqp", None)
    # from the straight path (a given start: not staged), then again from SQP's end
    straight = pl.problem_and_solver()[0].straight_waypoints(data.start, data.goal)
    x_star = pl.plan(data, pl.plan(data, straight).w).w
    ref = pl.evaluate(x_star, data)
    R_star, C_star = np.array(ref["rotations"]), ref["cost"]
    x1 = x_star + np.random.default_rng(0).normal(0, 0.05, x_star.size)
    for name, hessian in SOLVERS:
        pl, data = _agreement_planner(mode, goal, name, hessian)
        C_start = pl.evaluate(x1, data)["cost"]
        rep = pl.evaluate(pl.plan(data, x1).w, data)
        R = np.array(rep["rotations"])
        if hessian == "exact":
            assert rep["cost"] == pytest.approx(C_star, rel=1e-8), name
            np.testing.assert_allclose(R, R_star, atol=1e-6)
        else:
            assert rep["cost"] < C_start, (name, hessian)
            assert rep["cost"] == pytest.approx(C_star, rel=2e-3), (name, hessian)
            np.testing.assert_allclose(R, R_star, atol=0.1)


@pytest.mark.parametrize("solver, hessian", [("ipopt", "gauss-newton"), ("lm", None),
                                             ("sqp", None)])
def test_free_is_never_worse_than_look_at_under_the_marginal(solver, hessian):
    la, data = planner("look-at", "look-at", solver, hessian)
    free, _ = planner("free", "free", solver, hessian)
    w = la.plan(data).w
    C_la = la.evaluate(w, data)["cost"]
    # theta = 0 is exactly the look-at cameras: the same hard-evaluated marginal cost ...
    assert free.evaluate(w, data)["cost"] == pytest.approx(C_la, rel=1e-12)
    # ... and the free plan from there is never worse
    assert free.evaluate(free.plan(data, w).w, data)["cost"] <= C_la * (1 + 1e-9)


@pytest.mark.parametrize("mode", ["yaw-pitch", "free"])
def test_given_goal_rotation_enters_the_marginal_U(mode):
    from nlpplan.model.camera import rotation_numeric

    rng = np.random.default_rng(5)
    X, c, hist, L0 = scene(rng, N_POINTS)
    shape = ProblemShape(N_POINTS, K, INTR, orientation=mode, pitch_limits=(-0.6, 0.6),
                         goal_orientation="given", edge_inset=0.0)
    pr = MarginalViewPathProblem(shape)
    RG = rotation_numeric(GOAL, c + np.array([0.8, 0.3, 0.0]), (0.0, 0.0, 1.0))  # no roll
    data = MarginalProblemData(X, L0, hist[-1], GOAL, c, alpha=3e-6, q=3.0, sharpness=0.08,
                               sigma=1.3, rotation_sigma=SIGMAS[0], position_sigma=SIGMAS[1],
                               goal_rotation=RG)
    x = pr.initial_variables(pr.straight_waypoints(data.start, data.goal)
                             + rng.normal(0, 0.3, 3 * K), data)
    P, Rs = ref_rotations(mode, x, K, data.start, data.goal, data.interest, shape.pitch, False)
    Rs = [*Rs[:-1], RG]  # the goal camera takes the given rotation
    np.testing.assert_allclose(pr.rotations(x, data)[-1], RG, atol=1e-15)
    tr, _ = dense_marginal_U(data, P, Rs)
    U = float(pr.evaluate_hard(x, pr.pack(data))[0])
    np.testing.assert_allclose(U, tr.mean(), rtol=1e-9)
    # and it is not the look-at goal's U
    tr_look, _ = dense_marginal_U(data, P, ref_rotations(mode, x, K, data.start, data.goal,
                                                         data.interest, shape.pitch, False)[1])
    assert abs(tr_look.mean() - U) > 1e-6 * U
