"""COLMAP text models (``cameras.txt``, ``images.txt``, ``points3D.txt``) as planning scenes.

A model folder becomes a ``Scene`` (``scene.kind: colmap``, ``scene.path: DIR``):

- points: the model's 3D points, the structure estimate planned on, after COLMAP's own kind
  of filters (on by default, ``scenes.colmap_filters``: ``scene.max_reprojection_error``,
  ``scene.positive_depth``, ``scene.min_triangulation_angle``) and the optional
  ``scene.min_track``, ``scene.max_error`` and ``scene.box_percentile`` (the scene's notes
  say how many each dropped and why).
- prior of point ``i``: the information of the images in its own track, each with its real
  pose (not look-at), its camera's intrinsics and radial distortion, at ``camera.sigma``,
  plus ``scene.regularization * I``.
- history: the model's cameras in image-name order, the last one the start; when the
  config gives ``path.history``, those positions are the history instead (look-at cameras;
  the prior is still the tracks' information, the only images there are).
- planning camera: with ``scene.intrinsics: model`` (the default) the config's
  ``camera`` intrinsics and distortion are replaced by those of the camera that took the
  last image (``Config`` does it when it is built, so ``result.json`` shows the camera
  planned with); ``scene.intrinsics: config`` plans with ``camera:`` as written.
  ``camera.sigma`` and ``camera.up`` always come from the config; ``estimate_up`` gives
  the up direction of a model (COLMAP worlds are arbitrarily oriented).

Reading the text files is ``scenes.colmap_reader`` (its names are re-exported here).
"""

from __future__ import annotations

import math

import numpy as np

from nlpplan.errors import ColmapError, SceneError
from nlpplan.model.camera import Intrinsics, look_at_rotations
from nlpplan.model.information import (
    add_regularization,
    check_positive_definite,
    information_from_views,
)
from nlpplan.scenes.base import Scene, history_array, interest_point
from nlpplan.scenes.colmap_filters import (
    DEFAULT_MAX_REPROJECTION_ERROR,
    DEFAULT_MIN_TRIANGULATION_ANGLE,
    colmap_filters,
)
from nlpplan.scenes.colmap_reader import (
    CAMERA_MODELS,
    MODEL_FILES,
    ColmapCamera,
    Reconstruction,
    estimate_up,
    planning_camera,
    quaternion_rotation,
    read_cameras,
    read_model,
)
from nlpplan.scenes.visibility_evidence import fit_reconstruction

# The goal must be farther than this from the start [model units].
SAME_POSITION_ATOL = 1e-12
# camera.up further than this from the model's up [deg] is noted.
UP_WARN_DEG = 30

__all__ = ["CAMERA_MODELS", "MODEL_FILES", "ColmapCamera", "ColmapError", "Reconstruction",
           "colmap_scene", "estimate_up", "filter_points", "planning_camera",
           "quaternion_rotation", "read_cameras", "read_model", "track_prior"]


# ------------------------------------------------------------------------------------------
# Filters and prior


def filter_points(rec: Reconstruction, min_track: int | None = None,
                  max_error: float | None = None,
                  box_percentile: float | None = None) -> tuple[Reconstruction, list[str]]:
    """Drop outlier points; every filter is optional and each says how many it dropped.

    Parameters
    ----------
    min_track : keep points seen in at least this many distinct images.
    max_error : keep points whose COLMAP mean reprojection error is at most this [px].
    box_percentile : q in [0, 50): keep points inside the box spanned, on every axis, by the
        q-th and (100-q)-th percentiles of the points the other filters kept.

    Returns
    -------
    The filtered model and one note per filter applied.
    """
    keep = np.ones(rec.n_points, dtype=bool)
    notes = []
    n = rec.n_points
    if min_track is not None:
        drop = keep & (rec.track_lengths() < min_track)
        notes.append(f"scene.min_track {min_track}: dropped {int(drop.sum())} of {n} points "
                     f"seen in fewer than {min_track} images")
        keep &= ~drop
    if max_error is not None:
        drop = keep & ~(rec.errors <= max_error)
        notes.append(f"scene.max_error {max_error:g} px: dropped {int(drop.sum())} of {n} "
                     "points with a larger reprojection error")
        keep &= ~drop
    if box_percentile is not None and keep.any():
        lo, hi = np.percentile(rec.points[keep], [box_percentile, 100 - box_percentile], axis=0)
        drop = keep & ~np.all((rec.points >= lo) & (rec.points <= hi), axis=1)
        notes.append(f"scene.box_percentile {box_percentile:g}: dropped {int(drop.sum())} of "
                     f"{n} points outside the box {np.round(lo, 4).tolist()} .. "
                     f"{np.round(hi, 4).tolist()}")
        keep &= ~drop
    if not keep.any():
        raise ColmapError(f"scene: the filters dropped all {n} points of the model ("
                          + "; ".join(notes) + "); relax scene.min_track, scene.max_error or "
                          "scene.box_percentile")
    return (rec if keep.all() else rec.subset(keep)), notes


