"""The C export's never-worse guard has the Python guard's rules (``planner.guard``):
camera.max_turn below the straight path's largest turn, compiled and run."""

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
from nlpplan.planner import Planner, guard
from nlpplan.scenes.scene import interest_point

REPO = Path(__file__).resolve().parents[2]
CONFIG = REPO / "configs/pointcloud.yaml"


def export_and_run(tmp_path, sets):
    compiler = build.find_compiler()
    if compiler is None or shutil.which("make") is None:
        pytest.skip("needs a C compiler and make")
    out = tmp_path / "planner"
    assert main(["codegen", str(CONFIG), "--out", str(out),
                 *[a for s in sets for a in ("--set", s)]]) == 0
    make = subprocess.run(["make", f"CC={compiler}", "PROGRAM=plan_demo"], cwd=out,
                          capture_output=True, text=True)
    assert make.returncode == 0, make.stderr
    return subprocess.run(["./plan_demo"], cwd=out, capture_output=True, text=True)


def python_plan(sets):
    cfg = load_config(CONFIG, [*sets, "solver.compiled=false"])
    scene = build_scene(cfg)
    pl = Planner(planner_options(cfg), scene.n_points)
    data = pl.data(scene.points, scene.prior, scene.history[-1], cfg.path.goal,
                   interest_point(cfg.path.interest, scene.points))
    return pl, data, pl.plan(data)


@pytest.mark.compiler
@pytest.mark.slow
def test_export_returns_the_start_when_max_turn_cannot_be_kept(tmp_path):
    sets = ["scene.n_points=30", "path.waypoints=3", "solver.name=sqp",
            "solver.hessian=gauss-newton", "camera.max_turn=0.1"]
    run = export_and_run(tmp_path, sets)
    assert run.returncode == 2, run.stderr  # a path printed that breaks a hard constraint
    rows = [[float(v) for v in line.split()] for line in run.stdout.splitlines()]
    P = np.array([r for r in rows if len(r) == 3])  # the path (then 9 numbers a rotation)
    pl, data, sol = python_plan(sets)
    problem, _ = pl.problem_and_solver()
    w0 = problem.straight_waypoints(data.start, data.goal)
    # both guards return the straight path, which breaks max_turn
    np.testing.assert_allclose(P, problem.path(w0, data.start, data.goal), rtol=0, atol=1e-12)
    np.testing.assert_allclose(sol.path, P, rtol=0, atol=1e-12)
    assert sol.status.value == "infeasible" and not sol.improved
    lines = run.stderr.splitlines()
    assert lines[0].startswith("breaks a hard constraint: C = ")
    assert ("guard: the solver's path breaks a hard constraint no less than the initial "
            "path: the initial path is returned") in lines
    # the excess (turn measure over 4 sin^2(0.1 / 2)) the Python guard computes, independent
    # of the C code: from the straight path's rotations
    R = problem.rotations(w0, data)
    phi = 3.0 - np.einsum("kij,kij->k", R[1:], R[:-1])  # |R_a - R_b|_F^2 / 2 = 3 - tr
    want = phi.max() - 4.0 * np.sin(0.05) ** 2
    found = guard.broken_constraints(problem, problem.initial_variables(w0, data), data,
                                     problem.pack(data), np.inf)
    assert found["max_turn"][0] == pytest.approx(want, rel=1e-9)
    assert f"the printed path breaks camera.max_turn by {want:.6g} (the initial path breaks " \
           "it too)" in lines
