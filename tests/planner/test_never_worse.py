"""The plan is never worse than the path it started from under the hard visibility test
(``Planner.plan``), recomputed with the independent numpy reference (tests/reference.py)."""

from __future__ import annotations

import numpy as np
import pytest
from test_solvers import INTR, NAMES, UP, cloud

import reference as ref
from nlpplan.model.information import matrix_from_sym3
from nlpplan.planner import Planner, PlannerOptions
from nlpplan.solvers import SolverOptions, make_solver

K = 4


def hard_cost(data, w):
    """C = U + alpha D with hard visibility, numpy reference (no obstacles: Phi = 0)."""
    P = np.vstack([data.start, np.reshape(w, (-1, 3)), data.goal])
    Ls = [ref.information(INTR.matrix(), INTR.k1, INTR.k2, INTR.width, INTR.height,
                          ref.look_at(cam, data.interest, UP), cam, data.points, data.sigma,
                          None) for cam in P[1:]]
    U = ref.uncertainty(matrix_from_sym3(data.prior6), Ls)
    return U + data.alpha * ref.path_cost(P, data.q, data.offset)


def planner(name, sharpness, multistart=0, continuation=True):
    return Planner(PlannerOptions(INTR, sharpness=sharpness, alpha=1e-7, q=3.0, seed=3,
                                  continuation=continuation,
                                  solver=SolverOptions(name=name, compiled=False, max_iter=100,
                                                       multistart=multistart)), 40)


def test_a_smooth_optimum_worse_under_the_hard_test_returns_the_start():
    # Sharpness 0.005/px credits points far outside the image with visibility near 1/2:
    # the smooth optimum trades real views for phantom ones. Without the sharpness
    # continuation (which would sharpen it out of the trap) the guarantee must catch it.
    pl = planner("lm", 0.005, continuation=False)
    d0 = cloud()
    data = pl.data(d0.points, d0.prior6, d0.start, d0.goal, d0.interest)
    problem, _ = pl.problem_and_solver()
    w_straight = problem.straight_waypoints(data.start, data.goal)
    raw = make_solver("lm", problem, pl.options.solver).solve(data, w_straight)
    assert hard_cost(data, raw.w) > hard_cost(data, w_straight) * (1 + 1e-6)  # the trap
    r = pl.plan(data)
    assert not r.improved and "worse under the hard visibility test" in r.note
    np.testing.assert_allclose(r.w, w_straight, rtol=0, atol=1e-12)
    np.testing.assert_allclose(r.path[1:-1], w_straight.reshape(-1, 3), atol=1e-12)
    assert r.summary()["improved"] is False and r.summary()["note"] == r.note


@pytest.mark.parametrize("name", NAMES)
@pytest.mark.parametrize("sharpness", [0.1, 0.005])
def test_returned_hard_cost_never_above_the_start(name, sharpness):
    pl = planner(name, sharpness)
    for seed in (1, 2):
        d0 = cloud(seed=seed)
        data = pl.data(d0.points, d0.prior6, d0.start, d0.goal, d0.interest)
        problem, _ = pl.problem_and_solver()
        w0 = problem.straight_waypoints(data.start, data.goal)
        w0 = w0 + np.tile([0.0, -0.5, 0.3], K)  # a start off the straight line
        r = pl.plan(data, w0=w0)
        c_r, c_0 = hard_cost(data, r.w), hard_cost(data, w0)
        assert c_r <= c_0 * (1 + 1e-9)
        assert r.improved == (c_r < c_0 * (1 - 1e-9))


@pytest.mark.parametrize("sharpness", [0.1, 0.005])
def test_multistart_every_start_and_the_best_never_worse(sharpness):
    pl = planner("lm", sharpness, multistart=2)
    d0 = cloud()
    data = pl.data(d0.points, d0.prior6, d0.start, d0.goal, d0.interest)
    r = pl.plan(data)
    problem, _ = pl.problem_and_solver()
    w0 = problem.straight_waypoints(data.start, data.goal)
    assert hard_cost(data, r.w) <= hard_cost(data, w0) * (1 + 1e-9)
    assert len(r.multistart) == 3
    for e in r.multistart:
        start, end = np.array(e["initial_path"]), np.array(e["path"])
        c_end, c_start = hard_cost(data, end[1:-1]), hard_cost(data, start[1:-1])
        assert c_end <= c_start * (1 + 1e-9)
        assert e["improved"] == (c_end < c_start * (1 - 1e-9))


def test_multistart_picks_the_run_of_least_hard_cost():
    # a soft visibility ranks the runs differently from the hard test: the best is the
    # least hard cost (numpy reference), not the least smooth one
    pl = planner("lm", 0.005, multistart=4, continuation=False)
    d0 = cloud(seed=2)
    data = pl.data(d0.points, d0.prior6, d0.start, d0.goal, d0.interest)
    r = pl.plan(data)
    runs = [e for e in r.multistart if e["path"] is not None]
    hard = [hard_cost(data, np.array(e["path"])[1:-1]) for e in runs]
    best = [e["best"] for e in runs].index(True)
    assert hard[best] <= min(hard) * (1 + 1e-9)
    np.testing.assert_allclose([e["hard_cost"] for e in runs], hard, rtol=1e-9)
    assert hard_cost(data, r.w) <= min(hard) * (1 + 1e-9)


