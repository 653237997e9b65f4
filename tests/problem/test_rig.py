"""Multi-camera rigs (``rig:``, ``model.rig``, ``problem.views.rig_views``): the uncertainty
against a numpy reference that composes the body pose and the extrinsics itself, the
identity rig against the planner without one (bitwise), doubled information, derivatives
against central differences in every orientation mode, every solver, compiled Functions."""

from __future__ import annotations

import numpy as np
import pytest

import reference as ref
from nlpplan.errors import ConfigError
from nlpplan.model.camera import Intrinsics, rotation_numeric
from nlpplan.model.information import information_from_views, matrix_from_sym3
from nlpplan.model.rig import RigCamera
from nlpplan.problem import ProblemData, ProblemShape, ViewPathProblem

UP = np.array([0.0, 0.0, 1.0])
INTR = Intrinsics(520.0, 480.0, 310.0, 250.0, 640.0, 480.0, k1=-0.05, k2=0.01)
INTR2 = Intrinsics(400.0, 410.0, 330.0, 235.0, 660.0, 470.0, k1=0.03, k2=-0.002)
MODES = ("look-at", "yaw", "yaw-pitch", "free")


def rot_x(a):
    """Body-to-camera rotation of a camera pitched down by ``a`` [rad] about the body x
    axis (rows: the camera's axes in body coordinates; body y is down)."""
    c, s = np.cos(a), np.sin(a)
    return np.array([[1.0, 0, 0], [0, c, s], [0, -s, c]])


def rot_y(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0, -s], [0, 1.0, 0], [s, 0, c]])


# a stereo pair with a second camera model and its own noise, and a camera pitched down
RIG = (RigCamera(INTR, 1.3),
       RigCamera(INTR2, 0.9, rotation=tuple(rot_y(0.15).ravel()), position=(0.2, 0.0, 0.0)),
       RigCamera(INTR, 2.0, rotation=tuple(rot_x(0.35).ravel()), position=(0.0, 0.1, 0.05)))


def scene(rng, n=30):
    X = rng.uniform([-1.5, 3.0, -0.8], [1.5, 5.0, 0.8], (n, 3))
    c = X.mean(0)
    hist = [np.array([3.0, 0.0, 0.2]), np.array([2.0, 0.0, 0.0])]
    Rs = [rotation_numeric(h, c, UP) for h in hist]
    return X, c, hist, information_from_views(INTR, X, Rs, hist, 1.0)


def make(mode, rig=RIG, n=30, K=3, seed=11, goal="look-at"):
    rng = np.random.default_rng(seed)
    X, c, hist, L0 = scene(rng, n)
    shape = ProblemShape(len(X), K, INTR, orientation=mode, goal_orientation=goal, rig=rig)
    pr = ViewPathProblem(shape)
    data = ProblemData(X, L0, hist[-1], np.array([-2.0, 0.0, 0.3]), c, alpha=3e-6, q=3.0,
                       offset=0.2, sharpness=0.08, sigma=1.3)
    w = pr.straight_waypoints(data.start, data.goal) + rng.normal(0, 0.3, 3 * K)
    x = pr.initial_variables(w, data)
    x[3 * K:] += rng.normal(0, 0.15, shape.n_theta)
    return pr, data, x


def outputs(value) -> tuple:
    """A Function call's outputs as a tuple (one output comes back bare)."""
    return tuple(value) if isinstance(value, (tuple, list)) else (value,)


def ref_rig_information(rig, R_body, p, X, sigma, sharpness, inset):
    """Information of every camera of the rig at body pose ``(R_body, p)``, composed here:
    world-to-camera ``rotation @ R_body``, centre ``p + R_body^T position``."""
    out = []
    for cam in rig:
        Rc = np.array(cam.rotation).reshape(3, 3) @ R_body
        pc = p + R_body.T @ np.array(cam.position)
        i = cam.intrinsics
        out.append(ref.information(i.matrix(), i.k1, i.k2, i.width, i.height, Rc, pc, X,
                                   sigma * cam.sigma / rig[0].sigma, sharpness, inset))
    return out


