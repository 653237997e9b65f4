"""Criteria (``cost.criterion``) and per-point weights against independent computations:
the numpy reference (tests/reference.py), central differences and other solvers."""

from __future__ import annotations

import numpy as np
import pytest

import reference as ref
from nlpplan.errors import ConfigError, SceneError, SolverError
from nlpplan.model import criteria
from nlpplan.model.camera import Intrinsics, rotation_numeric
from nlpplan.model.information import (
    information_from_views,
    logdet_sym3,
    matrix_from_sym3,
    sym3_from_matrix,
)
from nlpplan.planner import Planner, PlannerOptions
from nlpplan.problem import ProblemData, ProblemShape, ViewPathProblem
from nlpplan.solvers import SolverOptions, make_solver

UP = np.array([0.0, 0.0, 1.0])
INTR = Intrinsics(500.0, 500.0, 320.0, 240.0, 640.0, 480.0, k1=-0.03)
N, K = 30, 3
# phi-p (a criterion with a parameter) has its own tests: tests/problem/test_phi_p.py
KINDS = tuple(c for c in criteria.CRITERIA if c != "phi-p")


def cloud(n=N, seed=3, alpha=1e-6, **kw):
    """The pass-by scene of the paper's figure 2, small."""
    rng = np.random.default_rng(seed)
    X = rng.uniform([-2, 3, -1], [2, 5, 1], (n, 3))
    c = X.mean(0)
    hist = [np.array([6.0, 0.0, 0.0]), np.array([5.0, 0.0, 0.2])]
    L0 = information_from_views(INTR, X, [rotation_numeric(h, c, UP) for h in hist], hist, 1.0)
    return ProblemData(X, L0, hist[-1], [-5.0, 0.0, 0.0], c, alpha=alpha, q=3.0,
                       sharpness=0.05, **kw)


def relative_weights(prior6):
    """``1 / trace(L0_i^-1)`` by numpy's inverse (not the package's closed form)."""
    return 1.0 / np.trace(np.linalg.inv(matrix_from_sym3(prior6)), axis1=1, axis2=2)


def with_weights(data, rho, n_eff=None):
    return ProblemData(data.points, data.prior6, data.start, data.goal, data.interest,
                       alpha=data.alpha, q=data.q, offset=data.offset, beta=data.beta,
                       sharpness=data.sharpness, sigma=data.sigma, point_weights=rho,
                       n_effective=n_eff)


def criterion_data(kind, **kw):
    data = cloud(**kw)
    return with_weights(data, relative_weights(data.prior6)) if kind == "relative-a" else data


@pytest.fixture(scope="module")
def problems():
    return {m: ViewPathProblem(ProblemShape(N, K, INTR, measure=m, edge_inset=0.0))
            for m in criteria.MEASURES}


def problem_of(problems, kind):
    return problems[criteria.MEASURE[kind]]


def reference_infos(data, w, sharpness):
    P = np.vstack([data.start, np.reshape(w, (-1, 3)), data.goal])
    return [ref.information(INTR.matrix(), INTR.k1, INTR.k2, INTR.width, INTR.height,
                            ref.look_at(cam, data.interest, UP), cam, data.points, data.sigma,
                            sharpness) for cam in P[1:]]


def test_logdet_closed_form_matches_numpy():
    rng = np.random.default_rng(5)
    A = rng.standard_normal((300, 3, 3))
    S = A @ A.transpose(0, 2, 1) + 1e-3 * np.eye(3)
    S *= 10.0 ** rng.uniform(-4, 4, (300, 1, 1))
    b = sym3_from_matrix(S)
    np.testing.assert_allclose(logdet_sym3(*(b[:, k] for k in range(6))),
                               np.linalg.slogdet(S)[1], rtol=1e-9, atol=1e-9)


