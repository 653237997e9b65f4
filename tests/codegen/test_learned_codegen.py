"""The C export with the learned visibility model: the scene file carries every point's 7
parameters and the 2 globals, the exported C reads them and plans as Python does (the
Python SQP from the same start), and rejects a scene file without them or with a bad
direction."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
from colmap_synth import wall_points, write_model  # noqa: E402

from nlpplan.app.cli import main  # noqa: E402
from nlpplan.app.config import load_config  # noqa: E402
from nlpplan.app.options import planner_options  # noqa: E402
from nlpplan.app.scene import build_scene  # noqa: E402
from nlpplan.codegen import build  # noqa: E402
from nlpplan.planner import Planner  # noqa: E402
from nlpplan.scenes.scene import interest_point  # noqa: E402

COMPILER = build.find_compiler()
needs_cc = pytest.mark.skipif(COMPILER is None or shutil.which("make") is None,
                              reason="needs a C compiler and make")
CONFIG = """name: learned_export
seed: 0
camera: {{sigma: 1.0, up: [0, -1, 0]}}
scene: {{kind: colmap, path: {model}}}
path: {{goal: [6.0, 0.0, 0.0], waypoints: 2}}
cost: {{alpha: 1.0e-5, q: 2}}
visibility: {{continuation: false}}
solver: {{name: sqp, hessian: gauss-newton, max_iter: 100}}
output: {{figures: false}}
"""


@pytest.fixture(scope="module")
def config(tmp_path_factory):
    folder = tmp_path_factory.mktemp("learned_export")
    write_model(folder / "m", [f"im{k:02d}.png" for k in range(8)], [1] * 8, X=wall_points(30),
                miss=0.35, spacing=0.6)
    path = folder / "learned.yaml"
    path.write_text(CONFIG.format(model=folder / "m"))
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("NLPPLAN_CACHE", str(folder / "cache"))
        yield path


def _python_plan(path):
    cfg = load_config(path, ["solver.compiled=false"])
    scene = build_scene(cfg)
    planner = Planner(planner_options(cfg), scene.n_points)
    data = planner.data(scene.points, scene.prior, scene.history[-1], cfg.path.goal,
                        interest_point(cfg.path.interest, scene.points),
                        start_rotation=scene.history_rotations[-1], **scene.visibility_data())
    w0 = planner.problem_and_solver()[0].straight_waypoints(data.start, data.goal)
    return scene, planner, data, planner.plan(data, w0)


def _run(out, scene_file="nlpplan_scene.txt"):
    return subprocess.run(["./plan_demo", scene_file], cwd=out, capture_output=True, text=True)


@pytest.mark.compiler
@pytest.mark.slow
@needs_cc
def test_export_plans_as_python_with_learned(config, tmp_path):
    out = tmp_path / "planner"
    assert main(["codegen", str(config), "--out", str(out)]) == 0
    text = (out / "nlpplan_scene.txt").read_text()
    assert "nlpplan-scene 5" in text and "#define NLPPLAN_LEARNED 1" in (
        out / "nlpplan_planner.h").read_text()
    scene, planner, data, sol = _python_plan(config)
    # the scene file's last N + 1 lines: the fit's parameters and globals, exactly
    n = scene.n_points
    lines = text.strip().splitlines()
    rows = [[float(v) for v in line.split()] for line in lines[-n - 1:]]
    np.testing.assert_array_equal(np.array(rows[:n]), scene.visibility.params)
    assert rows[n] == [scene.visibility.far_coef, scene.visibility.axis_coef]
    make = subprocess.run(["make", f"CC={COMPILER}", "PROGRAM=plan_demo"], cwd=out,
                          capture_output=True, text=True)
    assert make.returncode == 0, make.stderr
    run = _run(out)
    assert run.returncode in (0, 2), run.stderr
    P = np.array([[float(v) for v in line.split()] for line in run.stdout.splitlines()])
    np.testing.assert_allclose(P[: sol.path.shape[0]], sol.path, rtol=0, atol=1e-8)
    w_line = planner.problem_and_solver()[0].straight_waypoints(data.start, data.goal)
    assert np.max(np.abs(sol.path[1:-1].ravel() - w_line)) > 0.05  # a plan, not the line
    # the C's hard cost is Python's learned one (and not the field of view's)
    hard = float(run.stderr.split("hard-visibility C = ")[1].split()[0])
    assert hard == pytest.approx(planner.hard_cost(sol.w, data), rel=1e-8)
    # a scene file without the parameters, or with a direction that is not a unit vector
    (out / "v3.txt").write_text("\n".join(lines[:-n - 1]).replace("nlpplan-scene 5",
                                                               "nlpplan-scene 3") + "\n")
    bad = _run(out, "v3.txt")
    assert bad.returncode == 1 and "needs version 5" in bad.stderr
    first = lines[-n - 1].split()
    first[0] = repr(float(first[0]) * 1.01 + 0.01)
    (out / "bad.txt").write_text("\n".join(lines[:-n - 1] + [" ".join(first)] + lines[-n:])
                                 + "\n")
    bad = _run(out, "bad.txt")
    assert bad.returncode == 1 and "bad input" in bad.stderr.lower()
