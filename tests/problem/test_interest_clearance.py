"""The interest clearance (``problem.terms.clearance``): free cameras of the look-at modes
cannot reach the interest point, where the look-at rotation degenerates; away from it the
term adds exact zeros (the numbers of a plan that keeps the margin are bit for bit those
without the term)."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

from nlpplan.app.cli import main
from nlpplan.app.config import load_config
from nlpplan.app.options import planner_options
from nlpplan.app.scene import build_scene
from nlpplan.model.camera import GUARD_EPS
from nlpplan.planner import Planner
from nlpplan.problem import ViewPathProblem
from nlpplan.problem.base import INTEREST_MARGIN
from nlpplan.problem.terms.clearance import clearance_function
from nlpplan.scenes.scene import interest_point
from nlpplan.solvers import make_solver

REPO = Path(__file__).resolve().parents[2]
CONFIG = REPO / "configs/pointcloud.yaml"
BASE = ["scene.n_points=40", "receding.enabled=false", "output.figures=false",
        "solver.compiled=false"]
NEAR = ["camera.orientation=free", "path.interest=[-5,1,0]", "solver.hessian=null"]


def barrier_reference(P, c, m):
    """``sum max(0, m^2 / (d^2 + eps^2) - 1)^4`` over the rows of ``P`` (numpy)."""
    d2 = np.sum((np.asarray(P) - c) ** 2, axis=1)
    return float(np.sum(np.maximum(0.0, m * m / (d2 + GUARD_EPS ** 2) - 1.0) ** 4))


def test_the_barrier_against_numpy_and_central_differences():
    from nlpplan.model.camera import Intrinsics
    from nlpplan.problem import ProblemShape

    shape = ProblemShape(n_points=3, n_free=3, intrinsics=Intrinsics(500, 500, 320, 240,
                                                                     640, 480))
    f = clearance_function(shape)
    start, goal, c = np.zeros(3), np.array([10.0, 0, 0]), np.array([5.0, 0.0, 0.0])
    m = INTEREST_MARGIN * 10.0
    rng = np.random.default_rng(0)
    for scale in (0.3, 0.9, 3.0):  # inside, near and beyond the margin
        P = c + scale * m * rng.standard_normal((3, 3)) / np.sqrt(3)
        x = P.ravel()
        r, Jr, H = (np.asarray(v) for v in f(x, start, goal, c))
        assert np.sum(r ** 2) == pytest.approx(barrier_reference(P, c, m), rel=1e-12)
        h = 1e-7 * m
        for k in range(x.size):
            e = np.zeros(x.size)
            e[k] = h
            rp, rm = (np.asarray(f(x + s * e, start, goal, c)[0]).ravel() for s in (1, -1))
            np.testing.assert_allclose(Jr[:, k], (rp - rm) / (2 * h),
                                       rtol=1e-5, atol=1e-6 * np.abs(Jr).max() + 1e-300)
    far = c + np.array([[2 * m, 0, 0], [0, 1.0001 * m, 0], [0, 0, -50 * m]])
    r, Jr, H = (np.asarray(v) for v in f(far.ravel(), start, goal, c))
    assert not np.any(r) and not np.any(Jr) and not np.any(H)  # exact zeros


def plan(sets, margin=None, solver=None):
    cfg = load_config(CONFIG, BASE + sets)
    scene = build_scene(cfg)
    pl = Planner(planner_options(cfg), scene.n_points)
    data = pl.data(scene.points, scene.prior, scene.history[-1], cfg.path.goal,
                   interest_point(cfg.path.interest, scene.points))
    if margin is None:
        return pl, data, pl.plan(data)
    problem, solver_ = pl.problem_and_solver()
    shape = dataclasses.replace(problem.shape, interest_margin=margin)
    pr = ViewPathProblem(shape)
    s = make_solver(solver or cfg.solver.name, pr, pl.options.solver)
    d = pl.planning_data(data)
    return pr, d, s.solve(d, pr.straight_waypoints(d.start, d.goal), np.inf)


@pytest.mark.slow
@pytest.mark.parametrize("solver", [["solver.name=lm"], ["solver.name=ipopt"],
                                    ["solver.name=sqp", "solver.hessian=gauss-newton"],
                                    ["solver.name=paper-lm", "solver.hessian=null"]])
def test_far_from_the_interest_point_every_number_is_unchanged(solver):
    # the paper's scene: every camera stays metres from the interest point
    with_term, d, a = plan(solver, INTEREST_MARGIN)
    without, _, b = plan(solver, 0.0)
    assert len(with_term.terms) == len(without.terms) + 1
    np.testing.assert_array_equal(a.w, b.w)
    assert a.cost == b.cost and a.iterations == b.iterations and a.history == b.history
    gap = np.linalg.norm(a.path[1:-1] - d.interest, axis=1)
    assert gap.min() > 10 * INTEREST_MARGIN * np.linalg.norm(d.goal - d.start)


@pytest.mark.slow
def test_without_the_term_a_camera_parks_on_the_interest_point():
    # the trap the term removes: LM with free orientation ends on the interest point
    pr, d, sol = plan([*NEAR, "solver.name=lm"], 0.0)
    gap = np.linalg.norm(sol.path[1:-1] - d.interest, axis=1)
    R = pr.rotations(sol.w, d)
    assert gap.min() < 1e-6 and abs(np.linalg.det(R[1 + int(np.argmin(gap))]) - 1) > 0.1


@pytest.mark.slow
@pytest.mark.parametrize("solver", ["lm", "ipopt", "paper-lm"])
def test_free_orientation_near_the_interest_point_finishes_cleanly(tmp_path, capsys, solver):
    out = tmp_path / "run"
    sets = BASE + NEAR + [f"solver.name={solver}"]
    rc = main(["run", str(CONFIG), "--out", str(out), *[a for s in sets for a in ("--set", s)]])
    printed, err = capsys.readouterr()
    assert rc == 0, err
    result = json.loads((out / "result.json").read_text())
    o = result["optimized"]
    # paper-lm crawls (the paper's scalar LM): it may stop at max_iter, with a plan
    assert "error" not in err and f"pointcloud: {o['status']} in" in printed
    assert o["status"] in ("success", "acceptable", "max_iter")
    assert o["improved"] is True and o["breaks"] == {}
    R = np.asarray(o["rotations"])
    np.testing.assert_allclose(np.linalg.det(R), 1.0, rtol=0, atol=1e-9)
    np.testing.assert_allclose(R @ R.transpose(0, 2, 1), np.broadcast_to(np.eye(3), R.shape),
                               rtol=0, atol=1e-9)
    P = np.asarray(o["path"])
    c = np.array([-5.0, 1.0, 0.0])
    m = INTEREST_MARGIN * np.linalg.norm(P[-1] - P[0])
    assert np.linalg.norm(P[1:-1] - c, axis=1).min() >= m
    # the exports hold the same rotations (scipy reads the TUM quaternions)
    from scipy.spatial.transform import Rotation

    tum = np.loadtxt(out / "trajectory_tum.txt")
    np.testing.assert_allclose(np.linalg.norm(tum[:, 4:], axis=1), 1.0, rtol=0, atol=1e-12)
    np.testing.assert_allclose(Rotation.from_quat(tum[:, 4:]).as_matrix(),
                               R.transpose(0, 2, 1), rtol=0, atol=1e-9)
    np.testing.assert_allclose(tum[:, 1:4], P, rtol=0, atol=1e-9)
    assert (out / "colmap_plan" / "images.txt").is_file()


@pytest.mark.parametrize("command", ["run", "codegen"])
def test_a_straight_path_through_the_interest_point_is_refused(tmp_path, capsys, command):
    # the straight path's second waypoint (of four from [5, 0, 0] to [-15, 0, 0]) is at
    # [-3, 0, 0]: its look-at rotation would be zero in result.json and the exports
    out = tmp_path / "out"
    sets = BASE + ["path.interest=[-3,0,0]", "scene.center=[-3,1,0]", "scene.extent=[1,1,1]"]
    rc = main([command, str(CONFIG), "--out", str(out), *[a for s in sets for a in ("--set", s)]])
    assert rc == 2
    assert capsys.readouterr().err.strip() == (
        "nlpplan: error: the straight path's waypoint 2 (of path.waypoints = 4) at [-3.0, 0.0, "
        "0.0] coincides with the interest point [-3.0, 0.0, 0.0]: the viewing direction is "
        "undefined; move the camera or the interest point")
    assert list(tmp_path.iterdir()) == []
