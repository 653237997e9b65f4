"""A multi-camera rig read from a COLMAP model (pycolmap's rig and frame structures).

COLMAP (3.12 and later) stores a rig as its reference sensor and every other sensor's fixed
``sensor_from_rig``; a frame is one pose of the rig (``rig_from_world``) with the images its
sensors took there. ``model_rig`` turns the model's one rig of several cameras into
``model.rig.RigCamera`` objects: the body frame is the rig's (the reference camera's), so a
camera's body-to-camera rotation is its ``sensor_from_rig`` rotation and its position the
camera centre in rig coordinates, ``-R^T t``. Models without such a rig (each image on its
own trivial rig, as COLMAP writes older models) have none: ``()``.
"""

from __future__ import annotations

import os

import numpy as np

from nlpplan.errors import ColmapError
from nlpplan.model.rig import IDENTITY, ZERO, RigCamera
from nlpplan.scenes.colmap_pycolmap import _cameras, _pycolmap


def model_rig(path: str | os.PathLike, sigma: float) -> tuple[tuple, dict[str, int]]:
    """``(rig, camera_of)``: the ``RigCamera`` tuple of the model's rig of several cameras
    (the reference camera first, then by camera id; each with pixel noise ``sigma`` [px])
    and, per image name, the index of its camera in the rig; ``((), {})`` without one.
    ``ColmapError`` for several rigs of several cameras (one body is planned)."""
    pycolmap = _pycolmap()
    rec = pycolmap.Reconstruction(str(path))
    rigs = [r for r in rec.rigs.values() if r.num_sensors() > 1]
    if not rigs:
        return (), {}
    if len(rigs) > 1:
        raise ColmapError(f"{path}: {len(rigs)} rigs of several cameras (rig ids "
                          f"{sorted(int(r.rig_id) for r in rigs)}); nlpplan plans one rig: "
                          "give the rig in the config (rig:) instead")
    rig = rigs[0]
    cameras = _cameras(rec, str(path))
    ref = int(rig.ref_sensor_id.id)
    others = sorted(((int(s.id), T) for s, T in rig.non_ref_sensors.items()),
                    key=lambda item: item[0])
    cams = [RigCamera(cameras[ref].intrinsics(), sigma, IDENTITY, ZERO)]
    for cid, T in others:
        R = np.asarray(T.rotation.matrix(), float)
        position = -R.T @ np.asarray(T.translation, float)
        cams.append(RigCamera(cameras[cid].intrinsics(), sigma, tuple(R.ravel()),
                              tuple(position)))
    index = {ref: 0, **{cid: k + 1 for k, (cid, _) in enumerate(others)}}
    camera_of = {im.name: index[int(im.camera_id)] for im in rec.images.values()
                 if int(im.camera_id) in index}
    return tuple(cams), camera_of
