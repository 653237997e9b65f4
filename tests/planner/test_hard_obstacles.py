"""Hard obstacles hold over whole segments, not only at their samples (the tunnel case),
in the Python solvers and in the C export; endpoints inside a hard margin are refused."""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from nlpplan.app.cli import main
from nlpplan.app.config import load_config
from nlpplan.app.options import planner_options
from nlpplan.app.scene import build_scene
from nlpplan.codegen import build
from nlpplan.errors import SceneError
from nlpplan.model.obstacles import build_obstacles
from nlpplan.planner import Planner
from nlpplan.scenes.scene import interest_point
from reference import dense_clearance

ROOT = Path(__file__).resolve().parents[2]
BALL = "{kind: sphere, center: [2, 0, 0], radius: 0.5, margin: 0.1, hard: true}"
# One waypoint and a small alpha: the cheapest sampled path puts the samples of both
# segments around the ball and cuts through it (before the fix: 6e-4 from its centre).
TUNNEL = ["receding.enabled=false", "path.waypoints=1", "cost.alpha=1e-4",
          "scene.n_points=60", f"obstacles=[{BALL}]"]
DENSE = 100_000  # samples per segment of the independent clearance check


def _planner(cfg):
    scene = build_scene(cfg)
    planner = Planner(planner_options(cfg), scene.n_points)
    data = planner.data(scene.points, scene.prior, scene.history[-1], cfg.path.goal,
                        interest_point(cfg.path.interest, scene.points))
    return planner, data


@pytest.mark.parametrize("solver", ["ipopt", "sqp"])
def test_the_tunnel_path_keeps_the_margin_on_every_segment(solver):
    cfg = load_config(ROOT / "configs/pointcloud.yaml",
                      [*TUNNEL, f"solver.name={solver}", "solver.compiled=false",
                       f"solver.hessian={'exact' if solver == 'ipopt' else 'gauss-newton'}"])
    planner, data = _planner(cfg)
    obstacles = build_obstacles(cfg.obstacles)
    straight = planner.problem_and_solver()[0].straight_waypoints(data.start, data.goal)
    assert dense_clearance(planner.evaluate(straight, data)["path"], obstacles)[0] < 0
    sol = planner.plan(data)
    # sqpmethod's Gauss-Newton steps end at max_iter within ~1e-5 of the optimum here
    assert sol.status.converged or sol.status.value == "max_iter", sol.message
    report = planner.evaluate(sol.w, data)
    dense = dense_clearance(report["path"], obstacles, DENSE)[0]
    exact = report["segment_clearance"][0]
    assert dense >= 0.1 * (1 - 1e-6), dense  # the margin, on the whole path
    assert exact["keeps_margin"] and exact["clearance"] == pytest.approx(dense, abs=1e-6)
    # the straight path's report is exact too: it goes through the centre
    assert planner.evaluate(straight, data)["segment_clearance"][0]["clearance"] == \
        pytest.approx(-0.5, abs=1e-12)


@pytest.mark.compiler
@pytest.mark.skipif(build.find_compiler() is None or shutil.which("make") is None,
                    reason="needs a C compiler and make")
def test_the_exported_c_plan_keeps_the_margin(tmp_path, monkeypatch):
    monkeypatch.setenv("NLPPLAN_CACHE", str(tmp_path / "cache"))
    sets = [*TUNNEL, "solver.name=sqp", "solver.hessian=gauss-newton"]
    out = tmp_path / "planner"
    assert main(["codegen", str(ROOT / "configs/pointcloud.yaml"), "--out", str(out),
                 *[a for s in sets for a in ("--set", s)]]) == 0
    make = subprocess.run(["make", f"CC={build.find_compiler()}", "PROGRAM=plan_demo"],
                          cwd=out, capture_output=True, text=True)
    assert make.returncode == 0, make.stderr
    run = subprocess.run(["./plan_demo"], cwd=out, capture_output=True, text=True)
    # 2: stopped at max_iter (dual infeasibility ~2e-8 against tol 1e-8, as in Python)
    assert run.returncode in (0, 2) and "Phi = 0" in run.stderr, run.stderr
    P = np.array([[float(v) for v in line.split()] for line in run.stdout.splitlines()])
    assert P.shape == (3, 3)
    obstacles = build_obstacles(load_config(ROOT / "configs/pointcloud.yaml", sets).obstacles)
    assert dense_clearance(P, obstacles, DENSE)[0] >= 0.1 * (1 - 1e-6)


