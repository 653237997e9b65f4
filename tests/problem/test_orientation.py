"""Camera orientation as a decision (``camera.orientation``): rotations, derivatives and
reported uncertainties against independent computations (numpy, central differences)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import reference as ref
from nlpplan.errors import ConfigError
from nlpplan.model.camera import Intrinsics, rotation_numeric
from nlpplan.model.information import information_from_views
from nlpplan.problem import ProblemData, ProblemShape, ViewPathProblem
from nlpplan.problem.terms.clearance import has_clearance

UP = np.array([0.0, 0.0, 1.0])
INTR = Intrinsics(520.0, 480.0, 310.0, 250.0, 640.0, 480.0, k1=-0.05, k2=0.01)
MODES = ("yaw", "yaw-pitch", "free")


def scene(rng, n=30):
    X = rng.uniform([-1.5, 3.0, -0.8], [1.5, 5.0, 0.8], (n, 3))
    c = X.mean(0)
    hist = [np.array([3.0, 0.0, 0.2]), np.array([2.0, 0.0, 0.0])]
    Rs = [rotation_numeric(h, c, UP) for h in hist]
    return X, c, hist, information_from_views(INTR, X, Rs, hist, 1.0)


def ref_heading(psi, pitch):
    """Zero-roll rotation looking along heading ``psi`` and pitch ``pitch`` (z up), written
    from the definition: the look-at rotation of a camera looking in that direction."""
    d = np.array([np.cos(pitch) * np.cos(psi), np.cos(pitch) * np.sin(psi), np.sin(pitch)])
    return ref.look_at(np.zeros(3), d, UP)


def ref_rotations(mode, x, K, start, goal, c, pitch, goal_free):
    """Future cameras' positions and rotations of ``x = [w; theta]`` in numpy."""
    P = np.vstack([x[: 3 * K].reshape(K, 3), goal])
    dof = {"yaw": 1, "yaw-pitch": 2, "free": 3}[mode]
    th = x[3 * K:].reshape(-1, dof)
    Rs = []
    for j, p in enumerate(P):
        if j >= th.shape[0] and mode in ("yaw", "yaw-pitch"):
            # the default goal camera: the look-at heading at the mode's pitch (yaw-pitch:
            # the look-at pitch clipped to the limits), zero roll
            z = ref.look_at(p, c, UP)[2]
            look = np.arcsin(z @ UP)
            Rs.append(ref_heading(np.arctan2(z[1], z[0]),
                                  pitch if mode == "yaw" else np.clip(look, -0.6, 0.6)))
        elif j >= th.shape[0]:
            Rs.append(ref.look_at(p, c, UP))
        elif mode == "yaw":
            Rs.append(ref_heading(th[j, 0], pitch))
        elif mode == "yaw-pitch":
            Rs.append(ref_heading(th[j, 0], th[j, 1]))
        else:  # R = exp([v]x)^T R_lookat
            Rs.append(Rotation.from_rotvec(th[j]).as_matrix().T @ ref.look_at(p, c, UP))
    return P, Rs


@pytest.fixture(scope="module", params=[(m, g) for m in MODES for g in ("look-at", "free")],
                ids=lambda v: f"{v[0]}-goal-{v[1]}")
def case(request):
    mode, goal_mode = request.param
    rng = np.random.default_rng(11)
    X, c, hist, L0 = scene(rng)
    K = 3
    # edge_inset: the visibility default's inset (an exact Hessian without it once passed
    # these tests at inset 0 and was 7-240 % off at the default)
    shape = ProblemShape(len(X), K, INTR, orientation=mode, pitch=0.1,
                         pitch_limits=(-0.6, 0.6), goal_orientation=goal_mode, edge_inset=0.5)
    pr = ViewPathProblem(shape)
    data = ProblemData(X, L0, hist[-1], np.array([-2.0, 0.0, 0.3]), c, alpha=3e-6, q=3.0,
                       offset=0.2, sharpness=0.08, sigma=1.3)
    w = pr.straight_waypoints(data.start, data.goal) + rng.normal(0, 0.3, 3 * K)
    x = pr.initial_variables(w, data)
    x[3 * K:] += rng.normal(0, 0.15, shape.n_theta)
    return pr, data, x


