"""Solvers against each other, against known optima and against the numpy reference."""

from __future__ import annotations

import json
import math

import casadi as ca
import numpy as np
import pytest

import reference as ref
from nlpplan.errors import SceneError
from nlpplan.model import constraints as cons
from nlpplan.model.camera import Intrinsics, rotation_numeric
from nlpplan.model.constraints import Ellipsoid
from nlpplan.model.information import information_from_views, matrix_from_sym3
from nlpplan.problem import ProblemData, ProblemShape, ViewPathProblem
from nlpplan.solvers import SOLVERS, SolverOptions, SolveStatus, make_solver
from nlpplan.solvers.multistart import sample_initial_paths, solve_multistart

UP = np.array([0.0, 0.0, 1.0])
INTR = Intrinsics(500.0, 500.0, 320.0, 240.0, 640.0, 480.0)  # centred: mirror symmetric
NAMES = ("ipopt", "sqp", "lm", "paper-lm")
K = 4


def solver_config(**kw):
    """``SolverOptions`` of these tests (the virtual machine, Gauss-Newton) with ``kw``."""
    base = dict(name="ipopt", max_iter=300, tol=1e-8, time_limit=None, multistart=0,
                compiled=False, hessian="gauss-newton", options={})
    base.update(kw)
    return SolverOptions(**base)


