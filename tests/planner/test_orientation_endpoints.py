"""The path's end cameras' rotations as parameters: the start camera's real rotation
(``ProblemData.start_rotation``, the turning cost's first segment) and a given goal rotation
(``path.goal_orientation: given``), against numpy (the turning cost, U with the rotations)
and central differences."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation
from test_orientation import INTR, UP, ref_heading, scene

import reference as ref
from nlpplan.errors import ConfigError, SceneError
from nlpplan.problem.terms.clearance import has_clearance

MODES = ("look-at", "yaw", "yaw-pitch", "free")
PITCH = 0.1  # camera.pitch of the yaw cases [rad]


def numpy_turning(Rs):
    """``T = (M-1) sum_j (3 - tr(R_{j+1}^T R_j))`` of the M rotations, from the definition."""
    Rs = np.asarray(Rs)
    return (len(Rs) - 1) * sum(3.0 - np.trace(Rs[j + 1].T @ Rs[j]) for j in range(len(Rs) - 1))


def planner_for(mode, goal="look-at", gamma=0.3, goal_rotation=None, solver="lm", n=30):
    from nlpplan.planner import Planner, PlannerOptions
    from nlpplan.solvers import SolverOptions

    rng = np.random.default_rng(7)
    X, c, hist, L0 = scene(rng, n)
    opts = PlannerOptions(intrinsics=INTR, alpha=1e-6, waypoints=3, bound="tight",
                          continuation=False, orientation=mode, pitch=PITCH,
                          goal_orientation=goal, gamma=gamma, goal_rotation=goal_rotation,
                          solver=SolverOptions(name=solver, compiled=False, max_iter=100))
    planner = Planner(opts, len(X))
    return planner, (X, L0, hist[-1], np.array([-2.0, 0.0, 0.3]), c)


def tilted(R, angle=0.4):
    """``R`` turned by ``angle`` [rad] about its camera's x axis (a real, not look-at, start)."""
    return Rotation.from_rotvec([angle, 0.0, 0.0]).as_matrix().T @ R


@pytest.mark.parametrize("mode", MODES)
def test_turning_cost_starts_from_the_given_start_rotation(mode):
    planner, (X, L0, start, goal, c) = planner_for(mode)
    R_start = tilted(ref.look_at(start, c, UP))
    data = planner.data(X, L0, start, goal, c, start_rotation=R_start)
    problem, _ = planner.problem_and_solver()
    x = problem.initial_variables(problem.straight_waypoints(start, goal), data) + 0.05
    Rs = problem.rotations(x, data)
    np.testing.assert_array_equal(Rs[0], R_start)
    T = numpy_turning(Rs)
    C, U, D, Phi = (float(v) for v in problem.cost(x, problem.pack(data)))
    np.testing.assert_allclose(C - (U + data.alpha * D + data.beta * Phi), 0.3 * T, rtol=1e-10)
    r = np.asarray(problem.residual(x, problem.pack(data))).ravel()
    np.testing.assert_allclose(r @ r, float(problem.gradient(x, problem.pack(data))[0]),
                               rtol=1e-10)
    # the default (None) is the start's look-at rotation: the same numbers as passing it
    d0 = planner.data(X, L0, start, goal, c)
    d1 = planner.data(X, L0, start, goal, c, start_rotation=ref.look_at(start, c, UP))
    np.testing.assert_allclose(problem.pack(d0), problem.pack(d1), rtol=0, atol=1e-15)
    assert T > numpy_turning(problem.rotations(x, d0))  # the tilt costs a turn


def test_turning_gradient_with_a_start_rotation_matches_central_differences():
    planner, (X, L0, start, goal, c) = planner_for("free")
    data = planner.data(X, L0, start, goal, c, start_rotation=tilted(ref.look_at(start, c, UP)))
    problem, _ = planner.problem_and_solver()
    p = problem.pack(data)
    x = problem.initial_variables(problem.straight_waypoints(start, goal), data) + 0.03
    _, g = problem.gradient(x, p)
    g = np.asarray(g).ravel()
    h, fd = 1e-6, np.zeros(x.size)
    for i in range(x.size):
        e = np.zeros(x.size)
        e[i] = h
        fd[i] = (float(problem.cost(x + e, p)[0]) - float(problem.cost(x - e, p)[0])) / (2 * h)
    np.testing.assert_allclose(g, fd, rtol=1e-5, atol=1e-7)


