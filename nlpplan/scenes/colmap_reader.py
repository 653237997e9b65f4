"""Reading COLMAP text models (``cameras.txt``, ``images.txt``, ``points3D.txt``) into
arrays: ``read_model`` -> ``Reconstruction`` (cameras, images, points, tracks).

Conventions (COLMAP's documentation): a pose ``(QW, QX, QY, QZ, TX, TY, TZ)`` maps world to
camera, ``Y = R X + t``, so the camera centre is ``-R^T t``; the camera looks along +z with
image x right and y down, as here. Pixel coordinates are continuous with the image's
top-left corner at (0, 0) (pixel centres at +0.5), which is what ``x = f m + c`` gives: no
shift is applied.

Image order: natural name order (``natural_key``: runs of digits compare as numbers, so
``frame_2`` comes before ``frame_10``; names equal as numbers, ``frame_02`` and ``frame_2``,
by their text), the order of a recorded sequence. Names must be unique (COLMAP's own rule).

Ids are exact Python/numpy integers end to end: ``IMAGE_ID``, ``CAMERA_ID`` and
``POINT3D_ID`` are parsed as integers (never through a float, which changes ids >= 2^53) and
must fit the signed 64-bit range they are stored in.

Parsing is vectorized: each file is split into tokens once and converted to one float
array; no per-point Python work beyond splitting lines. This module imports only numpy at
load time (``nlpplan.app.config`` uses ``planning_camera``); CasADi is imported by the
functions that project. ``scenes.colmap`` turns a model into a planning scene.
"""

from __future__ import annotations

import itertools
import math
import os
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from nlpplan.errors import ColmapError

# Parameter names of the supported camera models, in COLMAP's order.
CAMERA_MODELS: dict[str, tuple[str, ...]] = {
    "SIMPLE_PINHOLE": ("f", "cx", "cy"),
    "PINHOLE": ("fx", "fy", "cx", "cy"),
    "SIMPLE_RADIAL": ("f", "cx", "cy", "k"),
    "RADIAL": ("f", "cx", "cy", "k1", "k2"),
    "OPENCV": ("fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2"),
    "OPENCV_FISHEYE": ("fx", "fy", "cx", "cy", "k1", "k2", "k3", "k4"),
}
# nlpplan's camera model (``nlpplan.model.camera.CAMERA_MODELS``) of each COLMAP model.
PLANNING_MODELS = {"SIMPLE_PINHOLE": "radial", "PINHOLE": "radial", "SIMPLE_RADIAL": "radial",
                   "RADIAL": "radial", "OPENCV": "opencv", "OPENCV_FISHEYE": "opencv_fisheye"}
MODEL_FILES = ("cameras.txt", "images.txt", "points3D.txt")
# A quaternion with a norm below this has no rotation.
QUATERNION_MIN_NORM = 1e-12
# Ids are stored as int64.
ID_MIN, ID_MAX = -(2**63), 2**63 - 1
_DIGITS = re.compile(r"([0-9]+)")


def natural_key(name: str) -> tuple:
    """Sort key of an image name in natural order: ``frame_2`` < ``frame_10`` (runs of ASCII
    digits compare as numbers, the rest as text); ties (``frame_02``, ``frame_2``) by the
    name itself."""
    parts = _DIGITS.split(name)
    return (tuple(int(p) if i % 2 else p for i, p in enumerate(parts)), name)


