"""The receding-horizon loop (section 4 of the paper, steps 3-4 repeated).

Plan; move to the next waypoint; take an image there (``sources.ImageSource``: the simulator
or a real camera); re-estimate the structure over every image so far and rebuild the prior
at the new estimate (``estimators.Estimator``: bundle adjustment by default); move the
interest point to the new centroid if ``update_interest``; re-plan the remaining waypoints,
one fewer each time, from the previous plan; until the goal's image is taken. The same loop
flies the straight path (no re-planning) with the same images, for comparison.

Trials. Trial 0 of a simulated scene starts from the scene itself (its history images,
triangulated estimate and prior, what ``scene.npz`` holds); the other trials, and every
trial of a scene read from a file, take their history images anew from the source. A file
scene keeps its given estimate and prior for the first plan. The simulator's seeds: see
``sources``.

Rigs (``PlannerOptions.rig``): the plan is the body's; each step takes one image per rig
camera at its pose (``model.rig.camera_pose`` of the body's), with its intrinsics and
noise (``sources.RigImageSource.capture_camera``), and the estimator adjusts and weighs
each image with its camera (``Views.cameras``). The history images are the scene's (its
camera's), the plan starts from the body at the last one. ``n_observed`` sums the step's
images.

Reported (per run, ``report.RunReport``): the Table 1 quantities ``reconstruction_error``
``(1/N) sum_i |X_i - X_true_i|`` of the final estimate (with truth) and ``relative_error =
U_final / U_0``, with ``U_0`` the uncertainty of the initial prior at the initial estimate
(the planner's ``U_0``) and ``U_final`` that of every image taken (history and path, actual
visibility) at the final estimate.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from nlpplan.errors import ConfigError
from nlpplan.loop.estimators import BundleAdjustment, Estimator
from nlpplan.loop.report import (
    MODES,
    RecedingReport,
    RunReport,
    StepReport,
    TrialStats,
    mean_uncertainty,
    reconstruction_error,
)
from nlpplan.loop.sources import (
    RIG_SEEDS_NOTE,
    ImageSource,
    NoisyPoseImages,
    RigImageSource,
    Views,
    simulated_source,
)
from nlpplan.loop.step import Previous, plan_step, warm_start
from nlpplan.model.camera import rotation_numeric
from nlpplan.model.information import look_at_information
from nlpplan.model.rig import camera_pose, rig_information
from nlpplan.planner import Planner, prior_uncertainty
from nlpplan.scenes.base import CENTROID, Scene, interest_point


@dataclass(frozen=True)
class RecedingOptions:
    """What the loop reads (``nlpplan.app.options.receding_options`` builds it).

    Attributes
    ----------
    goal : (3,) the path's goal [scene units].
    waypoints : K, free waypoints of the first plan.
    interest : ``"centroid"`` (of the current estimate) or a fixed 3-vector.
    trials : number of trials, >= 1.
    update_interest : move the interest point to the new estimate's centroid after each image.
    regularization : ``lambda`` of the default estimator's ``lambda I``.
    seed : the default simulator's seed.
    """

    goal: tuple[float, float, float]
    waypoints: int
    interest: str | tuple[float, float, float] = CENTROID
    trials: int = 1
    update_interest: bool = False
    regularization: float = 0.0
    seed: int = 0


@dataclass
class Start:
    """What a trial starts from: the history images, the estimate and its prior."""

    views: Views
    points: np.ndarray
    prior: np.ndarray
    fallback_prior: np.ndarray


class RecedingHorizon:
    """Receding-horizon runs of one scene with one planner.

    Parameters
    ----------
    options : RecedingOptions
    planner : its problems (one per remaining-waypoint count) are reused by every run; its
        options give the camera (intrinsics, up, sigma).
    scene : the scene (history cameras, initial estimate and prior).
    source : the images; default the simulator of ``scene.points_true`` (``SceneError``
        without truth).
    estimator : default ``BundleAdjustment`` with ``options.regularization``.
    """

    def __init__(self, options: RecedingOptions, planner: Planner, scene: Scene,
                 source: ImageSource | None = None, estimator: Estimator | None = None):
        po = planner.options
        self.options = options
        self.planner = planner
        self.scene = scene
        self.source = source or simulated_source(scene.points_true, po.intrinsics, po.sigma,
                                                 options.seed)
        if po.rig:
            _check_rig_loop(planner, self.source)
            if source is None:
                self.source = replace(self.source, seeds=RIG_SEEDS_NOTE)
        if planner.pose_aware and source is None:
            self.source = NoisyPoseImages(self.source.truth, po.intrinsics, po.sigma,
                                          options.seed, rotation_sigma=po.poses.prior_sigma[0],
                                          position_sigma=po.poses.prior_sigma[1])
        if estimator is None and planner.pose_aware:
            from nlpplan.loop.gtsam_ba import FullBundleAdjustment

            estimator = FullBundleAdjustment(po.intrinsics, po.sigma, *po.poses.prior_sigma,
                                             regularization=options.regularization)
        self.estimator = estimator or BundleAdjustment(po.intrinsics, po.sigma,
                                                       options.regularization)

    def trial_start(self, trial: int) -> Start:
        """History images, estimate and prior that trial ``trial`` starts from (see module)."""
        scene = self.scene
        views = Views()
        if trial == 0 and scene.observations:
            for R, p, (obs, mask) in zip(scene.history_rotations, scene.history,
                                         scene.observations, strict=True):
                views.add(R, p, obs, mask)
            return Start(views, scene.points.copy(), scene.prior.copy(), scene.prior.copy())
        images = self.source.capture_history(scene.history_rotations, scene.history, trial)
        for R, p, (obs, mask) in zip(scene.history_rotations, scene.history, images,
                                     strict=True):
            views.add(R, p, obs, mask)
        if not scene.observations:  # a file scene: its estimate and prior are given
            return Start(views, scene.points.copy(), scene.prior.copy(), scene.prior.copy())
        points, prior = self.estimator.initial(views)
        return Start(views, points, prior, prior.copy())

    def fly(self, start: Start, trial: int, mode: str, frames: list | None = None) -> RunReport:
        """One run of ``mode`` from ``start`` (not modified).

        ``"optimized"`` re-plans before every move, warm-started from the remaining waypoints
        of the previous plan; ``"straight"`` flies the equally spaced straight path. ``trial``
        selects the images (the simulator's noise). If ``frames`` is a list, one dict per plan
        is appended (estimate, prior, interest, plan, cameras whose images are taken, history
        included, and from the plan's report the information expected after it and its U)
        for figures.
        """
        if mode not in MODES:
            raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
        o, truth = self.options, self.source.truth
        views = start.views.copy()
        n_history = len(views)
        seen_before = np.asarray(views.centres[:n_history - 1], dtype=float).reshape(-1, 3)
        X, prior = start.points.copy(), start.prior.copy()
        goal = np.asarray(o.goal, dtype=float)
        current = np.asarray(views.centres[-1], dtype=float)
        current_R = np.asarray(views.rotations[-1], dtype=float)  # the turning cost's start
        interest = interest_point(o.interest, X)
        K = int(o.waypoints)
        u_initial = prior_uncertainty(prior)
        previous = None  # the last plan (``step.Previous``): the next one's warm start
        steps, flown, fallbacks = [], [current.copy()], 0
        for k in range(K + 1):
            step, w, path, R, report = self._plan(mode, k, X, prior, (current, current_R),
                                                  goal, interest, previous, frames is not None)
            if frames is not None:
                frames.append({"points": X.copy(), "prior": prior.copy(),
                               "interest": interest.copy(), "plan": path.copy(),
                               "cameras": np.vstack([seen_before, *flown]),
                               **_expected(report)})
            nxt = path[1]
            n = 3 * step.n_free
            previous = Previous(path, w[n:] if w.size > n else None, step.n_free, goal)
            n_seen = self._take_images(views, R, nxt, trial, k + 1)
            X, ba = self.estimator.refine(views, X)
            prior, bad = self.estimator.prior(X, views, start.fallback_prior)
            fallbacks = max(fallbacks, bad)
            if o.update_interest:
                interest = interest_point(o.interest, X)
            current, current_R = nxt, R
            flown.append(nxt.copy())
            step.position, step.plan = nxt, path
            step.uncertainty = mean_uncertainty(prior)
            step.reconstruction_error = reconstruction_error(X, truth)
            step.ba_rms_px, step.n_observed = ba["rms_px"], n_seen
            step.position_error = ba.get("position_error")
            step.rotation_error = ba.get("rotation_error")
            steps.append(step)
        u_final = mean_uncertainty(prior)
        notes = []
        if fallbacks:
            notes.append(f"{fallbacks} point(s) not determined by the images kept their "
                         "initial prior")
        return RunReport(
            steps=steps, path=np.array(flown), final_estimate=X,
            reconstruction_error=reconstruction_error(X, truth),
            initial_reconstruction_error=reconstruction_error(start.points, truth),
            u_initial=u_initial, u_final=u_final,
            u_history_final=mean_uncertainty(self.estimator.information(
                X, views.head(n_history))),
            relative_error=u_final / u_initial,
            total_solve_time_s=float(sum(s.solve_time_s for s in steps)), notes=notes,
            position_error=steps[-1].position_error, rotation_error=steps[-1].rotation_error)

    def _plan(self, mode: str, k: int, X, prior, camera, goal, interest, previous,
              information: bool = False):
        """Step ``k``'s report so far, the free waypoints flown, the plan (start to goal),
        the rotation of its next camera and the plan's ``PlanReport`` (None when only the
        goal is left; ``information``: with the per-point information); ``camera`` the
        current ``(centre, R)``; ``previous`` the last plan (``step.warm_start``: the
        optimized run starts from it, the straight run flies the rest of its line)."""
        planner = self.planner
        current, current_R = camera
        n_free = int(self.options.waypoints) - k
        step = StepReport(step=k + 1, n_free=n_free)
        if n_free == 0:  # only the goal's image is left: nothing to plan
            path = np.vstack([current, goal])
            step.status = "goal"
            if planner.options.orientation.goal == "given":
                R = np.asarray(planner.options.orientation.goal_rotation,
                               dtype=float).reshape(3, 3)
            else:
                R = rotation_numeric(goal, interest, planner.options.up)
            step.planned_uncertainty = self._expected_uncertainty(X, prior, path[1:], interest,
                                                                  R)
            return step, np.zeros(0), path, R, None
        data = planner.data(X, prior, current, goal, interest, start_rotation=current_R)
        problem, _ = planner.problem_and_solver(n_free)
        w0 = warm_start(planner, previous, current, goal, n_free)
        sol, w, report = plan_step(planner, data, w0, n_free, mode == "optimized",
                                   information=information)
        if sol is not None:
            step.status, step.iterations = sol.status.value, sol.iterations
            step.solve_time_s, step.improved = sol.solve_time_s, sol.improved
        step.planned_uncertainty = report.uncertainty
        # the next image is taken with the plan's rotation of its first waypoint (look-at:
        # towards the interest point, the pose checked)
        path = np.asarray(report.path)
        if problem.shape.n_theta:
            return step, w, path, np.asarray(report.rotations[1]), report
        return step, w, path, rotation_numeric(path[1], interest, planner.options.up), report

    def _take_images(self, views: Views, R, p, trial: int, step: int) -> int:
        """The images of step ``step`` at the body pose ``(R, p)`` added to ``views``: one,
        or with a rig one per camera (``RigImageSource.capture_camera`` at
        ``rig.camera_pose``); returns the keypoints observed (summed over the cameras)."""
        rig = self.planner.options.rig
        if not rig:
            obs, mask = self.source.capture(R, p, trial, step)
            views.add(R, p, obs, mask, self.source.pose_measurement(R, p, trial, step))
            return int(mask.sum())
        seen = 0
        for k, cam in enumerate(rig):
            Rc, pc = camera_pose(cam, np.asarray(R, float), np.asarray(p, float))
            obs, mask = self.source.capture_camera(cam, Rc, pc, trial, step, k)
            views.add(Rc, pc, obs, mask, None, cam)
            seen += int(mask.sum())
        return seen

    def _expected_uncertainty(self, X, prior, cameras, interest, R=None) -> float:
        """Hard-visibility U of ``prior`` plus the views from ``cameras`` looking at
        ``interest`` (with a rig, every camera of the body at ``cameras`` with the body's
        rotation ``R``)."""
        po = self.planner.options
        if po.rig:
            return mean_uncertainty(prior + rig_information(po.rig, X, [R], cameras, po.sigma))
        return mean_uncertainty(prior + look_at_information(po.intrinsics, X, cameras,
                                                            interest, po.up, po.sigma))

    def run(self, frames: list | None = None) -> RecedingReport:
        """``options.trials`` trials of the optimized and the straight path; trial 0 of each
        mode in full with the statistics over all trials (``report.TrialStats``). ``frames``
        collects the plans of trial 0's optimized run (see ``fly``)."""
        T = int(self.options.trials)
        per_trial: dict = {mode: {} for mode in MODES}
        first: dict = {}
        for t in range(T):
            start = self.trial_start(t)
            for mode in MODES:
                run = self.fly(start, t, mode, frames if (t == 0 and mode == "optimized")
                               else None)
                for key, value in run.trial_values().items():
                    per_trial[mode].setdefault(key, []).append(value)
                if t == 0:
                    first[mode] = run
        for mode in MODES:
            first[mode].stats = TrialStats.of(per_trial[mode])
        return RecedingReport(trials=T, update_interest=bool(self.options.update_interest),
                              seeds=self.source.seeds, runs=first)


def _check_rig_loop(planner: Planner, source) -> None:
    """``ConfigError`` for a rig the loop cannot fly: estimated poses (its adjustment has
    one camera) or a source without ``capture_camera``."""
    if planner.pose_aware:
        raise ConfigError("receding.enabled with rig and cost.poses: estimated: the loop's "
                          "joint adjustment (gtsam) has one camera; use cost.poses: known, "
                          "or the Session")
    if not isinstance(source, RigImageSource):
        raise ConfigError(f"the receding loop with a rig takes one image per camera: its "
                          f"image source must implement RigImageSource.capture_camera, "
                          f"{type(source).__name__} does not")


def _expected(report) -> dict:
    """A frame's entries from its plan's report: ``information`` (N, 6) expected after the
    plan and its ``uncertainty`` U (none when only the goal was left)."""
    if report is None:
        return {}
    return {"information": report.information, "uncertainty": float(report.uncertainty)}


def run_receding(options: RecedingOptions, scene: Scene, planner: Planner,
                 source: ImageSource | None = None, estimator: Estimator | None = None,
                 frames: list | None = None) -> RecedingReport:
    """``RecedingHorizon(options, planner, scene, source, estimator).run(frames)``."""
    return RecedingHorizon(options, planner, scene, source, estimator).run(frames)
