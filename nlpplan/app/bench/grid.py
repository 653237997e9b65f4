"""The benchmark's grid: the timed methods, the grid options and the scene of one grid
point (``scene_config``, and ``one_more_image`` for the warm re-solve).
"""

from __future__ import annotations

import importlib.util
from dataclasses import dataclass

import numpy as np

from nlpplan.app.config import config_from_dict
from nlpplan.estimation import bundle_adjust, simulate_image
from nlpplan.scenes.scene import history_prior

ROW_KEYS = ("method", "N", "M", "cold_s", "warm_s", "iterations", "cost", "build_s",
            "peak_rss_mb")
HISTORY = 10  # images already taken, along the approach from x = 7 to x = 5 [m]
QUICK = {"n_sweep": (250, 1000, 4000), "m_sweep": (6, 12, 24), "n_at": 1000, "m_at": 12,
         "reps": 3, "rep_budget_s": 3.0, "time_limit_s": 30.0, "scipy_cap_s": 10.0,
         "compiled": True}
FULL = {**QUICK, "n_sweep": (250, 1000, 4000, 16000), "reps": 7, "rep_budget_s": 20.0,
        "time_limit_s": 300.0, "scipy_cap_s": 60.0}
SUBSETS = (250, 1000, 2000, 4000)  # cost.subset sizes tried on the real scene


@dataclass(frozen=True)
class Method:
    """One timed method: ``kind`` "solver" (an nlpplan solver), "paper-lm" or "scipy"."""

    name: str
    kind: str
    solver: str = ""
    hessian: str | None = None
    compiled: bool | None = None


SOLVER_METHODS = (("ipopt", "exact"), ("ipopt", "gauss-newton"), ("ipopt", "lbfgs"),
                  ("lm", "gauss-newton"), ("lm", "exact"), ("sqp", "gauss-newton"),
                  ("trust-region", "exact"))
_SHORT = {"exact": "exact", "gauss-newton": "gn", "lbfgs": "lbfgs"}


def methods(compiled: bool = True) -> list[Method]:
    """Every method of a grid point, compiled solvers first (``compiled``: include them)."""
    out = []
    for comp in ((True, False) if compiled else (False,)):
        tag = "compiled" if comp else "vm"
        out += [Method(f"{s}-{_SHORT[h]}/{tag}", "solver", s, h, comp) for s, h in SOLVER_METHODS]
    out.append(Method("paper-lm", "paper-lm", "paper-lm", "gauss-newton", False))
    if importlib.util.find_spec("scipy") is not None:  # the extra nlpplan[bench]
        out.append(Method("scipy-lsq", "scipy"))
    return out


def scene_config(n_points: int, n_cameras: int, seed: int = 0, time_limit: float | None = None):
    """Config of the benchmark scene: the paper's Figure 2 pass-by (a 4 x 2 x 2 m cloud 8 m
    beside a 20 m path, 640 x 480 px, f = 500 px, 1 px noise, alpha = 0.5e-7, q = 3) with
    ``n_points`` points and ``n_cameras`` cameras on the path, ``HISTORY`` history images."""
    hist = [[7.0 - 2.0 * k / (HISTORY - 1), 0.0, 0.0] for k in range(HISTORY)]
    return config_from_dict({
        "name": f"bench-n{n_points}-m{n_cameras}", "seed": seed,
        "camera": {"fx": 500, "fy": 500, "cx": 320, "cy": 240, "width": 640, "height": 480,
                   "distortion": [0, 0], "sigma": 1.0, "up": [0, 0, 1]},
        "scene": {"kind": "cloud", "n_points": int(n_points), "center": [-5, 8, 0],
                  "extent": [4, 2, 2]},
        "path": {"history": hist, "goal": [-15, 0, 0], "waypoints": int(n_cameras) - 2,
                 "interest": "centroid"},
        "cost": {"alpha": 0.5e-7, "q": 3},
        "visibility": {"sharpness": 0.1},
        "bound": "tight",
        "solver": {"name": "lm", "hessian": "exact", "max_iter": 200, "tol": 1e-8,
                   "time_limit": time_limit},
    })


def one_more_image(cfg, scene, seed: int = 0):
    """Structure estimate and prior after one more noisy image from the current camera.

    The image (true points, hard visibility, ``camera.sigma`` of pixel noise, seeded by
    ``[seed, 1]``) is taken from the last history camera; every point is re-estimated by
    bundle adjustment over all images, poses known, from the current estimate, and the prior
    is rebuilt at the new estimate from all images.

    Returns
    -------
    points : (N, 3); prior : (N, 6) SYM3.
    """
    intr = cfg.camera.intrinsics()
    rng = np.random.default_rng([int(seed), 1])
    R, c = scene.history_rotations[-1], scene.history[-1]
    obs, mask = simulate_image(intr, R, c, scene.points_true, cfg.camera.sigma, rng)
    rotations = [*scene.history_rotations, R]
    centres = [*scene.history, c]
    observations = [o for o, _ in scene.observations] + [obs]
    masks = [m for _, m in scene.observations] + [mask]
    X, _ = bundle_adjust(intr, rotations, centres, observations, masks, scene.points)
    prior = history_prior(intr, X, rotations, centres, cfg.camera.sigma,
                          cfg.scene.regularization)
    return X, prior