@dataclass(frozen=True)
class ColmapCamera:
    """One line of ``cameras.txt``.

    Attributes
    ----------
    camera_id : int
    model : str, one of ``CAMERA_MODELS``.
    width, height : float, image size [px].
    params : tuple of float, the model's parameters in COLMAP's order [px, except the
        dimensionless distortion coefficients].
    """

    camera_id: int
    model: str
    width: float
    height: float
    params: tuple[float, ...]

    def parameters(self) -> dict[str, float]:
        """``fx, fy, cx, cy`` [px] and ``k1, k2`` (zero for pinhole models), and ``p1, p2``
        (``OPENCV``) or ``k3, k4`` (``OPENCV_FISHEYE``)."""
        p = dict(zip(CAMERA_MODELS[self.model], self.params, strict=True))
        fx = p.get("fx", p.get("f"))
        fy = p.get("fy", p.get("f"))
        k1 = p.get("k1", p.get("k", 0.0))
        extra = {k: p[k] for k in ("p1", "p2", "k3", "k4") if k in p}
        return {"fx": fx, "fy": fy, "cx": p["cx"], "cy": p["cy"], "k1": k1,
                "k2": p.get("k2", 0.0), **extra}

    def camera_fields(self) -> dict:
        """The ``camera:`` config fields of this camera (``fx ... height``, ``model``,
        ``distortion``)."""
        intr = self.intrinsics()
        return {"fx": intr.fx, "fy": intr.fy, "cx": intr.cx, "cy": intr.cy,
                "width": self.width, "height": self.height, "model": intr.model,
                "distortion": intr.distortion}

    def intrinsics(self):
        """``nlpplan.model.camera.Intrinsics`` of this camera (``PLANNING_MODELS``)."""
        from nlpplan.model.camera import Intrinsics

        p = self.parameters()
        return Intrinsics(p["fx"], p["fy"], p["cx"], p["cy"], self.width, self.height,
                          **{k: v for k, v in p.items() if k not in ("fx", "fy", "cx", "cy")},
                          model=PLANNING_MODELS[self.model])


@dataclass
class Reconstruction:
    """A COLMAP model with its images in natural name order (``natural_key``).

    Attributes
    ----------
    cameras : dict camera_id -> ColmapCamera.
    image_ids, image_camera_ids : (I,) int; image_names : list of I names (sorted).
    rotations : (I, 3, 3) world-to-camera rotations; translations : (I, 3);
    centres : (I, 3) camera centres ``-R^T t`` [model units].
    point_ids : (N,) int; points : (N, 3) [model units]; colors : (N, 3) uint8;
    errors : (N,) COLMAP's mean reprojection error of each point [px].
    track_point : (T,) index into ``points`` of each observation; track_image : (T,) index
        into the images; track_xy : (T, 2) the observed pixel [px].
    notes : inconsistencies found while reading that did not prevent it.
    """

    cameras: dict[int, ColmapCamera]
    image_ids: np.ndarray
    image_names: list[str]
    image_camera_ids: np.ndarray
    rotations: np.ndarray
    translations: np.ndarray
    centres: np.ndarray
    point_ids: np.ndarray
    points: np.ndarray
    colors: np.ndarray
    errors: np.ndarray
    track_point: np.ndarray
    track_image: np.ndarray
    track_xy: np.ndarray
    notes: list[str] = field(default_factory=list)

    @property
    def n_points(self) -> int:
        return int(self.points.shape[0])

    @property
    def n_images(self) -> int:
        return int(self.image_ids.shape[0])

    def views(self) -> tuple[np.ndarray, np.ndarray]:
        """Distinct (image, point) index pairs of the tracks, sorted by image then point (a
        point seen twice in one image counts once). Sparse: a model's images x points mask
        would not fit in memory for large models."""
        pair = np.unique(self.track_image * np.int64(self.n_points) + self.track_point)
        return pair // self.n_points, pair % self.n_points

    def track_lengths(self) -> np.ndarray:
        """(N,) number of distinct images observing each point."""
        return np.bincount(self.views()[1], minlength=self.n_points)

    def image_camera(self, k: int) -> ColmapCamera:
        """Camera of the ``k``-th image (name order)."""
        return self.cameras[int(self.image_camera_ids[k])]

    def subset(self, keep: np.ndarray) -> Reconstruction:
        """The model with only the points where ``keep`` (N,) is true, tracks remapped."""
        keep = np.asarray(keep, dtype=bool)
        new_index = np.cumsum(keep) - 1
        sel = keep[self.track_point]
        return Reconstruction(
            cameras=self.cameras, image_ids=self.image_ids, image_names=self.image_names,
            image_camera_ids=self.image_camera_ids, rotations=self.rotations,
            translations=self.translations, centres=self.centres,
            point_ids=self.point_ids[keep], points=self.points[keep], colors=self.colors[keep],
            errors=self.errors[keep], track_point=new_index[self.track_point[sel]],
            track_image=self.track_image[sel], track_xy=self.track_xy[sel], notes=self.notes)

    def reprojection_errors(self) -> np.ndarray:
        """(T,) distance [px] between each stored observation and its point projected with
        the image's pose, intrinsics and distortion."""
        from nlpplan.model.camera import project_points

        err = np.empty(self.track_point.shape[0])
        for k in range(self.n_images):
            sel = np.flatnonzero(self.track_image == k)
            if sel.size:
                uv, _ = project_points(self.image_camera(k).intrinsics(), self.rotations[k],
                                       self.centres[k], self.points[self.track_point[sel]])
                err[sel] = np.linalg.norm(uv - self.track_xy[sel], axis=1)
        return err


