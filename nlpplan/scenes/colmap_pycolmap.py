"""COLMAP models, binary or text, read through pycolmap into the text reader's ``Reconstruction``.

``read_model_pycolmap(path)`` reads ``cameras.bin, images.bin, points3D.bin`` (or the
``.txt`` files) with pycolmap and returns the same ``Reconstruction`` dataclass as
``nlpplan.scenes.colmap.read_model``: same fields, dtypes, camera parameters, image order
(by name), ids and observation arrays, so one scene builder serves both.
``read_any_model(path)`` picks the reader from the files in the folder.

Ordering: images in natural name order (``colmap_reader.natural_key``: ``frame_2`` before
``frame_10``), as the text reader does; names must be unique. The points follow
ascending ``POINT3D_ID`` (a binary model has no file order that pycolmap keeps); each
point's observations keep their track order. The text reader keeps the order of the lines
of ``points3D.txt``, which is ascending id for every model COLMAP itself wrote, so both
readers give identical arrays there; for a text file in another order the two differ only
by that permutation (``sorted_by_point_id`` makes a text-read model canonical).

Values: pycolmap stores every float as a double (poses, points, errors, keypoints, camera
parameters) and does not normalize the quaternions it reads, so the rotations are computed
from the stored quaternion by ``quaternion_rotation`` exactly as the text reader does. When
pycolmap parses a text file it uses ``std::stold``, which may differ from Python's
``float`` by one unit in the last place on rare inputs.

Notes: when pycolmap reads text it sets each keypoint's point id from the tracks, so a
``images.txt`` whose POINT3D_ID column disagrees with the tracks gives the text reader's
note but none here (both use the tracks: the arrays agree). Images without a pose (not in
the text format) are left out with a note.

pycolmap (an optional extra, ``pip install 'nlpplan[colmap]'``) is imported only when a
model is read through it; this module imports only numpy at load time.

pycolmap 4.x API used: ``Reconstruction.read_binary/read_text``, ``cameras``, ``images``,
``points3D`` (id-keyed maps), ``Camera.model_name/width/height/params``,
``Image.has_pose``, ``Image.cam_from_world()`` (a *method* since 3.12: the pose is the
frame's ``rig_from_world`` composed with the sensor's ``cam_from_rig``),
``Rigid3d.rotation.quat`` (**x, y, z, w** order), ``Rigid3d.translation``,
``Image.points2D[i].xy/.point3D_id`` (invalid id ``2**64 - 1``),
``Point3D.xyz/color/error/track.elements[j].image_id/.point2D_idx``.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from nlpplan.errors import ColmapError, require_extra
from nlpplan.scenes.colmap import (
    CAMERA_MODELS,
    MODEL_FILES,
    ColmapCamera,
    Reconstruction,
    quaternion_rotation,
    read_model,
)
from nlpplan.scenes.colmap_reader import ID_MAX, natural_key

BINARY_FILES = ("cameras.bin", "images.bin", "points3D.bin")
_INVALID_POINT3D_ID = 2**64 - 1


def _pycolmap():
    return require_extra("pycolmap", "colmap", "reading COLMAP binary models")


def model_format(path: str | os.PathLike) -> str:
    """``"text"`` when the folder has the three ``.txt`` files, else ``"binary"`` when it has
    the three ``.bin`` files.

    Raises
    ------
    ColmapError
        Not a folder, or neither complete set of files (naming the folder, the files looked
        for and the ones present).
    """
    folder = Path(path)
    if not folder.is_dir():
        raise ColmapError(f"{folder}: not a folder (expected a COLMAP model with "
                          f"{', '.join(MODEL_FILES)} or {', '.join(BINARY_FILES)})")
    if all((folder / f).is_file() for f in MODEL_FILES):
        return "text"
    if all((folder / f).is_file() for f in BINARY_FILES):
        return "binary"
    present = [f for f in MODEL_FILES + BINARY_FILES if (folder / f).is_file()]
    raise ColmapError(f"{folder}: not a COLMAP model; looked for the text files "
                      f"{', '.join(MODEL_FILES)} or the binary files {', '.join(BINARY_FILES)}"
                      f", found {', '.join(present) if present else 'none of them'}")


def read_any_model(path: str | os.PathLike) -> Reconstruction:
    """Read a COLMAP model folder, text or binary.

    The text files (``cameras.txt, images.txt, points3D.txt``) are read by
    ``nlpplan.scenes.colmap.read_model`` (numpy only) when all three are there; otherwise
    the binary files (``cameras.bin, images.bin, points3D.bin``) by ``read_model_pycolmap``.

    Raises
    ------
    ColmapError
        Neither complete set of files (naming the folder and the files looked for), or the
        model cannot be read.
    MissingExtraError
        A binary model without pycolmap installed (naming ``nlpplan[colmap]``).
    """
    if model_format(path) == "text":
        return read_model(path)
    return read_model_pycolmap(path)


def read_model_pycolmap(path: str | os.PathLike) -> Reconstruction:
    """Read a COLMAP model folder through pycolmap: binary if the ``.bin`` files are all
    there, else text. See the module docstring for the order of the arrays.

    Raises
    ------
    ColmapError
        Not a model folder, pycolmap failing to read it, an unsupported camera model
        (naming the supported ones), no posed image, no point, or a point without a track.
    MissingExtraError
        pycolmap is not installed (``pip install 'nlpplan[colmap]'``).
    """
    folder = Path(path)
    model_format(folder)  # a folder with one complete set of files, else ColmapError
    fmt = "binary" if all((folder / f).is_file() for f in BINARY_FILES) else "text"
    pycolmap = _pycolmap()
    rec = pycolmap.Reconstruction()
    try:
        (rec.read_binary if fmt == "binary" else rec.read_text)(str(folder))
    except Exception as err:  # pycolmap raises ValueError / RuntimeError with its message
        raise ColmapError(f"{folder}: pycolmap cannot read the {fmt} model ({err})") from None
    return reconstruction_from_pycolmap(rec, source=str(folder))


def reconstruction_from_pycolmap(rec, source: str = "model") -> Reconstruction:
    """``Reconstruction`` of a ``pycolmap.Reconstruction`` (``source`` names it in errors).

    Images without a pose are left out (with a note); the text format has none.
    """
    cameras = _cameras(rec, source)
    notes: list[str] = []
    images = sorted((im for im in rec.images.values() if im.has_pose),
                    key=lambda im: (natural_key(im.name), im.image_id))
    names = [im.name for im in images]
    if len(set(names)) != len(names):
        dup = next(n for n in names if names.count(n) > 1)
        raise ColmapError(f"{source}: duplicate image name {dup!r}; every image needs its own "
                          "name")
    unposed = len(rec.images) - len(images)
    if unposed:
        notes.append(f"{unposed} of {len(rec.images)} images have no pose; left out")
    if not images:
        raise ColmapError(f"{source}: no image with a pose")
    for im in images:
        if im.camera_id not in cameras:
            raise ColmapError(f"{source}: image {im.image_id} ({im.name}) refers to camera "
                              f"{im.camera_id}, which is not in the model "
                              f"(cameras: {sorted(cameras)})")
    quats, trans = [], []
    for im in images:
        pose = im.cam_from_world
        pose = pose() if callable(pose) else pose  # a method since pycolmap 3.12
        x, y, z, w = (float(v) for v in pose.rotation.quat)  # pycolmap: x, y, z, w
        quats.append((w, x, y, z))
        trans.append(np.asarray(pose.translation, dtype=float))
    quats = np.array(quats, dtype=float)
    if np.any(np.linalg.norm(quats, axis=1) < 1e-12):
        k = int(np.flatnonzero(np.linalg.norm(quats, axis=1) < 1e-12)[0])
        raise ColmapError(f"{source}: the quaternion of image {images[k].image_id} is zero")
    R = quaternion_rotation(quats)
    t = np.array(trans, dtype=float).reshape(-1, 3)
    tracks = _points_and_tracks(rec, images, source)
    pids, X, rgb, err, track_point, track_image, track_xy, mismatch = tracks
    if mismatch:
        notes.append(mismatch)
    if not np.all(np.isfinite(X)) or not np.all(np.isfinite(t)):
        raise ColmapError(f"{source}: point coordinates or translations that are not finite")
    return Reconstruction(
        cameras=cameras, image_ids=np.array([im.image_id for im in images], dtype=np.int64),
        image_names=[im.name for im in images],
        image_camera_ids=np.array([im.camera_id for im in images], dtype=np.int64),
        rotations=R, translations=t, centres=-np.einsum("nji,nj->ni", R, t),
        point_ids=pids, points=X, colors=rgb, errors=err, track_point=track_point,
        track_image=track_image, track_xy=track_xy, notes=notes)


def _cameras(rec, source: str) -> dict[int, ColmapCamera]:
    """The model's cameras as ``ColmapCamera`` (ascending id), checked like ``cameras.txt``."""
    cameras: dict[int, ColmapCamera] = {}
    for cid in sorted(rec.cameras.keys()):
        cam = rec.cameras[cid]
        model = str(cam.model_name)
        if model not in CAMERA_MODELS:
            raise ColmapError(f"{source}: camera {cid}: camera model {model!r} is not "
                              f"supported; supported models: {', '.join(CAMERA_MODELS)}")
        names = CAMERA_MODELS[model]
        params = tuple(float(p) for p in np.asarray(cam.params, dtype=float))
        if len(params) != len(names):
            raise ColmapError(f"{source}: camera {cid}: a {model} camera has {len(names)} "
                              f"parameters ({', '.join(names)}), got {len(params)}")
        width, height = float(cam.width), float(cam.height)
        if width <= 0 or height <= 0:
            raise ColmapError(f"{source}: camera {cid}: image size must be positive, got "
                              f"{width:g} x {height:g}")
        for name, value in zip(names, params, strict=True):
            if not np.isfinite(value) or (name in ("f", "fx", "fy") and value <= 0):
                raise ColmapError(f"{source}: camera {cid}: parameter {name} must be "
                                  f"{'> 0' if name.startswith('f') else 'finite'}, got "
                                  f"{value:g}")
        cameras[int(cid)] = ColmapCamera(int(cid), model, width, height, params)
    if not cameras:
        raise ColmapError(f"{source}: no camera")
    return cameras