def track_prior(rec: Reconstruction, sigma: float, regularization: float = 0.0) -> np.ndarray:
    """Prior information (N, 6) of every point from the images of its track.

    Each image contributes ``J^T J / sigma^2`` at the point (``J`` the derivative of its
    pixel under the image's real pose, intrinsics and distortion) if and only if the point
    is in its track; ``regularization * I`` is added.

    Evaluated per image on the points it observed, through
    ``information.information_from_views`` (the one implementation), so the work is the
    number of observations, not images x points.

    Raises
    ------
    ColmapError
        A point seen in fewer than two images without regularization, or another singular
        prior (naming the point id and what to do).
    """
    L = np.zeros((rec.n_points, 6))
    image, point = rec.views()
    bounds = np.searchsorted(image, np.arange(rec.n_images + 1))
    for k in range(rec.n_images):
        idx = point[bounds[k]:bounds[k + 1]]
        if idx.size:
            L[idx] += information_from_views(rec.image_camera(k).intrinsics(), rec.points[idx],
                                             [rec.rotations[k]], [rec.centres[k]], sigma,
                                             visibility="all")
    L = add_regularization(L, regularization)
    if regularization == 0:
        short = np.flatnonzero(np.bincount(point, minlength=rec.n_points) < 2)
        if short.size:
            raise ColmapError(
                f"scene: point {int(rec.point_ids[short[0]])} (and {short.size - 1} more) is "
                "seen in fewer than two images, so its prior is singular; set "
                "scene.min_track: 2 to drop such points or scene.regularization > 0")
    try:
        check_positive_definite(L)
    except SceneError as err:
        raise ColmapError(f"scene: {err} (COLMAP point ids of the model: see scene.npz; "
                          "scene.min_track or scene.max_error drop weak points)") from None
    return L


# ------------------------------------------------------------------------------------------
# Scene