# ------------------------------------------------------------------------------------------
# Reading


def _read_text(path: Path) -> str:
    try:
        return path.read_text(encoding="utf-8", errors="strict")
    except FileNotFoundError:
        raise ColmapError(f"{path}: not found; a COLMAP text model needs "
                          f"{', '.join(MODEL_FILES)}") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ColmapError(f"{path}: cannot read it ({exc})") from None


def _data_lines(text: str) -> list[tuple[int, str]]:
    """(1-based line number, stripped text) of the non-empty, non-comment lines."""
    return [(i + 1, s) for i, line in enumerate(text.splitlines())
            if (s := line.strip()) and not s.startswith("#")]


def _number(token: str, path: Path, line: int, what: str, integer: bool = False) -> float:
    try:
        value = float(token)
    except ValueError:
        value = math.nan
    if not math.isfinite(value) or (integer and not value.is_integer()):
        kind = "an integer" if integer else "a finite number"
        raise ColmapError(f"{path}, line {line}: {what} must be {kind}, got {token!r}")
    return value


def _integer(token: str, path: Path, line: int, what: str) -> int:
    """An id of a model file: an exact integer in the int64 range (``ID_MIN``, ``ID_MAX``)."""
    try:
        value = int(token)
    except ValueError:
        value = None
        f = _number(token, path, line, what, integer=True)  # "3.0" as COLMAP tools write
        if abs(f) < 2**53:
            value = int(f)
    if value is None or not ID_MIN <= value <= ID_MAX:
        raise ColmapError(f"{path}, line {line}: {what} must be an integer in [-2^63, 2^63 - "
                          f"1] (ids are stored as 64-bit integers), got {token!r}")
    return value


def read_cameras(path: str | os.PathLike) -> dict[int, ColmapCamera]:
    """Cameras of a ``cameras.txt`` file: ``CAMERA_ID MODEL WIDTH HEIGHT PARAMS[]``.

    Raises
    ------
    ColmapError
        Unsupported model (naming it and the supported ones), wrong parameter count, bad
        numbers, duplicate ids, or no camera.
    """
    path = Path(path)
    cameras: dict[int, ColmapCamera] = {}
    for line, text in _data_lines(_read_text(path)):
        tok = text.split()
        if len(tok) < 4:
            raise ColmapError(f"{path}, line {line}: expected CAMERA_ID MODEL WIDTH HEIGHT "
                              f"PARAMS[], got {text[:80]!r}")
        cid = _integer(tok[0], path, line, "CAMERA_ID")
        model = tok[1]
        if model not in CAMERA_MODELS:
            raise ColmapError(f"{path}, line {line}: camera model {model!r} is not supported; "
                              f"supported models: {', '.join(CAMERA_MODELS)}")
        names = CAMERA_MODELS[model]
        if len(tok) - 4 != len(names):
            raise ColmapError(f"{path}, line {line}: a {model} camera has {len(names)} "
                              f"parameters ({', '.join(names)}), got {len(tok) - 4}")
        width = _number(tok[2], path, line, "WIDTH")
        height = _number(tok[3], path, line, "HEIGHT")
        params = tuple(_number(t, path, line, n) for t, n in zip(tok[4:], names, strict=True))
        if width <= 0 or height <= 0:
            raise ColmapError(f"{path}, line {line}: image size must be positive, got "
                              f"{width:g} x {height:g}")
        for name, value in zip(names, params, strict=True):
            if name in ("f", "fx", "fy") and value <= 0:
                raise ColmapError(f"{path}, line {line}: focal length {name} must be > 0, "
                                  f"got {value:g}")
        if cid in cameras:
            raise ColmapError(f"{path}, line {line}: duplicate CAMERA_ID {cid}")
        cameras[cid] = ColmapCamera(cid, model, width, height, params)
    if not cameras:
        raise ColmapError(f"{path}: no camera")
    return cameras


