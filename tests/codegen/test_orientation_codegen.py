"""Orientation modes compiled: the compiled problem and the standalone C export plan as the
Python problem does (every mode)."""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

from nlpplan.app.cli import main
from nlpplan.app.config import load_config
from nlpplan.app.options import planner_options
from nlpplan.app.scene import build_scene
from nlpplan.codegen import build
from nlpplan.codegen.backend import ProblemBuilder
from nlpplan.codegen.compiled import CompiledProblem
from nlpplan.planner import Planner
from nlpplan.problem import ViewPathProblem
from nlpplan.scenes.scene import interest_point

ROOT = Path(__file__).resolve().parents[2]
COMPILER = build.find_compiler()
SMALL = ["scene.n_points=40", "path.waypoints=3", "receding.enabled=false"]
MODES = [("yaw", "look-at"), ("yaw-pitch", "look-at"), ("free", "free")]
needs_cc = pytest.mark.skipif(COMPILER is None or shutil.which("make") is None,
                              reason="needs a C compiler and make")


@pytest.fixture(scope="module", autouse=True)
def cache(tmp_path_factory):
    folder = tmp_path_factory.mktemp("nlpplan-cache")
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("NLPPLAN_CACHE", str(folder))
        yield folder


def _sets(mode, goal):
    return [*SMALL, f"camera.orientation={mode}", f"path.goal_orientation={goal}",
            "camera.pitch_limits=[-0.3, 0.3]", "solver.name=sqp",
            "solver.hessian=gauss-newton",
            # the C export solves once, at the configured sharpness: no continuation
            "visibility.continuation=false"]


def _python_plan(sets, config="configs/pointcloud.yaml", coupling="numpy"):
    """The Python plan of the config, from the start camera's real rotation (what runs and
    the export pass: the scene's last history camera), solved from the straight path as
    the export solves (a given start: not staged from the simpler mode's plan);
    ``coupling``: the estimated-pose problems' (``codegen.backend.ProblemBuilder``)."""
    cfg = load_config(ROOT / config, [*sets, "solver.compiled=false"])
    scene = build_scene(cfg)
    planner = Planner(planner_options(cfg), scene.n_points,
                      builder=ProblemBuilder(compiled=False, coupling=coupling))
    data = planner.data(scene.points, scene.prior, scene.history[-1], cfg.path.goal,
                        interest_point(cfg.path.interest, scene.points),
                        start_rotation=scene.history_rotations[-1])
    w0 = planner.problem_and_solver()[0].straight_waypoints(data.start, data.goal)
    return planner, data, planner.plan(data, w0)


@pytest.mark.compiler
@needs_cc
@pytest.mark.parametrize("mode, goal", MODES)
def test_compiled_problem_equals_the_virtual_machine(mode, goal):
    planner, data, sol = _python_plan(_sets(mode, goal))
    problem = planner.problem_and_solver()[0]
    assert isinstance(problem, ViewPathProblem)
    cp = CompiledProblem(problem, COMPILER, exact_hessian=True)
    p = ca.DM(problem.pack(data))
    x = ca.DM(sol.w)
    for name in ("cost", "gradient", "residual_jac", "gn_hessian", "evaluate_hard",
                 "hessian"):
        for a, b in zip(getattr(cp, name).call([x, p]), getattr(problem, name).call([x, p]),
                        strict=True):
            a, b = np.asarray(a), np.asarray(b)
            np.testing.assert_allclose(a, b, rtol=1e-11, atol=1e-12 * max(1, np.abs(b).max()))


@pytest.mark.compiler
@pytest.mark.slow
@needs_cc
@pytest.mark.parametrize("mode, goal", MODES)
def test_export_plans_as_python(mode, goal, tmp_path):
    sets = _sets(mode, goal)
    out = tmp_path / "planner"
    assert main(["codegen", str(ROOT / "configs/pointcloud.yaml"), "--out", str(out),
                 *[a for s in sets for a in ("--set", s)]]) == 0
    make = subprocess.run(["make", f"CC={COMPILER}", "PROGRAM=plan_demo"], cwd=out,
                          capture_output=True, text=True)
    assert make.returncode == 0, make.stderr
    run = subprocess.run(["./plan_demo"], cwd=out, capture_output=True, text=True)
    assert run.returncode in (0, 2), run.stderr
    rows = [[float(v) for v in line.split()] for line in run.stdout.splitlines()]
    planner, data, sol = _python_plan(sets)
    M = sol.path.shape[0]
    P, R = np.array(rows[:M]), np.array(rows[M:]).reshape(M, 3, 3)
    np.testing.assert_allclose(P, sol.path, rtol=0, atol=1e-8)
    np.testing.assert_allclose(R, sol.rotations, rtol=0, atol=1e-8)
    w_line = planner.problem_and_solver()[0].straight_waypoints(data.start, data.goal)
    assert np.max(np.abs(sol.path[1:-1].ravel() - w_line)) > 0.05  # a plan, not the line


