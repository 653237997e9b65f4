"""Scenes: a structure estimate with its prior information and the cameras already seen.

Simulated kinds (``doorway``, ``cloud``, ``random``) generate the true points, take a noisy
image from every history camera, triangulate the estimate from those images and build the
prior at the estimate, as the paper does (section 5). ``file`` reads an estimate (and
optionally truth and prior) from disk; ``colmap`` reads a real reconstruction.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from nlpplan.model.camera import Intrinsics, check_pose, rotation_numeric
from nlpplan.model.information import information_from_views, sym3_from_matrix
from nlpplan.problem import sym3_prior_check

SCENE_KINDS = ("doorway", "cloud", "random", "file", "colmap")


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
    """

    points: np.ndarray
    prior: np.ndarray
    history: np.ndarray
    history_rotations: np.ndarray
    points_true: np.ndarray | None = None
    observations: list = field(default_factory=list)
    notes: list = field(default_factory=list)

    @property
    def n_points(self) -> int:
        return int(self.points.shape[0])


def interest_point(interest, points: np.ndarray) -> np.ndarray:
    """The configured interest point: ``"centroid"`` of ``points`` or a fixed 3-vector."""
    if isinstance(interest, str):
        return np.asarray(points, dtype=float).mean(axis=0)
    return np.asarray(interest, dtype=float).reshape(3)


def check_points(points, what: str = "points") -> np.ndarray:
    """Validate an (N, 3) finite array, with an error naming ``what``."""
    a = np.asarray(points, dtype=float)
    if a.ndim != 2 or a.shape[1] != 3 or a.shape[0] < 1:
        raise ValueError(f"{what}: expected an array of shape (N, 3) with N >= 1, got {a.shape}")
    bad = np.flatnonzero(~np.all(np.isfinite(a), axis=1))
    if bad.size:
        raise ValueError(f"{what}: row {int(bad[0])} is not finite ({a[bad[0]].tolist()}); "
                         f"{bad.size} non-finite rows in all")
    return a


def history_prior(intr: Intrinsics, points, rotations, centres, sigma: float,
                  regularization: float) -> np.ndarray:
    """Prior information of the history cameras at the estimate (hard visibility), plus
    ``regularization * I``; raises ``ValueError`` if a prior is singular."""
    L = information_from_views(intr, points, rotations, centres, sigma)
    L[:, [0, 3, 5]] += regularization
    sym3_prior_check(L)
    return L


def _true_points(cfg, rng: np.random.Generator) -> np.ndarray:
    sc = cfg.scene
    center = np.asarray(sc.center, dtype=float)
    extent = np.asarray(sc.extent, dtype=float)
    if sc.kind == "cloud":
        return center + (rng.random((sc.n_points, 3)) - 0.5) * extent
    if sc.kind == "random":
        return center + rng.standard_normal((sc.n_points, 3)) * extent / 4
    # doorway: a rectangular rows x cols grid in the plane y = center_y, facing -y
    u = np.linspace(-sc.door_width / 2, sc.door_width / 2, sc.cols)
    v = np.linspace(-sc.door_height / 2, sc.door_height / 2, sc.rows)
    U, V = np.meshgrid(u, v)
    return np.column_stack([center[0] + U.ravel(), np.full(U.size, center[1]),
                            center[2] + V.ravel()])


def simulated_scene(cfg, rng: np.random.Generator) -> Scene:
    """Truth, noisy history images, triangulated estimate and prior (doorway/cloud/random).

    Points that fewer than two history cameras see cannot be triangulated and are dropped
    (the number is recorded in ``notes``). The history cameras look at the configured
    interest point of the truth (its centroid by default).
    """
    from nlpplan.estimation import simulate_image, triangulate

    intr = cfg.camera.intrinsics()
    truth = _true_points(cfg, rng)
    history = np.asarray(cfg.path.history, dtype=float).reshape(-1, 3)
    if history.shape[0] < 2:
        raise ValueError(f"path.history: a {cfg.scene.kind} scene is triangulated from the "
                         f"history images and needs at least 2 cameras, got {history.shape[0]}")
    c = interest_point(cfg.path.interest, truth)
    rotations = []
    for k, h in enumerate(history):
        check_pose(h, c, cfg.camera.up, f"path.history[{k}]")
        rotations.append(rotation_numeric(h, c, cfg.camera.up))
    obs = [simulate_image(intr, R, h, truth, cfg.camera.sigma, rng)
           for R, h in zip(rotations, history, strict=False)]
    seen = np.sum([m for _, m in obs], axis=0)
    keep = seen >= 2
    notes = []
    if not keep.any():
        raise ValueError(f"scene: no point of the {cfg.scene.kind} scene is seen by two history "
                         "cameras; move path.history or scene.center")
    if not keep.all():
        notes.append(f"dropped {int((~keep).sum())} of {keep.size} points seen by fewer than "
                     "two history cameras")
    truth = truth[keep]
    obs = [(uv[keep], m[keep]) for uv, m in obs]
    est = triangulate(intr, rotations, list(history), [o[0] for o in obs], [o[1] for o in obs])
    prior = history_prior(intr, est, rotations, history, cfg.camera.sigma,
                          cfg.scene.regularization)
    return Scene(points=est, prior=prior, history=history, history_rotations=np.array(rotations),
                 points_true=truth, observations=obs, notes=notes)