def test_sizes_and_initial_cameras_are_look_at(case):
    pr, data, x = case
    sh = pr.shape
    assert x.size == pr.n_variables == 3 * sh.n_free + sh.orientation_dof * sh.n_oriented
    x0 = pr.initial_variables(x[: 3 * sh.n_free], data)
    R = pr.rotations(x0, data)
    P = pr.path(x0, data.start, data.goal)
    assert R.shape == (sh.n_cameras, 3, 3)
    for j, p in enumerate(P):
        R_la = ref.look_at(p, data.interest, UP)
        if sh.orientation == "yaw" and j >= 1:
            # same heading; the fixed pitch (the default goal camera too)
            np.testing.assert_allclose(R[j], ref_heading(np.arctan2(*(R_la[2, 1::-1])), 0.1),
                                       atol=1e-12)
        else:
            np.testing.assert_allclose(R[j], R_la, atol=1e-12)


def test_rotations_match_reference_and_are_proper(case):
    pr, data, x = case
    sh = pr.shape
    R = pr.rotations(x, data)
    _, R_ref = ref_rotations(sh.orientation, x, sh.n_free, data.start, data.goal,
                             data.interest, sh.pitch, sh.goal_orientation == "free")
    np.testing.assert_allclose(R[1:], np.array(R_ref), atol=1e-12)
    for Rj in R:
        np.testing.assert_allclose(Rj @ Rj.T, np.eye(3), atol=1e-12)
        assert abs(np.linalg.det(Rj) - 1) < 1e-12
    if sh.orientation in ("yaw", "yaw-pitch"):
        x_c = R[1:, 0]
        np.testing.assert_allclose(x_c @ UP, 0, atol=1e-12)  # zero roll: x_c horizontal
    if sh.orientation == "yaw":
        pitch = np.arcsin(R[1:1 + sh.n_oriented, 2] @ UP)
        np.testing.assert_allclose(pitch, sh.pitch, atol=1e-12)


def test_cost_and_hard_uncertainty_match_numpy(case):
    pr, data, x = case
    sh = pr.shape
    p = pr.pack(data)
    P, Rs = ref_rotations(sh.orientation, x, sh.n_free, data.start, data.goal, data.interest,
                          sh.pitch, sh.goal_orientation == "free")
    from nlpplan.model.information import matrix_from_sym3

    prior = matrix_from_sym3(data.prior6)
    for sharp, got in ((data.sharpness, float(pr.cost(x, p)[1])),
                       (None, float(pr.evaluate_hard(x, p)[0]))):
        Ls = [ref.information(INTR.matrix(), INTR.k1, INTR.k2, INTR.width, INTR.height, R, pj,
                              data.points, data.sigma, sharp, sh.edge_inset)
              for R, pj in zip(Rs, P, strict=True)]
        np.testing.assert_allclose(got, ref.uncertainty(prior, Ls), rtol=1e-6)


def test_gradient_and_hessians_match_central_differences(case):
    pr, data, x = case
    ref.check_derivatives(pr, pr.pack(data), x)


@pytest.mark.parametrize("kwargs, word, yaml", [
    ({"orientation": "roll"}, "orientation", "camera.orientation"),
    ({"orientation": "yaw", "pitch": 2.0}, "pitch", "camera.pitch"),
    ({"orientation": "yaw-pitch", "pitch_limits": (0.5, -0.5)}, "pitch_limits",
     "camera.pitch_limits"),
    ({"orientation": "free", "goal_orientation": "up"}, "goal_orientation",
     "path.goal_orientation"),
])
def test_bad_orientation_settings_name_the_key(kwargs, word, yaml):
    # the core names its argument; the app's table names the config key
    from nlpplan.app.config.keys import yaml_error

    with pytest.raises(ConfigError, match=rf"^ProblemShape\.{word} must be") as err:
        ProblemShape(5, 2, INTR, **kwargs)
    assert err.value.key == f"ProblemShape.{word}"
    assert str(yaml_error(err.value)).startswith(f"{yaml} must be")