@pytest.mark.parametrize("bad, match", [
    (np.diag([1.0, 1.0, 1.1]), "orthonormal"),
    (np.diag([1.0, 1.0, -1.0]), "determinant"),
    (np.full((3, 3), np.nan), "finite"),
    (np.eye(2), r"\(3, 3\)"),
])
def test_bad_start_and_goal_rotations_are_refused(bad, match):
    planner, (X, L0, start, goal, c) = planner_for("yaw")
    for key in ("start_rotation", "goal_rotation"):
        with pytest.raises(SceneError, match=match):
            planner.data(X, L0, start, goal, c, **{key: bad})


def goal_rotation_for(mode, goal, c):
    """A goal rotation the mode's camera can take, not the look-at one."""
    if mode == "yaw":
        return ref_heading(2.5, PITCH)
    if mode == "yaw-pitch":
        return ref_heading(2.5, -0.3)
    return tilted(ref.look_at(goal, c, UP), 0.5)


@pytest.mark.parametrize("mode", MODES)
def test_given_goal_rotation_is_the_plans_and_u_matches_numpy(mode):
    from nlpplan.model.information import matrix_from_sym3

    planner, (X, L0, start, goal, c) = planner_for(mode, goal="given", gamma=0.0)
    RG = goal_rotation_for(mode, goal, c)
    data = planner.data(X, L0, start, goal, c, goal_rotation=RG)
    sol = planner.plan(data)
    rep = planner.evaluate(sol.w, data)
    R, P = np.array(rep["rotations"]), np.array(rep["path"])
    np.testing.assert_allclose(R[-1], RG, rtol=0, atol=1e-15)
    Ls = [ref.information(INTR.matrix(), INTR.k1, INTR.k2, INTR.width, INTR.height, R[j],
                          P[j], data.points, data.sigma, None) for j in range(1, len(P))]
    np.testing.assert_allclose(rep["uncertainty"], ref.uncertainty(matrix_from_sym3(L0), Ls),
                               rtol=1e-6)
    # one problem serves every goal rotation: another one re-solves without a rebuild
    problem, _ = planner.problem_and_solver()
    other = planner.data(X, L0, start, goal, c,
                         goal_rotation=goal_rotation_for(mode, goal, c) @ np.eye(3))
    assert planner.problem_and_solver()[0] is problem
    np.testing.assert_allclose(problem.rotations(sol.w, other)[-1], RG, atol=1e-15)


def test_given_goal_rotation_gradient_matches_central_differences():
    planner, (X, L0, start, goal, c) = planner_for("yaw-pitch", goal="given", gamma=0.2)
    data = planner.data(X, L0, start, goal, c, goal_rotation=ref_heading(2.5, -0.3),
                        start_rotation=tilted(ref.look_at(start, c, UP)))
    problem, _ = planner.problem_and_solver()
    assert problem.n_variables == 9 + 2 * 3  # the goal has no orientation variables
    p = problem.pack(data)
    x = problem.initial_variables(problem.straight_waypoints(start, goal), data) + 0.02
    g = np.asarray(problem.gradient(x, p)[1]).ravel()
    h, fd = 1e-6, np.zeros(x.size)
    for i in range(x.size):
        e = np.zeros(x.size)
        e[i] = h
        fd[i] = (float(problem.cost(x + e, p)[0]) - float(problem.cost(x - e, p)[0])) / (2 * h)
    np.testing.assert_allclose(g, fd, rtol=1e-5, atol=1e-7)


@pytest.mark.parametrize("mode, R, match", [
    ("yaw", ref_heading(1.0, 0.3), "pitch 0.1"),  # the wrong pitch
    ("yaw", Rotation.from_rotvec([0, 0, 0.2]).as_matrix().T @ ref_heading(1.0, PITCH),
     "roll 0.2"),
    ("yaw-pitch", ref_heading(1.0, 1.3), r"pitch in \[-1.2, 1.2\]"),
])
def test_goal_rotations_the_yaw_camera_cannot_take_are_refused(mode, R, match):
    planner, (X, L0, start, goal, c) = planner_for(mode, goal="given", gamma=0.0)
    data = planner.data(X, L0, start, goal, c, goal_rotation=R)
    problem, _ = planner.problem_and_solver()
    with pytest.raises(SceneError, match=match):
        problem.pack(data)
    with pytest.raises(SceneError, match="needs the goal rotation"):
        problem.pack(planner.data(X, L0, start, goal, c))


