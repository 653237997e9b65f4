"""Estimated poses with a rig: one pose (and one pose prior) per body, every camera's pose
and observation Jacobian composed from the body's through its fixed extrinsics. Against
gtsam's marginals (projection factors with ``body_P_sensor``), a dense numpy inverse of the
joint information whose body-pose Jacobians are central differences of the composed
projection, and central differences of the problem's derivatives."""

from __future__ import annotations

import numpy as np
import pytest
from test_rig import INTR, RIG, UP

import reference as ref
import reference_marginal as refm
from nlpplan.model.camera import rotation_numeric
from nlpplan.model.information import information_from_views, matrix_from_sym3
from nlpplan.model.marginal import marginal_uncertainty
from nlpplan.model.rig import RigCamera
from nlpplan.planner import Planner, PlannerOptions
from nlpplan.problem import ProblemShape
from nlpplan.problem.marginal import MarginalProblemData, MarginalViewPathProblem

SIGMAS = (0.03, 0.15)  # rotation [rad], position [scene units] prior of each body pose
MODES = ("look-at", "yaw", "yaw-pitch", "free")


def scene(rng, n):
    X = rng.uniform([-1.5, 3.0, -0.8], [1.5, 5.0, 0.8], (n, 3))
    c = X.mean(0)
    hist = [np.array([3.0, 0.0, 0.2]), np.array([2.0, 0.0, 0.0])]
    Rs = [rotation_numeric(h, c, UP) for h in hist]
    # a small isotropic floor: every point's prior is invertible (gtsam needs it)
    L0 = information_from_views(INTR, X, Rs, hist, 1.0) + 1e-2 * np.array([1, 0, 0, 1, 0, 1.0])
    return X, c, hist, L0


def make(mode, rig=RIG, n=16, K=3, seed=11, goal="look-at"):
    rng = np.random.default_rng(seed)
    X, c, hist, L0 = scene(rng, n)
    shape = ProblemShape(n, K, INTR, orientation=mode, goal_orientation=goal, rig=rig,
                         edge_inset=0.0)
    pr = MarginalViewPathProblem(shape)
    data = MarginalProblemData(X, L0, hist[-1], np.array([-2.0, 0.0, 0.3]), c, alpha=3e-6,
                               q=3.0, offset=0.2, sharpness=0.08, sigma=1.3,
                               rotation_sigma=SIGMAS[0], position_sigma=SIGMAS[1])
    w = pr.straight_waypoints(data.start, data.goal) + rng.normal(0, 0.3, 3 * K)
    x = pr.initial_variables(w, data)
    x[3 * K:] += rng.normal(0, 0.15, shape.n_theta)
    return pr, data, x


def camera_of(cam, R_body, p):
    """World-to-camera rotation and centre of ``cam``, composed here."""
    Q = np.array(cam.rotation).reshape(3, 3)
    return Q @ R_body, p + R_body.T @ np.array(cam.position)


def hard_weights(cam, R, c, X):
    i = cam.intrinsics
    return refm.weights_hard(i.matrix(), i.k1, i.k2, i.width, i.height, R, c, X)


def gtsam_covariances(rig, X, L0, bodies, sigma):
    """The points' marginal covariances (N, 3, 3) from gtsam: one Pose3 per body with its
    prior, one projection factor per point seen (hard test) by each camera, the camera
    placed on the body by ``body_P_sensor``."""
    gtsam = pytest.importorskip("gtsam")
    graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
    pose_noise = gtsam.noiseModel.Diagonal.Sigmas(np.array([SIGMAS[0]] * 3 + [SIGMAS[1]] * 3))
    for i in range(len(X)):
        values.insert(gtsam.symbol("l", i), gtsam.Point3(*X[i]))
        graph.add(gtsam.PriorFactorPoint3(gtsam.symbol("l", i), gtsam.Point3(*X[i]),
                                          gtsam.noiseModel.Gaussian.Information(L0[i])))
    for j, (R_body, p) in enumerate(bodies):
        key = gtsam.symbol("x", j)
        body = gtsam.Pose3(gtsam.Rot3(R_body.T), gtsam.Point3(*p))  # body-to-world
        values.insert(key, body)
        graph.add(gtsam.PriorFactorPose3(key, body, pose_noise))
        for cam in rig:
            i_ = cam.intrinsics
            cal = gtsam.Cal3DS2(i_.fx, i_.fy, 0.0, i_.cx, i_.cy, i_.k1, i_.k2, 0.0, 0.0)
            sensor = gtsam.Pose3(gtsam.Rot3(np.array(cam.rotation).reshape(3, 3).T),
                                 gtsam.Point3(*cam.position))  # camera-to-body
            noise = gtsam.noiseModel.Isotropic.Sigma(2, sigma * cam.sigma / rig[0].sigma)
            R, c = camera_of(cam, R_body, p)
            camera = gtsam.PinholeCameraCal3DS2(gtsam.Pose3(gtsam.Rot3(R.T), gtsam.Point3(*c)),
                                                cal)
            for i in np.flatnonzero(hard_weights(cam, R, c, X)):
                uv = camera.project(gtsam.Point3(*X[i]))  # exact: zero residual
                graph.add(gtsam.GenericProjectionFactorCal3DS2(
                    uv, noise, key, gtsam.symbol("l", i), cal, sensor))
    marginals = gtsam.Marginals(graph, values)
    return np.array([marginals.marginalCovariance(gtsam.symbol("l", i))
                     for i in range(len(X))])


