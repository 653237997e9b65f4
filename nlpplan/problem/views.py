"""Views: what the images taken at a waypoint see, between the poses and the information.

A waypoint's pose (its position and the rotation of its orientation variables, or its
look-at rotation) gives one or more views: a camera model and that camera's pose. The
information of a point from a waypoint is the sum over its views, each weighted by the
visibility model (``terms.visibility``). Without a rig every waypoint has one view, the
planning camera at the waypoint's pose (``single_view``); with a rig (``model.rig``, the
shape's ``rig``) the waypoint's pose is the body's and every rig camera is a view
(``rig_views``), with its own intrinsics, visibility and noise. With the learned
visibility model every view's weight is also multiplied by the point's detection
probability from that view's pose (``model.visibility_model``; ``detect``, the point's
parameters and the two globals, symbols of the per-point functions: ``detection_symbols``).
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca

from nlpplan.model.camera import Intrinsics, project
from nlpplan.model.information import SYM3
from nlpplan.model.rig import camera_pose
from nlpplan.model.visibility_model import N_POINT_PARAMS, detection_probability


@dataclass(frozen=True)
class View:
    """One camera of a waypoint: its model and its pose (world-to-camera ``R``, centre
    ``p`` [scene units]), symbolic or numeric."""

    intrinsics: Intrinsics
    R: object
    p: object
    noise: float = 1.0  # its pixel noise relative to the problem's sigma


def single_view(intrinsics: Intrinsics, R, p) -> list[View]:
    """The views of a waypoint with rotation ``R`` (3 x 3) at ``p``: the planning camera."""
    return [View(intrinsics, R, p)]


def rig_views(rig, R, p) -> list[View]:
    """The views of a body with rotation ``R`` (world-to-body, 3 x 3) at ``p``: one per
    camera of ``rig`` (``model.rig.camera_pose``), its noise relative to the first
    camera's (the problem's ``sigma`` is the first camera's)."""
    ref = rig[0].sigma
    views = []
    for cam in rig:
        Rc, pc = camera_pose(cam, R, p)
        views.append(View(cam.intrinsics, Rc, pc, cam.sigma / ref))
    return views


# The names of the learned model's inputs (``detection_symbols``), in order.
DETECT_NAMES = ("vis", "far_coef", "axis_coef")


def detection_symbols(learned: bool):
    """``(lane, shared, detect)``: the SX inputs a per-point function adds for the learned
    model, the point's parameters (``lane``: one 7-vector) and the globals (``shared``:
    ``far_coef``, ``axis_coef``), and ``detect`` for ``view_information``; ``([], [],
    None)`` for the field-of-view test (the functions are then exactly those without)."""
    if not learned:
        return [], [], None
    V = ca.SX.sym("vis", N_POINT_PARAMS)
    g, h = ca.SX.sym("far_coef"), ca.SX.sym("axis_coef")
    return [V], [g, h], (V, g, h)


def view_information(view: View, X, sigma, visibility, sharpness, detect=None):
    """Information ``w J^T J / sigma^2`` of the point ``X`` in ``view`` (its six SYM3
    entries, CasADi): ``J`` the projection's Jacobian in ``X``, ``w`` the visibility
    model's weight (``sharpness`` [1/px] the smooth one, None the hard test), times the
    detection probability ``p(X, view)`` when ``detect`` (the point's parameters and the
    globals, ``detection_symbols``) is given: the expected information."""
    uv, depth, cos = project(view.intrinsics, view.R, view.p, X)
    J = ca.jacobian(uv, X)
    w = visibility.weight(view.intrinsics, uv, depth, cos, sharpness)
    if detect is not None:
        w = w * detection_probability(X, view.p, view.R, *detect)
    s2 = sigma**2 if view.noise == 1.0 else (sigma * view.noise) ** 2
    A = ca.mtimes(J.T, J) * (w / s2)
    return ca.vertcat(*[A[i, j] for i, j in SYM3])


def waypoint_information(intrinsics: Intrinsics, R, p, X, sigma, visibility, sharpness,
                         rig=(), detect=None):
    """Information of ``X`` from every view of the waypoint at pose ``(R, p)``: the sum
    over its views (``view_information``, ``detect`` the learned model's inputs or None):
    ``single_view``'s, or ``rig_views`` with a ``rig``."""
    views = rig_views(rig, R, p) if rig else single_view(intrinsics, R, p)
    L = view_information(views[0], X, sigma, visibility, sharpness, detect)
    for v in views[1:]:
        L = L + view_information(v, X, sigma, visibility, sharpness, detect)
    return L
