"""Scenes read from point files: an estimate, optionally its truth and its prior."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from nlpplan.errors import SceneError
from nlpplan.model.camera import Intrinsics, look_at_rotations
from nlpplan.model.information import check_positive_definite, sym3_from_matrix
from nlpplan.scenes.base import Scene, check_points, history_array, history_prior, interest_point

POINT_FILE_TYPES = (".npz", ".npy", ".csv")
# Relative tolerance of the symmetry test of a given (N, 3, 3) prior.
SYMMETRY_RTOL = 1e-9


def load_point_arrays(path: Path) -> dict:
    """``points`` (and from an npz ``points_true`` and ``prior`` when present) of a file."""
    suffix = path.suffix.lower()
    if suffix == ".npz":
        with np.load(path, allow_pickle=False) as z:
            if "points" not in z:
                raise SceneError(f"scene.points: {path} has no array 'points' "
                                 f"(found {sorted(z.files)}); expected points, optional "
                                 "points_true and prior")
            return {k: np.array(z[k]) for k in ("points", "points_true", "prior") if k in z}
    if suffix == ".npy":
        return {"points": np.load(path, allow_pickle=False)}
    if suffix == ".csv":
        return {"points": np.loadtxt(path, delimiter=",", ndmin=2)}
    raise SceneError(f"scene.points: unsupported file type {suffix!r} of {path}; "
                     f"accepted: {', '.join(POINT_FILE_TYPES)}")


def given_prior(prior, n: int) -> np.ndarray:
    """A file's prior, (N, 3, 3) symmetric or (N, 6), as (N, 6); validated."""
    prior = np.asarray(prior, dtype=float)
    if prior.shape == (n, 3, 3):
        if not np.allclose(prior, prior.transpose(0, 2, 1), rtol=SYMMETRY_RTOL, atol=0):
            raise SceneError("scene.points: prior matrices must be symmetric")
        prior = sym3_from_matrix(prior)
    elif prior.shape != (n, 6):
        raise SceneError(f"scene.points: prior has shape {prior.shape}; expected ({n}, 3, 3)"
                         f" or ({n}, 6) for {n} points")
    if not np.all(np.isfinite(prior)):
        raise SceneError("scene.points: prior has non-finite entries")
    check_positive_definite(prior)
    return prior


def file_scene(path, intr: Intrinsics, history, interest, up, sigma: float,
               regularization: float) -> Scene:
    """Scene from a point file: npz with ``points``, optional ``points_true``, optional
    ``prior`` (N, 3, 3) or (N, 6), used exactly as given; or npy / csv of points. Without a
    prior, the prior is the history cameras' (look-at towards ``interest``) at the points."""
    path = Path(path)
    if not path.is_file():
        raise SceneError(f"scene.points: file {str(path)!r} not found")
    arrays = load_point_arrays(path)
    points = check_points(arrays["points"], "scene.points")
    truth = None
    if "points_true" in arrays:
        truth = check_points(arrays["points_true"], "scene.points: points_true")
        if truth.shape != points.shape:
            raise SceneError(f"scene.points: points_true has shape {truth.shape}, points "
                             f"{points.shape}; they must match")
    history = history_array(history)
    c = interest_point(interest, points)
    rotations = look_at_rotations(history, c, up, "path.history")
    if "prior" in arrays:
        prior = given_prior(arrays["prior"], points.shape[0])
    else:
        prior = history_prior(intr, points, rotations, history, sigma, regularization)
    return Scene(points=points, prior=prior, history=history, history_rotations=rotations,
                 points_true=truth)