def test_multistart_with_continuation_never_worse_than_the_single_start():
    # run 0 of a multistart is the single solve (straight start, then the continuation):
    # ranking finished plans by their hard cost can only do as well or better
    d0 = cloud(seed=2)
    single, multi = planner("lm", 0.02), planner("lm", 0.02, multistart=3)
    data = single.data(d0.points, d0.prior6, d0.start, d0.goal, d0.interest)
    r1, rk = single.plan(data), multi.plan(data)
    assert hard_cost(data, rk.w) <= hard_cost(data, r1.w) * (1 + 1e-9)
    runs = [e for e in rk.multistart if e["path"] is not None]
    np.testing.assert_allclose(np.array(runs[0]["path"])[1:-1].ravel(), r1.w, atol=1e-9)


def test_run_reports_a_plan_that_did_not_improve(tmp_path, capsys):
    import json
    from pathlib import Path

    from nlpplan.app.cli import main

    out = tmp_path / "pc"
    config = Path(__file__).resolve().parents[2] / "configs/pointcloud.yaml"
    sets = ["scene.n_points=40", "path.waypoints=3", "visibility.sharpness=0.003",
            "visibility.continuation=false", "output.figures=false", "solver.compiled=false"]
    assert main(["run", str(config), "--out", str(out),
                 *[a for s in sets for a in ("--set", s)]]) == 0
    printed = capsys.readouterr().out
    result = json.loads((out / "result.json").read_text())
    o, s = result["optimized"], result["straight"]
    assert o["improved"] is False and "worse under the hard visibility test" in o["reason"]
    assert "did not improve" in printed
    np.testing.assert_allclose(o["path"], s["path"], rtol=0, atol=1e-12)
    assert o["cost"] == s["cost"]
    steps = result["receding"]["optimized"]["steps"]
    assert all(isinstance(st["improved"], bool) for st in steps if st["n_free"] > 0)
    assert all("improved" not in st for st in steps if st["n_free"] == 0)


@pytest.mark.compiler
@pytest.mark.slow
def test_export_keeps_a_feasible_plan_when_the_start_cuts_a_hard_obstacle(tmp_path):
    """The straight path goes through a hard sphere: the initial path is no fallback, so
    the C planner (like the Python one) returns the solver's feasible path."""
    import shutil
    import subprocess
    from pathlib import Path

    from nlpplan.app.cli import main
    from nlpplan.app.config import load_config
    from nlpplan.app.options import planner_options
    from nlpplan.app.scene import build_scene
    from nlpplan.codegen import build
    from nlpplan.scenes.scene import interest_point

    compiler = build.find_compiler()
    if compiler is None or shutil.which("make") is None:
        pytest.skip("needs a C compiler and make")
    config = Path(__file__).resolve().parents[2] / "configs/pointcloud.yaml"
    sets = ["scene.n_points=30", "path.waypoints=3", "solver.name=sqp",
            "solver.hessian=gauss-newton", "solver.max_iter=300",
            "obstacles=[{kind: sphere, center: [-5, 0.1, 0], radius: 0.8, margin: 0.3, "
            "hard: true}]"]
    out = tmp_path / "planner"
    assert main(["codegen", str(config), "--out", str(out),
                 *[a for s in sets for a in ("--set", s)]]) == 0
    make = subprocess.run(["make", f"CC={compiler}", "PROGRAM=plan_demo"], cwd=out,
                          capture_output=True, text=True)
    assert make.returncode == 0, make.stderr
    run = subprocess.run(["./plan_demo"], cwd=out, capture_output=True, text=True)
    assert run.returncode in (0, 2), run.stderr
    P = np.array([[float(v) for v in line.split()] for line in run.stdout.splitlines()])

    cfg = load_config(config, [*sets, "solver.compiled=false"])
    scene = build_scene(cfg)
    pl = Planner(planner_options(cfg), scene.n_points)
    data = pl.data(scene.points, scene.prior, scene.history[-1], cfg.path.goal,
                   interest_point(cfg.path.interest, scene.points))
    sol = pl.plan(data)
    problem, _ = pl.problem_and_solver()
    w0 = problem.straight_waypoints(data.start, data.goal)
    e0 = np.asarray(problem.constraints(w0, problem.pack(data))[0]).ravel()[3:]
    e = np.asarray(problem.constraints(sol.w, problem.pack(data))[0]).ravel()[3:]
    assert e0.max() > 0.5 and e.max() <= 1e-6  # straight infeasible, the plan feasible
    assert sol.improved and "did not improve" not in run.stderr
    np.testing.assert_allclose(P, sol.path, rtol=0, atol=1e-7)