def _image_headers(path: Path, text: str):
    """Header fields and the 2D-point line of every image of ``images.txt``.

    Like COLMAP's own reader: a non-comment, non-empty line is a header
    ``IMAGE_ID QW QX QY QZ TX TY TZ CAMERA_ID NAME``; the line after it (possibly empty) holds
    its ``X Y POINT3D_ID`` triples.
    """
    lines = text.splitlines()
    out = []
    i = 0
    while i < len(lines):
        s = lines[i].strip()
        if not s or s.startswith("#"):
            i += 1
            continue
        tok = s.split(maxsplit=9)  # NAME is the rest of the line
        if len(tok) < 10:
            raise ColmapError(f"{path}, line {i + 1}: expected IMAGE_ID QW QX QY QZ TX TY TZ "
                              f"CAMERA_ID NAME, got {s[:80]!r}")
        points = lines[i + 1] if i + 1 < len(lines) else ""
        out.append((i + 1, tok, points))
        i += 2
    return out


def quaternion_rotation(q: np.ndarray) -> np.ndarray:
    """Rotation matrices (..., 3, 3) of quaternions (..., 4) ``(w, x, y, z)``, normalized."""
    q = np.asarray(q, dtype=float)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = (q[..., k] for k in range(4))
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
    ], -2)


def _read_images(path: Path, cameras: dict[int, ColmapCamera]):
    """Images sorted by name: ids, names, camera ids, rotations, translations, and per
    image its (n, 2) keypoints and (n,) point ids."""
    headers = _image_headers(path, _read_text(path))
    if not headers:
        raise ColmapError(f"{path}: no image")
    rows = []
    for line, tok, points_line in headers:
        iid = _integer(tok[0], path, line, "IMAGE_ID")
        pose = [_number(t, path, line, n) for t, n in zip(tok[1:8], ("QW", "QX", "QY", "QZ",
                                                                      "TX", "TY", "TZ"),
                                                           strict=True)]
        if math.hypot(*pose[:4]) < QUATERNION_MIN_NORM:
            raise ColmapError(f"{path}, line {line}: the quaternion is zero")
        cid = _integer(tok[8], path, line, "CAMERA_ID")
        if cid not in cameras:
            raise ColmapError(f"{path}, line {line}: CAMERA_ID {cid} is not in cameras.txt "
                              f"(cameras: {sorted(cameras)})")
        xy, pid = _keypoint_line(points_line, path, line + 1, iid)
        rows.append((tok[9], iid, cid, pose, xy, pid, line))
    ids = [r[1] for r in rows]
    if len(set(ids)) != len(ids):
        dup = next(i for i in ids if ids.count(i) > 1)
        raise ColmapError(f"{path}: duplicate IMAGE_ID {dup}")
    first: dict[str, int] = {}
    for r in rows:
        if r[0] in first:
            raise ColmapError(f"{path}, line {r[6]}: duplicate image NAME {r[0]!r} (also on "
                              f"line {first[r[0]]}); every image needs its own name")
        first[r[0]] = r[6]
    rows.sort(key=lambda r: natural_key(r[0]))
    poses = np.array([r[3] for r in rows])
    return ([r[1] for r in rows], [r[0] for r in rows], [r[2] for r in rows],
            quaternion_rotation(poses[:, :4]), poses[:, 4:], [r[4] for r in rows],
            [r[5] for r in rows])


def _keypoint_line(text: str, path: Path, line: int, iid: int):
    """The ``X Y POINT3D_ID`` triples of an image: (n, 2) pixels and (n,) int64 point ids
    (exact; -1 where a keypoint has no point)."""
    tok = text.split()
    try:
        if len(tok) % 3:
            raise ValueError
        a = np.array(tok, dtype=float).reshape(-1, 3)
        xy = a[:, :2]
        if not np.all(np.isfinite(a)) or np.any(a[:, 2] != np.round(a[:, 2])):
            raise ValueError
        pid = _exact(a[:, 2], lambda: tok[2::3])
        if not np.all(np.isfinite(xy)):
            raise ValueError
    except (ValueError, OverflowError):
        raise ColmapError(f"{path}, line {line}: expected X Y POINT3D_ID triples of numbers "
                          f"(the ids integers in the 64-bit range) for image {iid}") from None
    return xy, pid


