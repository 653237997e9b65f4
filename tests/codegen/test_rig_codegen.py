"""The C export of a rig: the rig compiled into the planner and recorded in the scene file;
its plan equals the Python plan of the same config (``configs/stereo.yaml``, a stereo
pair with a third camera pitched down, in the yaw mode)."""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
from test_orientation_codegen import _python_plan as orientation_python_plan

from nlpplan.app.cli import main
from nlpplan.codegen import build

ROOT = Path(__file__).resolve().parents[2]
COMPILER = build.find_compiler()
SETS = ["path.waypoints=3", "camera.orientation=yaw", "solver.name=sqp",
        "solver.hessian=gauss-newton", "visibility.continuation=false",
        "output.figures=false",
        "rig=[{position: [0, 0, 0]}, {position: [0.12, 0, 0], sigma: 1.5},"
        " {rotation: [[1, 0, 0], [0, 0.9553364891, 0.2955202067],"
        " [0, -0.2955202067, 0.9553364891]], position: [0.06, 0.05, 0], fx: 400}]"]


@pytest.fixture(scope="module", autouse=True)
def cache(tmp_path_factory):
    folder = tmp_path_factory.mktemp("nlpplan-cache")
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("NLPPLAN_CACHE", str(folder))
        yield folder


def _python_plan():
    return orientation_python_plan(SETS, "configs/stereo.yaml")


@pytest.mark.compiler
@pytest.mark.slow
@pytest.mark.skipif(COMPILER is None or shutil.which("make") is None,
                    reason="needs a C compiler and make")
def test_rig_export_plans_as_python(tmp_path):
    out = tmp_path / "planner"
    assert main(["codegen", str(ROOT / "configs/stereo.yaml"), "--out", str(out),
                 *[a for s in SETS for a in ("--set", s)]]) == 0
    text = (out / "nlpplan_scene.txt").read_text()
    lines = text.splitlines()
    head = lines.index("rig 3")
    rig_rows = [ln.split() for ln in lines[head + 1:]]
    assert len(rig_rows) == 3 and float(rig_rows[2][1]) == 400.0  # camera 2's fx
    make = subprocess.run(["make", f"CC={COMPILER}", "PROGRAM=plan_demo"], cwd=out,
                          capture_output=True, text=True)
    assert make.returncode == 0, make.stderr
    run = subprocess.run(["./plan_demo"], cwd=out, capture_output=True, text=True)
    assert run.returncode in (0, 2), run.stderr
    rows = [[float(v) for v in line.split()] for line in run.stdout.splitlines()]
    planner, data, sol = _python_plan()
    M = sol.path.shape[0]
    P, R = np.array(rows[:M]), np.array(rows[M:]).reshape(M, 3, 3)
    np.testing.assert_allclose(P, sol.path, rtol=0, atol=1e-8)
    np.testing.assert_allclose(R, sol.rotations, rtol=0, atol=1e-8)
    w_line = planner.problem_and_solver()[0].straight_waypoints(data.start, data.goal)
    assert np.max(np.abs(sol.path[1:-1].ravel() - w_line)) > 0.05  # a plan, not the line
    # the rig is compiled in: a scene whose rig differs (an extrinsic, a camera less, no
    # rig section) is refused, naming what differs; the same numbers written otherwise pass
    moved = [*lines[:head + 2], " ".join([*rig_rows[1][:-3], "0.13", "0", "0"]),
             *lines[head + 3:]]
    fewer = [*lines[:head], "rig 2", *lines[head + 1:head + 3]]
    cases = {"moved.txt": (moved, "differs"), "fewer.txt": (fewer, "rig of 2 cameras"),
             "none.txt": (lines[:head], "no rig section")}
    for name, (rows_, word) in cases.items():
        (out / name).write_text("\n".join(rows_) + "\n")
        bad = subprocess.run(["./plan_demo", name], cwd=out, capture_output=True, text=True)
        assert bad.returncode == 1 and word in bad.stderr, (name, bad.stderr)
        assert bad.stdout == ""
    same = [*lines[:head + 2], " ".join(rig_rows[1][:-3] + ["1.2e-1", "0.0", "0"]),
            *lines[head + 3:]]
    assert rig_rows[1][-3:] == ["0.12", "0.0", "0.0"]
    (out / "same.txt").write_text("\n".join(same) + "\n")
    again = subprocess.run(["./plan_demo", "same.txt"], cwd=out, capture_output=True,
                           text=True)
    assert again.returncode == run.returncode and again.stdout == run.stdout, again.stderr
