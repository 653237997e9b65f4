"""The C export of the pose-aware problem (``cost.poses: estimated``): the standalone planner
prints the Python SQP plan of the same marginal problem (look-at and an orientation mode),
links no CasADi or Python, takes the pose prior sigmas from a version-3 scene file and
refuses bad ones."""

from __future__ import annotations

import json
import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
from test_orientation_codegen import _python_plan  # the same config and start rotation

from nlpplan.app.cli import main
from nlpplan.app.config import load_config
from nlpplan.app.options import planner_options
from nlpplan.app.scene import build_scene
from nlpplan.codegen import build
from nlpplan.planner import Planner
from nlpplan.problem.marginal import MarginalViewPathProblem

ROOT = Path(__file__).resolve().parents[2]
CONFIG = ROOT / "configs/pointcloud.yaml"
COMPILER = build.find_compiler()
SMALL = ["scene.n_points=40", "path.waypoints=3", "receding.enabled=false", "solver.name=sqp",
         "solver.hessian=gauss-newton", "cost.poses=estimated",
         "cost.pose_prior_sigma=[0.03, 0.3]",
         # the C export solves once, at the configured sharpness: no continuation
         "visibility.continuation=false"]
MODES = {"look-at": [], "free": ["camera.orientation=free", "path.goal_orientation=free"]}
needs_cc = pytest.mark.skipif(COMPILER is None or shutil.which("make") is None,
                              reason="needs a C compiler and make")


def _sets(mode):
    return [*SMALL, *MODES[mode]]


def _export(out: Path, sets) -> None:
    assert main(["codegen", str(CONFIG), "--out", str(out),
                 *[a for s in sets for a in ("--set", s)]]) == 0


def test_export_writes_the_pose_aware_layout_and_a_version_4_scene(tmp_path):
    out = tmp_path / "planner"
    _export(out, _sets("look-at"))
    info = json.loads((out / "export.json").read_text())
    assert info["poses"] == "estimated"
    cfg = load_config(CONFIG, [*_sets("look-at"), "solver.compiled=false"])
    scene = build_scene(cfg)
    lay = MarginalViewPathProblem(Planner(planner_options(cfg), scene.n_points).shape(3)).layout
    src = (out / "nlpplan_planner.c").read_text()
    for name in ("rotation_sigma", "position_sigma", "scale"):
        assert re.search(rf"#define P_{name.upper()} {lay.slices[name].start}\b", src), name
    assert "#define NLPPLAN_POSE_AWARE 1" in (out / "nlpplan_planner.h").read_text()
    # the scene file: version 4, the sigmas on the line after n_eff (comments stripped)
    rows = [ln for ln in (out / "nlpplan_scene.txt").read_text().splitlines()
            if ln and not ln.startswith("#")]
    assert rows[0] == "nlpplan-scene 4"
    N = 40
    n_eff_row = 2 + 3 * N + 4  # tag, N K, 3N, start goal interest, scalars
    assert float(rows[n_eff_row]) == N
    assert [float(v) for v in rows[n_eff_row + 1].split()] == [0.03, 0.3]


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    if COMPILER is None or shutil.which("make") is None:
        pytest.skip("needs a C compiler and make")
    folders = {}
    for mode in MODES:
        out = tmp_path_factory.mktemp(f"pose-aware-{mode}") / "planner"
        _export(out, _sets(mode))
        make = subprocess.run(["make", f"CC={COMPILER}", "PROGRAM=plan_demo"], cwd=out,
                              capture_output=True, text=True)
        assert make.returncode == 0, make.stderr
        folders[mode] = out
    return folders


@pytest.mark.compiler
@pytest.mark.slow
@needs_cc
@pytest.mark.parametrize("mode", list(MODES))
def test_export_plans_as_the_python_sqp(exported, mode):
    out = exported[mode]
    run = subprocess.run(["./plan_demo"], cwd=out, capture_output=True, text=True)
    assert run.returncode in (0, 2), run.stderr
    rows = [[float(v) for v in line.split()] for line in run.stdout.splitlines()]
    # the export's arithmetic: CasADi's products of the pose coupling (numpy's round
    # differently, and the SQP stops within its tolerance elsewhere: 6e-7 here)
    planner, data, sol = _python_plan(_sets(mode), coupling="casadi")
    assert planner.problem_and_solver()[0].pose_aware
    M = sol.path.shape[0]
    np.testing.assert_allclose(np.array(rows[:M]), sol.path, rtol=0, atol=1e-8)
    if mode != "look-at":
        np.testing.assert_allclose(np.array(rows[M:]).reshape(M, 3, 3), sol.rotations,
                                   rtol=0, atol=1e-8)
    w_line = planner.problem_and_solver()[0].straight_waypoints(data.start, data.goal)
    assert np.max(np.abs(sol.path[1:-1].ravel() - w_line)) > 0.05  # a plan, not the line
    # the reported hard C is the planner's marginal one (the never-worse test's)
    hard = float(run.stderr.split("hard-visibility C = ")[1].split()[0])
    assert hard == pytest.approx(planner.evaluate(sol.w, data)["cost"], rel=1e-9)


@pytest.mark.compiler
@pytest.mark.slow
@needs_cc
def test_export_links_no_casadi_or_python_and_checks_the_pose_prior(exported, tmp_path):
    out = exported["look-at"]
    if shutil.which("ldd"):
        libs = subprocess.run(["ldd", str(out / "plan_demo")], capture_output=True,
                              text=True).stdout.lower()
        assert "casadi" not in libs and "python" not in libs
    text = (out / "nlpplan_scene.txt").read_text()
    lines = text.splitlines()
    i = lines.index("0.03 0.3")

    def run(new_lines):
        f = tmp_path / "scene.txt"
        f.write_text("\n".join(new_lines) + "\n")
        return subprocess.run([str(out / "plan_demo"), str(f)], capture_output=True, text=True)

    bad = run(lines[:i] + ["0.0 0.3"] + lines[i + 1:])  # a sigma not > 0
    assert bad.returncode == 1 and "bad input" in bad.stderr
    # a version-3 file (no sigmas) is refused by name
    v3 = [ln.replace("nlpplan-scene 4", "nlpplan-scene 3") for ln in lines[:i] + lines[i + 1:]]
    old = run(v3)
    assert old.returncode == 1 and "version 4" in old.stderr
    # the planner depends on the sigmas: a tighter prior gives a smaller marginal U
    tight = run(lines[:i] + ["1e-06 1e-05"] + lines[i + 1:])
    base = run(lines)
    U = [float(r.stderr.split("U = ")[1].split(",")[0]) for r in (tight, base)]
    assert U[0] < U[1]