def _read_points(path: Path):
    """``points3D.txt`` in one vectorized pass: ids (N,), XYZ (N, 3), RGB (N, 3), error
    (N,), and the tracks as (T,) point index, (T,) image id, (T,) 2D-point index."""
    lines = _data_lines(_read_text(path))
    if not lines:
        raise ColmapError(f"{path}: no point")
    tokens = [text.split() for _, text in lines]
    counts = np.fromiter(map(len, tokens), dtype=np.int64, count=len(tokens))
    bad = np.flatnonzero((counts < 10) | ((counts - 8) % 2 != 0))
    if bad.size:
        line, text = lines[int(bad[0])]
        raise ColmapError(f"{path}, line {line}: expected POINT3D_ID X Y Z R G B ERROR and at "
                          f"least one (IMAGE_ID, POINT2D_IDX) pair, got {text[:80]!r}")
    try:
        flat = np.array(list(itertools.chain.from_iterable(tokens)), dtype=float)
    except ValueError:
        flat = None
    if flat is None or not np.all(np.isfinite(flat)):
        for line, text in lines:  # error path only: find the offending line
            for t in text.split():
                _number(t, path, line, "every entry")
        raise ColmapError(f"{path}: entries that are not finite numbers")
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    head = flat[starts[:, None] + np.arange(8)]
    is_track = np.ones(flat.size, dtype=bool)
    is_track[(starts[:, None] + np.arange(8)).ravel()] = False
    # ids, colours and track entries must be integers
    integral = is_track.copy()
    integral[(starts[:, None] + np.array([0, 4, 5, 6])).ravel()] = True
    bad = np.flatnonzero(integral & (flat != np.round(flat)))
    if bad.size:
        i = int(np.searchsorted(starts, bad[0], side="right") - 1)
        raise ColmapError(f"{path}, line {lines[i][0]}: POINT3D_ID, R G B and the track "
                          "entries must be integers")
    try:  # the ids exactly: through a float an id >= 2^53 would change
        ids = _exact(flat[starts], [t[0] for t in tokens])
        track = _exact(flat[is_track], lambda: [x for t in tokens for x in t[8:]])
        track = track.reshape(-1, 2)
    except (ValueError, OverflowError):
        bad_line = next(n for (n, _), t in zip(lines, tokens, strict=True)
                        if not all(_is_int64(x) for x in [t[0], *t[8:]]))
        raise ColmapError(f"{path}, line {bad_line}: POINT3D_ID and the track entries must "
                          "be integers in [-2^63, 2^63 - 1] (ids are stored as 64-bit "
                          "integers)") from None
    if np.unique(ids).size != ids.size:
        u, c = np.unique(ids, return_counts=True)
        raise ColmapError(f"{path}: duplicate POINT3D_ID {int(u[c > 1][0])}")
    track_point = np.repeat(np.arange(len(lines)), (counts - 8) // 2)
    rgb = np.clip(head[:, 4:7], 0, 255).astype(np.uint8)
    return (ids, head[:, 1:4].copy(), rgb, head[:, 7].copy(), track_point,
            track[:, 0], track[:, 1], lines)


def _exact(values: np.ndarray, tokens) -> np.ndarray:
    """int64 of integer ``values`` parsed as floats, exactly: from the floats where every
    one is below 2^53 (exact in a double), else from their ``tokens`` (a list, or a callable
    returning it). ``ValueError``/``OverflowError`` outside the int64 range."""
    if not values.size or np.max(np.abs(values)) < 2.0**53:
        return values.astype(np.int64)
    tokens = tokens() if callable(tokens) else tokens
    return np.array([int(t) for t in tokens], dtype=np.int64)


def _is_int64(token: str) -> bool:
    try:
        return ID_MIN <= int(token) <= ID_MAX
    except ValueError:
        return False


def read_model(path: str | os.PathLike) -> Reconstruction:
    """Read a COLMAP text model folder.

    Parameters
    ----------
    path : folder holding ``cameras.txt``, ``images.txt`` and ``points3D.txt``.

    Returns
    -------
    Reconstruction, images in natural name order (``natural_key``).

    Raises
    ------
    ColmapError
        A missing file, a malformed line (file and line named), an unsupported camera
        model, or a track that refers to an image or keypoint the model does not have.
    """
    folder = Path(path)
    if not folder.is_dir():
        raise ColmapError(f"{folder}: not a folder (expected a COLMAP text model with "
                          f"{', '.join(MODEL_FILES)})")
    cameras = read_cameras(folder / "cameras.txt")
    images_txt, points_txt = folder / "images.txt", folder / "points3D.txt"
    ids, names, cids, R, t, keypoints, kp_point_ids = _read_images(images_txt, cameras)
    pids, X, rgb, err, track_point, track_image_id, track_p2d, lines = _read_points(points_txt)

    image_ids = np.array(ids, dtype=np.int64)
    order = np.argsort(image_ids)
    pos = np.searchsorted(image_ids[order], track_image_id)
    pos = np.minimum(pos, image_ids.size - 1)
    known = image_ids[order][pos] == track_image_id
    if not known.all():
        k = int(np.flatnonzero(~known)[0])
        raise ColmapError(f"{points_txt}, line {lines[track_point[k]][0]}: IMAGE_ID "
                          f"{track_image_id[k]} in the track is not in images.txt")
    track_image = order[pos]
    n_kp = np.array([len(k) for k in keypoints], dtype=np.int64)
    if np.any(track_p2d < 0) or np.any(track_p2d >= n_kp[track_image]):
        k = int(np.flatnonzero((track_p2d < 0) | (track_p2d >= n_kp[track_image]))[0])
        raise ColmapError(f"{points_txt}, line {lines[track_point[k]][0]}: POINT2D_IDX "
                          f"{track_p2d[k]} is out of range for image {track_image_id[k]} "
                          f"({n_kp[track_image[k]]} keypoints in images.txt)")
    offsets = np.concatenate([[0], np.cumsum(n_kp)[:-1]])
    all_xy = np.concatenate(keypoints) if n_kp.sum() else np.zeros((0, 2))
    all_pid = np.concatenate(kp_point_ids) if n_kp.sum() else np.zeros(0, dtype=np.int64)
    flat_index = offsets[track_image] + track_p2d
    # The tracks in points3D.txt define the observations; images.txt's POINT3D_ID column
    # repeats them. Some exporters leave it inconsistent: say so, do not fail.
    mismatch = all_pid[flat_index] != pids[track_point]
    notes = []
    if mismatch.any():
        k = int(np.flatnonzero(mismatch)[0])
        notes.append(f"{int(mismatch.sum())} of {mismatch.size} track entries of "
                     f"{points_txt.name} disagree with the POINT3D_ID column of images.txt "
                     f"(first: line {lines[track_point[k]][0]}, keypoint {track_p2d[k]} of "
                     f"image {track_image_id[k]} belongs to point {int(all_pid[flat_index[k]])}"
                     f" there, not to {pids[track_point[k]]}); the tracks are used")
    centres = -np.einsum("nji,nj->ni", R, t)
    return Reconstruction(
        cameras=cameras, image_ids=image_ids, image_names=names,
        image_camera_ids=np.array(cids, dtype=np.int64), rotations=R, translations=t,
        centres=centres, point_ids=pids, points=X, colors=rgb, errors=err,
        track_point=track_point, track_image=track_image, track_xy=all_xy[flat_index],
        notes=notes)


def planning_camera(path: str | os.PathLike) -> ColmapCamera:
    """The camera that took the model's last image in natural name order (``natural_key``;
    the current camera).

    Reads only ``cameras.txt`` when it holds a single camera, else also the image headers.
    """
    folder = Path(path)
    cameras = read_cameras(folder / "cameras.txt")
    if len(cameras) == 1:
        return next(iter(cameras.values()))
    images_txt = folder / "images.txt"
    headers = _image_headers(images_txt, _read_text(images_txt))
    if not headers:
        raise ColmapError(f"{images_txt}: no image")
    line, tok, _ = max(headers, key=lambda h: natural_key(h[1][9]))
    cid = _integer(tok[8], images_txt, line, "CAMERA_ID")
    if cid not in cameras:
        raise ColmapError(f"{images_txt}, line {line}: CAMERA_ID {cid} is not in cameras.txt "
                          f"(cameras: {sorted(cameras)})")
    return cameras[cid]


def estimate_up(rec: Reconstruction) -> np.ndarray:
    """World up direction of a model: minus the mean image-y axis of its cameras (image y
    points down in every upright photo), normalized. A suggestion for ``camera.up``."""
    y = -rec.rotations[:, 1, :].mean(axis=0)
    n = np.linalg.norm(y)
    return y / n if n > 0 else np.array([0.0, 0.0, 1.0])
