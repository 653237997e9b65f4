"""A goal at the interest point is refused like a history camera there (its look-at
rotation is undefined): by ``nlpplan run``, ``nlpplan codegen`` and ``Session.plan``."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
from colmap_synth import CAMERAS, project, wall_points

from nlpplan.app.cli import main
from nlpplan.app.config import load_config
from nlpplan.app.options import planner_options
from nlpplan.errors import SessionError
from nlpplan.loop.session import Session, SessionOptions
from nlpplan.model.camera import Intrinsics

ROOT = Path(__file__).resolve().parents[2]
POINT = [-5.0, 8.0, 0.0]
ARGS = ["--set", f"path.interest={POINT}", "--set", f"path.goal={POINT}", "--set",
        "scene.n_points=30", "--set", "output.figures=false", "--set", "solver.compiled=false",
        "--set", "receding.enabled=false"]
MESSAGE = (f"nlpplan: error: path.goal at {POINT} coincides with the interest point {POINT}: "
           "the viewing direction is undefined; move the camera or the interest point")


@pytest.mark.parametrize("command", ["run", "codegen"])
def test_the_command_line_refuses_a_goal_on_the_interest_point(tmp_path, capsys, command):
    out = tmp_path / "out"
    code = main([command, str(ROOT / "configs/pointcloud.yaml"), "--out", str(out), *ARGS])
    assert code == 2
    assert capsys.readouterr().err.strip() == MESSAGE
    assert list(tmp_path.iterdir()) == []


def test_a_session_refuses_to_plan_to_a_goal_on_the_interest_point():
    w, h, fx, fy, cx, cy = CAMERAS[1]
    cfg = load_config(ROOT / "configs/pointcloud.yaml", ["solver.compiled=false",
                                                          "path.waypoints=1"])
    po = planner_options(cfg)
    po = dataclasses.replace(po, intrinsics=Intrinsics(fx, fy, cx, cy, w, h),
                             up=(0.0, -1.0, 0.0))
    goal = (1.0, 0.0, 10.0)
    s = Session(po, SessionOptions(goal=goal, interest=goal))
    X = wall_points(20)
    for k in range(2):
        c = np.array([0.5 * k, 0.0, 0.0])
        uv, inside = project(CAMERAS[1], np.eye(3), c, X)
        s.add_image(k, np.eye(3), c, {i: uv[i] for i in np.flatnonzero(inside)})
    assert s.n_points == 20
    with pytest.raises(SessionError, match=r"plan\(\): goal at \[1.0, 0.0, 10.0\] coincides "
                                           r"with the interest point \[1.0, 0.0, 10.0\]"):
        s.plan()