def _load_array(path: Path) -> dict:
    suffix = path.suffix.lower()
    if suffix == ".npz":
        with np.load(path, allow_pickle=False) as z:
            if "points" not in z:
                raise ValueError(f"scene.points: {path} has no array 'points' "
                                 f"(found {sorted(z.files)}); expected points, optional "
                                 "points_true and prior")
            return {k: np.array(z[k]) for k in ("points", "points_true", "prior") if k in z}
    if suffix == ".npy":
        return {"points": np.load(path, allow_pickle=False)}
    if suffix == ".csv":
        return {"points": np.loadtxt(path, delimiter=",", ndmin=2)}
    raise ValueError(f"scene.points: unsupported file type {suffix!r} of {path}; "
                     "accepted: .npz, .npy, .csv")


def file_scene(cfg) -> Scene:
    """Scene from ``scene.points`` (npz with ``points``, optional ``points_true``, optional
    ``prior`` (N, 3, 3) or (N, 6), used exactly as given; or npy / csv of points)."""
    path = Path(cfg.scene.points)
    if not path.is_file():
        raise ValueError(f"scene.points: file {str(path)!r} not found")
    arrays = _load_array(path)
    points = check_points(arrays["points"], "scene.points")
    truth = None
    if "points_true" in arrays:
        truth = check_points(arrays["points_true"], "scene.points: points_true")
        if truth.shape != points.shape:
            raise ValueError(f"scene.points: points_true has shape {truth.shape}, points "
                             f"{points.shape}; they must match")
    intr = cfg.camera.intrinsics()
    history = np.asarray(cfg.path.history, dtype=float).reshape(-1, 3)
    c = interest_point(cfg.path.interest, points)
    rotations = []
    for k, h in enumerate(history):
        check_pose(h, c, cfg.camera.up, f"path.history[{k}]")
        rotations.append(rotation_numeric(h, c, cfg.camera.up))
    if "prior" in arrays:
        prior = np.asarray(arrays["prior"], dtype=float)
        n = points.shape[0]
        if prior.shape == (n, 3, 3):
            if not np.allclose(prior, prior.transpose(0, 2, 1), rtol=1e-9, atol=0):
                raise ValueError("scene.points: prior matrices must be symmetric")
            prior = sym3_from_matrix(prior)
        elif prior.shape != (n, 6):
            raise ValueError(f"scene.points: prior has shape {prior.shape}; expected ({n}, 3, 3)"
                             f" or ({n}, 6) for {n} points")
        if not np.all(np.isfinite(prior)):
            raise ValueError("scene.points: prior has non-finite entries")
        sym3_prior_check(prior)
    else:
        prior = history_prior(intr, points, rotations, history, cfg.camera.sigma,
                              cfg.scene.regularization)
    return Scene(points=points, prior=prior, history=history,
                 history_rotations=np.array(rotations), points_true=truth)


def build_scene(cfg, rng: np.random.Generator | None = None) -> Scene:
    """The scene of a config (``cfg.scene.kind``), seeded by ``cfg.seed`` unless ``rng``."""
    rng = np.random.default_rng(cfg.seed) if rng is None else rng
    kind = cfg.scene.kind
    if kind in ("doorway", "cloud", "random"):
        return simulated_scene(cfg, rng)
    if kind == "file":
        return file_scene(cfg)
    if kind == "colmap":
        from nlpplan.scenes.colmap import colmap_scene

        return colmap_scene(cfg)
    raise ValueError(f"scene.kind must be one of {SCENE_KINDS}, got {kind!r}")