def dense_covariances(rig, X, L0, bodies, sigma, h=1e-6):
    """The points' blocks of the dense inverse of the joint information of points and body
    poses; each camera's Jacobian in the body pose ``(R_body exp([omega]x), p + dp)`` by
    central differences of its projection at the composed pose."""
    N, F = len(X), len(bodies)
    n = 3 * N + 6 * F
    H = np.zeros((n, n))
    for i in range(N):
        H[3 * i:3 * i + 3, 3 * i:3 * i + 3] += L0[i]
    prior = np.diag([SIGMAS[0] ** -2] * 3 + [SIGMAS[1] ** -2] * 3)
    for j, (R_body, p) in enumerate(bodies):
        k = 3 * N + 6 * j
        H[k:k + 6, k:k + 6] += prior
        for cam in rig:
            i_ = cam.intrinsics
            Km = i_.matrix()

            def uv(delta, cam=cam, R_body=R_body, p=p, Km=Km, i_=i_):
                R, c = camera_of(cam, R_body @ refm.rodrigues(delta[:3]), p + delta[3:])
                return refm.project(Km, i_.k1, i_.k2, R, c, X)[0]

            E = np.eye(6) * h
            Jp = np.stack([(uv(e) - uv(-e)) / (2 * h) for e in E], axis=-1)  # N x 2 x 6
            R, c = camera_of(cam, R_body, p)
            Jx, _ = refm.jacobians(Km, i_.k1, i_.k2, R, c, X)
            w = hard_weights(cam, R, c, X)
            s2 = (sigma * cam.sigma / rig[0].sigma) ** 2
            for i in range(N):
                J = np.zeros((2, n))
                J[:, 3 * i:3 * i + 3] = Jx[i]
                J[:, k:k + 6] = Jp[i]
                H += w[i] * J.T @ J / s2
    return refm.point_marginals(H, N)


def bodies_of(pr, data, x):
    R = pr.rotations(x, data)[1:]
    P = pr.path(x, data.start, data.goal)[1:]
    return list(zip(R, P, strict=True))


@pytest.mark.parametrize("mode", ("look-at", "yaw", "free"))
def test_rig_marginal_matches_gtsam_and_the_dense_inverse(mode):
    pr, data, x = make(mode)
    bodies = bodies_of(pr, data, x)
    L0 = matrix_from_sym3(data.prior6)
    cov_g = gtsam_covariances(RIG, data.points, L0, bodies, data.sigma)
    cov_d = dense_covariances(RIG, data.points, L0, bodies, data.sigma)
    np.testing.assert_allclose(cov_d, cov_g, rtol=1e-6, atol=1e-9 * np.abs(cov_g).max())
    traces = np.trace(cov_g, axis1=1, axis2=2)
    U, t = pr.evaluate_hard(x, pr.pack(data))[:2]
    np.testing.assert_allclose(np.asarray(t).ravel(), traces, rtol=1e-6)
    np.testing.assert_allclose(float(U), traces.mean(), rtol=1e-6)
    # the numeric marginal (the report's, over all points) composes the same way
    m = marginal_uncertainty(INTR, data.points, data.prior6, [b[0] for b in bodies],
                             [b[1] for b in bodies], data.sigma, *SIGMAS, rig=RIG)
    np.testing.assert_allclose(m["traces"], traces, rtol=1e-6)
    # the pose uncertainty raises U above the known-pose U of the same rig path
    assert m["U"] > m["U_known"] * (1 + 1e-3)


@pytest.mark.parametrize("mode, goal", [(m, "look-at") for m in MODES] + [("free", "free")])
def test_rig_marginal_derivatives_match_central_differences(mode, goal):
    pr, data, x = make(mode, goal=goal, n=12, K=2)
    # the coupling's Hessian is itself differences of its exact gradient (module notes)
    ref.check_derivatives(pr, pr.pack(data), x, hess_rtol=1e-3, hess_atol=1e-4)