def _keypoints(images) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Per image its (n, 2) keypoints and (n,) point ids (-1 where none)."""
    xy, ids = [], []
    for im in images:
        pts = list(im.points2D)
        xy.append(np.array([p.xy for p in pts], dtype=float).reshape(-1, 2))
        ids.append(np.array([-1 if p.point3D_id == _INVALID_POINT3D_ID else p.point3D_id
                             for p in pts], dtype=np.int64))
    return xy, ids


def _points_and_tracks(rec, images, source: str):
    """Points in ascending id with colours, errors and tracks: ids (N,), XYZ (N, 3), RGB
    (N, 3) uint8, error (N,), track point index (T,), track image index (T,), track pixel
    (T, 2), and a note on tracks that disagree with the keypoints' point ids (or "")."""
    keys = sorted(rec.points3D.keys())
    if keys and keys[-1] > ID_MAX:
        raise ColmapError(f"{source}: point id {keys[-1]} is outside the 64-bit signed range "
                          "ids are stored in (at most 2^63 - 1)")
    pids = np.array(keys, dtype=np.int64)
    if pids.size == 0:
        raise ColmapError(f"{source}: no point")
    image_index = {im.image_id: k for k, im in enumerate(images)}
    X = np.empty((pids.size, 3))
    rgb = np.empty((pids.size, 3), dtype=np.uint8)
    err = np.empty(pids.size)
    counts = np.empty(pids.size, dtype=np.int64)
    t_image, t_p2d = [], []
    for i, pid in enumerate(pids.tolist()):
        p = rec.points3D[pid]
        X[i] = p.xyz
        rgb[i] = p.color
        err[i] = p.error
        elements = p.track.elements
        if not elements:
            raise ColmapError(f"{source}: point {pid} has an empty track (every point needs at "
                              "least one observation, as in points3D.txt)")
        counts[i] = len(elements)
        for el in elements:
            if el.image_id not in image_index:
                raise ColmapError(f"{source}: point {pid}: image {el.image_id} in the track "
                                  "is not a posed image of the model")
            t_image.append(image_index[el.image_id])
            t_p2d.append(el.point2D_idx)
    track_point = np.repeat(np.arange(pids.size), counts)
    track_image = np.array(t_image, dtype=np.int64)
    track_p2d = np.array(t_p2d, dtype=np.int64)
    kp_xy, kp_ids = _keypoints(images)
    n_kp = np.array([len(k) for k in kp_xy], dtype=np.int64)
    bad = (track_p2d < 0) | (track_p2d >= n_kp[track_image])
    if bad.any():
        k = int(np.flatnonzero(bad)[0])
        raise ColmapError(f"{source}: point {pids[track_point[k]]}: POINT2D_IDX {track_p2d[k]}"
                          f" is out of range for image {images[track_image[k]].image_id} "
                          f"({n_kp[track_image[k]]} keypoints)")
    offsets = np.concatenate([[0], np.cumsum(n_kp)[:-1]])
    flat = offsets[track_image] + track_p2d
    all_xy = np.concatenate(kp_xy) if n_kp.sum() else np.zeros((0, 2))
    all_ids = np.concatenate(kp_ids) if n_kp.sum() else np.zeros(0, dtype=np.int64)
    mismatch = all_ids[flat] != pids[track_point]
    note = ""
    if mismatch.any():
        note = (f"{int(mismatch.sum())} of {mismatch.size} track entries disagree with the "
                "keypoints' POINT3D_ID; the tracks are used")
    return pids, X, rgb, err, track_point, track_image, all_xy[flat], note


