"""What every scene kind shares: the ``Scene`` dataclass, the interest point, point
validation and the history cameras' prior.

Scene kinds: the simulated ones (``scenes.simulated``), point files (``scenes.files``) and
COLMAP models (``scenes.colmap``); ``scenes.scene.build_scene`` picks one from a config.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from nlpplan.errors import SceneError
from nlpplan.model.camera import Intrinsics
from nlpplan.model.information import (
    add_regularization,
    check_positive_definite,
    information_from_views,
)

SIMULATED_KINDS = ("doorway", "cloud", "random")
SCENE_KINDS = (*SIMULATED_KINDS, "file", "colmap")
CENTROID = "centroid"


@dataclass
class Scene:
    """Structure estimate and what is known about it.

    Attributes
    ----------
    points : (N, 3) estimate planned on [scene units].
    prior : (N, 6) SYM3 prior information [1 / scene unit^2].
    history : (H, 3) centres of the cameras already seen; the last is the current position.
    history_rotations : (H, 3, 3) their world-to-camera rotations.
    points_true : (N, 3) truth when known, else None.
    observations : per history camera, (N, 2) pixels and (N,) mask (simulated scenes), for
        bundle adjustment in the receding horizon.
    notes : what was done to the input (points dropped, ...), reported in result.json.
    has_map_observations : whether the map carries its observations (which images saw which
        points: a COLMAP model), the evidence the learned visibility model is fitted to.
    visibility : the learned visibility model fitted to them
        (``visibility_evidence.VisibilityFit``), when the builder was asked to fit it; None
        otherwise.
    """

    points: np.ndarray
    prior: np.ndarray
    history: np.ndarray
    history_rotations: np.ndarray
    points_true: np.ndarray | None = None
    observations: list = field(default_factory=list)
    notes: list = field(default_factory=list)
    has_map_observations: bool = False
    visibility: object | None = None

    @property
    def n_points(self) -> int:
        return int(self.points.shape[0])

    def visibility_data(self) -> dict:
        """The learned model's keywords of ``Planner.data`` (``visibility_params``,
        ``visibility_globals``), empty without a fit."""
        fit = self.visibility
        if fit is None:
            return {}
        return {"visibility_params": fit.params,
                "visibility_globals": (fit.far_coef, fit.axis_coef)}

    def visibility_summary(self, model: str) -> dict:
        """``result.json["visibility"]``: the model planned with and, for ``learned``, a
        summary of the fit (pairs, observed pairs, mean log-likelihood per pair [nats], the
        globals)."""
        out = {"model": model}
        fit = self.visibility
        if model == "learned" and fit is not None:
            out["fit"] = {"n_pairs": int(fit.n_pairs), "n_positive": int(fit.n_positive),
                          "log_likelihood": float(fit.log_likelihood),
                          "far_coef": float(fit.far_coef), "axis_coef": float(fit.axis_coef),
                          "n_points": int(fit.params.shape[0])}
        return out


def interest_point(interest, points: np.ndarray) -> np.ndarray:
    """The configured interest point: ``"centroid"`` of ``points`` or a fixed 3-vector."""
    if isinstance(interest, str):
        return np.asarray(points, dtype=float).mean(axis=0)
    return np.asarray(interest, dtype=float).reshape(3)


def check_points(points, what: str = "points") -> np.ndarray:
    """Validate an (N, 3) finite array; ``SceneError`` naming ``what`` otherwise."""
    a = np.asarray(points, dtype=float)
    if a.ndim != 2 or a.shape[1] != 3 or a.shape[0] < 1:
        raise SceneError(f"{what}: expected an array of shape (N, 3) with N >= 1, got {a.shape}")
    bad = np.flatnonzero(~np.all(np.isfinite(a), axis=1))
    if bad.size:
        raise SceneError(f"{what}: row {int(bad[0])} is not finite ({a[bad[0]].tolist()}); "
                         f"{bad.size} non-finite rows in all")
    return a


def history_prior(intr: Intrinsics, points, rotations, centres, sigma: float,
                  regularization: float) -> np.ndarray:
    """Prior information of the history cameras at the estimate (hard visibility), plus
    ``regularization * I``; raises ``SceneError`` if a prior is singular."""
    L = add_regularization(information_from_views(intr, points, rotations, centres, sigma),
                           regularization)
    check_positive_definite(L)
    return L


def history_array(history) -> np.ndarray:
    """History camera centres as an (H, 3) float array."""
    return np.asarray(history, dtype=float).reshape(-1, 3)
