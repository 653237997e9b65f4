"""Views: what the images taken at a waypoint see, between the poses and the information.

A waypoint's pose (its position and the rotation of its orientation variables, or its
look-at rotation) gives one or more views: a camera model and that camera's pose. The
information of a point from a waypoint is the sum over its views, each weighted by the
visibility model (``terms.visibility``). Today every waypoint has one view, the planning
camera at the waypoint's pose (``single_view``); a rig adds views here (its cameras'
intrinsics and their poses relative to the waypoint) without touching the terms, the
solvers or the app.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca

from nlpplan.model.camera import Intrinsics, project
from nlpplan.model.information import SYM3


@dataclass(frozen=True)
class View:
    """One camera of a waypoint: its model and its pose (world-to-camera ``R``, centre
    ``p`` [scene units]), symbolic or numeric."""

    intrinsics: Intrinsics
    R: object
    p: object


def single_view(intrinsics: Intrinsics, R, p) -> list[View]:
    """The views of a waypoint with rotation ``R`` (3 x 3) at ``p``: the planning camera."""
    return [View(intrinsics, R, p)]


def view_information(view: View, X, sigma, visibility, sharpness):
    """Information ``w J^T J / sigma^2`` of the point ``X`` in ``view`` (its six SYM3
    entries, CasADi): ``J`` the projection's Jacobian in ``X``, ``w`` the visibility
    model's weight (``sharpness`` [1/px] the smooth one, None the hard test)."""
    uv, depth, cos = project(view.intrinsics, view.R, view.p, X)
    J = ca.jacobian(uv, X)
    w = visibility.weight(view.intrinsics, uv, depth, cos, sharpness)
    A = ca.mtimes(J.T, J) * (w / sigma**2)
    return ca.vertcat(*[A[i, j] for i, j in SYM3])


def waypoint_information(intrinsics: Intrinsics, R, p, X, sigma, visibility, sharpness):
    """Information of ``X`` from every view of the waypoint at pose ``(R, p)``: the sum
    over ``single_view``'s views (``view_information``)."""
    views = single_view(intrinsics, R, p)
    L = view_information(views[0], X, sigma, visibility, sharpness)
    for v in views[1:]:
        L = L + view_information(v, X, sigma, visibility, sharpness)
    return L
