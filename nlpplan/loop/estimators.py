"""How the receding horizon estimates the structure from the images taken.

``Estimator`` is what the loop needs; ``BundleAdjustment`` (triangulation, structure-only
bundle adjustment with the poses known, the prior rebuilt from every image at the new
estimate) is the default.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np

from nlpplan.estimation import bundle_adjust, triangulate
from nlpplan.loop.map_cameras import MapCameras
from nlpplan.loop.sources import Views
from nlpplan.model.camera import Intrinsics
from nlpplan.model.information import (
    add_regularization,
    information_from_views,
    singular_points,
)
from nlpplan.scenes.base import history_prior


@runtime_checkable
class Estimator(Protocol):
    """Structure estimate and its information from images with known poses."""

    def initial(self, views: Views) -> tuple[np.ndarray, np.ndarray]:
        """Estimate (N, 3) and prior (N, 6) from the history images alone."""
        ...

    def refine(self, views: Views, X: np.ndarray) -> tuple[np.ndarray, dict]:
        """The estimate refined over every image; info with ``rms_px`` [px]."""
        ...

    def information(self, X: np.ndarray, views: Views) -> np.ndarray:
        """Information (N, 6) of ``views`` at ``X`` (what each image really saw)."""
        ...

    def prior(self, X: np.ndarray, views: Views,
              fallback: np.ndarray) -> tuple[np.ndarray, int]:
        """The prior for the next plan and the number of points that kept ``fallback``."""
        ...


@dataclass(frozen=True)
class BundleAdjustment:
    """Triangulation and structure-only bundle adjustment (``nlpplan.estimation``).

    Attributes
    ----------
    intrinsics, sigma : the camera and its pixel noise [px].
    regularization : ``lambda`` of the ``lambda I`` added to every information [1 / scene
        unit^2].
    """

    intrinsics: Intrinsics
    sigma: float
    regularization: float = 0.0

    def initial(self, views: Views):
        points = triangulate(self.intrinsics, views.rotations, views.centres,
                             views.observations, views.masks)
        prior = history_prior(self.intrinsics, points, views.rotations, views.centres,
                              self.sigma, self.regularization)
        return points, prior

    def refine(self, views: Views, X: np.ndarray):
        """Bundle adjustment over every image, each with its camera (``Views.cameras``: a
        rig camera's intrinsics, else ``intrinsics``)."""
        intr = self.intrinsics
        if any(c is not None for c in views.cameras):
            intr = [intr if c is None else c.intrinsics for c in views.cameras]
        return bundle_adjust(intr, views.rotations, views.centres,
                             views.observations, views.masks, X, underdetermined="keep")

    def information(self, X: np.ndarray, views: Views) -> np.ndarray:
        """The information of what each image saw at ``X``, each with its camera and noise
        (``Views.cameras``: a rig camera's, else ``intrinsics`` and ``sigma``)."""
        if any(c is not None for c in views.cameras):
            L = MapCameras(False).information(
                [self.intrinsics if c is None else c.intrinsics for c in views.cameras],
                views.rotations, views.centres, X, views.masks,
                [self.sigma if c is None else c.sigma for c in views.cameras])
        else:
            L = information_from_views(self.intrinsics, X, views.rotations, views.centres,
                                       self.sigma, observed=views.masks)
        return add_regularization(L, self.regularization)

    def prior(self, X: np.ndarray, views: Views, fallback: np.ndarray):
        """Information of every image taken, at ``X``, with the masks of what each image
        really saw, plus ``regularization * I``. A point that is still singular (seen too
        rarely; possible only in a file scene) keeps ``fallback``, its initial prior."""
        L = self.information(X, views)
        bad, _ = singular_points(L)
        L[bad] = fallback[bad]
        return L, int(bad.size)