def _heading_rows(psi, pitch):
    """Zero-roll world-to-camera rotation (z up) of heading ``psi``, pitch ``pitch``: the
    look-at rotation towards that direction, from the definition (rows x_c, y_c, z_c)."""
    z = np.array([np.cos(pitch) * np.cos(psi), np.cos(pitch) * np.sin(psi), np.sin(pitch)])
    x = np.cross(z, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    return np.vstack([x, np.cross(z, x), z])


# (orientation, goal orientation, extra settings): gamma > 0 in every mode, a given goal
# rotation in the yaw modes and in free, max_turn once
TURNING_CASES = [
    ("look-at", "look-at", ["cost.gamma=2e-4", "camera.max_turn=0.6"]),
    ("yaw", "given", ["cost.gamma=2e-4", "camera.pitch=0.05"]),
    ("yaw-pitch", "free", ["cost.gamma=2e-4"]),
    ("free", "given", ["cost.gamma=2e-4"]),
]


def _turning_sets(mode, goal, extra):
    sets = [*_sets(mode, goal), *extra]
    if goal == "given":
        pitch = 0.05 if mode == "yaw" else 0.1
        R = _heading_rows(2.8, pitch)
        sets.append("path.goal_rotation=" + str(R.tolist()))
    return sets


@pytest.mark.compiler
@pytest.mark.slow
@needs_cc
@pytest.mark.parametrize("mode, goal, extra", TURNING_CASES,
                         ids=[f"{m}-{g}" for m, g, _ in TURNING_CASES])
def test_export_with_the_turning_cost_plans_as_python(mode, goal, extra, tmp_path):
    sets = _turning_sets(mode, goal, extra)
    out = tmp_path / "planner"
    assert main(["codegen", str(ROOT / "configs/pointcloud.yaml"), "--out", str(out),
                 *[a for s in sets for a in ("--set", s)]]) == 0
    assert (out / "nlpplan_scene.txt").read_text().count("nlpplan-scene 3") == 2
    make = subprocess.run(["make", f"CC={COMPILER}", "PROGRAM=plan_demo"], cwd=out,
                          capture_output=True, text=True)
    assert make.returncode == 0, make.stderr
    run = subprocess.run(["./plan_demo"], cwd=out, capture_output=True, text=True)
    assert run.returncode in (0, 2), run.stderr
    rows = [[float(v) for v in line.split()] for line in run.stdout.splitlines()]
    planner, data, sol = _python_plan(sets)
    M = sol.path.shape[0]
    P, R = np.array(rows[:M]), np.array(rows[M:]).reshape(M, 3, 3)
    np.testing.assert_allclose(P, sol.path, rtol=0, atol=1e-8)
    np.testing.assert_allclose(R, sol.rotations, rtol=0, atol=1e-8)
    assert sol.improved  # a plan, not the initial path
    if goal == "given":
        np.testing.assert_allclose(R[-1], data.goal_rotation, atol=1e-15)
    # the same scene as a version-2 file (no gamma, look-at start rotation) still reads
    v3 = (out / "nlpplan_scene.txt").read_text().splitlines()
    body = [ln for ln in v3 if not ln.startswith("#")]
    (out / "v2.txt").write_text("\n".join(["nlpplan-scene 2", *body[1:-7]]) + "\n")
    run2 = subprocess.run(["./plan_demo", "v2.txt"], cwd=out, capture_output=True, text=True)
    if goal == "given":  # no goal rotation in a version-2 file: refused as bad input
        assert run2.returncode == 1 and "bad input" in run2.stderr
    else:
        assert run2.returncode in (0, 2), run2.stderr
    # a start rotation that is none, and (yaw) a goal rotation the camera cannot take
    start_row = len(body) - 6
    bad = body.copy()
    bad[start_row] = " ".join(repr(1.01 * float(v)) for v in bad[start_row].split())
    variants = [bad]
    if mode == "yaw":
        rolled = body.copy()
        Rg = np.array([[float(v) for v in ln.split()] for ln in body[-3:]])
        c, s_ = np.cos(0.1), np.sin(0.1)
        Rg = np.array([[c, s_, 0], [-s_, c, 0], [0, 0, 1.0]]) @ Rg  # a roll of 0.1 rad
        rolled[-3:] = [" ".join(repr(float(v)) for v in row) for row in Rg]
        variants.append(rolled)
    for lines in variants:
        (out / "bad.txt").write_text("\n".join(lines) + "\n")
        run3 = subprocess.run(["./plan_demo", "bad.txt"], cwd=out, capture_output=True,
                              text=True)
        assert run3.returncode == 1 and "bad input" in run3.stderr
