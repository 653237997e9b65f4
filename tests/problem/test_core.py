"""Camera, information, cost and problem against independent numpy computations."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

import reference as ref
from nlpplan.model import constraints as cons
from nlpplan.model.camera import (
    DegeneratePoseError,
    Intrinsics,
    check_pose,
    project_points,
    projection_jacobians,
    rotation_numeric,
)
from nlpplan.model.information import (
    information_from_views,
    matrix_from_sym3,
    sym3_from_matrix,
    trace_inv_sym3_array,
)
from nlpplan.problem import ProblemData, ProblemShape, ViewPathProblem

UP = np.array([0.0, 0.0, 1.0])
INTR = Intrinsics(520.0, 480.0, 310.0, 250.0, 640.0, 480.0, k1=-0.05, k2=0.01)


def scene(rng, n=40):
    X = rng.uniform([-1.5, 3.0, -0.8], [1.5, 5.0, 0.8], (n, 3))
    c = X.mean(0)
    hist = [np.array([3.0, 0.0, 0.2]), np.array([2.0, 0.0, 0.0])]
    Rs = [rotation_numeric(h, c, UP) for h in hist]
    L0 = information_from_views(INTR, X, Rs, hist, 1.0)
    return X, c, hist, L0


def test_trace_closed_form_matches_inverse():
    rng = np.random.default_rng(1)
    A = rng.standard_normal((500, 3, 3))
    S = A @ A.transpose(0, 2, 1) + 1e-3 * np.eye(3)
    S *= 10.0 ** rng.uniform(-4, 4, (500, 1, 1))
    expect = np.trace(np.linalg.inv(S), axis1=1, axis2=2)
    np.testing.assert_allclose(trace_inv_sym3_array(S), expect, rtol=1e-7)
    np.testing.assert_allclose(matrix_from_sym3(sym3_from_matrix(S)), S)


def test_projection_and_jacobian_against_numpy():
    rng = np.random.default_rng(2)
    X = rng.uniform([-1, 3, -1], [1, 5, 1], (30, 3))
    p = np.array([0.3, -0.2, 0.1])
    R = rotation_numeric(p, X.mean(0), UP)
    np.testing.assert_allclose(R, ref.look_at(p, X.mean(0), UP), atol=1e-12)
    uv, depth = project_points(INTR, R, p, X)
    uv_ref, depth_ref = ref.project(INTR.matrix(), INTR.k1, INTR.k2, R, p, X)
    np.testing.assert_allclose(uv, uv_ref, rtol=1e-12)
    np.testing.assert_allclose(depth, depth_ref, rtol=1e-12)
    J = projection_jacobians(INTR, R, p, X)
    J_ref = ref.jacobian(INTR.matrix(), INTR.k1, INTR.k2, R, p, X)
    np.testing.assert_allclose(J, J_ref, rtol=1e-6, atol=1e-6)


@pytest.mark.parametrize("sharpness", [None, 0.05])
def test_information_against_numpy(sharpness):
    rng = np.random.default_rng(3)
    X, c, hist, _ = scene(rng)
    p = np.array([1.0, 1.0, 0.5])
    R = rotation_numeric(p, c, UP)
    vis = "hard" if sharpness is None else "soft"
    L = information_from_views(INTR, X, [R], [p], 1.7, visibility=vis,
                               sharpness=sharpness or 0.0)
    L_ref = ref.information(INTR.matrix(), INTR.k1, INTR.k2, INTR.width, INTR.height, R, p, X,
                            1.7, sharpness)
    np.testing.assert_allclose(matrix_from_sym3(L), L_ref, rtol=1e-6, atol=1e-9)


def test_soft_visibility_tends_to_hard():
    rng = np.random.default_rng(4)
    X = rng.uniform([-6, 2, -4], [6, 6, 4], (400, 3))  # many points outside the image
    p = np.zeros(3)
    R = rotation_numeric(p, np.array([0.0, 4.0, 0.0]), UP)
    hard = information_from_views(INTR, X, [R], [p], 1.0, visibility="hard")
    uv, _ = project_points(INTR, R, p, X)
    edge = np.minimum.reduce([uv[:, 0], INTR.width - uv[:, 0], uv[:, 1], INTR.height - uv[:, 1]])
    away = np.abs(edge) > 5.0  # away from the border the limit is reached at finite sharpness
    errs = []
    for s in (0.1, 1.0, 10.0):
        soft = information_from_views(INTR, X, [R], [p], 1.0, visibility="soft", sharpness=s)
        errs.append(np.abs(soft - hard)[away].max() / np.abs(hard).max())
    assert errs[0] > errs[1] > errs[2] and errs[2] < 1e-12


def test_information_invariant_to_roll():
    rng = np.random.default_rng(5)
    intr = Intrinsics(500.0, 500.0, 320.0, 240.0, 640.0, 480.0, k1=-0.1, k2=0.02)
    X = rng.uniform([-1, 3, -1], [1, 5, 1], (20, 3))
    p = np.array([0.2, 0.0, 0.1])
    R = rotation_numeric(p, X.mean(0), UP)
    for th in (0.3, 1.2, 2.9):
        Rz = np.array([[np.cos(th), -np.sin(th), 0], [np.sin(th), np.cos(th), 0], [0, 0, 1]])
        a = information_from_views(intr, X, [R], [p], 1.0, visibility="all")
        b = information_from_views(intr, X, [Rz @ R], [p], 1.0, visibility="all")
        np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-12)


def test_proposition_1_adding_a_camera_never_increases_uncertainty():
    rng = np.random.default_rng(6)
    X, c, hist, L0 = scene(rng)
    L = L0.copy()
    u_prev = np.mean(trace_inv_sym3_array(L))
    for _ in range(8):
        p = rng.uniform([-3, -1, -1], [3, 1, 1])
        L = L + information_from_views(INTR, X, [rotation_numeric(p, c, UP)], [p], 1.0,
                                       visibility="soft", sharpness=0.1)
        u = np.mean(trace_inv_sym3_array(L))
        assert u <= u_prev * (1 + 1e-12)
        u_prev = u


def test_degenerate_poses_are_errors():
    with pytest.raises(DegeneratePoseError, match="coincides with the interest point"):
        check_pose([1, 2, 3], [1, 2, 3], UP)
    with pytest.raises(DegeneratePoseError, match="up vector"):
        check_pose([0, 0, 0], [0, 0, 5], UP)
    check_pose([0, 0, 0], [0, 5, 0], UP)


@pytest.fixture(scope="module")
def problem_case():
    rng = np.random.default_rng(7)
    X, c, hist, L0 = scene(rng)
    K = 3
    pr = ViewPathProblem(ProblemShape(len(X), K, INTR, edge_inset=0.0))
    data = ProblemData(X, L0, hist[-1], np.array([-2.0, 0.0, 0.3]), c, alpha=3e-6, q=3.0,
                       offset=0.2, sharpness=0.08, sigma=1.3)
    w = pr.straight_waypoints(data.start, data.goal) + rng.normal(0, 0.3, 3 * K)
    return pr, data, w


def test_cost_against_numpy_reference(problem_case):
    pr, data, w = problem_case
    p = pr.pack(data)
    C, U, D, Phi = (float(v) for v in pr.cost(w, p))
    P = pr.path(w, data.start, data.goal)
    K = INTR.matrix()
    Ls = []
    for cam in P[1:]:
        R = ref.look_at(cam, data.interest, UP)
        Ls.append(ref.information(K, INTR.k1, INTR.k2, INTR.width, INTR.height, R, cam,
                                  data.points, data.sigma, data.sharpness))
    prior = matrix_from_sym3(data.prior6)
    U_ref = ref.uncertainty(prior, Ls)
    D_ref = ref.path_cost(P, data.q, data.offset)
    assert U == pytest.approx(U_ref, rel=1e-6)
    assert D == pytest.approx(D_ref, rel=1e-10)
    assert Phi == 0.0
    assert C == pytest.approx(U_ref + data.alpha * D_ref, rel=1e-6)
    # Hard-visibility report against the reference with hard weights.
    Lh = [ref.information(K, INTR.k1, INTR.k2, INTR.width, INTR.height,
                          ref.look_at(cam, data.interest, UP), cam, data.points, data.sigma, None)
          for cam in P[1:]]
    assert float(pr.evaluate_hard(w, p)[0]) == pytest.approx(ref.uncertainty(prior, Lh), rel=1e-6)


def test_equally_spaced_path_cost_is_length_to_q():
    pr = ViewPathProblem(ProblemShape(1, 4, INTR, edge_inset=0.0))
    X = np.array([[0.0, 5.0, 0.0]])
    data = ProblemData(X, np.eye(3)[None], [0, 0, 0], [3.0, 4.0, 0.0], X[0], alpha=1.0, q=2.5)
    w = pr.straight_waypoints(data.start, data.goal)
    assert float(pr.cost(w, pr.pack(data))[2]) == pytest.approx(5.0**2.5, rel=1e-12)


@pytest.mark.parametrize("form", ["vector", "scalar"])
def test_residual_squares_to_cost_and_jacobians_match_differences(problem_case, form):
    pr0, data, w = problem_case
    pr = pr0 if form == "vector" else ViewPathProblem(ProblemShape(pr0.shape.n_points, 3, INTR,
                                                                   residual_form="scalar",
                                                                   edge_inset=0.0))
    p = pr.pack(data)
    r, Jr = (np.asarray(a) for a in pr.residual_jac(w, p))
    assert np.sum(r**2) == pytest.approx(float(pr.cost(w, p)[0]), rel=1e-10)
    h = 1e-6
    res = lambda x: np.asarray(pr.residual(x, p)).ravel()  # noqa: E731
    fd = np.column_stack([(res(w + h * e) - res(w - h * e)) / (2 * h) for e in np.eye(w.size)])
    np.testing.assert_allclose(Jr, fd, rtol=1e-5, atol=1e-7 * np.abs(fd).max())
    C, g = pr.gradient(w, p)
    g_fd = np.array([(float(pr.cost(w + h * e, p)[0]) - float(pr.cost(w - h * e, p)[0])) / (2 * h)
                     for e in np.eye(w.size)])
    g = np.asarray(g).ravel()
    np.testing.assert_allclose(g, g_fd, rtol=1e-5, atol=1e-9 * np.abs(g_fd).max())
    H = np.asarray(pr.gn_hessian(w, p))
    np.testing.assert_allclose(H, 2 * Jr.T @ Jr, rtol=1e-12, atol=1e-300)
    np.testing.assert_allclose(H, H.T, rtol=0, atol=1e-12 * np.abs(H).max())


def test_residual_is_finite_at_coincident_waypoints(problem_case):
    pr, data, _ = problem_case
    p = pr.pack(data)
    w = np.tile(data.start, 3)  # every waypoint on the start: zero-length segments
    r, Jr = (np.asarray(a) for a in pr.residual_jac(w, p))
    assert np.all(np.isfinite(r)) and np.all(np.isfinite(Jr))
    # the offset d = 0.2 makes zero-length segments cost |0 - d|^q each: |r|^2 = C still
    assert np.sum(r**2) == pytest.approx(float(pr.cost(w, p)[0]), rel=1e-12)


def test_tight_bound_never_above_paper_bound():
    rng = np.random.default_rng(8)
    for _ in range(2000):
        M = int(rng.integers(3, 30))
        q = rng.uniform(1.0, 5.0)
        alpha = 10 ** rng.uniform(-9, 0)
        u_prior = 10 ** rng.uniform(-6, 0)
        u_init = u_prior * rng.uniform(0, 1)  # Proposition 1: U(P0) <= U_0
        length = 10 ** rng.uniform(-1, 2)
        d0 = length**q  # equally spaced straight initial path
        offset = rng.choice([0.0, rng.uniform(0, 1)])
        bp = rng.choice([0.0, 10 ** rng.uniform(-6, 0)])
        kw = dict(n_cameras=M, q=q, alpha=alpha, offset=offset, d_initial=d0, beta_phi_initial=bp)
        tight = cons.tight_bound(u_initial=u_init, **kw)
        assert tight <= cons.paper_bound(u_prior=u_prior, **kw) * (1 + 1e-12)
        assert cons.tight_bound(u_initial=u_init, **kw) >= length


def test_problem_rebuild_free_resolve_uses_parameters(problem_case):
    pr, data, w = problem_case
    p1 = pr.pack(data)
    data2 = ProblemData(data.points * 1.01, data.prior6, data.start, data.goal, data.interest,
                        alpha=data.alpha * 2, q=data.q, offset=data.offset,
                        sharpness=data.sharpness, sigma=data.sigma)
    p2 = pr.pack(data2)
    c1, c2 = float(pr.cost(w, p1)[0]), float(pr.cost(w, p2)[0])
    assert c1 != c2
    with pytest.raises(ValueError, match="built for"):
        pr.pack(ProblemData(data.points[:5], data.prior6[:5], data.start, data.goal,
                            data.interest, alpha=1.0))


def test_casadi_functions_have_named_io(problem_case):
    pr, _, _ = problem_case
    assert pr.cost.name_in() == ["w", "p"]
    assert pr.cost.name_out() == ["C", "U", "D", "Phi"]
    assert isinstance(pr.residual_jac, ca.Function)


def test_exact_hessian_matches_differences_of_the_gradient(problem_case):
    pr, data, w = problem_case
    p = pr.pack(data)
    H = np.asarray(pr.hessian(w, p))
    h = 1e-6
    grad = lambda x: np.asarray(pr.gradient(x, p)[1]).ravel()  # noqa: E731
    fd = np.column_stack([(grad(w + h * e) - grad(w - h * e)) / (2 * h) for e in np.eye(w.size)])
    np.testing.assert_allclose(H, fd, rtol=1e-4, atol=1e-6 * np.abs(fd).max())
    np.testing.assert_allclose(H, H.T, rtol=0, atol=1e-14 * np.abs(H).max())