def ref_uncertainty(pr, data, x, sharpness, rig=RIG):
    R = pr.rotations(x, data)  # the body's (tests/problem/test_orientation.py checks them)
    P = pr.path(x, data.start, data.goal)
    Ls = [L for j in range(1, len(P))
          for L in ref_rig_information(rig, R[j], P[j], data.points, data.sigma, sharpness,
                                       pr.shape.edge_inset)]
    return ref.uncertainty(matrix_from_sym3(data.prior6), Ls)


@pytest.mark.parametrize("mode", MODES)
def test_rig_uncertainty_matches_numpy_composition(mode):
    pr, data, x = make(mode)
    p = pr.pack(data)
    np.testing.assert_allclose(float(pr.cost(x, p)[1]),
                               ref_uncertainty(pr, data, x, data.sharpness), rtol=1e-6)
    np.testing.assert_allclose(float(pr.evaluate_hard(x, p)[0]),
                               ref_uncertainty(pr, data, x, None), rtol=1e-6)
    # every camera adds information: the rig's U is below the first camera's alone
    alone, _, _ = make(mode, rig=RIG[:1])
    assert float(pr.cost(x, p)[1]) < float(alone.cost(x, p)[1])


FUNCTIONS = ("cost", "residual", "residual_jac", "gradient", "gn_hessian", "hessian",
             "constraints", "evaluate_hard")


@pytest.mark.parametrize("mode", ("look-at", "yaw", "free"))
def test_one_body_camera_rig_is_bitwise_the_planner_without_one(mode):
    mono, data, x = make(mode, rig=())
    body, _, _ = make(mode, rig=(RigCamera(INTR, 1.3),))
    assert body.shape.key() != mono.shape.key()  # other shapes, ...
    p = mono.pack(data)
    for name in FUNCTIONS:  # ... the same numbers, bit for bit
        for a, b in zip(outputs(getattr(mono, name)(x, p)),
                        outputs(getattr(body, name)(x, p)), strict=True):
            assert np.array_equal(np.asarray(a), np.asarray(b)), name


def test_shape_keys_without_a_rig_are_unchanged():
    import hashlib

    import casadi as ca

    shape = ProblemShape(5, 2, INTR)
    # (nor those of the field-of-view visibility model)
    text = repr((shape, ca.__version__)).replace(", rig=()", "").replace(
        ", visibility_model='fov'", "")
    assert shape.key() == hashlib.sha256(text.encode()).hexdigest()[:16]


@pytest.mark.parametrize("mode", ("look-at", "yaw"))
def test_two_identical_cameras_give_twice_the_information(mode):
    cam = RigCamera(INTR2, 1.3, rotation=tuple(rot_y(0.1).ravel()), position=(0.1, 0, 0))
    one, data, x = make(mode, rig=(cam,))
    two, _, _ = make(mode, rig=(cam, cam))
    # trace((2 L0 + 2 L)^-1) = trace((L0 + L)^-1) / 2, exactly in binary floating point
    doubled = ProblemData(data.points, 2 * data.prior6, data.start, data.goal, data.interest,
                          alpha=0.0, q=3.0, offset=0.2, sharpness=0.08, sigma=1.3)
    for f in ("cost", "evaluate_hard"):
        u1 = float(getattr(one, f)(x, one.pack(data))[1 if f == "cost" else 0])
        u2 = float(getattr(two, f)(x, two.pack(doubled))[1 if f == "cost" else 0])
        np.testing.assert_allclose(u2, u1 / 2, rtol=1e-14, atol=0)
    # and the same numbers as one camera with sigma / sqrt(2)
    half = ProblemData(data.points, data.prior6, data.start, data.goal, data.interest,
                       alpha=3e-6, q=3.0, offset=0.2, sharpness=0.08, sigma=1.3 / np.sqrt(2))
    np.testing.assert_allclose(np.asarray(two.evaluate_hard(x, two.pack(data))[1]),
                               np.asarray(one.evaluate_hard(x, one.pack(half))[1]),
                               rtol=1e-12)


