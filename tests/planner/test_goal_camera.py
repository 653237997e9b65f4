"""The default goal camera obeys the orientation mode: in ``yaw`` the look-at heading at
the fixed pitch, in ``yaw-pitch`` the look-at heading and pitch clipped to the limits, zero
roll in both (checked on the rotation matrices with numpy, not the package's angles)."""

from __future__ import annotations

import numpy as np
import pytest
from test_solvers import INTR, UP

from nlpplan.planner import Planner, PlannerOptions
from nlpplan.problem import ProblemData, ProblemShape, ViewPathProblem
from nlpplan.solvers import SolverOptions

LIMITS = (-0.6, 0.6)


def case(goal):
    rng = np.random.default_rng(5)
    X = rng.uniform([-3, -3, -1], [3, 3, 1], (30, 3))
    prior = np.repeat(np.eye(3)[None] * 25.0, len(X), axis=0)
    c = np.zeros(3)
    return ProblemData(X, prior, np.array([8.0, 1.0, 0.5]), goal, c, alpha=1e-6, q=3.0)


def expected(mode, pitch, goal, c):
    """Heading and pitch [rad] of the look-at direction from ``goal`` to ``c``, the pitch
    the mode's (``yaw``: fixed; ``yaw-pitch``: clipped to the limits)."""
    d = c - goal
    psi = np.arctan2(d[1], d[0])
    look = np.arctan2(d[2], np.hypot(d[0], d[1]))
    return psi, (pitch if mode == "yaw" else float(np.clip(look, *LIMITS)))


def angles(R):
    """Heading, pitch and the two roll checks of a world-to-camera rotation (rows
    ``x_c, y_c, z_c``): ``x_c . up`` (0 for zero roll) and ``y_c . up`` (< 0: image y down)."""
    z = R[2]
    return np.arctan2(z[1], z[0]), np.arcsin(z @ UP), R[0] @ UP, R[1] @ UP


@pytest.mark.parametrize("mode,pitch,goal", [
    ("yaw", 0.0, np.array([-6.0, 2.0, 0.4])),
    ("yaw", 0.1, np.array([-6.0, 2.0, 3.0])),
    ("yaw-pitch", 0.0, np.array([-6.0, -2.0, 1.5])),   # look-at pitch within the limits
    ("yaw-pitch", 0.0, np.array([-3.0, -1.0, 6.0])),   # look-at pitch below -0.6: clipped
])
def test_default_goal_camera_is_the_modes(mode, pitch, goal):
    data = case(goal)
    pr = ViewPathProblem(ProblemShape(len(data.points), 3, INTR, orientation=mode, pitch=pitch,
                                      pitch_limits=LIMITS))
    assert pr.shape.goal_orientation == "look-at" and pr.shape.n_oriented == 3
    x = pr.initial_variables(pr.straight_waypoints(data.start, data.goal), data)
    R = pr.rotations(x, data)[-1]
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
    psi, th, x_up, y_up = angles(R)
    psi_e, th_e = expected(mode, pitch, goal, data.interest)
    np.testing.assert_allclose([psi, th, x_up], [psi_e, th_e, 0.0], atol=1e-12)
    assert y_up < 0


def test_a_yaw_plan_ends_with_the_modes_goal_camera():
    data = case(np.array([-6.0, 2.0, 3.0]))
    opts = PlannerOptions(INTR, alpha=1e-6, q=3.0, orientation="yaw", pitch=0.1,
                          solver=SolverOptions(name="lm", compiled=False, max_iter=20))
    pl = Planner(opts, len(data.points))
    sol = pl.plan(pl.data(data.points, data.prior6, data.start, data.goal, data.interest))
    psi, th, x_up, _ = angles(sol.rotations[-1])
    psi_e, th_e = expected("yaw", 0.1, data.goal, data.interest)
    np.testing.assert_allclose([psi, th, x_up], [psi_e, th_e, 0.0], atol=1e-12)
    # the waypoints' cameras have the fixed pitch and zero roll too
    for R in sol.rotations[1:-1]:
        np.testing.assert_allclose([np.arcsin(R[2] @ UP), R[0] @ UP], [0.1, 0.0], atol=1e-12)