def sorted_by_point_id(rec: Reconstruction) -> Reconstruction:
    """``rec`` with its points (and their observations, each point's in track order) in
    ascending ``point_ids``: the order ``read_model_pycolmap`` gives."""
    order = np.argsort(rec.point_ids, kind="stable")
    rank = np.empty_like(order)
    rank[order] = np.arange(order.size)
    obs = np.lexsort((np.arange(rec.track_point.size), rank[rec.track_point]))
    return Reconstruction(
        cameras=rec.cameras, image_ids=rec.image_ids, image_names=rec.image_names,
        image_camera_ids=rec.image_camera_ids, rotations=rec.rotations,
        translations=rec.translations, centres=rec.centres, point_ids=rec.point_ids[order],
        points=rec.points[order], colors=rec.colors[order], errors=rec.errors[order],
        track_point=rank[rec.track_point[obs]], track_image=rec.track_image[obs],
        track_xy=rec.track_xy[obs], notes=list(rec.notes))


def planning_camera_any(path: str | os.PathLike) -> ColmapCamera:
    """``nlpplan.scenes.colmap.planning_camera`` for a text or binary model: the camera that
    took the last image in name order."""
    from nlpplan.scenes.colmap import planning_camera

    if model_format(path) == "text":
        return planning_camera(path)
    rec = read_model_pycolmap(path)
    return rec.image_camera(rec.n_images - 1)