def test_one_body_camera_rig_estimated_is_bitwise_the_problem_without_one():
    mono, data, x = make("yaw", rig=())
    body, _, _ = make("yaw", rig=(RigCamera(INTR, 1.3),))
    p = mono.pack(data)
    for name in ("cost", "residual_jac", "gradient", "hessian", "evaluate_hard"):
        a, b = getattr(mono, name)(x, p), getattr(body, name)(x, p)
        a, b = (a, b) if isinstance(a, (tuple, list)) else ((a,), (b,))
        for u, v in zip(a, b, strict=True):
            assert np.array_equal(np.asarray(u), np.asarray(v)), name


def test_planner_plans_a_rig_with_estimated_poses_and_reports_gtsam_marginal():
    from nlpplan.solvers import SolverOptions

    X, c, hist, L0 = scene(np.random.default_rng(5), 16)
    opts = PlannerOptions(intrinsics=INTR, sigma=1.3, alpha=3e-6, waypoints=3, rig=RIG,
                          orientation="yaw", poses="estimated", pose_prior_sigma=SIGMAS,
                          solver=SolverOptions(name="lm", max_iter=100, compiled=False))
    planner = Planner(opts, len(X))
    data = planner.data(X, L0, hist[-1], np.array([-2.0, 0.0, 0.3]), c)
    res = planner.plan(data)
    report = planner.report(res.w, data)
    bodies = list(zip(report.rotations[1:], report.path[1:], strict=True))
    cov = gtsam_covariances(RIG, X, matrix_from_sym3(data.prior6), bodies, data.sigma)
    np.testing.assert_allclose(report.uncertainty, np.trace(cov, axis1=1, axis2=2).mean(),
                               rtol=1e-6)
    assert report.uncertainty_known_poses < report.uncertainty
    assert report.uncertainty < report.uncertainty / report.relative_uncertainty  # below U0


@pytest.mark.compiler
@pytest.mark.slow
def test_compiled_estimated_rig_functions_equal_the_virtual_machine(tmp_path, monkeypatch):
    from nlpplan.codegen import build
    from nlpplan.codegen.compiled import compile_problem

    if build.find_compiler() is None:
        pytest.skip("needs a C compiler")
    monkeypatch.setenv("NLPPLAN_CACHE", str(tmp_path))
    pr, data, x = make("yaw", n=8, K=2)
    comp = compile_problem(pr, True, exact_hessian=True)
    assert comp.compiled and comp.pose_aware
    p = pr.pack(data)
    for name in ("cost", "residual_jac", "gradient", "hessian", "evaluate_hard"):
        a, b = getattr(pr, name)(x, p), getattr(comp, name)(x, p)
        a, b = (a, b) if isinstance(a, (tuple, list)) else ((a,), (b,))
        for u, v in zip(a, b, strict=True):
            np.testing.assert_allclose(np.asarray(v), np.asarray(u), rtol=1e-9, atol=1e-13)


@pytest.mark.compiler
@pytest.mark.slow
def test_estimated_rig_export_plans_as_python(tmp_path, monkeypatch):
    import shutil
    import subprocess

    from test_orientation_codegen import _python_plan
    from test_pose_aware_codegen import CONFIG, SMALL

    from nlpplan.app.cli import main
    from nlpplan.codegen import build

    compiler = build.find_compiler()
    if compiler is None or shutil.which("make") is None:
        pytest.skip("needs a C compiler and make")
    monkeypatch.setenv("NLPPLAN_CACHE", str(tmp_path / "cache"))
    sets = [*SMALL, "rig=[{position: [0, 0, 0]}, {position: [0.3, 0, 0], sigma: 1.5}]"]
    out = tmp_path / "planner"
    assert main(["codegen", str(CONFIG), "--out", str(out),
                 *[a for s in sets for a in ("--set", s)]]) == 0
    make = subprocess.run(["make", f"CC={compiler}", "PROGRAM=plan_demo"], cwd=out,
                          capture_output=True, text=True)
    assert make.returncode == 0, make.stderr
    run = subprocess.run(["./plan_demo"], cwd=out, capture_output=True, text=True)
    assert run.returncode in (0, 2), run.stderr
    rows = [[float(v) for v in line.split()] for line in run.stdout.splitlines()]
    planner, data, sol = _python_plan(sets, "configs/pointcloud.yaml")
    assert planner.problem_and_solver()[0].pose_aware and planner.options.rig
    M = sol.path.shape[0]
    np.testing.assert_allclose(np.array(rows[:M]), sol.path, rtol=0, atol=1e-8)
    w_line = planner.problem_and_solver()[0].straight_waypoints(data.start, data.goal)
    assert np.max(np.abs(sol.path[1:-1].ravel() - w_line)) > 0.05  # a plan, not the line
    hard = float(run.stderr.split("hard-visibility C = ")[1].split()[0])
    assert hard == pytest.approx(planner.evaluate(sol.w, data)["cost"], rel=1e-9)