def cloud(n=40, seed=1, mirror=False, alpha=1e-7):
    """The point-cloud pass-by scene of the paper's figure 2 (history at x = 6, 5, goal at
    x = -5, points at y in [3, 5]); ``mirror``: symmetric under z -> -z."""
    rng = np.random.default_rng(seed)
    if mirror:
        half = rng.uniform([-2, 3, 0.1], [2, 5, 1], (n // 2, 3))
        X = np.vstack([half, half * [1, 1, -1]])
    else:
        X = rng.uniform([-2, 3, -1], [2, 5, 1], (n, 3))
    c = X.mean(0)
    if mirror:
        c[2] = 0.0
    hist = [np.array([6.0, 0.0, 0.0]), np.array([5.0, 0.0, 0.0])]
    L0 = information_from_views(INTR, X, [rotation_numeric(h, c, UP) for h in hist], hist, 1.0)
    return ProblemData(X, L0, hist[-1], [-5.0, 0.0, 0.0], c, alpha=alpha, q=3.0)


def tight(problem, data):
    w0 = problem.straight_waypoints(data.start, data.goal)
    _, U0, D0, _ = (float(v) for v in problem.cost(w0, problem.pack(data)))
    return cons.tight_bound(K + 2, data.q, data.alpha, data.offset, U0, D0)


@pytest.fixture(scope="module")
def problem():
    return ViewPathProblem(ProblemShape(40, K, INTR, edge_inset=0.0))


@pytest.fixture(scope="module")
def solvers(problem):
    return {name: make_solver(name, problem, solver_config(name=name)) for name in NAMES}


def reference_cost(data, w):
    """C = U + alpha D of the numpy reference (tests/reference.py)."""
    P = np.vstack([data.start, np.reshape(w, (-1, 3)), data.goal])
    Ls = [ref.information(INTR.matrix(), 0.0, 0.0, INTR.width, INTR.height,
                          ref.look_at(cam, data.interest, UP), cam, data.points, data.sigma,
                          data.sharpness) for cam in P[1:]]
    U = ref.uncertainty(matrix_from_sym3(data.prior6), Ls)
    return U + data.alpha * ref.path_cost(P, data.q, data.offset)


def sums(data, w):
    W = np.reshape(w, (-1, 3))
    return np.linalg.norm(W - data.start, axis=1) + np.linalg.norm(W - data.goal, axis=1)


# ------------------------------------------------------------------------- agreement
@pytest.mark.parametrize("case", ["inactive", "active"])
def test_solvers_reach_the_same_optimum(problem, solvers, case):
    data = cloud()
    L = tight(problem, data) if case == "inactive" else 10.2  # 10.2: the bound is active
    w0 = problem.straight_waypoints(data.start, data.goal)
    results = {name: s.solve(data, w0, L) for name, s in solvers.items()}
    costs = {name: r.cost for name, r in results.items()}
    best = min(costs.values())
    for name, r in results.items():
        assert r.status.converged, (name, r.status, r.message)
        assert r.cost == pytest.approx(best, rel=1e-6), costs
        assert np.max(np.abs(r.w - results["lm"].w)) < 1e-3, name
        assert np.all(sums(data, r.w) <= L * (1 + 1e-7)), name
        assert r.history[0] == pytest.approx(float(problem.cost(w0, problem.pack(data))[0]))
        assert r.history[-1] == pytest.approx(r.cost, rel=1e-9)
        assert len(r.history) >= 2 and r.solver == name
    # The reported cost is the independent reference's.
    assert costs["lm"] == pytest.approx(reference_cost(data, results["lm"].w), rel=1e-6)
    if case == "active":
        assert np.max(sums(data, results["lm"].w)) == pytest.approx(L, rel=1e-9)
        return
    # First-order optimality checked on the reference cost by central differences.
    h = 1e-4
    w = results["lm"].w
    eye = np.eye(w.size)

    def g_ref(x):
        return np.array([(reference_cost(data, x + h * e) - reference_cost(data, x - h * e))
                         / (2 * h) for e in eye])

    assert np.max(np.abs(g_ref(w))) < 1e-3 * np.max(np.abs(g_ref(w0)))


@pytest.mark.parametrize("name", NAMES)
def test_large_alpha_gives_the_straight_line(problem, name):
    data = cloud(alpha=1e2)  # the path term dominates: equally spaced on the segment
    straight = problem.straight_waypoints(data.start, data.goal)
    w0 = straight + np.tile([0.3, 0.8, -0.4], K)
    solver = make_solver(name, problem, solver_config(name=name))
    r = solver.solve(data, w0, math.inf)
    assert r.status.converged, r.message
    assert np.max(np.abs(r.w - straight)) < 1e-4


def test_symmetric_scene_gives_a_symmetric_path(solvers, problem):
    data = cloud(mirror=True)
    L = tight(problem, data)
    w0 = problem.straight_waypoints(data.start, data.goal) + np.tile([0.0, 0.5, 0.3], K) * \
        np.repeat([1.0, -1.0, 1.0, -1.0], 3)  # off the symmetry plane, not symmetric
    costs = []
    for name, s in solvers.items():
        r = s.solve(data, w0, L)
        assert r.status.converged, (name, r.message)
        assert np.max(np.abs(r.w.reshape(-1, 3)[:, 2])) < 1e-5, name  # in the plane z = 0
        costs.append(r.cost)
    assert max(costs) == pytest.approx(min(costs), rel=1e-6)


# ------------------------------------------------------------------------- derivatives
@pytest.mark.parametrize("form", ["vector", "scalar"])
def test_lm_and_paper_lm_jacobians_match_central_differences(form):
    pr = ViewPathProblem(ProblemShape(30, K, INTR, residual_form=form, edge_inset=0.0))
    data = cloud(n=30)
    rng = np.random.default_rng(2)
    w = pr.straight_waypoints(data.start, data.goal) + rng.normal(0, 0.3, 3 * K)
    p = pr.pack(data)
    h = 1e-6
    r = np.asarray(pr.residual(w, p)).ravel()
    J = np.column_stack([(np.asarray(pr.residual(w + h * e, p)).ravel()
                          - np.asarray(pr.residual(w - h * e, p)).ravel()) / (2 * h)
                         for e in np.eye(w.size)])
    lm = make_solver("lm", pr, solver_config(name="lm"))
    C, g, H = lm._callbacks(ca.DM(p))[0](w)
    assert C == pytest.approx(r @ r, rel=1e-12)
    np.testing.assert_allclose(g, J.T @ r, rtol=1e-5, atol=1e-6 * np.abs(J.T @ r).max())
    np.testing.assert_allclose(H, J.T @ J, rtol=1e-5, atol=1e-6 * np.abs(J.T @ J).max())
    plm = make_solver("paper-lm", pr, solver_config(name="paper-lm"))
    ctx = plm._setup(data)
    r_fd, J_fd = plm._residual_jac(w, ctx, 1.5e-8)
    # the problem's last rows are the interest clearance's, exactly 0 this far from the
    # interest point: paper-lm leaves zero clearance rows out
    n = r_fd.size
    assert np.all(r[n:] == 0.0) and np.all(J[n:] == 0.0)
    np.testing.assert_allclose(r_fd, r[:n], rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(J_fd, J[:n], rtol=0, atol=1e-5 * np.abs(J).max())


def test_ellipsoid_projection_is_the_nearest_point():
    rng = np.random.default_rng(3)
    ell = Ellipsoid([5.0, 0.0, 0.0], [-5.0, 1.0, 0.0], 11.5)
    X = ell.centre + rng.normal(0, 6, (200, 3))
    P = ell.project(X)
    s = ell.sums(P)
    out = ell.sums(X) > ell.bound
    assert np.all(s <= ell.bound * (1 + 1e-12))
    np.testing.assert_allclose(s[out], ell.bound, rtol=1e-9)
    np.testing.assert_array_equal(P[~out], X[~out])
    # Optimality: x - P(x) is along the outward normal at P(x).
    idx, n, _ = ell.active(P[out], -(X[out] - P[out]))
    assert idx.size == out.sum()
    d = X[out] - P[out]
    cosang = np.einsum("ij,ij->i", d, n) / np.linalg.norm(d, axis=1) / np.linalg.norm(n, axis=1)
    np.testing.assert_allclose(cosang, 1.0, atol=1e-8)


# ------------------------------------------------------------------------- warm, anytime
@pytest.mark.parametrize("name,hessian", [(n, "gauss-newton") for n in NAMES]
                         + [("ipopt", "exact"), ("lm", "exact")])
def test_warm_start_needs_fewer_iterations(problem, solvers, name, hessian):
    data = cloud()
    L = tight(problem, data)
    w0 = problem.straight_waypoints(data.start, data.goal)
    s = solvers[name] if hessian == "gauss-newton" else make_solver(
        name, problem, solver_config(name=name, hessian=hessian))
    first = s.solve(data, w0, L)
    rng = np.random.default_rng(4)
    n_cold = n_warm = 0
    for _ in range(3):  # re-estimations move the points, alpha changes
        moved = ProblemData(data.points + rng.normal(0, 0.005, data.points.shape),
                            data.prior6, data.start, data.goal, data.interest,
                            alpha=rng.uniform(0.9, 1.1) * data.alpha, q=data.q)
        cold = s.solve(moved, w0, L)
        warm = s.solve(moved, first.w, L, warm=first)
        assert cold.status.converged and warm.status.converged
        assert warm.cost == pytest.approx(cold.cost, rel=1e-6)
        n_cold += cold.iterations
        n_warm += warm.iterations
    assert n_warm < n_cold, (n_warm, n_cold)
    again = s.solve(data, first.w, L, warm=first)  # unchanged parameters: next to nothing
    assert again.iterations <= 3 and again.cost == pytest.approx(first.cost, rel=1e-9)


@pytest.mark.parametrize("name", NAMES)
def test_max_iter_and_time_limit_stop_early_with_the_best_iterate(problem, name):
    data = cloud()
    L = tight(problem, data)
    w0 = problem.straight_waypoints(data.start, data.goal)
    c0 = float(problem.cost(w0, problem.pack(data))[0])
    r = make_solver(name, problem, solver_config(name=name, max_iter=2)).solve(data, w0, L)
    assert r.status == SolveStatus.MAX_ITER and not r.status.converged
    assert r.iterations == 2 and len(r.history) == 3
    assert math.isfinite(r.cost) and r.cost < c0
    assert np.all(sums(data, r.w) <= L * (1 + 1e-7))
    r = make_solver(name, problem, solver_config(name=name, time_limit=1e-6)).solve(data, w0, L)
    assert r.status == SolveStatus.TIME_LIMIT, r.message
    assert math.isfinite(r.cost) and r.cost <= c0 * (1 + 1e-12)


# ------------------------------------------------------------------------- multistart
def test_sampled_paths_are_seeded_and_inside_the_ellipsoid():
    s, g, L = np.array([5.0, 0, 0]), np.array([-5.0, 0, 0]), 12.0
    for mode in ("detour", "uniform"):
        a = sample_initial_paths(s, g, L, K, 20, seed=3, mode=mode)
        assert a.shape == (20, 3 * K)
        np.testing.assert_array_equal(a, sample_initial_paths(s, g, L, K, 20, seed=3, mode=mode))
        assert not np.allclose(a, sample_initial_paths(s, g, L, K, 20, seed=4, mode=mode))
        W = a.reshape(-1, 3)
        assert np.all(np.linalg.norm(W - s, axis=1) + np.linalg.norm(W - g, axis=1) <= L)
    with pytest.raises(ValueError, match="sampling must be one of"):
        sample_initial_paths(s, g, L, K, 2, mode="grid")
    with pytest.raises(ValueError, match="finite"):
        sample_initial_paths(s, g, math.inf, K, 2)


@pytest.mark.parametrize("name", ["lm", "ipopt"])
def test_multistart_is_never_worse_than_one_start(problem, solvers, name):
    data = cloud(alpha=3e-8)
    L = tight(problem, data)
    w0 = problem.straight_waypoints(data.start, data.goal)
    one = solvers[name].solve(data, w0, L)
    ms = solve_multistart(solvers[name], data, w0, L, 3, seed=0)
    assert ms.cost <= one.cost * (1 + 1e-9)
    entries = ms.multistart
    assert len(entries) == 4 and sum(e["best"] for e in entries) == 1
    assert entries[0]["cost"] == pytest.approx(one.cost, rel=1e-9)
    best = next(e for e in entries if e["best"])
    assert best["cost"] == ms.cost == min(e["cost"] for e in entries)
    assert ms.extra["multistart_best"] == best["start"]
    for e in entries:
        assert np.all(sums(data, np.array(e["initial_path"])[1:-1]) <= L * (1 + 1e-12))
        assert e["same_as"] is None or e["same_as"] < e["start"]
    json.dumps(entries)  # result.json-ready
    assert "multistart" in ms.summary()


def test_planner_plan_runs_multistart():
    from nlpplan.app import config
    from nlpplan.app.options import planner_options
    from nlpplan.planner import Planner

    cfg = config.config_from_dict({
        "name": "t", "camera": {"fx": 500, "fy": 500, "cx": 320, "cy": 240, "width": 640,
                                "height": 480},
        "scene": {"kind": "cloud"}, "path": {"history": [[6, 0, 0], [5, 0, 0]],
                                             "goal": [-5, 0, 0], "waypoints": K},
        "cost": {"alpha": 1e-7, "q": 3}, "bound": "tight",
        # the virtual machine: multistart is checked, not the compiled code (test_codegen)
        "solver": {"name": "lm", "multistart": 2, "hessian": "gauss-newton",
                   "compiled": False}})
    data0 = cloud()
    planner = Planner(planner_options(cfg), 40)
    data = planner.data(data0.points, data0.prior6, data0.start, data0.goal, data0.interest)
    r = planner.plan(data)
    assert len(r.multistart) == 3 and r.status.converged


# ------------------------------------------------------------------------- residual forms
def test_scalar_residual_makes_gauss_newton_stall_and_vector_does_not():
    data = cloud(n=30)
    found = {}
    for form in ("vector", "scalar"):
        pr = ViewPathProblem(ProblemShape(30, K, INTR, residual_form=form, edge_inset=0.0))
        L = tight(pr, data)
        gn = make_solver("lm", pr, solver_config(name="lm", max_iter=40,
                                                 options={"damping": "none"}))
        r = gn.solve(data, None, L)
        H = np.asarray(pr.gn_hessian(r.w, pr.pack(data)))
        ev = np.linalg.eigvalsh(H)
        found[form] = (r, ev[0] / ev[-1])
    assert found["vector"][0].status == SolveStatus.SUCCESS
    assert found["scalar"][0].status != SolveStatus.SUCCESS
    assert found["scalar"][0].cost > found["vector"][0].cost * (1 + 1e-6)
    # The scalar form's Gauss-Newton matrix is (nearly) singular: one rank per segment.
    assert found["scalar"][1] < 1e-3 * found["vector"][1]


# ------------------------------------------------------------------------- options, failures
def test_owned_options_are_validated_and_backend_options_pass_through(problem):
    with pytest.raises(ValueError, match=r"SolverOptions.options.damping must be one of .*madsen"):
        make_solver("lm", problem, solver_config(name="lm", options={"damping": "strong"}))
    with pytest.raises(ValueError, match="unknown option.*'tua'.*valid options"):
        make_solver("lm", problem, solver_config(name="lm", options={"tua": 1.0}))
    with pytest.raises(ValueError, match="SolverOptions.options.tau must be a number > 0"):
        make_solver("paper-lm", problem, solver_config(name="paper-lm", options={"tau": -1}))
    with pytest.raises(ValueError, match=r"SolverOptions.hessian.*paper-lm.*gauss-newton"):
        make_solver("paper-lm", problem, solver_config(name="paper-lm", hessian="lbfgs"))
    with pytest.raises(ValueError, match=r"SolverOptions.hessian.*sqp"):
        make_solver("sqp", problem, solver_config(name="sqp", hessian="exact"))
    with pytest.raises(ValueError, match="SolverOptions.name must be one of"):
        make_solver("newton", problem, solver_config())
    # trust-region (exact Hessian only) has its own tests: tests/solvers/test_trust_region.py
    assert set(SOLVERS) == {*NAMES, "trust-region"}
    for name in NAMES:  # an unset solver.hessian is the solver's default
        unset = SolverOptions(name=name, max_iter=10, compiled=False, hessian=None)
        default = "exact" if name == "ipopt" else "gauss-newton"
        assert make_solver(name, problem, unset).hessian == default
    data = cloud()
    for name, opts in (("ipopt", {"ipopt.max_iter": 1}), ("sqp", {"max_iter": 1})):
        r = make_solver(name, problem, solver_config(name=name, options=opts)).solve(data)
        assert r.status == SolveStatus.MAX_ITER and r.iterations == 1


@pytest.mark.parametrize("name", NAMES)
def test_numerical_failure_is_reported_not_raised(problem, solvers, name):
    data = cloud()
    # a NaN prior is refused up front (SceneError); a start whose squares overflow makes the
    # derivatives NaN inside the solver instead
    with pytest.raises(SceneError, match="not finite"):
        ProblemData(data.points, data.prior6 * np.nan, data.start, data.goal, data.interest,
                    alpha=data.alpha, q=data.q)
    r = solvers[name].solve(data, np.full(3 * K, 1e200), 12.0)
    assert r.status in (SolveStatus.NONFINITE, SolveStatus.FAILED, SolveStatus.INFEASIBLE)
    assert r.w.shape == (3 * K,)
