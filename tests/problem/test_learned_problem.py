"""The learned visibility model inside the problem: expected information against a numpy
reference, the field-of-view problem reproduced bitwise when every detection probability is
exactly 1, and derivatives against central differences in every orientation mode."""

import numpy as np
import pytest

from nlpplan.model.camera import Intrinsics, pose_function
from nlpplan.model.information import matrix_from_sym3
from nlpplan.model.visibility_model import expected_information
from nlpplan.problem.base import ProblemData, ProblemShape
from nlpplan.problem.viewpath import ViewPathProblem

INTR = Intrinsics(fx=300.0, fy=300.0, cx=160.0, cy=120.0, width=320, height=240)
N, K = 24, 3


def _scene(seed=0):
    rng = np.random.default_rng(seed)
    X = rng.normal(scale=1.5, size=(N, 3)) + [0.0, 6.0, 0.0]
    d = rng.normal(size=(N, 3)) + [0.0, -2.0, 0.0]
    params = np.column_stack([d / np.linalg.norm(d, axis=1)[:, None],
                              rng.uniform(-1, 2, N), rng.uniform(0.5, 3, N),
                              np.log(rng.uniform(4, 8, N)), rng.uniform(0.1, 1, N)])
    return X, params


def _data(X, params, globals_=(0.4, 1.5), **kw):
    return ProblemData(points=X, prior=np.tile(np.eye(3) * 0.05, (len(X), 1, 1)),
                       start=[-4.0, 0.0, 0.5], goal=[4.0, 0.0, 0.0], interest=[0.0, 6.0, 0.0],
                       alpha=1e-3, sharpness=0.2, visibility_params=params,
                       visibility_globals=globals_, **kw)


def _w(seed=1):
    rng = np.random.default_rng(seed)
    base = np.linspace([-4, 0, 0.5], [4, 0, 0], K + 2)[1:-1]
    return (base + rng.normal(scale=0.3, size=base.shape)).ravel()


def test_hard_uncertainty_is_the_expected_information_of_a_numpy_reference():
    X, params = _scene()
    data = _data(X, params)
    pr = ViewPathProblem(ProblemShape(N, K, INTR, visibility_model="learned"))
    w = _w()
    U, traces = (np.asarray(v).ravel() for v in pr.evaluate_hard(w, pr.pack(data))[:2])
    # the future cameras: the K waypoints and the goal, looking at the interest point
    centres = list(w.reshape(K, 3)) + [data.goal]
    pose = pose_function((0.0, 0.0, 1.0))
    rotations = [np.asarray(pose(c, data.interest)).reshape(3, 3, order="F") for c in centres]
    L = data.prior6 + expected_information(INTR, X, rotations, centres, data.sigma, params,
                                           *data.visibility_globals)
    ref = np.array([np.trace(np.linalg.inv(matrix_from_sym3(a))) for a in L])
    np.testing.assert_allclose(traces, ref, rtol=1e-10)
    assert U == pytest.approx(ref.mean(), rel=1e-12)
    # and the learned model sees less than the field-of-view test: larger traces
    fov = ViewPathProblem(ProblemShape(N, K, INTR))
    t_fov = np.asarray(fov.evaluate_hard(w, fov.pack(data))[1]).ravel()
    assert np.all(traces >= t_fov - 1e-12) and np.any(traces > t_fov * 1.01)


@pytest.mark.parametrize("orientation", ["look-at", "yaw"])
def test_certain_detection_reproduces_the_field_of_view_problem_bitwise(orientation):
    # intercept 50 and no other term: p = logistic(50) is exactly 1.0 in float64
    X, params = _scene()
    params[:, 3:] = [50.0, 0.0, 0.0, 0.0]
    data = _data(X, params, (0.0, 0.0))
    fov = ViewPathProblem(ProblemShape(N, K, INTR, orientation=orientation))
    lrn = ViewPathProblem(ProblemShape(N, K, INTR, orientation=orientation,
                                       visibility_model="learned"))
    x = fov.initial_variables(_w(), data)
    for name in ("cost", "gradient", "hessian", "evaluate_hard", "residual"):
        a = fov.function(name)(x, fov.pack(data))
        b = lrn.function(name)(x, lrn.pack(data))
        a, b = (a, b) if isinstance(a, (list, tuple)) else ([a], [b])
        for u, v in zip(a, b, strict=True):
            np.testing.assert_array_equal(np.asarray(u), np.asarray(v), err_msg=name)


@pytest.mark.parametrize("orientation", ["look-at", "yaw", "yaw-pitch", "free"])
def test_learned_derivatives_match_central_differences(orientation):
    X, params = _scene(2)
    data = _data(X, params)
    pr = ViewPathProblem(ProblemShape(N, K, INTR, orientation=orientation,
                                      visibility_model="learned"))
    p = pr.pack(data)
    x = pr.initial_variables(_w(3), data) + 0.05 * np.random.default_rng(4).normal(
        size=pr.n_variables)

    def cost(v):
        return float(pr.cost(v, p)[0])

    def grad(v):
        return np.asarray(pr.gradient(v, p)[1]).ravel()

    g = grad(x)
    H = np.asarray(pr.hessian(x, p))
    h = 1e-6
    E = np.eye(x.size)
    fd_g = np.array([(cost(x + h * e) - cost(x - h * e)) / (2 * h) for e in E])
    fd_H = np.column_stack([(grad(x + h * e) - grad(x - h * e)) / (2 * h) for e in E])
    scale = np.abs(g).max()
    np.testing.assert_allclose(g, fd_g, atol=1e-6 * scale)
    np.testing.assert_allclose(H, fd_H, atol=1e-5 * np.abs(H).max())
    # the residual's squared norm is the cost; its Jacobian the residual's differences
    r = np.asarray(pr.residual(x, p)).ravel()
    assert float(r @ r) == pytest.approx(cost(x), rel=1e-10)
    Jr = np.asarray(pr.residual_jac(x, p)[1] if isinstance(pr.residual_jac(x, p), (list, tuple))
                    else pr.residual_jac(x, p))
    fd_J = np.column_stack([(np.asarray(pr.residual(x + h * e, p)).ravel()
                             - np.asarray(pr.residual(x - h * e, p)).ravel()) / (2 * h)
                            for e in E])
    np.testing.assert_allclose(Jr, fd_J, atol=1e-6 * np.abs(Jr).max())


