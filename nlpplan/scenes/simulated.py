"""Simulated scenes (``doorway``, ``cloud``, ``random``): true points, a noisy image from
every history camera, the estimate triangulated from those images and the prior at the
estimate, as the paper does (section 5)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from nlpplan.errors import SceneError
from nlpplan.estimation import simulate_image, triangulate
from nlpplan.model.camera import Intrinsics, look_at_rotations
from nlpplan.scenes.base import SIMULATED_KINDS, Scene, history_array, history_prior, interest_point

# A point must be seen by this many history cameras to be triangulated.
MIN_VIEWS = 2


@dataclass(frozen=True)
class PointLayout:
    """Where the true points of a simulated scene are.

    Attributes
    ----------
    kind : one of ``SIMULATED_KINDS``: ``cloud`` uniform in the box ``center +- extent/2``,
        ``random`` Gaussian about ``center`` (standard deviation ``extent / 4``),
        ``doorway`` a ``rows x cols`` grid of ``door_width x door_height`` in the plane
        ``y = center_y`` [scene units].
    n_points : points of ``cloud`` and ``random``.
    """

    kind: str
    n_points: int
    center: tuple[float, float, float]
    extent: tuple[float, float, float]
    door_width: float = 0.0
    door_height: float = 0.0
    rows: int = 0
    cols: int = 0


def true_points(layout: PointLayout, rng: np.random.Generator) -> np.ndarray:
    """(N, 3) true points of ``layout`` (``cloud`` and ``random`` draw from ``rng``)."""
    if layout.kind not in SIMULATED_KINDS:
        raise SceneError(f"scene.kind: a simulated scene is one of {SIMULATED_KINDS}, got "
                         f"{layout.kind!r}")
    center = np.asarray(layout.center, dtype=float)
    extent = np.asarray(layout.extent, dtype=float)
    if layout.kind == "cloud":
        return center + (rng.random((layout.n_points, 3)) - 0.5) * extent
    if layout.kind == "random":
        return center + rng.standard_normal((layout.n_points, 3)) * extent / 4
    # doorway: a rectangular rows x cols grid in the plane y = center_y, facing -y
    u = np.linspace(-layout.door_width / 2, layout.door_width / 2, layout.cols)
    v = np.linspace(-layout.door_height / 2, layout.door_height / 2, layout.rows)
    U, V = np.meshgrid(u, v)
    return np.column_stack([center[0] + U.ravel(), np.full(U.size, center[1]),
                            center[2] + V.ravel()])


def simulated_scene(layout: PointLayout, intr: Intrinsics, history, interest, up,
                    sigma: float, regularization: float, rng: np.random.Generator) -> Scene:
    """Truth, noisy history images, triangulated estimate and prior.

    Parameters
    ----------
    layout : the true points.
    intr, sigma, up : the camera's intrinsics, pixel noise [px] and world up.
    history : (H, 3) history camera centres, H >= 2 [scene units].
    interest : ``"centroid"`` or a 3-vector: what the history cameras look at (of the truth).
    regularization : added to the prior's diagonal [1 / scene unit^2].
    rng : the truth (``cloud``, ``random``) and the image noise, in that order.

    Points that fewer than two history cameras see cannot be triangulated and are dropped
    (the number is recorded in ``notes``).
    """
    truth = true_points(layout, rng)
    history = history_array(history)
    if history.shape[0] < MIN_VIEWS:
        raise SceneError(f"path.history: a {layout.kind} scene is triangulated from the "
                         f"history images and needs at least {MIN_VIEWS} cameras, got "
                         f"{history.shape[0]}")
    c = interest_point(interest, truth)
    rotations = look_at_rotations(history, c, up, "path.history")
    obs = [simulate_image(intr, R, h, truth, sigma, rng)
           for R, h in zip(rotations, history, strict=False)]
    seen = np.sum([m for _, m in obs], axis=0)
    keep = seen >= MIN_VIEWS
    notes = []
    if not keep.any():
        # A plain ValueError on purpose, for now: a sweep records a failed grid point as
        # "<class name>: <message>" (app.experiment.run_one) and tests/app/test_sweep.py
        # expects "ValueError" there; becomes SceneError once run_one reports the builtin
        # category.
        raise SceneError(f"scene: no point of the {layout.kind} scene is seen by two history "
                         "cameras; move path.history or scene.center")
    if not keep.all():
        notes.append(f"dropped {int((~keep).sum())} of {keep.size} points seen by fewer than "
                     "two history cameras")
    truth = truth[keep]
    obs = [(uv[keep], m[keep]) for uv, m in obs]
    est = triangulate(intr, list(rotations), list(history), [o[0] for o in obs],
                      [o[1] for o in obs])
    prior = history_prior(intr, est, rotations, history, sigma, regularization)
    return Scene(points=est, prior=prior, history=history, history_rotations=rotations,
                 points_true=truth, observations=obs, notes=notes)