@pytest.mark.parametrize("mode, goal", [(m, "look-at") for m in MODES] + [("free", "free")])
def test_rig_derivatives_match_central_differences(mode, goal):
    pr, data, x = make(mode, goal=goal, n=20)
    ref.check_derivatives(pr, pr.pack(data), x)


def rig_planner(mode, solver, hessian=None, rig=RIG, sigma=1.3, compiled=False,
                multistart=1):
    from nlpplan.planner import Planner, PlannerOptions
    from nlpplan.solvers import SolverOptions

    rng = np.random.default_rng(5)
    X, c, hist, L0 = scene(rng, 30)
    opts = PlannerOptions(intrinsics=INTR, sigma=sigma, alpha=1e-6, waypoints=3, rig=rig,
                          orientation=mode,
                          solver=SolverOptions(name=solver, hessian=hessian, max_iter=200,
                                               compiled=compiled, multistart=multistart))
    planner = Planner(opts, len(X))
    return planner, planner.data(X, L0, hist[-1], np.array([-2.0, 0.0, 0.3]), c)


SOLVER_CASES = [("ipopt", None), ("lm", None), ("lm", "gauss-newton"), ("sqp", None)]


@pytest.mark.slow
@pytest.mark.parametrize("mode", ("look-at", "yaw"))
@pytest.mark.parametrize("solver, hessian", SOLVER_CASES)
def test_every_solver_plans_a_rig_and_reports_the_reference_uncertainty(mode, solver,
                                                                        hessian):
    planner, data = rig_planner(mode, solver, hessian)
    problem, _ = planner.problem_and_solver()
    sol = planner.plan(data)
    rep = planner.evaluate(sol.w, data)
    start = planner.evaluate(problem.straight_waypoints(data.start, data.goal), data)
    assert rep["cost"] < start["cost"]
    R, P = np.array(rep["rotations"]), np.array(rep["path"])
    Ls = [L for j in range(1, len(P))
          for L in ref_rig_information(RIG, R[j], P[j], data.points, data.sigma, None, 0.0)]
    U = ref.uncertainty(matrix_from_sym3(data.prior6), Ls)
    np.testing.assert_allclose(rep["uncertainty"], U, rtol=1e-6)


@pytest.mark.slow
def test_multistart_plans_a_rig_and_reports_the_reference_uncertainty():
    planner, data = rig_planner("yaw", "lm", multistart=3)
    rep = planner.evaluate(planner.plan(data).w, data)
    R, P = np.array(rep["rotations"]), np.array(rep["path"])
    Ls = [L for j in range(1, len(P))
          for L in ref_rig_information(RIG, R[j], P[j], data.points, data.sigma, None, 0.0)]
    np.testing.assert_allclose(rep["uncertainty"],
                               ref.uncertainty(matrix_from_sym3(data.prior6), Ls), rtol=1e-6)
    single, _ = rig_planner("yaw", "lm")
    assert rep["cost"] <= single.evaluate(single.plan(data).w, data)["cost"] * (1 + 1e-9)


def test_two_cameras_plan_as_one_with_sigma_over_sqrt2():
    cam = RigCamera(INTR, 1.0)
    two, data = rig_planner("look-at", "lm", rig=(cam, cam), sigma=1.0)
    one, data1 = rig_planner("look-at", "lm", rig=(), sigma=1.0 / np.sqrt(2))
    a, b = two.plan(data), one.plan(data1)
    np.testing.assert_allclose(a.w, b.w, rtol=1e-6, atol=1e-6)
    # (the plans agree to the solver's tolerance; so do their U)
    np.testing.assert_allclose(two.evaluate(a.w, data)["uncertainty"],
                               one.evaluate(b.w, data1)["uncertainty"], rtol=1e-6)