def test_config_goal_rotation():
    from nlpplan.app.config.schema import Config

    base = {"name": "t", "path": {"goal": [-5, 0, 0]}}
    R = ref_heading(0.5, 0.0)
    cfg = Config(**{**base, "path": {"goal": [-5, 0, 0], "goal_orientation": "given",
                                             "goal_rotation": R.tolist()}})
    np.testing.assert_array_equal(np.array(cfg.path.goal_rotation), R)
    with pytest.raises(ConfigError, match="needs path.goal_rotation"):
        Config(**{**base, "path": {"goal": [-5, 0, 0], "goal_orientation": "given"}})
    with pytest.raises(ConfigError, match="only with path.goal_orientation: given"):
        Config(**{**base, "path": {"goal": [-5, 0, 0], "goal_rotation": R.tolist()}})
    with pytest.raises(ConfigError, match="orthonormal"):
        Config(**{**base, "path": {"goal": [-5, 0, 0], "goal_orientation": "given",
                                           "goal_rotation": (2 * R).tolist()}})
    with pytest.raises(ConfigError, match="three rows of three numbers"):
        Config(**{**base, "path": {"goal": [-5, 0, 0], "goal_orientation": "given",
                                           "goal_rotation": [1, 0, 0]}})
    with pytest.raises(ConfigError, match="pitch 0.2"):
        Config(**{**base, "camera": {"orientation": "yaw", "pitch": 0.2},
                          "path": {"goal": [-5, 0, 0], "goal_orientation": "given",
                                   "goal_rotation": R.tolist()}})


def test_session_turns_from_the_added_images_rotation(monkeypatch):
    """The Session's plan data carry the last image's R (add_image) as the start rotation."""
    from nlpplan.loop.session import Session, SessionOptions
    from nlpplan.planner import Planner

    planner, (X, L0, start, goal, c) = planner_for("yaw", gamma=0.5)
    seen = []
    orig = Planner.data

    def spy(self, *args, **kwargs):
        d = orig(self, *args, **kwargs)
        seen.append(d.start_rotation)
        return d

    monkeypatch.setattr(Planner, "data", spy)
    session = Session(planner.options, SessionOptions(goal=tuple(goal)))
    rng = np.random.default_rng(1)
    cams = [np.array([3.0, 0.0, 0.2]), np.array([2.5, -0.3, 0.1]), np.array([2.0, 0.0, 0.0])]
    for k, p in enumerate(cams):
        R = tilted(ref.look_at(p, c, UP), 0.05 * k)
        uv, depth = ref.project(INTR.matrix(), INTR.k1, INTR.k2, R, p, X)
        obs = {i: uv[i] + rng.normal(0, 0.3, 2) for i in range(len(X))
               if depth[i] > 0 and 0 <= uv[i, 0] < INTR.width and 0 <= uv[i, 1] < INTR.height}
        session.add_image(k, R, p, obs)
    plan = session.plan()
    np.testing.assert_array_equal(seen[-1], R)
    np.testing.assert_array_equal(plan.rotations[0], R)


def paper_case(mode, goal="look-at"):
    planner, (X, L0, start, goal_p, c) = planner_for(mode, goal=goal, gamma=0.4,
                                                     solver="paper-lm")
    kw = {"goal_rotation": goal_rotation_for(mode, goal_p, c)} if goal == "given" else {}
    data = planner.data(X, L0, start, goal_p, c,
                        start_rotation=tilted(ref.look_at(start, c, UP)), **kw)
    return planner, data


@pytest.mark.parametrize("mode, goal", [("look-at", "look-at"), ("yaw", "free"),
                                        ("yaw-pitch", "given"), ("free", "free")])
