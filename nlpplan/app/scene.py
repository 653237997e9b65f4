"""The scene of a config: ``build_scene(cfg)`` reads the config's ``scene``, ``camera`` and
``path`` sections and calls the typed builder of the kind (``nlpplan.scenes``)."""

from __future__ import annotations

import numpy as np

from nlpplan.errors import SceneError
from nlpplan.scenes.base import SCENE_KINDS, SIMULATED_KINDS, Scene
from nlpplan.scenes.colmap import colmap_scene
from nlpplan.scenes.colmap_pycolmap import read_any_model
from nlpplan.scenes.files import file_scene
from nlpplan.scenes.simulated import PointLayout, simulated_scene

__all__ = ["build_scene", "point_layout", "visibility_model"]


def _fit_request(cfg) -> str | None:
    """``colmap_scene``'s ``fit_visibility`` for the config's visibility model: required
    when ``visibility.model: learned`` is written, tried by default, None for ``fov``."""
    if cfg.visibility_model != "learned":
        return None
    return "required" if cfg.visibility.model == "learned" else "default"


def visibility_model(cfg, scene: Scene) -> str:
    """The visibility model a run of ``cfg`` plans ``scene`` with: ``cfg.visibility_model``,
    or ``fov`` where the default ``learned`` could not be fitted (``scene.visibility`` None,
    the scene's notes say why)."""
    model = cfg.visibility_model
    return "fov" if model == "learned" and scene.visibility is None else model


def point_layout(scene_cfg) -> PointLayout:
    """The ``PointLayout`` of a config's ``scene`` section (a simulated kind)."""
    sc = scene_cfg
    return PointLayout(kind=sc.kind, n_points=sc.n_points, center=tuple(sc.center),
                       extent=tuple(sc.extent), door_width=sc.door_width,
                       door_height=sc.door_height, rows=sc.rows, cols=sc.cols)


def build_scene(cfg, rng: np.random.Generator | None = None) -> Scene:
    """The scene of a config (``cfg.scene.kind``), seeded by ``cfg.seed`` unless ``rng``.

    Reads ``cfg.scene``, ``cfg.camera`` and ``cfg.path`` and calls the typed builder of the
    kind.
    """
    rng = np.random.default_rng(cfg.seed) if rng is None else rng
    sc, cam, path = cfg.scene, cfg.camera, cfg.path
    kind = sc.kind
    if kind in SIMULATED_KINDS:
        return simulated_scene(point_layout(sc), cam.intrinsics(), path.history, path.interest,
                               cam.up, cam.sigma, sc.regularization, rng)
    if kind == "file":
        return file_scene(sc.points, cam.intrinsics(), path.history, path.interest, cam.up,
                          cam.sigma, sc.regularization)
    if kind == "colmap":
        return colmap_scene(sc.path, cam.sigma, sc.regularization, path.interest, path.goal,
                            cam.up, cam.intrinsics(), sc.intrinsics, history=path.history,
                            min_track=sc.min_track, max_error=sc.max_error,
                            box_percentile=sc.box_percentile, read=read_any_model,
                            max_reprojection_error=sc.max_reprojection_error,
                            positive_depth=sc.positive_depth,
                            min_triangulation_angle=sc.min_triangulation_angle,
                            fit_visibility=_fit_request(cfg))
    raise SceneError(f"scene.kind must be one of {SCENE_KINDS}, got {kind!r}")
