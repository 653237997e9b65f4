"""Experiment configuration: frozen dataclasses, YAML loading, validation and dotted overrides.

A configuration is a tree of frozen dataclasses, one per YAML section (``schema``; the
layout is described in docs/architecture.md). Every value is validated and normalized when
its dataclass is constructed (``fields``), so an invalid ``Config`` cannot exist. Every
error is a ``ConfigError`` (``nlpplan.errors``) whose one-line message names the dotted
field, the bad value and what is accepted. ``config_from_dict`` and ``load_config``
(``loader``) validate, then resolve the config against its inputs
(``nlpplan.app.resolve.resolve_config``: a COLMAP scene's camera).

Typical use::

    cfg = load_config("configs/doorway.yaml", ["cost.alpha=2e-7"])
    runs = [cfg.with_overrides({"cost.alpha": a}) for a in cfg.sweep.get("cost.alpha", ())]
"""

from __future__ import annotations

from nlpplan.app.config.fields import FrozenDict, obstacle_entry
from nlpplan.app.config.loader import config_from_dict, load_config, parse_override
from nlpplan.app.config.schema import (
    BOUND_KINDS,
    DEFAULT_HISTORY,
    HESSIANS,
    INTRINSICS_SOURCES,
    MAX_POINTS,
    MAX_WAYPOINTS,
    POINT_FILE_SUFFIXES,
    RESIDUAL_FORMS,
    SCENE_KINDS,
    SOLVER_NAMES,
    CameraConfig,
    Config,
    CostConfig,
    OutputConfig,
    PathConfig,
    RecedingConfig,
    SceneConfig,
    SolverConfig,
    VisibilityConfig,
    build_config,
)
from nlpplan.errors import ConfigError
from nlpplan.model.obstacles import OBSTACLE_KINDS

__all__ = [
    "BOUND_KINDS",
    "DEFAULT_HISTORY",
    "HESSIANS",
    "INTRINSICS_SOURCES",
    "MAX_POINTS",
    "MAX_WAYPOINTS",
    "OBSTACLE_KINDS",
    "POINT_FILE_SUFFIXES",
    "RESIDUAL_FORMS",
    "SCENE_KINDS",
    "SOLVER_NAMES",
    "CameraConfig",
    "Config",
    "ConfigError",
    "CostConfig",
    "FrozenDict",
    "OutputConfig",
    "PathConfig",
    "RecedingConfig",
    "SceneConfig",
    "SolverConfig",
    "VisibilityConfig",
    "build_config",
    "config_from_dict",
    "load_config",
    "obstacle_entry",
    "parse_override",
]