@pytest.mark.parametrize(("center", "what", "short"), [
    ([5.0, 0.0, 0.3], "start", 0.3),  # the start is 0.3 - 0.5 = -0.2 from the surface
    ([-15.0, 0.55, 0.0], "goal", 0.05),  # 0.05 outside the ball, inside the 0.1 margin
])
def test_an_endpoint_inside_a_hard_margin_is_refused_before_solving(center, what, short):
    ball = f"{{kind: sphere, center: {center}, radius: 0.5, margin: 0.1, hard: true}}"
    cfg = load_config(ROOT / "configs/pointcloud.yaml",
                      [*TUNNEL[:-1], f"obstacles=[{ball}]", "solver.compiled=false"])
    planner, data = _planner(cfg)
    _, solver = planner.problem_and_solver()
    solver.solve = lambda *a, **k: pytest.fail("solved despite the endpoint")
    with pytest.raises(SceneError, match=rf"the path's {what} \(.*\) is .*hard obstacles\[0\] "
                                         r"\(sphere\): signed distance") as err:
        planner.plan(data)
    # independent: the distance of the endpoint from the ball's centre, less the radius
    sd = float(np.linalg.norm(np.asarray(getattr(data, what)) - center)) - 0.5
    assert f"signed distance {sd:.6g}, margin 0.1, short by {0.1 - sd:.6g}" in str(err.value)
    assert abs((0.1 - sd) - short) < 1e-9
    # a soft obstacle there is allowed: its potential is a constant of the cost
    soft = load_config(ROOT / "configs/pointcloud.yaml",
                       [*TUNNEL[:-1], f"obstacles=[{ball.replace('true', 'false')}]",
                        "solver.compiled=false"])
    planner, data = _planner(soft)
    assert np.all(np.isfinite(planner.plan(data).w))


@pytest.mark.parametrize(("entry", "samples"), [
    ("{kind: box, lower: [1.5, -0.5, -0.5], upper: [2.5, 0.5, 0.5], margin: 0.1, "
     "hard: true}", 4),
    ("{kind: halfspace, point: [0, 0, -0.2], normal: [0, 0, 1], margin: 0.1, hard: true}", 1),
])
def test_hard_boxes_and_halfspaces_hold_between_the_samples(entry, samples):
    # few samples per segment: a box keeps its margin through the raised sample margin
    # (box_sample_margin, 0.1 + |segment| / 10 here), a half-space through its vertices
    sets = [*TUNNEL[:-1], f"obstacles=[{entry}]", f"path.segment_samples={samples}",
            "path.goal=[-15, 0, -0.05]", "solver.compiled=false", "solver.hessian=exact"]
    cfg = load_config(ROOT / "configs/pointcloud.yaml", sets)
    planner, data = _planner(cfg)
    obstacles = build_obstacles(cfg.obstacles)
    # from a feasible start beside the obstacles (the straight path through the middle of
    # the box has no direction out of it that IPOPT's restoration finds)
    sol = planner.plan(data, w0=np.array([-5.0, 1.5, 0.0]))
    assert sol.status.converged, sol.message
    report = planner.evaluate(sol.w, data)
    dense = dense_clearance(report["path"], obstacles, DENSE)[0]
    assert dense >= 0.1 * (1 - 1e-6), dense
    assert report["segment_clearance"][0]["clearance"] == pytest.approx(dense, abs=1e-6)
    straight = planner.evaluate(planner.problem_and_solver()[0].straight_waypoints(
        data.start, data.goal), data)
    if obstacles[0].kind == "box":  # in the way (a half-space never is, its side is convex)
        assert straight["segment_clearance"][0]["clearance"] < 0
