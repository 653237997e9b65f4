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
        if j >= th.shape[0]:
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
    shape = ProblemShape(len(X), K, INTR, orientation=mode, pitch=0.1,
                         pitch_limits=(-0.6, 0.6), goal_orientation=goal_mode)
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
        if sh.orientation == "yaw" and 1 <= j <= sh.n_oriented:
            # same heading; the fixed pitch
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
                              data.points, data.sigma, sharp) for R, pj in zip(Rs, P, strict=True)]
        np.testing.assert_allclose(got, ref.uncertainty(prior, Ls), rtol=1e-6)


def test_gradient_and_hessians_match_central_differences(case):
    pr, data, x = case
    p = pr.pack(data)
    h = 1e-6
    cost = lambda v: float(pr.cost(v, p)[0])  # noqa: E731
    grad = lambda v: np.asarray(pr.gradient(v, p)[1]).ravel()  # noqa: E731
    E = np.eye(x.size)
    g_fd = np.array([(cost(x + h * e) - cost(x - h * e)) / (2 * h) for e in E])
    g = grad(x)
    np.testing.assert_allclose(g, g_fd, rtol=1e-4, atol=1e-6 * np.abs(g_fd).max())
    H = np.asarray(pr.hessian(x, p))
    H_fd = np.column_stack([(grad(x + h * e) - grad(x - h * e)) / (2 * h) for e in E])
    np.testing.assert_allclose(H, H_fd, rtol=1e-4, atol=1e-5 * np.abs(H_fd).max())
    r, J = (np.asarray(v) for v in pr.residual_jac(x, p))
    J_fd = np.column_stack([(np.asarray(pr.residual(x + h * e, p)).ravel()
                             - np.asarray(pr.residual(x - h * e, p)).ravel()) / (2 * h)
                            for e in E])
    np.testing.assert_allclose(J, J_fd, rtol=1e-4, atol=1e-6 * np.abs(J_fd).max())
    np.testing.assert_allclose(np.sum(r ** 2), cost(x), rtol=1e-10)


@pytest.mark.parametrize("kwargs, word", [
    ({"orientation": "roll"}, "camera.orientation"),
    ({"orientation": "yaw", "pitch": 2.0}, "camera.pitch"),
    ({"orientation": "yaw-pitch", "pitch_limits": (0.5, -0.5)}, "camera.pitch_limits"),
    ({"orientation": "free", "goal_orientation": "up"}, "path.goal_orientation"),
])
def test_bad_orientation_settings_name_the_key(kwargs, word):
    with pytest.raises(ConfigError, match=word):
        ProblemShape(5, 2, INTR, **kwargs)
