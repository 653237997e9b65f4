"""The never-worse guard over every hard constraint and finiteness (``planner.guard``):
camera.max_turn below the straight path's largest turn (SQP, IPOPT at max_iter), paths
far away, non-finite or with degenerate rotations, the bound note, the exit codes."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from nlpplan.app.cli import main
from nlpplan.app.experiment import check_result
from nlpplan.errors import ResultError
from nlpplan.planner import guard
from nlpplan.solvers import SolveStatus

REPO = Path(__file__).resolve().parents[2]
CONFIG = REPO / "configs/pointcloud.yaml"
BASE = ["scene.n_points=40", "receding.enabled=false", "output.figures=false",
        "solver.compiled=false"]


def turns_of(rotations) -> np.ndarray:
    """Angles [rad] between consecutive rotations, from the trace (independent of
    ``cost.turn_measures``)."""
    R = np.asarray(rotations, float)
    c = (np.einsum("kij,kij->k", R[1:], R[:-1]) - 1.0) / 2.0
    return np.arccos(np.clip(c, -1.0, 1.0))


def run(tmp_path, capsys, sets):
    out = tmp_path / "run"
    rc = main(["run", str(CONFIG), "--out", str(out),
               *[a for s in BASE + sets for a in ("--set", s)]])
    captured = capsys.readouterr()
    result = json.loads((out / "result.json").read_text()) if out.exists() else None
    return rc, captured.out, captured.err, result


@pytest.mark.slow
@pytest.mark.parametrize("solver", [["solver.name=sqp", "solver.hessian=gauss-newton"],
                                    ["solver.name=ipopt", "solver.max_iter=30"]])
def test_max_turn_below_the_straight_paths_turn_is_reported(tmp_path, capsys, solver):
    rc, printed, err, result = run(tmp_path, capsys, ["camera.max_turn=0.1", *solver])
    o, s = result["optimized"], result["straight"]
    straight_turns = turns_of(s["rotations"])
    assert straight_turns.max() > 0.1  # the start breaks the constraint
    # the start breaks it too: reported, exit 0 (no path keeps it; the start is returned
    # unless the solver's path breaks it less)
    assert rc == 0, err
    assert o["status"] == "infeasible" and set(o["breaks"]) == {"max_turn"}
    j = int(np.argmax(turns_of(o["rotations"])))
    worst = turns_of(o["rotations"])[j]
    assert worst <= straight_turns.max() + 1e-9
    line = (f"  the plan breaks a hard constraint: camera.max_turn (0.1 rad): the turn from "
            f"camera {j} to {j + 1} is {worst:.6g} rad (the straight path breaks it too)")
    assert line in printed.splitlines()
    assert o["improved"] is False and "the start path is returned" in o["reason"]
    np.testing.assert_allclose(o["path"], s["path"], rtol=0, atol=1e-12)
    assert math.isfinite(o["cost"]) and o["cost"] == s["cost"]
    note = result["bound"]["note"]
    assert note.startswith("the straight path breaks camera.max_turn (0.1 rad): the turn "
                           "from camera") and "hard obstacle" not in note
    assert result["bound"]["L"] is None  # not applied
    assert (tmp_path / "run" / "trajectory_tum.txt").is_file()


@pytest.mark.slow
def test_a_feasible_max_turn_plan_keeps_it(tmp_path, capsys):
    rc, printed, err, result = run(tmp_path, capsys, ["camera.max_turn=0.45",
                                                      "solver.name=sqp",
                                                      "solver.hessian=gauss-newton"])
    o, s = result["optimized"], result["straight"]
    assert rc == 0, err
    assert turns_of(s["rotations"]).max() > 0.45
    assert turns_of(o["rotations"]).max() <= 0.45 + 1e-6
    assert o["breaks"] == {} and o["improved"] is True and o["status"] == "success"
    assert o["cost"] < s["cost"]
    assert "breaks a hard constraint" not in printed


def test_a_plan_that_breaks_what_the_straight_path_keeps_fails_the_run():
    result = {"name": "x", "u_prior": 1.0,
              "optimized": {"breaks": {"max_turn": "camera.max_turn (0.1 rad): ..."}},
              "straight": {"breaks": {}}}
    with pytest.raises(ResultError, match=r"x: the plan breaks camera.max_turn \(0.1 rad\)"
                                          r": \.\.\., which the straight path keeps"):
        check_result(result)
    result["straight"]["breaks"] = {"max_turn": "..."}
    check_result(result)  # the start breaks it too: reported, not failed


# --------------------------------------------------------------------------------------
# candidates that are no plan: far, not finite, degenerate rotations


@pytest.fixture(scope="module")
def planned():
    from nlpplan.app.config import load_config
    from nlpplan.app.options import planner_options
    from nlpplan.app.scene import build_scene
    from nlpplan.planner import Planner
    from nlpplan.scenes.scene import interest_point

    cfg = load_config(CONFIG, BASE + ["camera.orientation=free", "solver.name=lm"])
    scene = build_scene(cfg)
    pl = Planner(planner_options(cfg), scene.n_points)
    data = pl.data(scene.points, scene.prior, scene.history[-1], cfg.path.goal,
                   interest_point(cfg.path.interest, scene.points))
    return pl, data


def guarded(pl, data, w_plan):
    problem, solver = pl.problem_and_solver()
    w0 = problem.initial_variables(problem.straight_waypoints(data.start, data.goal), data)
    p = problem.pack(data)
    with np.errstate(all="ignore"):
        sol = solver.result(w_plan, data, p, SolveStatus.SUCCESS, "test", 1, 0.0, [])
    return w0, guard.never_worse(solver, sol, data, w0, lambda w: pl.hard_cost(w, data))


def test_a_path_far_away_is_no_plan(planned):
    pl, data = planned
    problem, _ = pl.problem_and_solver()
    w0 = problem.initial_variables(problem.straight_waypoints(data.start, data.goal), data)
    far = w0.copy()
    far[3:6] = [1e11, 0.0, 0.0]
    _, r = guarded(pl, data, far)
    assert not r.improved
    np.testing.assert_array_equal(r.w, w0)
    size = max(np.linalg.norm(np.vstack([data.points, data.goal, data.interest])
                              - data.start, axis=1))
    assert f"more than 1e+06 times the scene's size ({size:.3g})" in r.note
    assert "the start path is returned" in r.note
    assert r.extra["guard"][-1]["invalid"] and r.extra["guard"][0]["chosen"]


def test_a_non_finite_path_is_no_plan(planned):
    pl, data = planned
    problem, _ = pl.problem_and_solver()
    w0 = problem.initial_variables(problem.straight_waypoints(data.start, data.goal), data)
    bad = w0.copy()
    bad[4] = np.nan
    _, r = guarded(pl, data, bad)
    assert not r.improved and r.status.value == "nonfinite"
    assert "its variables are not finite" in r.note
    assert np.all(np.isfinite(r.w))


def test_a_camera_on_the_interest_point_is_no_plan(planned):
    pl, data = planned
    problem, _ = pl.problem_and_solver()
    w0 = problem.initial_variables(problem.straight_waypoints(data.start, data.goal), data)
    bad = w0.copy()
    bad[3:6] = np.asarray(data.interest) + [1e-10, 0.0, 0.0]
    R = problem.rotations(bad, data)[2]
    assert abs(np.linalg.det(R) - 1.0) > 0.1  # the look-at rotation degenerates there
    _, r = guarded(pl, data, bad)
    assert not r.improved
    assert "camera 2's rotation is degenerate (det" in r.note
    np.testing.assert_array_equal(r.w, w0)


def test_choose_prefers_feasible_then_least_cost_then_less_breaking():
    A = guard.Assessment
    start = A("start path", np.zeros(1), broken={"max_turn": (0.5, "t")}, cost=1.0)
    worse_turn = A("plan", np.zeros(1), broken={"max_turn": (0.7, "t")}, cost=0.1)
    less_turn = A("plan", np.zeros(1), broken={"max_turn": (0.2, "t")}, cost=5.0)
    other = A("plan", np.zeros(1), broken={"obstacles[0]": (0.1, "o")}, cost=0.1)
    feasible = A("ref", np.zeros(1), cost=3.0)
    cheaper = A("plan", np.zeros(1), cost=2.0)
    invalid = A("plan", np.zeros(1), invalid="far")
    assert guard.choose([start, worse_turn]) == 0
    assert guard.choose([start, less_turn]) == 1
    assert guard.choose([start, other]) == 0  # incomparable: the earlier one
    assert guard.choose([start, feasible, cheaper]) == 2
    assert guard.choose([start, cheaper, feasible]) == 1
    assert guard.choose([start, invalid]) == 0
    assert guard.choose([feasible, A("plan", np.zeros(1), cost=3.0)]) == 0  # a tie


def test_a_better_reference_is_returned(planned):
    # a plan of another solve passed as a reference beats a one-iteration solve
    import dataclasses

    from nlpplan.planner import Planner, Reference

    pl, data = planned
    good = pl.plan(data)
    opts = pl.options
    short = Planner(dataclasses.replace(opts, solver=dataclasses.replace(opts.solver,
                                                                         max_iter=1)),
                    pl.n_points)
    alone = short.plan(data)
    assert pl.hard_cost(alone.w, data) > pl.hard_cost(good.w, data)
    r = short.plan(data, references=[Reference("earlier plan", good.w)])
    np.testing.assert_array_equal(r.w, good.w)
    assert r.improved and r.note.endswith("; the earlier plan is returned")
    names = [g["name"] for g in r.extra["guard"]]  # staged: the stages' plans are there too
    assert names[0] == "start path" and names[-1] == "optimizer's path"
    assert "earlier plan" in names and "straight path" in names
    assert [g["name"] for g in r.extra["guard"] if g["chosen"]] == ["earlier plan"]
