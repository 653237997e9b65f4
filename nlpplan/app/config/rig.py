"""The ``rig:`` key: the cameras of a multi-camera rig (``nlpplan.model.rig``).

Each entry is a mapping with any of the ``camera`` section's intrinsics keys (``fx, fy,
cx, cy, width, height, model, distortion``) and ``sigma`` (a key not given is the
``camera`` section's), ``rotation`` (3 x 3 body-to-camera, its rows the camera's axes in
body coordinates, or ``identity``, the default) and ``position`` (the camera centre in body
coordinates [scene units], default ``[0, 0, 0]``). ``rig: model`` reads the rig of a COLMAP
scene's model (``scenes.colmap_rig``: images that share frames), each camera with
``camera.sigma``. ``rig_entries`` validates the entries' form; ``rig_cameras`` builds the
``RigCamera`` objects against the config's camera.
"""

from __future__ import annotations

import dataclasses
from typing import Any

from nlpplan.app.config.fields import (
    FrozenDict,
    _fail,
    _is_number,
    _is_sequence,
    _mapping,
    _unknown_key,
    _vector,
)
from nlpplan.errors import ConfigError
from nlpplan.model.camera import check_rotation
from nlpplan.model.rig import IDENTITY, RigCamera

INTRINSICS_KEYS = ("fx", "fy", "cx", "cy", "width", "height", "model", "distortion", "sigma")
RIG_KEYS = (*INTRINSICS_KEYS, "rotation", "position")


def _rig_rotation(name: str, value: Any):
    """``identity`` or a 3 x 3 body-to-camera rotation (rows of numbers, a rotation)."""
    if isinstance(value, str) and value == "identity":
        return "identity"
    rows = value.tolist() if hasattr(value, "tolist") else value
    if not (_is_sequence(rows) and len(rows) == 3 and all(
            _is_sequence(r) and len(r) == 3 and all(_is_number(v) for v in r) for r in rows)):
        _fail(name, "identity or a 3 x 3 body-to-camera rotation (3 rows of 3 numbers)", value)
    R = check_rotation([[float(v) for v in r] for r in rows], f"{name} (body-to-camera)",
                       ConfigError)
    return tuple(tuple(float(v) for v in row) for row in R)


def rig_entries(name: str, value: Any) -> tuple[FrozenDict, ...]:
    """The validated ``rig`` entries (``()`` for none); ``ConfigError`` naming the entry."""
    if value is None:
        return ()
    if isinstance(value, str) and value == "model":
        return "model"
    if not _is_sequence(value):
        _fail(name, "'model' (a COLMAP scene's rig) or a list of camera mappings (each: "
                    "intrinsics keys, sigma, rotation, position)", value)
    out = []
    for i, item in enumerate(value):
        where = f"{name}[{i}]"
        item = _mapping(where, item)
        for key in item:
            if key not in RIG_KEYS:
                raise _unknown_key(key, RIG_KEYS, where)
        entry = dict(item)
        entry["rotation"] = _rig_rotation(f"{where}.rotation", item.get("rotation", "identity"))
        entry["position"] = _vector(3)(f"{where}.position", item.get("position", (0, 0, 0)))
        out.append(FrozenDict(entry))
    return tuple(out)


def rig_cameras(cfg) -> tuple:
    """The ``RigCamera`` tuple of ``cfg.rig`` (``()`` without one): each entry's intrinsics
    keys over the ``camera`` section's (validated as that section), its rotation and
    position."""
    if cfg.rig == "model":
        return model_rig_cameras(cfg)[0]
    cams = []
    for i, entry in enumerate(cfg.rig):
        keys = {k: entry[k] for k in INTRINSICS_KEYS if k in entry}
        try:
            cam = dataclasses.replace(cfg.camera, **keys)
        except ConfigError as err:
            raise ConfigError(str(err).replace("camera.", f"rig[{i}].")) from None
        rot = entry["rotation"]
        rot = IDENTITY if rot == "identity" else tuple(v for row in rot for v in row)
        cams.append(RigCamera(cam.intrinsics(), cam.sigma, rot, tuple(entry["position"])))
    return tuple(cams)


def model_rig_cameras(cfg) -> tuple[tuple, dict]:
    """``rig: model``: the rig of the COLMAP scene's model and each image's camera index
    (``scenes.colmap_rig.model_rig``); ``ConfigError`` without a COLMAP scene or a rig."""
    if cfg.scene.kind != "colmap":
        raise ConfigError(f"rig: model reads the rig of a COLMAP model (scene.kind: colmap), "
                          f"got scene.kind {cfg.scene.kind!r}; give the rig's cameras instead")
    from nlpplan.scenes.colmap_rig import model_rig

    rig, camera_of = model_rig(cfg.scene.path, cfg.camera.sigma)
    if not rig:
        raise ConfigError(f"rig: model: the model {cfg.scene.path} has no rig of several "
                          "cameras (its images share no frames); give the rig's cameras "
                          "instead")
    return rig, camera_of


def replay_rig_cameras(cfg, names) -> list[int]:
    """The rig camera index of each image ``names`` of a replay (``rig: model``: the model's
    frames say which camera took which image); ``ConfigError`` otherwise."""
    if cfg.rig != "model":
        raise ConfigError("nlpplan replay with a rig needs rig: model (the model's frames say "
                          "which rig camera took each image)")
    _, camera_of = model_rig_cameras(cfg)
    missing = [n for n in names if n not in camera_of]
    if missing:
        raise ConfigError(f"rig: model: images outside the rig: {missing[:5]}")
    return [camera_of[n] for n in names]
