"""The receding-horizon loop (section 4 of the paper, steps 3-4 repeated).

Plan; move to the next waypoint; take a simulated image there (true points, hard visibility,
Gaussian pixel noise of ``camera.sigma``); bundle-adjust the structure over every image so
far (poses known); rebuild the prior at the new estimate; move the interest point to the new
centroid if ``receding.update_interest``; re-plan the remaining waypoints, one fewer each
time, from the previous plan; until the goal's image is taken. The same loop flies the
straight path (no re-planning) with the same image noise, for comparison.

Seeds. Trial ``t`` and image ``k`` (``k = 0``: the history images, ``k >= 1``: the k-th image
taken on the path) draw their noise from ``numpy.random.default_rng([cfg.seed, t, k])``, so the
optimized and the straight run of a trial see exactly the same noise per step, and the numbers
depend on nothing but the config. Trial 0 of a simulated scene starts from the scene itself
(its history images, triangulated estimate and prior, what ``scene.npz`` holds); the other
trials, and every trial of a scene read from a file, take their history images anew from the
truth. A file scene keeps its given estimate and prior for the first plan.

Reported (per run, see ``run_receding``): the Table 1 quantities ``reconstruction_error``
``(1/N) sum_i |X_i - X_true_i|`` of the final estimate and ``relative_error = U_final / U_0``,
with ``U_0`` the uncertainty of the initial two-view prior at the initial estimate (the
planner's ``U_0``) and ``U_final`` that of every image taken (history and path, actual
visibility) at the final estimate.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from nlpplan.estimation import bundle_adjust, simulate_image, triangulate
from nlpplan.model.camera import rotation_numeric
from nlpplan.model.information import information_from_views, matrix_from_sym3, trace_inv_sym3_array
from nlpplan.planner import Planner, prior_uncertainty
from nlpplan.scenes.scene import Scene, history_prior, interest_point

MODES = ("optimized", "straight")
# Smallest eigenvalue (relative to the largest) below which a rebuilt information matrix is
# treated as singular: such a point is not determined by the images so far.
SINGULAR_REL = 1e-12


@dataclass
class Views:
    """Every image taken so far: world-to-camera rotations, centres [scene units], pixels
    [px] (NaN where unseen) and visibility masks."""

    rotations: list = field(default_factory=list)
    centres: list = field(default_factory=list)
    observations: list = field(default_factory=list)
    masks: list = field(default_factory=list)

    def add(self, R, p, obs, mask) -> None:
        self.rotations.append(np.asarray(R, float))
        self.centres.append(np.asarray(p, float))
        self.observations.append(obs)
        self.masks.append(mask)

    def copy(self) -> Views:
        return Views(list(self.rotations), list(self.centres), list(self.observations),
                     list(self.masks))


@dataclass
class Start:
    """What a trial starts from: the history images, the estimate and its prior."""

    views: Views
    points: np.ndarray
    prior: np.ndarray
    fallback_prior: np.ndarray


def image_rng(seed: int, trial: int, image: int) -> np.random.Generator:
    """The noise source of image ``image`` (0: the history) of trial ``trial``."""
    return np.random.default_rng([int(seed), int(trial), int(image)])


def t_quantile(p: float, df: int) -> float:
    """Quantile ``p`` in (0.5, 1) of Student's t distribution with ``df >= 1`` degrees of
    freedom, by bisection on the closed-form CDF of integer ``df`` (Abramowitz and Stegun
    26.7.3-4), so that no scipy is needed."""
    if not 0.5 < p < 1 or df < 1:
        raise ValueError(f"t_quantile needs 0.5 < p < 1 and df >= 1, got p={p}, df={df}")
    target = 2 * p - 1  # A(t|df) = P(|T| <= t)

    def central(t: float) -> float:
        theta = math.atan(t / math.sqrt(df))
        c, s = math.cos(theta), math.sin(theta)
        if df % 2:  # odd
            total, term = 0.0, c
            for k in range(1, (df - 1) // 2 + 1):
                total += term
                term *= c * c * (2 * k) / (2 * k + 1)
            return 2 / math.pi * (theta + s * total) if df > 1 else 2 * theta / math.pi
        total, term = 0.0, 1.0
        for k in range(1, df // 2 + 1):
            total += term
            term *= c * c * (2 * k - 1) / (2 * k)
        return s * total

    lo, hi = 0.0, 1.0
    while central(hi) < target:
        hi *= 2
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if central(mid) < target else (lo, mid)
    return 0.5 * (lo + hi)


def mean_interval(values, level: float = 0.95) -> tuple[float, list[float] | None]:
    """Mean and Student-t confidence interval of the mean (``None`` for one value)."""
    v = np.asarray(values, dtype=float)
    mean = float(np.mean(v))
    if v.size < 2:
        return mean, None
    half = t_quantile(0.5 + level / 2, v.size - 1) * float(np.std(v, ddof=1)) / math.sqrt(v.size)
    return mean, [mean - half, mean + half]


def reconstruction_error(points, truth) -> float:
    """``(1/N) sum_i |X_i - X_true_i|`` [scene units]."""
    return float(np.mean(np.linalg.norm(np.asarray(points) - np.asarray(truth), axis=1)))


def mean_uncertainty(info6: np.ndarray) -> float:
    """``(1/N) sum_i trace(L_i^-1)`` [scene units^2]; infinite if a point is singular."""
    t = trace_inv_sym3_array(info6)
    return float(np.mean(t)) if np.all(np.isfinite(t) & (t > 0)) else math.inf


def rebuild_prior(cfg, points, views: Views, fallback: np.ndarray) -> tuple[np.ndarray, int]:
    """Information (N, 6) of every image taken, at ``points``, with the masks of what each
    image really saw, plus ``scene.regularization * I``. A point that is still singular (seen
    too rarely; possible only in a file scene) keeps ``fallback``, its initial prior; the
    second value counts such points."""
    intr = cfg.camera.intrinsics()
    L = information_from_views(intr, points, views.rotations, views.centres, cfg.camera.sigma,
                               observed=views.masks)
    L[:, [0, 3, 5]] += cfg.scene.regularization
    ev = np.linalg.eigvalsh(matrix_from_sym3(L))
    bad = ~(ev[:, 0] > SINGULAR_REL * np.maximum(ev[:, -1], 1e-300))
    L[bad] = fallback[bad]
    return L, int(bad.sum())


def trial_start(cfg, scene: Scene, trial: int) -> Start:
    """History images, estimate and prior that trial ``trial`` starts from (see module)."""
    if scene.points_true is None:
        raise ValueError("receding.enabled: the receding horizon simulates images of the true "
                         "points, and this scene has no points_true (give points_true in the "
                         "scene file, or use a simulated scene)")
    intr = cfg.camera.intrinsics()
    truth = scene.points_true
    views = Views()
    if trial == 0 and scene.observations:
        for R, p, (obs, mask) in zip(scene.history_rotations, scene.history, scene.observations,
                                     strict=True):
            views.add(R, p, obs, mask)
        return Start(views, scene.points.copy(), scene.prior.copy(), scene.prior.copy())
    rng = image_rng(cfg.seed, trial, 0)
    for R, p in zip(scene.history_rotations, scene.history, strict=True):
        views.add(R, p, *simulate_image(intr, R, p, truth, cfg.camera.sigma, rng))
    if not scene.observations:  # a file scene: its estimate and prior are given
        return Start(views, scene.points.copy(), scene.prior.copy(), scene.prior.copy())
    points = triangulate(intr, views.rotations, views.centres, views.observations, views.masks)
    prior = history_prior(intr, points, views.rotations, views.centres, cfg.camera.sigma,
                          cfg.scene.regularization)
    return Start(views, points, prior, prior.copy())


def fly(cfg, planner: Planner, scene: Scene, start: Start, trial: int, mode: str,
        frames: list | None = None) -> dict:
    """One receding-horizon run of ``mode`` (``"optimized"`` or ``"straight"``).

    Parameters
    ----------
    cfg : nlpplan.app.config.Config
    planner : the run's planner; its problems (one per remaining-waypoint count) are reused.
    scene : the scene (truth, history cameras).
    start : what the trial starts from (``trial_start``); not modified.
    trial : trial index, selects the image noise.
    mode : ``"optimized"`` re-plans before every move, warm-started from the remaining
        waypoints of the previous plan; ``"straight"`` flies the equally spaced straight path.
    frames : if a list, one dict per plan is appended (estimate, prior, interest, plan,
        cameras whose images are taken, history included) for figures.

    Returns
    -------
    dict
        Plain values and numpy arrays (``experiment.json_safe`` makes it JSON): ``steps``
        (one per image taken: ``position``, ``plan`` (start to goal),
        ``planned_uncertainty`` (hard-visibility U of the plan before the move),
        ``uncertainty`` (U of every image so far at the new estimate), ``reconstruction_error``,
        ``status``, ``iterations``, ``solve_time_s``, ``ba_rms_px``, ``n_observed``), ``path``
        (the positions flown, start to goal), ``final_estimate`` (N x 3),
        ``reconstruction_error``, ``initial_reconstruction_error``, ``u_initial`` (U_0),
        ``u_final``, ``u_history_final`` (history images alone at the final estimate),
        ``relative_error`` (``u_final / u_initial``), ``total_solve_time_s``, ``notes``.
        Positions and errors in [scene units], uncertainties U in [scene units^2], times in
        [s].
    """
    if mode not in MODES:
        raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
    intr = cfg.camera.intrinsics()
    sigma, up = cfg.camera.sigma, cfg.camera.up
    truth = scene.points_true
    views = start.views.copy()
    n_history = len(views.centres)
    X, prior = start.points.copy(), start.prior.copy()
    goal = np.asarray(cfg.path.goal, dtype=float)
    current = np.asarray(scene.history[-1], dtype=float)
    interest = interest_point(cfg.path.interest, X)
    K = int(cfg.path.waypoints)
    u_initial = prior_uncertainty(prior)
    remaining = None  # the free waypoints still ahead (K_left x 3)
    steps, flown, fallbacks = [], [current.copy()], 0
    for k in range(K + 1):
        n_free = K - k
        data = planner.data(X, prior, current, goal, interest)
        step = {"step": k + 1, "n_free": n_free, "status": "straight", "iterations": 0,
                "solve_time_s": 0.0}
        if n_free == 0:  # only the goal's image is left: nothing to plan
            w = np.zeros(0)
            path = np.vstack([current, goal])
            planned = _expected_uncertainty(cfg, X, prior, path[1:], interest)
            step["status"] = "goal"
        else:
            problem, _ = planner.problem_and_solver(n_free)
            if remaining is None:
                remaining = problem.straight_waypoints(current, goal).reshape(-1, 3)
            w = remaining.reshape(-1)
            if mode == "optimized":
                sol = planner.plan(data, w.copy(), n_free=n_free)
                step.update(status=sol.status.value, iterations=sol.iterations,
                            solve_time_s=sol.solve_time_s)
                if np.all(np.isfinite(sol.w)):  # a failed solve still flies its last iterate
                    w = sol.w
            report = planner.evaluate(w, data, n_free)
            path, planned = np.asarray(report["path"]), report["uncertainty"]
        if frames is not None:
            frames.append({"points": X.copy(), "prior": prior.copy(), "interest": interest.copy(),
                           "plan": path.copy(),
                           "cameras": np.vstack([scene.history[:-1], *flown])})
        nxt = path[1]
        remaining = w.reshape(-1, 3)[1:] if n_free else None
        R = rotation_numeric(nxt, interest, up)
        obs, mask = simulate_image(intr, R, nxt, truth, sigma, image_rng(cfg.seed, trial, k + 1))
        views.add(R, nxt, obs, mask)
        X, ba = bundle_adjust(intr, views.rotations, views.centres, views.observations,
                              views.masks, X, underdetermined="keep")
        prior, bad = rebuild_prior(cfg, X, views, start.fallback_prior)
        fallbacks = max(fallbacks, bad)
        if cfg.receding.update_interest:
            interest = interest_point(cfg.path.interest, X)
        current = nxt
        flown.append(nxt.copy())
        step.update(position=nxt, plan=path, planned_uncertainty=planned,
                    uncertainty=mean_uncertainty(prior),
                    reconstruction_error=reconstruction_error(X, truth),
                    ba_rms_px=ba["rms_px"], n_observed=int(mask.sum()))
        steps.append(step)
    H = n_history
    L_history = information_from_views(intr, X, views.rotations[:H], views.centres[:H], sigma,
                                       observed=views.masks[:H])
    L_history[:, [0, 3, 5]] += cfg.scene.regularization
    u_final = mean_uncertainty(prior)
    notes = []
    if fallbacks:
        notes.append(f"{fallbacks} point(s) not determined by the images kept their initial "
                     "prior")
    return {
        "steps": steps,
        "path": np.array(flown),
        "final_estimate": X,
        "reconstruction_error": reconstruction_error(X, truth),
        "initial_reconstruction_error": reconstruction_error(start.points, truth),
        "u_initial": u_initial,
        "u_final": u_final,
        "u_history_final": mean_uncertainty(L_history),
        "relative_error": u_final / u_initial,
        "total_solve_time_s": float(sum(s["solve_time_s"] for s in steps)),
        "notes": notes,
    }


def _expected_uncertainty(cfg, X, prior, cameras, interest) -> float:
    """Hard-visibility U of ``prior`` plus the views from ``cameras`` looking at ``interest``."""
    Rs = [rotation_numeric(p, interest, cfg.camera.up) for p in cameras]
    L = prior + information_from_views(cfg.camera.intrinsics(), X, Rs, cameras, cfg.camera.sigma)
    return mean_uncertainty(L)


def run_receding(cfg, scene: Scene, planner: Planner | None = None,
                 frames: list | None = None) -> dict:
    """``receding.trials`` receding-horizon trials of the optimized and the straight path.

    Parameters
    ----------
    cfg : nlpplan.app.config.Config
    scene : the scene, with ``points_true``.
    planner : reused if given (its cached problems are shared by every trial).
    frames : if a list, the plans of trial 0's optimized run are appended (see ``fly``).

    Returns
    -------
    dict
        ``{"trials", "update_interest", "seeds", "optimized", "straight"}`` (numpy arrays
        inside, see ``fly``). Each
        run entry holds trial 0 in full (``fly``'s keys: ``steps``, ``final_estimate``,
        ``reconstruction_error``, ``relative_error``, ...) and, over all trials,
        ``trials`` (per-trial ``relative_error``, ``reconstruction_error`` and
        ``initial_reconstruction_error`` lists), ``mean`` and ``ci95`` (Student-t 95%
        interval of the mean; ``None`` for one trial) of those quantities.
    """
    planner = planner or Planner(cfg, scene.n_points)
    T = int(cfg.receding.trials)
    keys = ("relative_error", "reconstruction_error", "initial_reconstruction_error")
    out: dict = {"trials": T, "update_interest": bool(cfg.receding.update_interest),
                 "seeds": "image k of trial t: numpy.random.default_rng([seed, t, k]), "
                          "k = 0 the history images (trials t >= 1)"}
    per_trial = {mode: {key: [] for key in keys} for mode in MODES}
    for t in range(T):
        start = trial_start(cfg, scene, t)
        for mode in MODES:
            run = fly(cfg, planner, scene, start, t, mode,
                      frames if (t == 0 and mode == "optimized") else None)
            for key in keys:
                per_trial[mode][key].append(run[key])
            if t == 0:
                out[mode] = run
    for mode in MODES:
        stats = {key: mean_interval(per_trial[mode][key]) for key in keys}
        out[mode].update(trials=per_trial[mode], mean={k: v[0] for k, v in stats.items()},
                         ci95={k: v[1] for k, v in stats.items()})
    return out
