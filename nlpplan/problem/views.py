"""Views: what the images taken at a waypoint see, between the poses and the information.

A waypoint's pose (its position and the rotation of its orientation variables, or its
look-at rotation) gives one or more views: a camera model and that camera's pose. The
information of a point from a waypoint is the sum over its views, each weighted by the
visibility model (``terms.visibility``). Without a rig every waypoint has one view, the
planning camera at the waypoint's pose (``single_view``); with a rig (``model.rig``, the
shape's ``rig``) the waypoint's pose is the body's and every rig camera is a view
(``rig_views``), with its own intrinsics, visibility and noise.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca

from nlpplan.model.camera import Intrinsics, project
from nlpplan.model.information import SYM3
from nlpplan.model.rig import camera_pose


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


def view_information(view: View, X, sigma, visibility, sharpness):
    """Information ``w J^T J / sigma^2`` of the point ``X`` in ``view`` (its six SYM3
    entries, CasADi): ``J`` the projection's Jacobian in ``X``, ``w`` the visibility
    model's weight (``sharpness`` [1/px] the smooth one, None the hard test)."""
    uv, depth, cos = project(view.intrinsics, view.R, view.p, X)
    J = ca.jacobian(uv, X)
    w = visibility.weight(view.intrinsics, uv, depth, cos, sharpness)
    s2 = sigma**2 if view.noise == 1.0 else (sigma * view.noise) ** 2
    A = ca.mtimes(J.T, J) * (w / s2)
    return ca.vertcat(*[A[i, j] for i, j in SYM3])


def waypoint_information(intrinsics: Intrinsics, R, p, X, sigma, visibility, sharpness,
                         rig=()):
    """Information of ``X`` from every view of the waypoint at pose ``(R, p)``: the sum
    over its views (``view_information``): ``single_view``'s, or ``rig_views`` with a
    ``rig``."""
    views = rig_views(rig, R, p) if rig else single_view(intrinsics, R, p)
    L = view_information(views[0], X, sigma, visibility, sharpness)
    for v in views[1:]:
        L = L + view_information(v, X, sigma, visibility, sharpness)
    return L