@pytest.mark.parametrize("kind", KINDS)
def test_criterion_against_numpy_reference(problems, kind):
    pr = problem_of(problems, kind)
    data = criterion_data(kind)
    rng = np.random.default_rng(11)
    w = pr.straight_waypoints(data.start, data.goal) + rng.normal(0, 0.3, 3 * K)
    p = pr.pack(data)
    prior = matrix_from_sym3(data.prior6)
    _, U, D, _ = (float(v) for v in pr.cost(w, p))
    assert U == pytest.approx(ref.criterion(prior, reference_infos(data, w, data.sharpness),
                                            kind), rel=1e-6)
    Lh = reference_infos(data, w, None)
    U_hard, _, D_hard, _, V, _ = pr.evaluate_hard(w, p)
    assert float(V) == pytest.approx(ref.criterion(prior, Lh, kind), rel=1e-6)
    assert float(U_hard) == pytest.approx(ref.uncertainty(prior, Lh), rel=1e-6)
    # The numpy route of the planner (cost.subset reports) is the same formula.
    L6 = data.prior6 + sum(sym3_from_matrix(L) for L in Lh)
    assert criteria.criterion_value(pr.shape.measure, L6, data.point_weights) == \
        pytest.approx(float(V), rel=1e-10)


@pytest.mark.parametrize("kind", KINDS)
def test_derivatives_match_central_differences(problems, kind):
    pr = problem_of(problems, kind)
    data = criterion_data(kind)
    rng = np.random.default_rng(12)
    w = pr.straight_waypoints(data.start, data.goal) + rng.normal(0, 0.3, 3 * K)
    p = pr.pack(data)
    h, eye = 1e-5, np.eye(w.size)

    def cost(x):
        return float(pr.cost(x, p)[0])

    def grad(x):
        return np.asarray(pr.gradient(x, p)[1]).ravel()

    C, g = pr.gradient(w, p)
    assert float(C) == pytest.approx(cost(w), rel=1e-12)
    g_fd = np.array([(cost(w + h * e) - cost(w - h * e)) / (2 * h) for e in eye])
    np.testing.assert_allclose(np.asarray(g).ravel(), g_fd, rtol=1e-5,
                               atol=1e-7 * np.abs(g_fd).max())
    H = np.asarray(pr.hessian(w, p))
    H_fd = np.column_stack([(grad(w + h * e) - grad(w - h * e)) / (2 * h) for e in eye])
    np.testing.assert_allclose(H, H_fd, rtol=1e-4, atol=1e-6 * np.abs(H_fd).max())
    if not criteria.RESIDUAL[pr.shape.measure]:
        return
    r, Jr = (np.asarray(a) for a in pr.residual_jac(w, p))
    assert float(r.ravel() @ r.ravel()) == pytest.approx(cost(w), rel=1e-10)
    res = lambda x: np.asarray(pr.residual(x, p)).ravel()  # noqa: E731
    J_fd = np.column_stack([(res(w + h * e) - res(w - h * e)) / (2 * h) for e in eye])
    np.testing.assert_allclose(Jr, J_fd, rtol=1e-5, atol=1e-7 * np.abs(J_fd).max())
    np.testing.assert_allclose(np.asarray(pr.gn_hessian(w, p)), 2 * Jr.T @ Jr, rtol=1e-12,
                               atol=1e-300)


# Solvers and Hessians that handle each measure (d-opt has no residual form).
SOLVER_CASES = {
    "trace": [("ipopt", "exact"), ("ipopt", "gauss-newton"), ("sqp", "gauss-newton"),
              ("lm", "gauss-newton"), ("lm", "exact"), ("paper-lm", "gauss-newton")],
    "logdet": [("ipopt", "exact"), ("ipopt", "lbfgs"), ("lm", "exact"), ("sqp", "lbfgs")],
}