# ------------------------------------------------------------------ solvers and planner
def planner_case(mode, solver="lm", hessian=None, goal="look-at", pitch_limits=(-1.2, 1.2),
                 compiled=False, n=30, continuation=True):
    from nlpplan.planner import Planner, PlannerOptions
    from nlpplan.solvers import SolverOptions

    rng = np.random.default_rng(5)
    X, c, hist, L0 = scene(rng, n)
    opts = PlannerOptions(intrinsics=INTR, alpha=1e-6, waypoints=3, bound="tight",
                          continuation=continuation,
                          orientation=mode, pitch_limits=pitch_limits, goal_orientation=goal,
                          solver=SolverOptions(name=solver, hessian=hessian,
                                               compiled=compiled, max_iter=200))
    planner = Planner(opts, len(X))
    data = planner.data(X, L0, hist[-1], np.array([-2.0, 0.0, 0.3]), c)
    return planner, data


# ("lm", None) is lm with the exact Hessian on oriented cameras (Solver.default_hessian)
SOLVER_CASES = [("ipopt", None), ("lm", None), ("lm", "gauss-newton"), ("sqp", None)]


@pytest.mark.parametrize("mode", ("look-at",) + MODES)
def test_unset_hessian_is_exact_for_oriented_cameras_where_offered(mode):
    from nlpplan.solvers import SOLVERS, SolverOptions

    shape = ProblemShape(10, 2, INTR, orientation=mode, edge_inset=0.0)
    oriented = mode != "look-at"
    assert SOLVERS["lm"].default_hessian(shape) == ("exact" if oriented else "gauss-newton")
    assert SOLVERS["ipopt"].default_hessian(shape) == "exact"
    assert SOLVERS["sqp"].default_hessian(shape) == "gauss-newton"  # sqp has no exact one
    pr = ViewPathProblem(shape)
    assert SOLVERS["lm"](pr, SolverOptions(name="lm")).hessian == \
        ("exact" if oriented else "gauss-newton")


@pytest.mark.parametrize("mode", MODES)
@pytest.mark.parametrize("solver, hessian", SOLVER_CASES)
def test_solvers_plan_every_mode_and_report_the_reference_uncertainty(mode, solver, hessian):
    planner, data = planner_case(mode, solver, hessian)
    problem, _ = planner.problem_and_solver()
    sol = planner.plan(data)
    assert sol.w.size == problem.n_variables
    assert sol.status.value in ("success", "acceptable", "max_iter")  # Gauss-Newton LM: slow
    rep = planner.evaluate(sol.w, data)
    start = planner.evaluate(problem.straight_waypoints(data.start, data.goal), data)
    assert rep["cost"] < start["cost"]
    # the reported U: numpy with the reported rotations and positions
    from nlpplan.model.information import matrix_from_sym3

    R, P = np.array(rep["rotations"]), np.array(rep["path"])
    Ls = [ref.information(INTR.matrix(), INTR.k1, INTR.k2, INTR.width, INTR.height, R[j],
                          P[j], data.points, data.sigma, None) for j in range(1, len(P))]
    U = ref.uncertainty(matrix_from_sym3(data.prior6), Ls)
    np.testing.assert_allclose(rep["uncertainty"], U, rtol=1e-6)
    np.testing.assert_allclose(sol.rotations, R, atol=1e-12)
    # the ellipsoid bound holds on the positions (Theorem 1 with theta free)
    L = planner.bounds(data)["L"]
    sums = (np.linalg.norm(P[1:-1] - data.start, axis=1)
            + np.linalg.norm(P[1:-1] - data.goal, axis=1))
    assert np.all(sums <= L * (1 + 1e-7))


