"""The C export runs the Python planner's sharpness continuation (the schedule of
``nlpplan.solvers.continuation``) and prints the Python plan with continuation; with
``visibility.continuation: false`` it solves once, as Python does then."""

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
from nlpplan.codegen.export import continuation_macros
from nlpplan.errors import ConfigError
from nlpplan.planner import Planner
from nlpplan.scenes.scene import interest_point
from nlpplan.solvers.continuation import CONTINUATION_FACTOR

ROOT = Path(__file__).resolve().parents[2]
COMPILER = build.find_compiler()
needs_cc = pytest.mark.skipif(COMPILER is None or shutil.which("make") is None,
                              reason="needs a C compiler and make")
# A soft start (sharpness 0.01): Python's continuation re-solves twice on this scene.
SETS = ["scene.n_points=40", "path.waypoints=3", "solver.name=sqp",
        "solver.hessian=gauss-newton", "visibility.sharpness=0.01"]


@pytest.fixture(scope="module", autouse=True)
def cache(tmp_path_factory):
    """A fresh compile cache for this module (never the user's)."""
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("NLPPLAN_CACHE", str(tmp_path_factory.mktemp("nlpplan-cache")))
        yield


def _python_plan(*extra):
    cfg = load_config(ROOT / "configs/pointcloud.yaml", [*SETS, "solver.compiled=false", *extra])
    scene = build_scene(cfg)
    planner = Planner(planner_options(cfg), scene.n_points)
    data = planner.data(scene.points, scene.prior, scene.history[-1], cfg.path.goal,
                        interest_point(cfg.path.interest, scene.points))
    return planner.plan(data)


def _export_and_run(out: Path, *extra):
    sets = [*SETS, *extra]
    assert main(["codegen", str(ROOT / "configs/pointcloud.yaml"), "--out", str(out),
                 *[a for s in sets for a in ("--set", s)]]) == 0
    make = subprocess.run(["make", f"CC={COMPILER}", "PROGRAM=plan_demo"], cwd=out,
                          capture_output=True, text=True)
    assert make.returncode == 0, make.stderr
    run = subprocess.run(["./plan_demo"], cwd=out, capture_output=True, text=True)
    assert run.returncode == 0, run.stderr
    P = np.array([[float(v) for v in line.split()] for line in run.stdout.splitlines()])
    line = next(s for s in run.stderr.splitlines() if s.startswith("continuation:"))
    solves, sharpness = int(line.split()[1]), float(line.split()[-1])
    return P, solves, sharpness


@pytest.mark.compiler
@pytest.mark.slow
@needs_cc
def test_export_runs_the_continuation_and_plans_as_python(tmp_path):
    sol = _python_plan()
    stages = sol.extra["continuation"]
    assert len(stages) == 3 and stages[0]["gap"] > 0.5  # the continuation matters here
    P, solves, sharpness = _export_and_run(tmp_path / "planner")
    assert solves == len(stages)
    assert sharpness == 0.01 * CONTINUATION_FACTOR ** 2 == stages[-1]["sharpness"]
    np.testing.assert_allclose(P, sol.path, rtol=0, atol=1e-8)
    once = _python_plan("visibility.continuation=false")
    assert np.max(np.abs(once.path - sol.path)) > 1e-3  # the two Python plans differ


@pytest.mark.compiler
@pytest.mark.slow
@needs_cc
def test_export_without_continuation_solves_once_as_python(tmp_path):
    sol = _python_plan("visibility.continuation=false")
    P, solves, sharpness = _export_and_run(tmp_path / "planner", "visibility.continuation=false")
    assert (solves, sharpness) == (1, 0.01)
    assert "#define NLPPLAN_CONTINUATION 0" in (tmp_path / "planner/nlpplan_planner.h").read_text()
    np.testing.assert_allclose(P, sol.path, rtol=0, atol=1e-8)


@pytest.mark.parametrize("bad", [0.0, -1e-3, float("nan"), float("inf")])
def test_continuation_gap_tol_must_be_positive(bad):
    with pytest.raises(ConfigError, match="gap_tol"):
        continuation_macros(bad)