@pytest.mark.parametrize("kind", KINDS)
def test_every_solver_reaches_the_same_optimum(problems, kind):
    pr = problem_of(problems, kind)
    # alpha so that alpha D and the criterion are alike at the straight path.
    data = criterion_data(kind, alpha={"a-opt": 1e-7, "relative-a": 3e-6, "d-opt": 3e-3}[kind])
    w0 = pr.straight_waypoints(data.start, data.goal)
    costs, paths = {}, {}
    for name, hessian in SOLVER_CASES[pr.shape.measure]:
        solver = make_solver(name, pr, SolverOptions(name=name, hessian=hessian, max_iter=500,
                                                     tol=1e-8, compiled=False))
        sol = solver.solve(data, w0, np.inf)
        assert sol.status.converged, (name, hessian, sol.message)
        costs[(name, hessian)], paths[(name, hessian)] = sol.cost, sol.w
    best = min(costs.values())
    c0 = float(pr.cost(w0, pr.pack(data))[0])
    assert best < c0 - 1e-4 * abs(c0)  # a plan, not the straight line
    for key, c in costs.items():
        assert c == pytest.approx(best, rel=1e-6, abs=1e-9 * abs(best)), costs
        assert np.max(np.abs(paths[key] - paths[("ipopt", "exact")])) < 2e-3, key


@pytest.mark.parametrize("name,hessian", [("lm", "gauss-newton"), ("ipopt", "gauss-newton"),
                                          ("sqp", "gauss-newton"), ("paper-lm", None)])
def test_gauss_newton_refuses_d_opt(problems, name, hessian):
    with pytest.raises(SolverError, match="d-opt.*residual|residual.*d-opt"):
        make_solver(name, problems["logdet"], SolverOptions(name=name, hessian=hessian,
                                                            compiled=False))


@pytest.mark.parametrize("measure", criteria.MEASURES)
def test_weight_zero_points_change_nothing(problems, measure):
    """The problem with 8 extra points of weight 0 (identity prior, anywhere) and n_eff = N
    equals the problem without them."""
    data = cloud(alpha=2e-7)
    if measure == "trace":
        data = with_weights(data, relative_weights(data.prior6))
    rng = np.random.default_rng(13)
    extra = 8
    Xe = rng.uniform(-3, 3, (extra, 3))
    order = rng.permutation(N + extra)  # the masked points among the others
    X = np.vstack([data.points, Xe])[order]
    prior = np.vstack([data.prior6, np.tile([1.0, 0, 0, 1.0, 0, 1.0], (extra, 1))])[order]
    rho = np.concatenate([data.weights(), np.zeros(extra)])[order]
    masked = ProblemData(X, prior, data.start, data.goal, data.interest, alpha=data.alpha,
                         q=data.q, sharpness=data.sharpness, point_weights=rho,
                         n_effective=N)
    big = ViewPathProblem(ProblemShape(N + extra, K, INTR, measure=measure, edge_inset=0.0))
    pr = problems[measure]
    w = pr.straight_waypoints(data.start, data.goal) + rng.normal(0, 0.3, 3 * K)
    p, pm = pr.pack(data), big.pack(masked)
    for name in ("cost", "gradient", "hessian") + (("gn_hessian",) if measure == "trace"
                                                   else ()):
        outs, outs_m = pr.function(name)(w, p), big.function(name)(w, pm)
        if not isinstance(outs, (list, tuple)):
            outs, outs_m = [outs], [outs_m]
        for a, b in zip(outs, outs_m, strict=True):
            a, b = np.asarray(a), np.asarray(b)
            np.testing.assert_allclose(b, a, rtol=1e-12, atol=1e-12 * np.abs(a).max(),
                                       err_msg=name)
    hard, hard_m = pr.evaluate_hard(w, p), big.evaluate_hard(w, pm)
    for k in (0, 2, 3, 4):  # U (over the weighted-in points), D, Phi, criterion
        assert float(hard_m[k]) == pytest.approx(float(hard[k]), rel=1e-12)
    if measure != "trace":
        return
    r, J = (np.asarray(a) for a in pr.residual_jac(w, p))
    rm, Jm = (np.asarray(a) for a in big.residual_jac(w, pm))
    zero = np.flatnonzero(rho == 0)
    assert np.all(rm[zero] == 0) and np.all(Jm[zero] == 0) and np.all(np.isfinite(Jm))
    keep = np.concatenate([np.argsort(order)[:N], np.arange(N + extra, rm.shape[0])])
    np.testing.assert_allclose(rm[keep], r, rtol=1e-12, atol=0)
    np.testing.assert_allclose(Jm[keep], J, rtol=1e-12, atol=1e-12 * np.abs(J).max())
    # paper-lm's own residuals: the same plan.
    w0 = pr.straight_waypoints(data.start, data.goal)
    opts = SolverOptions(name="paper-lm", compiled=False, tol=1e-10)
    a = make_solver("paper-lm", pr, opts).solve(data, w0)
    b = make_solver("paper-lm", big, opts).solve(masked, w0)
    assert b.cost == pytest.approx(a.cost, rel=1e-9)
    np.testing.assert_allclose(b.w, a.w, rtol=0, atol=1e-7)