@pytest.mark.parametrize("solver, hessian", SOLVER_CASES)
def test_yaw_pitch_keeps_its_limits(solver, hessian):
    limits = (-0.05, 0.02)  # tighter than the look-at pitches (points above and below)
    planner, data = planner_case("yaw-pitch", solver, hessian, pitch_limits=limits)
    sol = planner.plan(data)
    R = np.array(planner.evaluate(sol.w, data)["rotations"])[1:-1]
    pitch = np.arcsin(R[:, 2] @ UP)
    assert np.all(pitch >= limits[0] - 1e-9) and np.all(pitch <= limits[1] + 1e-9)
    np.testing.assert_allclose(R[:, 0] @ UP, 0, atol=1e-12)  # zero roll


@pytest.mark.parametrize("solver, hessian", SOLVER_CASES)
def test_free_is_never_worse_than_look_at_from_the_same_start(solver, hessian):
    # one smooth problem each (no sharpness continuation: its stages are other problems)
    la, data = planner_case("look-at", solver, hessian, goal="look-at", continuation=False)
    free, _ = planner_case("free", solver, hessian, goal="free", continuation=False)
    w = la.plan(data).w
    C_la = la.evaluate(w, data)["cost"]
    # from the look-at optimum (theta = 0 there is exactly the look-at cameras) ...
    assert free.evaluate(w, data)["cost"] == pytest.approx(C_la, rel=1e-12)
    C_free = free.evaluate(free.plan(data, w).w, data)["cost"]
    assert C_free <= C_la * (1 + 1e-9)
    # ... and from the straight path
    C_la0 = la.evaluate(la.plan(data).w, data)["cost"]
    assert free.evaluate(free.plan(data).w, data)["cost"] <= C_la0 * 1.05


@pytest.mark.parametrize("mode", MODES)
@pytest.mark.parametrize("goal", ["look-at", "free"])
def test_paper_lm_differences_over_all_variables(mode, goal):
    """paper-lm's numpy bookkeeping against the problem's exact residual and Jacobian; its
    plan improves on the straight path."""
    planner, data = planner_case(mode, "paper-lm", goal=goal)
    problem, solver = planner.problem_and_solver()
    data = planner.planning_data(data)
    rng = np.random.default_rng(4)
    x = problem.initial_variables(problem.straight_waypoints(data.start, data.goal), data)
    x = x + rng.normal(0, 0.1, x.size)
    ctx = solver._setup(data)
    r, J = solver._oriented_residual_jac(x, ctx, 1e-7)
    r_ex, J_ex = (np.asarray(v) for v in problem.residual_jac(x, problem.pack(data)))
    if has_clearance(problem.shape):  # its K rows (before the turning rows) are zero
        K = problem.shape.n_free      # here: paper-lm leaves them out where they are
        n = r_ex.size - problem.shape.turning * 9 * (problem.shape.n_cameras - 1)
        rows = np.r_[0:n - K, n:r_ex.size]
        assert not np.any(r_ex[n - K:n]) and not np.any(J_ex[n - K:n])
        r_ex, J_ex = r_ex[rows], J_ex[rows]
    np.testing.assert_allclose(r, r_ex.ravel(), rtol=1e-9, atol=1e-15)
    np.testing.assert_allclose(solver._residual(x, ctx), r_ex.ravel(), rtol=1e-9, atol=1e-15)
    np.testing.assert_allclose(J, J_ex, rtol=1e-3, atol=1e-5 * np.abs(J_ex).max())
    C = planner.evaluate(planner.plan(data).w, data)["cost"]
    C0 = planner.evaluate(problem.straight_waypoints(data.start, data.goal), data)["cost"]
    assert C < 0.8 * C0  # (Gauss-Newton with differences: slow, may stop at max_iter)


def test_paper_lm_refuses_max_turn():
    # (the turning cost itself it has: tests/planner/test_orientation_endpoints.py)
    from nlpplan.errors import SolverError
    from nlpplan.planner import Planner, PlannerOptions
    from nlpplan.solvers import SolverOptions

    planner = Planner(PlannerOptions(intrinsics=INTR, orientation="yaw", gamma=1e-3,
                                     max_turn=0.5, solver=SolverOptions(name="paper-lm")), 10)
    with pytest.raises(SolverError, match="ProblemShape.max_turn"):
        planner.problem_and_solver()