def colmap_scene(path, sigma: float, regularization: float, interest, goal, up,
                 intr: Intrinsics, intrinsics_source: str, history=None,
                 min_track: int | None = None, max_error: float | None = None,
                 box_percentile: float | None = None, read=read_model,
                 max_reprojection_error: float | None = DEFAULT_MAX_REPROJECTION_ERROR,
                 positive_depth: bool = True,
                 min_triangulation_angle: float | None = DEFAULT_MIN_TRIANGULATION_ANGLE,
                 fit_visibility: str | None = None) -> Scene:
    """The ``Scene`` of a COLMAP model folder ``path`` (see the module docstring).

    Parameters
    ----------
    sigma, regularization : pixel noise [px] of the track prior and its ``lambda I``.
    interest : ``"centroid"`` or a 3-vector, what look-at history cameras look at.
    goal : (3,) the path's goal, which must differ from the start [model units].
    up : world up of the planning camera (compared with the model's, see ``estimate_up``).
    intr, intrinsics_source : the planning camera and where it came from (``"model"`` or
        ``"config"``), for the notes.
    history : None (the model's cameras) or (H, 3) look-at history centres.
    min_track, max_error, box_percentile : the optional filters (``filter_points``).
    read : the folder's reader, ``read_model`` (text) by default; ``scenes.scene`` passes
        ``colmap_pycolmap.read_any_model`` (text, else binary through pycolmap).
    max_reprojection_error, positive_depth, min_triangulation_angle : COLMAP's kind of
        point filters (``colmap_filters``), on by default, applied before the others.
    fit_visibility : None (no fit), ``"required"`` or ``"default"``: fit the learned
        visibility model (``visibility_evidence.fit_reconstruction``) on the points the
        filters kept, from every image of the model (``Scene.visibility``). A model with
        nothing to fit (e.g. every in-view point observed) raises ``SceneError`` when
        required; by default it is noted and ``Scene.visibility`` stays None (the
        field-of-view model).
    """
    try:
        rec = read(path)
    except ColmapError as err:
        raise ColmapError(f"scene.path: {err}") from None
    rec, colmap_notes = colmap_filters(rec, max_reprojection_error, positive_depth,
                                       min_triangulation_angle)
    rec, notes = filter_points(rec, min_track, max_error, box_percentile)
    notes = rec.notes + colmap_notes + notes
    prior = track_prior(rec, sigma, regularization)
    c = interest_point(interest, rec.points)
    goal = np.asarray(goal, dtype=float)
    if history is None:
        history, rotations = rec.centres, rec.rotations
        notes.append(f"history: the {rec.n_images} model cameras in image-name order, "
                     f"{rec.image_names[0]} .. {rec.image_names[-1]} (the start)")
        if np.allclose(goal, history[-1], rtol=0, atol=SAME_POSITION_ATOL):
            raise SceneError(f"path.goal: expected a position different from the start (the "
                             f"camera of {rec.image_names[-1]}), got {goal.tolist()}")
    else:
        history = history_array(history)
        rotations = look_at_rotations(history, c, up, "path.history")
        notes.append("history: path.history from the config (look-at cameras); the prior is "
                     f"the information of the model's {rec.n_images} images")
    notes += _up_notes(rec, up)
    notes.append(f"planning camera: {intrinsics_source} intrinsics fx {intr.fx:g}, "
                 f"{intr.width:g}x{intr.height:g} px; prior from "
                 f"{rec.track_point.size} observations at sigma {sigma:g} px")
    fit = _fit(rec, fit_visibility, notes)
    return Scene(points=rec.points, prior=prior, history=np.asarray(history, dtype=float),
                 history_rotations=np.asarray(rotations, dtype=float), points_true=None,
                 notes=notes, has_map_observations=True, visibility=fit)


def _fit(rec: Reconstruction, how: str | None, notes: list):
    """The learned visibility model of ``rec`` (``colmap_scene``'s ``fit_visibility``),
    its note appended to ``notes``; None when not asked, or not possible by default."""
    if how is None:
        return None
    if how not in ("required", "default"):
        raise ValueError(f"fit_visibility must be None, 'required' or 'default', got {how!r}")
    try:
        fit = fit_reconstruction(rec)
    except SceneError as err:
        if how == "required":
            raise SceneError(f"visibility.model: learned: {err}; plan with visibility.model: "
                             "fov") from None
        notes.append(f"visibility: the learned model could not be fitted ({err}); the "
                     "field-of-view model plans")
        return None
    notes.append(f"visibility: learned model fitted on {fit.n_pairs} (point, image) pairs "
                 f"of the {rec.n_points} points ({fit.n_positive} observed), mean "
                 f"log-likelihood {fit.log_likelihood:.4f} per pair")
    return fit


def _up_notes(rec: Reconstruction, up) -> list[str]:
    """A note when ``up`` is more than ``UP_WARN_DEG`` from the model's estimated up."""
    up = np.asarray(up, dtype=float)
    model_up = estimate_up(rec)
    angle = math.degrees(math.acos(np.clip(up @ model_up / np.linalg.norm(up), -1, 1)))
    if angle > UP_WARN_DEG:
        return [f"camera.up {up.tolist()} is {angle:.0f} deg from the model's up "
                f"{np.round(model_up, 3).tolist()} (minus the mean image y axis): the "
                "planned look-at cameras are rolled against the model's"]
    return []