def test_point_weights_and_normalizer_are_validated():
    data = cloud()
    with pytest.raises(SceneError, match="point_weights.*one entry per point"):
        with_weights(data, np.ones(N - 1))
    with pytest.raises(SceneError, match="finite and >= 0.*point 4"):
        with_weights(data, np.where(np.arange(N) == 4, -1.0, 1.0))
    with pytest.raises(SceneError, match="n_effective must be a finite number > 0"):
        with_weights(data, None, 0.0)


def test_planner_relative_a_weights_and_report():
    data = cloud(alpha=2e-7)
    opts = PlannerOptions(INTR, tuple(UP), criterion="relative-a", waypoints=K,
                          solver=SolverOptions(name="lm", hessian="exact", compiled=False))
    planner = Planner(opts, N)
    planned = planner.planning_data(data)
    np.testing.assert_allclose(planned.point_weights, relative_weights(data.prior6), rtol=1e-12)
    assert planner.planning_data(planned) is planned  # preparing twice changes nothing
    assert planner.criterion_prior(data) == pytest.approx(1.0, rel=1e-12)
    sol = planner.plan(data)
    rep = planner.evaluate(sol.w, data)
    prior = matrix_from_sym3(data.prior6)
    Lh = reference_infos(data, sol.w, None)
    assert rep["criterion"] == "relative-a"
    assert rep["criterion_value"] == pytest.approx(ref.criterion(prior, Lh, "relative-a"),
                                                   rel=1e-6)
    assert rep["uncertainty"] == pytest.approx(ref.uncertainty(prior, Lh), rel=1e-6)
    assert rep["cost"] == pytest.approx(rep["criterion_value"] + data.alpha * rep["path_cost"],
                                        rel=1e-12)
    # A subset reports over all points with the same numbers as the full problem.
    sub = Planner(PlannerOptions(INTR, tuple(UP), criterion="relative-a", waypoints=K,
                                 subset=N // 2, solver=opts.solver), N)
    rep_sub = sub.evaluate(sol.w, data)
    for key in ("criterion_value", "uncertainty", "criterion_prior", "path_cost"):
        assert rep_sub[key] == pytest.approx(rep[key], rel=1e-9), key
    part = sub.planning_data(data)
    assert part.normalizer() == N // 2 and part.point_weights.shape == (N // 2,)


def test_d_opt_refuses_the_ellipsoid_bound():
    with pytest.raises(ConfigError, match="d-opt.*PlannerOptions.bound none"):
        PlannerOptions(INTR, criterion="d-opt")  # bound: tight, the default
    with pytest.raises(ValueError, match="^criterion must be one of"):
        PlannerOptions(INTR, criterion="e-opt")
    PlannerOptions(INTR, criterion="d-opt", bound="none")


def test_config_criterion_choices_and_bound():
    from nlpplan.app.config import config_from_dict
    from nlpplan.app.options import planner_options

    base = {"name": "t", "scene": {"kind": "cloud", "n_points": 20}, "path": {"goal": [-5, 0, 0]}}
    cfg = config_from_dict({**base, "cost": {"criterion": "relative-a"}})
    assert planner_options(cfg).cost.criterion == "relative-a"
    with pytest.raises(ConfigError, match="cost.criterion.*a-opt.*relative-a.*d-opt"):
        config_from_dict({**base, "cost": {"criterion": "trace"}})
    with pytest.raises(ConfigError, match="bound: 'tight'.*d-opt.*bound: none"):
        config_from_dict({**base, "cost": {"criterion": "d-opt"}})
    config_from_dict({**base, "cost": {"criterion": "d-opt"}, "bound": "none"})


# ------------------------------------------------------------------ crane mast
@pytest.fixture(scope="module")
def crane():
    from pathlib import Path

    from nlpplan.app.config import load_config
    from nlpplan.app.options import planner_options
    from nlpplan.app.scene import build_scene

    # the criteria under the field-of-view test (the numpy reference's visibility)
    cfg = load_config(Path(__file__).resolve().parents[2] / "configs/crane_mast_relative.yaml",
                      ["visibility.model=fov"])
    scene = build_scene(cfg)
    planners = {kind: Planner(planner_options(cfg.with_overrides({"cost.criterion": kind})),
                              scene.n_points) for kind in ("a-opt", "relative-a")}
    return cfg, scene, planners


def _reference_relative(cfg, scene, data, path):
    """relative-a with hard visibility from the numpy reference (tests/reference.py)."""
    intr = cfg.camera.intrinsics()
    up = np.asarray(cfg.camera.up, float)
    Ls = [ref.information(intr.matrix(), intr.k1, intr.k2, intr.width, intr.height,
                          ref.look_at(cam, data.interest, up), cam, data.points, data.sigma,
                          None) for cam in np.asarray(path)[1:]]
    return ref.criterion(matrix_from_sym3(data.prior6), Ls, "relative-a")


@pytest.mark.slow
@pytest.mark.parametrize("goal,factor", [("ahead", 1.0), ("up", 1.0), ("side", 10.0)])
def test_relative_a_plans_where_a_opt_keeps_the_straight_line(crane, goal, factor):
    """All 2,122 points of data/crane_mast: a few far, ill-conditioned points dominate the
    mean trace, and the a-opt plan is the straight line (gain 1.0000); relative-a leaves the
    line and improves its criterion (checked with the numpy reference). alpha from
    alpha D(straight) = factor U0 / 10 under each criterion."""
    import dataclasses

    cfg, scene, planners = crane
    start, prev = scene.history[-1], scene.history[-2]
    ahead = (start - prev) / np.linalg.norm(start - prev)
    offsets = {"ahead": 3 * ahead, "up": np.array([0.0, -2.5, 0.0]),
               "side": np.array([0.0, 0.0, -2.5])}
    goal_p = start + offsets[goal]
    interest = scene.points.mean(axis=0)
    gains, plans = {}, {}
    for kind, planner in planners.items():
        data = planner.data(scene.points, scene.prior, start, goal_p, interest)
        u0 = planner.criterion_prior(data)
        data = dataclasses.replace(data, alpha=factor * u0 / (10 * np.sum(offsets[goal] ** 2)))
        problem, _ = planner.problem_and_solver()
        w_line = problem.straight_waypoints(start, goal_p)
        sol = planner.plan(data)
        assert sol.status.converged, (kind, sol.message)
        plan, line = planner.evaluate(sol.w, data), planner.evaluate(w_line, data)
        gains[kind] = line["criterion_value"] / plan["criterion_value"]
        plans[kind] = (data, plan, line, np.max(np.abs(sol.w - w_line)))
    assert abs(gains["a-opt"] - 1.0) < 1e-4, gains  # the failure this criterion addresses
    data, plan, line, moved = plans["relative-a"]
    assert moved > 0.01 * np.linalg.norm(offsets[goal]), moved
    assert gains["relative-a"] > 1.002, gains
    v_plan = _reference_relative(cfg, scene, data, plan["path"])
    v_line = _reference_relative(cfg, scene, data, line["path"])
    assert v_plan == pytest.approx(plan["criterion_value"], rel=1e-5)
    assert v_line / v_plan > 1.002