def test_warm_start_with_theta_and_positions_only():
    # sol.cost is the smooth cost of the last continuation stage: compare at one sharpness
    planner, data = planner_case("yaw", "lm", continuation=False)
    problem, _ = planner.problem_and_solver()
    sol = planner.plan(data)
    again = planner.plan(data, sol.w)  # the full variables
    assert again.cost <= sol.cost * (1 + 1e-12)
    with pytest.raises(Exception, match="orientation variables"):
        planner.plan(data, np.zeros(problem.n_variables + 1))


def test_run_folder_recomputes_u_with_the_rotations(tmp_path):
    import json
    from pathlib import Path

    import nlpplan

    root = Path(__file__).resolve().parents[2]
    cfg = nlpplan.load_config(root / "configs/pointcloud.yaml", [
        "scene.n_points=40", "path.waypoints=3", "receding.enabled=false",
        "camera.orientation=yaw-pitch", "path.goal_orientation=free",
        "output.figures=false", "solver.compiled=false"])
    nlpplan.run(cfg, tmp_path / "run")
    result = json.loads((tmp_path / "run" / "result.json").read_text())
    z = np.load(tmp_path / "run" / "scene.npz")
    fx, fy, cx, cy, width, height, k1, k2 = z["intrinsics"]
    K = np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1]])
    for plan in ("optimized", "straight"):
        R, P = z[f"rotations_{plan}"], z[f"path_{plan}"]
        np.testing.assert_allclose(R, np.array(result[plan]["rotations"]), rtol=0, atol=0)
        Ls = [ref.information(K, k1, k2, width, height, R[j], P[j], z["points"],
                              float(z["sigma"]), None) for j in range(1, len(P))]
        np.testing.assert_allclose(result[plan]["uncertainty"],
                                   ref.uncertainty(z["prior"], Ls), rtol=1e-6)
    # the straight path's cameras look at the interest point; its start camera is the
    # scene's start camera (the last history camera, looking at the scene's interest point)
    for p, R in zip(z["path_straight"][1:], z["rotations_straight"][1:], strict=True):
        np.testing.assert_allclose(R, ref.look_at(p, z["interest"], UP), atol=1e-12)
    scene = nlpplan.build_scene(cfg)
    for plan in ("optimized", "straight"):
        np.testing.assert_allclose(z[f"rotations_{plan}"][0], scene.history_rotations[-1],
                                   rtol=0, atol=1e-15)


def test_random_headings_turn_the_cameras_about_up():
    from nlpplan.solvers.multistart import random_headings

    for mode in MODES:
        planner, data = planner_case(mode, goal="free")
        problem, _ = planner.problem_and_solver()
        x0 = problem.initial_variables(problem.straight_waypoints(data.start, data.goal), data)
        rng = np.random.default_rng(3)
        x = random_headings(problem, data, x0, rng)
        a = np.random.default_rng(3).uniform(-np.pi, np.pi, problem.shape.n_oriented)
        R0, R = problem.rotations(x0, data)[1:], problem.rotations(x, data)[1:]
        for j in range(problem.shape.n_oriented):
            if mode != "free":  # the heading a_j itself, the pitch kept
                psi0 = np.arctan2(R0[j, 2, 1], R0[j, 2, 0])
                a[j] -= psi0
            turn = Rotation.from_rotvec(a[j] * UP).as_matrix()  # world up, by a_j
            # the camera's axes (rows of R, in the world) turned by a_j about up
            np.testing.assert_allclose(R[j], R0[j] @ turn.T, atol=1e-12)