def test_paper_lm_jacobian_with_turning_matches_central_differences(mode, goal):
    planner, data = paper_case(mode, goal)
    problem, solver = planner.problem_and_solver()
    p = problem.pack(data)
    x = problem.initial_variables(problem.straight_waypoints(data.start, data.goal), data)
    x = x + 0.02 * np.sin(np.arange(x.size))
    ctx = solver._setup(data)
    jac = solver._oriented_residual_jac if problem.shape.n_theta else solver._residual_jac
    r, J = jac(x, ctx, solver.options.fd_step)
    n_turn = 9 * (problem.shape.n_cameras - 1)
    # the interest clearance's K rows (before the turning rows) are zero here: paper-lm
    # leaves them out where they are
    K = problem.shape.n_free if has_clearance(problem.shape) else 0
    n = problem.n_residuals
    keep = np.r_[0:n - n_turn - K, n - n_turn:n]
    assert r.size == keep.size and np.any(np.abs(r[-n_turn:]) > 1e-3)

    def res(v):
        full = np.asarray(problem.residual(v, p)).ravel()
        assert not np.any(full[n - n_turn - K:n - n_turn])
        return full[keep]

    np.testing.assert_allclose(r, res(x), rtol=1e-10, atol=1e-14)
    np.testing.assert_allclose(solver._residual(x, ctx), res(x), rtol=1e-10, atol=1e-14)
    h, fd = 1e-6, np.zeros_like(J)
    for i in range(x.size):
        e = np.zeros(x.size)
        e[i] = h
        fd[:, i] = (res(x + e) - res(x - e)) / (2 * h)
    np.testing.assert_allclose(J, fd, rtol=0, atol=1e-5 * np.abs(fd).max())


@pytest.mark.parametrize("mode", ["look-at", "yaw"])
def test_paper_lm_reaches_lms_optimum_with_turning(mode):
    planner, data = paper_case(mode)
    problem, paper = planner.problem_and_solver()
    lm_planner, _ = planner_for(mode, gamma=0.4, solver="lm")
    _, lm = lm_planner.problem_and_solver()
    x0 = problem.straight_waypoints(data.start, data.goal)
    a = paper.solve(data, x0.copy())
    b = lm.solve(data, x0.copy())
    assert a.status.value in ("success", "acceptable") and b.status.value == "success"
    np.testing.assert_allclose(a.cost, b.cost, rtol=1e-6)


def test_run_reports_the_given_goal_rotation(tmp_path):
    """result.json's plans end with the configured goal rotation (path.goal_rotation)."""
    import json
    from pathlib import Path

    import nlpplan

    R = ref_heading(2.6, -0.2)
    cfg = nlpplan.load_config(Path(__file__).resolve().parents[2] / "configs/pointcloud.yaml", [
        "scene.n_points=30", "path.waypoints=2", "receding.enabled=false",
        "output.figures=false", "solver.compiled=false", "camera.orientation=yaw-pitch",
        "path.goal_orientation=given", "path.goal_rotation=" + str(R.tolist())])
    nlpplan.run(cfg, tmp_path / "run")
    result = json.loads((tmp_path / "run" / "result.json").read_text())
    for plan in ("optimized", "straight"):
        np.testing.assert_allclose(result[plan]["rotations"][-1], R, rtol=0, atol=1e-15)
    np.testing.assert_allclose(result["config"]["path"]["goal_rotation"], R, rtol=0, atol=0)


def test_receding_loop_turns_from_the_camera_it_flew(monkeypatch):
    """Every re-plan of the receding loop starts the turning cost from the rotation the
    previous image was taken with (the history camera's first, then the plans')."""
    from pathlib import Path

    from nlpplan.app.config import load_config
    from nlpplan.app.options import planner_options, receding_options
    from nlpplan.app.scene import build_scene
    from nlpplan.loop.receding import RecedingHorizon
    from nlpplan.loop.sources import Views
    from nlpplan.planner import Planner

    cfg = load_config(Path(__file__).resolve().parents[2] / "configs/pointcloud.yaml", [
        "scene.n_points=30", "path.waypoints=2", "output.figures=false",
        "solver.compiled=false", "camera.orientation=yaw", "cost.gamma=1e-4"])
    scene = build_scene(cfg)
    planner = Planner(planner_options(cfg), scene.n_points)
    seen, taken = [], []
    orig_data, orig_add = Planner.data, Views.add

    def data(self, *args, **kwargs):
        seen.append(kwargs.get("start_rotation"))
        return orig_data(self, *args, **kwargs)

    def add(self, R, *args, **kwargs):
        taken.append(np.array(R))
        return orig_add(self, R, *args, **kwargs)

    monkeypatch.setattr(Planner, "data", data)
    monkeypatch.setattr(Views, "add", add)
    loop = RecedingHorizon(receding_options(cfg), planner, scene)
    start = loop.trial_start(0)
    n_hist = len(taken)
    loop.fly(start, 0, "optimized")
    flown = [scene.history_rotations[-1], *taken[n_hist:]]
    assert len(seen) >= 2 and all(R is not None for R in seen)
    for k, R in enumerate(seen):
        np.testing.assert_array_equal(R, flown[k])
