"""The cameras' poses of the variables ``x = [w (3K); theta]``, once per shape.

``future_poses``: the future cameras' positions and rotations and their sparse Jacobian in
``x`` (what every term's information and turning reads); ``initial_function``: the
look-at orientation variables of given waypoints; ``camera_rotations``: all M rotations.
"""

from __future__ import annotations

import casadi as ca

from nlpplan.model.camera import look_at_angles, oriented_rotation, pose_function
from nlpplan.problem.base import ProblemShape


def future_poses(shape: ProblemShape) -> ca.Function:
    """``(Pf, Rf, J) = poses(x, start, goal, c, goal_R)``: positions (3xF) and flattened
    rotations (9xF) of the future cameras and the sparse Jacobian of ``[vec(Pf); vec(Rf)]``
    in the variables ``x = [w; theta]`` (``w`` alone for look-at). A camera with
    orientation variables has ``camera.oriented_rotation``; the goal with
    ``goal_orientation: given`` has ``goal_R`` (``vec`` of its rotation, a parameter); the
    others (all for look-at, the goal unless its orientation is free or given) look at
    ``c``, in ``yaw`` and ``yaw-pitch`` as the mode's camera can (``mode_look_at_angles``:
    the look-at heading at the fixed pitch, or the look-at pitch within the limits; zero
    roll)."""
    K, dof = shape.n_free, shape.orientation_dof
    x = ca.SX.sym("w", shape.n_variables)
    start = ca.SX.sym("start", 3)
    goal = ca.SX.sym("goal", 3)
    c = ca.SX.sym("c", 3)
    goal_R = ca.SX.sym("goal_R", 9)
    pose = pose_function(shape.up)
    Pf = ca.horzcat(ca.reshape(x[: 3 * K], 3, K), goal)
    cams = []
    for j in range(shape.n_future):
        if j == K and shape.goal_orientation == "given":
            cams.append(goal_R)
        elif j < shape.n_oriented:
            th = x[3 * K + dof * j: 3 * K + dof * (j + 1)]
            R = oriented_rotation(shape.orientation, Pf[:, j], c, th, ca.DM(shape.up),
                                  shape.pitch)
            cams.append(ca.reshape(R, 9, 1))
        elif shape.orientation in ("yaw", "yaw-pitch"):  # the goal the mode's camera takes
            R = oriented_rotation(shape.orientation, Pf[:, j], c,
                                  mode_look_at_angles(shape, Pf[:, j], c), ca.DM(shape.up),
                                  shape.pitch)
            cams.append(ca.reshape(R, 9, 1))
        else:
            cams.append(pose(Pf[:, j], c))
    Rf = ca.horzcat(*cams)
    z = ca.vertcat(ca.vec(Pf), ca.vec(Rf))
    return ca.Function(
        "future_poses", [x, start, goal, c, goal_R], [Pf, Rf, ca.jacobian(z, x)],
        ["w", "start", "goal", "c", "goal_R"], ["Pf", "Rf", "J"],
    )


def mode_look_at_angles(shape: ProblemShape, p, c):
    """The orientation variables of the camera at ``p`` closest to looking at ``c``
    (``camera.look_at_angles``), the pitch of ``yaw-pitch`` clipped to
    ``shape.pitch_limits``."""
    theta = look_at_angles(shape.orientation, p, c, shape.up)
    if shape.orientation == "yaw-pitch":
        lo, hi = shape.pitch_limits
        theta = ca.vertcat(theta[0], ca.fmin(ca.fmax(theta[1], lo), hi))
    return theta


def initial_function(shape: ProblemShape) -> ca.Function:
    """``x = initial(w, start, goal, c)``: the waypoints ``w`` (3K) and the orientation
    variables closest to the look-at cameras there (``camera.look_at_angles``; the pitch of
    ``yaw-pitch`` clipped to ``shape.pitch_limits``); ``x = w`` for look-at."""
    K, dof = shape.n_free, shape.orientation_dof
    w = ca.SX.sym("w", 3 * K)
    start, goal, c = ca.SX.sym("start", 3), ca.SX.sym("goal", 3), ca.SX.sym("c", 3)
    P = ca.horzcat(ca.reshape(w, 3, K), goal)
    theta = [mode_look_at_angles(shape, P[:, j], c) for j in range(shape.n_oriented)]
    x = ca.vertcat(w, *theta) if dof else w
    return ca.Function("initial_variables", [w, start, goal, c], [x],
                       ["w", "start", "goal", "c"], ["x"])


def camera_rotations(shape: ProblemShape, x, start, goal, c, start_R, goal_R) -> list:
    """The M cameras' rotations (3 x 3 each, start to goal) of the variables ``x``: the
    start's ``start_R`` (its 9 entries, ``vec``), the future ones as ``future_poses``
    (``goal_R`` the given goal's). Symbolic (SX) or numeric alike; what the turning cost
    sums over (``terms.turning``; ``paper-lm`` differences the same residual)."""
    _, Rf, _ = future_poses(shape)(x, start, goal, c, goal_R)
    return [ca.reshape(start_R, 3, 3)] + [ca.reshape(Rf[:, j], 3, 3)
                                         for j in range(shape.n_future)]