def test_multistart_over_headings_escapes_the_look_along_the_path_saddle():
    import dataclasses
    from pathlib import Path

    import nlpplan
    from nlpplan.app.scene import build_scene

    root = Path(__file__).resolve().parents[2]
    costs = {}
    for k in (0, 6):
        cfg = nlpplan.load_config(root / "configs/two_sides.yaml", [
            "camera.orientation=yaw", f"solver.multistart={k}", "solver.compiled=false"])
        scene = build_scene(cfg)
        opts = nlpplan.planner_options(cfg)
        # from the straight start (the saddle), not the staged one (tests/planner/test_staged.py)
        opts = dataclasses.replace(opts, orientation=dataclasses.replace(opts.orientation,
                                                                         staged=False))
        planner = nlpplan.Planner(opts, scene.n_points)
        data = planner.data(scene.points, scene.prior, scene.history[-1], cfg.path.goal,
                            scene.points.mean(axis=0))
        costs[k] = planner.evaluate(planner.plan(data).w, data)["cost"]
    assert costs[6] < 0.5 * costs[0]


# ------------------------------------------------------------------ turning cost
@pytest.fixture(scope="module", params=["look-at", "yaw", "free"])
def turning_case(request):
    rng = np.random.default_rng(13)
    X, c, hist, L0 = scene(rng)
    K = 3
    shape = ProblemShape(len(X), K, INTR, orientation=request.param, turning=True,
                         max_turn=0.4, goal_orientation="free", edge_inset=0.0)
    pr = ViewPathProblem(shape)
    data = ProblemData(X, L0, hist[-1], np.array([-2.0, 0.0, 0.3]), c, alpha=3e-6, q=3.0,
                       sharpness=0.08, gamma=2e-3)
    w = pr.straight_waypoints(data.start, data.goal) + rng.normal(0, 0.3, 3 * K)
    x = pr.initial_variables(w, data)
    x[3 * K:] += rng.normal(0, 0.2, shape.n_theta)
    return pr, data, x


def ref_turning(Rs):
    """(M-1) sum 4 sin^2(theta/2) with theta the angle of R_{j+1} R_j^T (scipy)."""
    th = [Rotation.from_matrix(Rs[j + 1] @ Rs[j].T).magnitude() for j in range(len(Rs) - 1)]
    return (len(Rs) - 1) * np.sum(4 * np.sin(np.array(th) / 2) ** 2), np.array(th)


def test_turning_cost_matches_reference(turning_case):
    pr, data, x = turning_case
    p = pr.pack(data)
    T, th = ref_turning(pr.rotations(x, data))
    C, U, D, Phi = (float(v) for v in pr.cost(x, p))
    np.testing.assert_allclose(C, U + data.alpha * D + data.beta * Phi + data.gamma * T,
                               rtol=1e-12)
    e = np.asarray(pr.constraints(x, p)[0]).ravel()
    np.testing.assert_allclose(e[-len(th):], 4 * np.sin(th / 2) ** 2, rtol=1e-10, atol=1e-14)
    ub = pr.constraint_upper(10.0)[-len(th):]
    np.testing.assert_allclose(ub, 4 * np.sin(0.2) ** 2)


def test_turning_derivatives_match_central_differences(turning_case):
    pr, data, x = turning_case
    p = pr.pack(data)
    h = 1e-6
    E = np.eye(x.size)
    cost = lambda v: float(pr.cost(v, p)[0])  # noqa: E731
    grad = lambda v: np.asarray(pr.gradient(v, p)[1]).ravel()  # noqa: E731
    g_fd = np.array([(cost(x + h * e) - cost(x - h * e)) / (2 * h) for e in E])
    np.testing.assert_allclose(grad(x), g_fd, rtol=1e-4, atol=1e-6 * np.abs(g_fd).max())
    H_fd = np.column_stack([(grad(x + h * e) - grad(x - h * e)) / (2 * h) for e in E])
    H = np.asarray(pr.hessian(x, p))
    np.testing.assert_allclose(H, H_fd, rtol=1e-4, atol=1e-5 * np.abs(H_fd).max())
    r = np.asarray(pr.residual(x, p)).ravel()
    np.testing.assert_allclose(np.sum(r ** 2), cost(x), rtol=1e-10)
    cons = lambda v: np.asarray(pr.constraints(v, p)[0]).ravel()  # noqa: E731
    Je = np.asarray(pr.constraints(x, p)[1])
    Je_fd = np.column_stack([(cons(x + h * e) - cons(x - h * e)) / (2 * h) for e in E])
    np.testing.assert_allclose(Je, Je_fd, rtol=1e-5, atol=1e-7)
    lam = np.random.default_rng(2).uniform(0.5, 2.0, pr.n_constraints)
    lg = lambda v: Je_at(v).T @ lam  # noqa: E731
    Je_at = lambda v: np.asarray(pr.constraints(v, p)[1])  # noqa: E731
    Hg_fd = np.column_stack([(lg(x + h * e) - lg(x - h * e)) / (2 * h) for e in E])
    Hg = np.asarray(pr.constraint_hessian(x, p, lam))
    np.testing.assert_allclose(Hg, Hg_fd, rtol=1e-4, atol=1e-5 * np.abs(Hg_fd).max())