def test_learned_problem_needs_the_parameters():
    X, _ = _scene()
    pr = ViewPathProblem(ProblemShape(N, K, INTR, visibility_model="learned"))
    data = ProblemData(points=X, prior=np.tile(np.eye(3), (N, 1, 1)), start=[-4, 0, 0],
                       goal=[4, 0, 0], interest=[0, 6, 0], alpha=1e-3)
    with pytest.raises(Exception, match="visibility parameters"):
        pr.pack(data)
    with pytest.raises(Exception, match="visibility_model must be one of"):
        ProblemShape(N, K, INTR, visibility_model="seen")
    bad = np.zeros((N, 7))
    with pytest.raises(Exception, match="unit vector"):
        _data(X, bad)


def _estimated(params, globals_=(0.4, 1.5), seed=0):
    from nlpplan.problem.marginal import MarginalProblemData

    X, _ = _scene(seed)
    return MarginalProblemData(points=X, prior=np.tile(np.eye(3) * 0.05, (N, 1, 1)),
                               start=[-4.0, 0.0, 0.5], goal=[4.0, 0.0, 0.0],
                               interest=[0.0, 6.0, 0.0], alpha=1e-3, sharpness=0.2,
                               visibility_params=params, visibility_globals=globals_,
                               rotation_sigma=0.02, position_sigma=0.2)


def test_estimated_poses_hard_uncertainty_against_the_dense_joint_inverse():
    import reference_marginal as refm
    from nlpplan.model.visibility_model import hard_probabilities

    _, params = _scene()
    data = _estimated(params)
    pr = ViewPathProblem(ProblemShape(N, K, INTR, visibility_model="learned"), "estimated")
    w = _w()
    U, traces = (np.asarray(v).ravel() for v in pr.evaluate_hard(w, pr.pack(data))[:2])
    centres = list(w.reshape(K, 3)) + [data.goal]
    pose = pose_function((0.0, 0.0, 1.0))
    rotations = [np.asarray(pose(c, data.interest)).reshape(3, 3, order="F") for c in centres]
    weights = np.array([hard_probabilities(INTR, data.points, c, R, params,
                                           *data.visibility_globals)
                        for R, c in zip(rotations, centres, strict=True)])
    assert 0.05 < weights.mean() < 0.8
    L0 = np.tile(np.eye(3) * 0.05, (N, 1, 1))
    H = refm.joint_information(INTR.matrix(), INTR.k1, INTR.k2, data.points, L0, rotations,
                               centres, weights, data.sigma, data.rotation_sigma,
                               data.position_sigma)
    ref = np.trace(refm.point_marginals(H, N), axis1=1, axis2=2)
    np.testing.assert_allclose(traces, ref, rtol=1e-9)
    assert U == pytest.approx(ref.mean(), rel=1e-9)


def test_estimated_poses_certain_detection_is_the_field_of_view_problem_bitwise():
    _, params = _scene()
    params[:, 3:] = [50.0, 0.0, 0.0, 0.0]
    data = _estimated(params, (0.0, 0.0))
    fov = ViewPathProblem(ProblemShape(N, K, INTR), "estimated")
    lrn = ViewPathProblem(ProblemShape(N, K, INTR, visibility_model="learned"), "estimated")
    x = _w()
    for name in ("cost", "gradient", "evaluate_hard", "residual"):
        a = fov.function(name)(x, fov.pack(data))
        b = lrn.function(name)(x, lrn.pack(data))
        a, b = (a, b) if isinstance(a, (list, tuple)) else ([a], [b])
        for u, v in zip(a, b, strict=True):
            np.testing.assert_array_equal(np.asarray(u), np.asarray(v), err_msg=name)


@pytest.mark.parametrize("orientation", ["look-at", "yaw"])
def test_estimated_poses_learned_gradient_matches_central_differences(orientation):
    _, params = _scene(2)
    data = _estimated(params, seed=2)
    pr = ViewPathProblem(ProblemShape(N, K, INTR, orientation=orientation,
                                      visibility_model="learned"), "estimated")
    p = pr.pack(data)
    x = pr.initial_variables(_w(3), data)

    def cost(v):
        return float(pr.cost(v, p)[0])

    g = np.asarray(pr.gradient(x, p)[1]).ravel()
    h = 1e-6
    fd = np.array([(cost(x + h * e) - cost(x - h * e)) / (2 * h) for e in np.eye(x.size)])
    np.testing.assert_allclose(g, fd, atol=1e-6 * np.abs(g).max())
