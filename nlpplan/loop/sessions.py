"""Sessions from your own data: a COLMAP model, or images with your own keypoints.

``nlpplan.sessions.from_colmap(path, goal)`` reads a COLMAP model (text, or binary with
pycolmap) and returns a ``Session`` that has seen its images in name order, with their real
poses and the keypoints of their tracks (the 2D points that belong to a 3D point, under the
3D point's id; nothing else of the model's 3D points): the session triangulates and
adjusts its own map from them. Its camera is the model's (the camera of the last image in
name order), its up the model's (minus the cameras' mean image-y axis) unless given.

Your own images: ``add_images(session, frames)`` with ``frames`` an iterable of
``(image_id, R, centre, keypoints)``: ``R`` the world-to-camera rotation (3 x 3, ``Y = R (X
- centre)``), ``centre`` the camera centre (3,) [scene units], ``keypoints`` a mapping
point id (int, the same id for the same 3D point in every image) -> pixel ``(u, v)`` [px]
(image x right, y down, origin the top-left corner's pixel centre as in COLMAP).
"""

from __future__ import annotations

import dataclasses
import os

import numpy as np

from nlpplan.loop.session import Session, SessionOptions
from nlpplan.planner import PlannerOptions, VisibilityOptions
from nlpplan.scenes.colmap_reader import Reconstruction, estimate_up

__all__ = ["add_images", "from_colmap", "image_keypoints", "model_frames"]


def image_keypoints(rec: Reconstruction, k: int) -> dict:
    """Point id (a Python int) -> pixel (u, v) [px] of the keypoints of image ``k`` (natural
    name order) that
    belong to a track (the first one where a point has two in one image)."""
    sel = np.flatnonzero(rec.track_image == k)
    out: dict = {}
    for pid, uv in zip(rec.point_ids[rec.track_point[sel]], rec.track_xy[sel], strict=True):
        out.setdefault(int(pid), uv)
    return out


def model_frames(rec: Reconstruction, images: int | None = None, cameras=None):
    """``(name, R, centre, keypoints, camera)`` of the first ``images`` (None: all) images
    of ``rec`` in natural name order; ``camera`` is ``cameras[k]`` (None: each image's own
    camera in the model, ``Intrinsics``)."""
    n = len(rec.image_names) if images is None else min(int(images), len(rec.image_names))
    for k in range(n):
        camera = rec.image_camera(k).intrinsics() if cameras is None else cameras[k]
        yield (rec.image_names[k], rec.rotations[k], rec.centres[k], image_keypoints(rec, k),
               camera)


def add_images(session: Session, frames) -> list[dict]:
    """``session.add_image`` of every ``(image_id, R, centre, keypoints[, camera])`` of
    ``frames`` (no camera: the planning camera); returns the ``add_image`` reports."""
    return [session.add_image(*frame[:4], camera=frame[4] if len(frame) > 4 else None)
            for frame in frames]


def from_colmap(path: str | os.PathLike, goal, planner_options: PlannerOptions | None = None,
                session_options: SessionOptions | None = None, images: int | None = None,
                **planner_fields) -> Session:
    """A ``Session`` that has seen the model's images (see the module notes).

    Parameters
    ----------
    path : COLMAP model folder (``cameras``, ``images``, ``points3D``; ``.txt`` or ``.bin``).
    goal : (3,) goal [model units].
    planner_options : the planning options; None: the model's camera and up, the learned
        visibility model (the map carries observations), the defaults of ``PlannerOptions``
        and ``planner_fields`` (e.g. ``waypoints=4``, ``alpha=1e-6``).
    session_options : None: ``SessionOptions(goal)``; given: its goal is replaced by ``goal``.
    images : feed only the first this many images in name order (None: all).
    """
    from nlpplan.scenes.colmap_pycolmap import planning_camera_any, read_any_model

    rec = read_any_model(path)
    if planner_options is None:
        fields = {"intrinsics": planning_camera_any(path).intrinsics(),
                  "up": tuple(float(v) for v in estimate_up(rec)),
                  "visibility": VisibilityOptions(model="learned"), **planner_fields}
        planner_options = PlannerOptions(**fields)
    elif planner_fields:
        planner_options = dataclasses.replace(planner_options, **planner_fields)
    options = (SessionOptions(goal=goal) if session_options is None
               else dataclasses.replace(session_options, goal=goal))
    session = Session(planner_options, options)
    add_images(session, model_frames(rec, images))
    return session