STEREO = (RigCamera(INTR, 1.3), RigCamera(INTR, 1.3, position=(0.12, 0.0, 0.0)))


@pytest.mark.parametrize("mode", ("look-at", "yaw"))
def test_paper_lm_residual_and_jacobian_of_a_rig_are_the_problems(mode):
    from nlpplan.solvers import SolverOptions, make_solver

    pr, data, x = make(mode, n=20)
    p = pr.pack(data)
    r = np.asarray(pr.residual(x, p)).ravel()
    J = np.asarray(pr.residual_jac(x, p)[1])
    plm = make_solver("paper-lm", pr, SolverOptions(name="paper-lm", compiled=False,
                                                    hessian="gauss-newton"))
    ctx = plm._setup(data)
    jac = plm._oriented_residual_jac if pr.shape.n_theta else plm._residual_jac
    r_fd, J_fd = jac(x, ctx, 1.5e-8)
    n = r_fd.size  # paper-lm leaves the interest clearance's zero rows out
    assert np.all(r[n:] == 0.0)
    np.testing.assert_allclose(r_fd, r[:n], rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(plm._residual(x, ctx), r[:n], rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(J_fd, J[:n], rtol=0, atol=1e-5 * np.abs(J).max())


@pytest.mark.slow
def test_paper_lm_plans_a_stereo_rig_to_the_lm_minimum():
    # look-at (the paper's cameras): both stop at max_iter with a relative gradient ~5e-8
    # (alpha is tiny here); with yaw paper-lm's forward differences stall 2.7 % away from
    # lm's minimum, as they do without a rig (docs/rigs.md)
    lm, data = rig_planner("look-at", "lm", rig=STEREO)
    plm, _ = rig_planner("look-at", "paper-lm", rig=STEREO)
    a, b = lm.plan(data), plm.plan(data)
    ra, rb = lm.evaluate(a.w, data), plm.evaluate(b.w, data)
    np.testing.assert_allclose(b.cost, a.cost, rtol=1e-5)
    np.testing.assert_allclose(rb["uncertainty"], ra["uncertainty"], rtol=1e-4)
    np.testing.assert_allclose(np.array(rb["path"]), np.array(ra["path"]), atol=2e-3)


def test_estimated_poses_take_a_rig():
    from nlpplan.planner import PlannerOptions

    # estimated poses: one pose per body (tests/problem/test_rig_estimated.py)
    assert PlannerOptions(INTR, rig=RIG, poses="estimated").poses.estimated
    assert ViewPathProblem(ProblemShape(5, 2, INTR, rig=RIG), poses="estimated").pose_aware


@pytest.mark.parametrize("kwargs, word", [
    ({"sigma": 0.0}, "sigma"),
    ({"rotation": (1, 0, 0, 0, 1, 0, 0, 0, 2)}, "rotation"),
    ({"rotation": (1, 0, 0, 0, 1, 0, 0, 0, -1)}, "rotation"),
    ({"position": (0, 0)}, "position"),
    ({"position": (0, np.nan, 0)}, "position"),
])
def test_bad_rig_cameras_name_what_is_wrong(kwargs, word):
    with pytest.raises(ConfigError, match=word):
        RigCamera(INTR, **kwargs)


@pytest.mark.compiler
@pytest.mark.slow
def test_compiled_rig_functions_equal_the_virtual_machine(tmp_path, monkeypatch):
    from nlpplan.codegen import build
    from nlpplan.codegen.compiled import compile_problem

    if build.find_compiler() is None:
        pytest.skip("needs a C compiler")
    pr, data, x = make("yaw", n=12, K=2)
    comp = compile_problem(pr, True, exact_hessian=True)
    assert comp.compiled
    p = pr.pack(data)
    for name in FUNCTIONS:
        for a, b in zip(outputs(getattr(pr, name)(x, p)),
                        outputs(getattr(comp, name)(x, p)), strict=True):
            np.testing.assert_allclose(np.asarray(b), np.asarray(a), rtol=1e-10, atol=1e-14)
