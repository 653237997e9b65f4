"""Resolution of a validated config against its inputs, a step of its own after validation.

Today one thing: with ``scene.kind: colmap`` and ``scene.intrinsics: model`` the planning
camera is the COLMAP model's (``nlpplan.scenes.colmap.planning_camera``), so its intrinsics
and distortion replace ``camera``'s. ``nlpplan.app.config.config_from_dict``,
``load_config`` and ``Config.with_overrides`` run ``resolve_config`` on the config they
validated; building a ``Config`` itself reads no model. The result is what ``result.json``
records as the config.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from nlpplan.app.values import show as _show
from nlpplan.errors import ColmapError, ConfigError

__all__ = ["resolve_config"]

# Relative tolerance of the agreement between a camera field the config set and the model's.
CAMERA_RTOL = 1e-12


def resolve_config(cfg: Any) -> Any:
    """``cfg`` (a validated ``nlpplan.app.config.Config``) with the camera of its COLMAP
    model when ``scene.intrinsics`` is ``model``; ``cfg`` itself otherwise (idempotent).

    Raises
    ------
    ConfigError
        The model's camera cannot be read (``scene.path: ...``), or a camera field the
        config set (``cfg.camera_given``) differs from the model's.
    """
    if cfg.scene.kind != "colmap" or cfg.scene.intrinsics != "model":
        return cfg
    camera = model_camera(cfg.camera, cfg.camera_given, cfg.scene.path)
    return cfg if camera == cfg.camera else dataclasses.replace(cfg, camera=camera)


def model_camera(camera: Any, given: Any, folder: str) -> Any:
    """``camera`` with the intrinsics and distortion of the COLMAP model in ``folder``.

    A field the config set (a key of ``given``, which maps it to the value as given, for
    the message) must agree with the model. A binary model (``cameras.bin``, ...) is read
    through pycolmap. Without a model (text or binary) the camera is left as it is:
    building the scene reports the missing model.
    """
    from nlpplan.scenes.colmap_pycolmap import model_format, planning_camera_any

    try:
        model_format(folder)
    except ColmapError:
        return camera
    try:
        model = planning_camera_any(folder)
    except ColmapError as exc:
        raise ConfigError(f"scene.path: {exc}") from None
    fields = model.camera_fields()
    for key, value in fields.items():
        if key in given and not _same(getattr(camera, key), value):
            raise ConfigError(
                f"camera.{key}: {given[key]} differs from the COLMAP model's "
                f"camera ({_show(value)}), which scene.intrinsics 'model' plans with; remove "
                f"camera.{key} or set scene.intrinsics: config")
    return dataclasses.replace(camera, **fields)


def _same(mine: Any, model: Any) -> bool:
    """A config camera field agrees with the model's (a name exactly, numbers to
    ``CAMERA_RTOL``)."""
    if isinstance(model, str) or isinstance(mine, str):
        return mine == model
    a, b = np.atleast_1d(mine), np.atleast_1d(model)
    return a.shape == b.shape and bool(np.allclose(a, b, rtol=CAMERA_RTOL, atol=0))
