"""Scenes: a structure estimate with its prior information and the cameras already seen.

Simulated kinds (``doorway``, ``cloud``, ``random``: ``scenes.simulated``) generate the true
points, take a noisy image from every history camera, triangulate the estimate from those
images and build the prior at the estimate, as the paper does (section 5). ``file``
(``scenes.files``) reads an estimate (and optionally truth and prior) from disk; ``colmap``
(``scenes.colmap``) reads a real reconstruction. The builders take typed arguments (the
config's dispatcher is ``nlpplan.app.scene.build_scene``); this module gathers the names.
"""

from __future__ import annotations

from nlpplan.scenes.base import (
    SCENE_KINDS,
    SIMULATED_KINDS,
    Scene,
    check_points,
    history_prior,
    interest_point,
)
from nlpplan.scenes.colmap import colmap_scene
from nlpplan.scenes.files import file_scene
from nlpplan.scenes.simulated import PointLayout, simulated_scene

__all__ = ["SCENE_KINDS", "SIMULATED_KINDS", "PointLayout", "Scene", "check_points",
           "colmap_scene", "file_scene", "history_prior", "interest_point", "simulated_scene"]