@pytest.mark.parametrize("solver", ["ipopt", "sqp"])
def test_max_turn_holds_in_the_plan(solver):
    from nlpplan.planner import Planner, PlannerOptions, turn_angles
    from nlpplan.solvers import SolverOptions

    rng = np.random.default_rng(5)
    X, c, hist, L0 = scene(rng)
    opts = PlannerOptions(intrinsics=INTR, alpha=1e-6, waypoints=3, orientation="free",
                          goal_orientation="free", gamma=1e-5, max_turn=0.15,
                          solver=SolverOptions(name=solver, hessian="gauss-newton",
                                               compiled=False))
    planner = Planner(opts, len(X))
    data = planner.data(X, L0, hist[-1], np.array([-2.0, 0.0, 0.3]), c)
    rep = planner.evaluate(planner.plan(data).w, data)
    _, th = ref_turning(np.array(rep["rotations"]))
    assert np.all(th <= 0.15 + 1e-6)
    np.testing.assert_allclose(turn_angles(np.array(rep["rotations"])), th, atol=1e-7)
    T, _ = ref_turning(np.array(rep["rotations"]))
    np.testing.assert_allclose(rep["turning_cost"], T, rtol=1e-9)
    with pytest.raises(Exception, match="max_turn"):
        Planner(PlannerOptions(intrinsics=INTR, orientation="yaw", max_turn=0.3,
                               solver=SolverOptions(name="lm")), len(X)).problem_and_solver()


def test_session_flies_the_planned_rotations_and_warm_starts_theta(monkeypatch):
    from pathlib import Path

    from nlpplan.app.config import load_config
    from nlpplan.app.options import planner_options, session_from_config
    from nlpplan.app.scene import build_scene
    from nlpplan.loop.session import fly_simulated
    from nlpplan.loop.sources import SimulatedImages

    root = Path(__file__).resolve().parents[2]
    cfg = load_config(root / "configs/pointcloud.yaml", [
        "scene.n_points=30", "path.waypoints=3", "output.figures=false",
        "solver.compiled=false", "camera.orientation=yaw-pitch"])
    scene = build_scene(cfg)
    po = planner_options(cfg)
    source = SimulatedImages(scene.points_true, po.intrinsics, po.sigma, 0)
    s = session_from_config(cfg)
    seen = []
    from nlpplan.loop import session as session_mod

    orig = session_mod.next_start

    def spy(planner, previous, current, target, K):
        out = orig(planner, previous, current, target, K)
        seen.append((K, out.size - 3 * K, previous))
        return out

    monkeypatch.setattr(session_mod, "next_start", spy)
    plans = fly_simulated(s, source, scene.history_rotations, scene.history, trial=1)
    assert [p.n_free for p in plans] == [3, 2, 1, 0]
    for p in plans[:-1]:  # the planned rotations: zero roll, the plan's theta
        assert p.theta is not None and p.theta.size == 2 * p.n_free
        R = p.rotations[1:1 + p.n_free]
        np.testing.assert_allclose(R[:, 0] @ np.array(cfg.camera.up), 0, atol=1e-12)
        np.testing.assert_allclose(np.arcsin(R[:, 2] @ np.array(cfg.camera.up)),
                                   p.theta[1::2], atol=1e-9)
    for K, extra, prev in seen[1:]:  # after the first: the previous theta, first dropped
        assert extra == 2 * K and prev.n_free == K + 1
