"""Scenes read from point files: an estimate, optionally its truth and its prior."""

from __future__ import annotations

import zipfile
import zlib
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
    """``points`` (and from an npz ``points_true`` and ``prior`` when present) of a file.

    Every failure is a ``SceneError`` that names the file and what is wrong with it (empty,
    truncated, not an array of real numbers, a row of a CSV), never numpy's own text."""
    suffix = path.suffix.lower()
    if suffix not in POINT_FILE_TYPES:
        raise SceneError(f"scene.points: unsupported file type {suffix!r} of {path}; "
                         f"accepted: {', '.join(POINT_FILE_TYPES)}")
    if path.stat().st_size == 0:
        raise SceneError(f"scene.points: {path} is empty (0 bytes); expected {_EXPECTED[suffix]}")
    if suffix == ".csv":
        arrays = {"points": _read_csv(path)}
    else:
        try:
            arrays = _read_numpy(path, suffix)
        except SceneError:
            raise
        except (ValueError, OSError, EOFError, KeyError, zipfile.BadZipFile, zlib.error) as err:
            raise SceneError(f"scene.points: cannot read {path}: {_numpy_reason(err)}; "
                             f"expected {_EXPECTED[suffix]}") from None
    for key, a in arrays.items():
        _check_real(path, key, a)
    return arrays


_EXPECTED = {
    ".npy": "a numpy array of shape (N, 3) written by numpy.save",
    ".npz": "a numpy.savez archive with an array 'points' (N, 3), optional 'points_true' "
            "and 'prior'",
    ".csv": "rows of 3 comma-separated numbers x, y, z",
}


def _read_numpy(path: Path, suffix: str) -> dict:
    if suffix == ".npy":
        return {"points": np.load(path, allow_pickle=False)}
    with np.load(path, allow_pickle=False) as z:
        if "points" not in z:
            raise SceneError(f"scene.points: {path} has no array 'points' "
                             f"(found {sorted(z.files)}); expected points, optional "
                             "points_true and prior")
        return {k: np.array(z[k]) for k in ("points", "points_true", "prior") if k in z}


def _numpy_reason(err: BaseException) -> str:
    """What is wrong with a numpy file, in our words (numpy's hints name its own options)."""
    text = str(err)
    if "Object arrays" in text:
        return "it holds Python objects (an object array), not numbers"
    if "pickle" in text:  # numpy reads a file without the .npy header as a pickle
        return "it is not a numpy array file (no .npy header)"
    if isinstance(err, (EOFError, zipfile.BadZipFile, zlib.error)) or any(
            hint in text for hint in ("reshape", "EOF", "not fully written", "truncat")):
        return "the file is truncated or damaged"
    return f"not a numpy file ({type(err).__name__})"


def _read_csv(path: Path) -> np.ndarray:
    """Rows ``x, y, z`` (blank lines and ``#`` comments skipped); a bad row is named."""
    try:  # the fast reader; when it fails, the scan below names the first bad line
        a = np.loadtxt(path, delimiter=",", ndmin=2)
        if a.shape[1:] == (3,):
            return a
    except (ValueError, UnicodeDecodeError):
        pass
    rows = []
    try:
        with open(path, encoding="utf-8") as f:
            for number, line in enumerate(f, start=1):
                text = line.split("#", 1)[0].strip()
                if not text:
                    continue
                cells = [c.strip() for c in text.split(",")]
                try:
                    row = [float(c) for c in cells]
                except ValueError:
                    row = []
                if len(row) != 3:
                    raise SceneError(f"scene.points: {path} line {number}: expected 3 "
                                     f"comma-separated numbers x, y, z, got {text[:60]!r}")
                rows.append(row)
    except UnicodeDecodeError:
        raise SceneError(f"scene.points: {path} is not a UTF-8 text file; expected "
                         f"{_EXPECTED['.csv']}") from None
    if not rows:
        raise SceneError(f"scene.points: {path} holds no rows; expected {_EXPECTED['.csv']}")
    return np.array(rows, dtype=float)


def _check_real(path: Path, key: str, a: np.ndarray) -> None:
    """Refuse arrays that are not real numbers: complex values would silently lose their
    imaginary part, strings or booleans are not coordinates."""
    if np.iscomplexobj(a):
        raise SceneError(f"scene.points: {path} array {key!r} holds complex numbers; "
                         "expected real numbers")
    if a.dtype.kind not in "fiu":
        raise SceneError(f"scene.points: {path} array {key!r} has dtype {a.dtype}; expected "
                         "real numbers (float or integer)")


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
