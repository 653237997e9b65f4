"""One planning run: plan a scene, compare with the straight path, report as a dict.

``plan_scene`` is what ``nlpplan run`` does for one config without a sweep; ``run_one``
is one grid point of a sweep (an error becomes an ``error`` entry); ``expected_information``
is shared with the figures.
"""

from __future__ import annotations

import math
import time

import numpy as np

from nlpplan.app.interrupts import reraise_pending
from nlpplan.app.options import planner_options, receding_result
from nlpplan.app.progress import compile_estimate_s
from nlpplan.app.scene import build_scene, visibility_model
from nlpplan.errors import NlpplanError
from nlpplan.model.camera import check_pose, rotation_numeric
from nlpplan.model.information import information_from_views, trace_inv_sym3_array
from nlpplan.planner import PlanCallbacks, Planner, prior_uncertainty
from nlpplan.planner.guard import path_breaks
from nlpplan.problem.terms.clearance import LOOK_AT_MODES
from nlpplan.scenes.scene import Scene, interest_point

__all__ = ["expected_information", "information_after", "plan_scene", "point_gains",
           "run_one"]

# Relative slack of the check that the optimized waypoints lie inside the ellipsoid bound.
BOUND_RTOL = 1e-9


def expected_information(cfg, scene: Scene, path: np.ndarray, interest,
                         rotations=None) -> np.ndarray:
    """Prior plus the hard-visibility information of the future cameras of ``path``
    (all but the start), (N, 6): the expected information after flying the path (with
    the learned visibility model, each view's times its detection probability)."""
    if visibility_model(cfg, scene) == "learned":
        return information_after(cfg, scene.points, scene.prior, path, interest, rotations,
                                 scene.visibility)
    return information_after(cfg, scene.points, scene.prior, path, interest, rotations)


def information_after(cfg, points, prior, path, interest, rotations=None,
                      fit=None) -> np.ndarray:
    """``prior`` (N, 6) plus the hard-visibility information of ``points`` from the cameras
    of ``path`` but its start (``cfg.camera``), with ``rotations`` (M, 3, 3, world-to-camera,
    start to goal: a plan's ``rotations``), or each looking at ``interest`` when None;
    ``fit`` (a ``VisibilityFit`` of ``points``): the learned model's expected information
    (``visibility_model.learned_information``)."""
    intr = cfg.camera.intrinsics()
    cams = np.asarray(path)[1:]
    if rotations is None:
        Rs = [rotation_numeric(p, interest, cfg.camera.up) for p in cams]
    else:
        Rs = list(np.asarray(rotations, dtype=float)[1:])
    if fit is not None:
        from nlpplan.app.config.rig import rig_cameras
        from nlpplan.model.visibility_model import learned_information

        rig = rig_cameras(cfg) if cfg.rig else ()
        sigma = rig[0].sigma if rig else cfg.camera.sigma
        return prior + learned_information(intr, points, Rs, cams, sigma, fit.params,
                                           fit.far_coef, fit.axis_coef, rig)
    if cfg.rig:  # every camera of the rig at the body poses
        from nlpplan.app.config.rig import rig_cameras
        from nlpplan.model.rig import rig_information

        rig = rig_cameras(cfg)
        return prior + rig_information(rig, points, Rs, cams, rig[0].sigma)
    return prior + information_from_views(intr, points, Rs, cams, cfg.camera.sigma)


def check_goal(cfg, goal, interest, start=None) -> None:
    """``DegeneratePoseError`` for a goal whose camera looks at the interest point from on it
    (or along the up vector), as for a history camera there: its look-at rotation is
    undefined. A goal with a given rotation (``path.goal_orientation: given``) is free.
    With ``start``, the same for each waypoint of the straight path (the initial path and
    the comparison) when its cameras look at the interest point (``look-at``, ``free``)."""
    if cfg.path.goal_orientation != "given":
        check_pose(goal, interest, cfg.camera.up, "path.goal")
    if start is None or cfg.camera.orientation not in LOOK_AT_MODES:
        return
    K = int(cfg.path.waypoints)
    t = np.arange(1, K + 1) / (K + 1)
    s, g = np.asarray(start, float), np.asarray(goal, float)
    for k, p in enumerate(s[None, :] + t[:, None] * (g - s)[None, :]):
        check_pose(p, interest, cfg.camera.up,
                   f"the straight path's waypoint {k + 1} (of path.waypoints = {K})")


def point_gains(cfg, scene: Scene, result: dict, interest) -> tuple[np.ndarray, np.ndarray]:
    """Per map point, the plan's gain over the straight path, ``trace(posterior cov of the
    plan) / trace(posterior cov of the straight path)`` (hard visibility; < 1 where the plan
    does better), and the prior uncertainty ``trace(prior cov)`` [units^2]."""
    info = {k: expected_information(cfg, scene, np.asarray(result[k]["path"]), interest,
                                    result[k].get("rotations"))
            for k in ("optimized", "straight")}
    return (trace_inv_sym3_array(info["optimized"]) / trace_inv_sym3_array(info["straight"]),
            trace_inv_sym3_array(scene.prior))


def _silent(message: str) -> None:
    """The default ``report`` of ``plan_scene``: no progress."""


class SolveProgress:
    """The ``solved`` callback of a run's planner: one progress line per solve after the
    first (the plan itself, reported by ``plan_scene``) to ``report``; during a receding
    horizon (``expect_receding``) with trial counts and the time left."""

    def __init__(self, report=_silent):
        self.report, self.solves = report, 0
        self.trials, self.per_trial, self.t_receding = 1, 0, None
        self.t_first_trial = None

    def expect_receding(self, trials: int, per_trial: int) -> None:
        """The receding horizon starts: ``trials`` trials of ``per_trial`` solves each (the
        shrinking horizon solves K, K - 1, ..., 1 waypoints), for its progress lines."""
        self.trials, self.per_trial = int(trials), int(per_trial)
        self.t_receding, self.solves = time.perf_counter(), 1
        self.t_first_trial = None

    def __call__(self, sol) -> None:
        self.solves += 1
        if self.solves > 1:
            self.report(self._line(sol))

    def _line(self, sol) -> str:
        done = self.solves - 1
        line = f"receding solve {done}: {sol.status.value} in {sol.iterations} iterations"
        if not self.per_trial or self.t_receding is None:
            return line
        total = self.trials * self.per_trial
        trial, k = (done - 1) // self.per_trial + 1, (done - 1) % self.per_trial + 1
        now = time.perf_counter()
        elapsed = now - self.t_receding
        if done == self.per_trial:  # the first trial compiles every K: time the rest after it
            self.t_first_trial = now
        first = self.t_first_trial
        rate = ((now - first) / (done - self.per_trial) if first is not None
                and done > self.per_trial else elapsed / done)
        left = rate * max(total - done, 0)
        return (f"receding trial {trial}/{self.trials}, solve {k}/{self.per_trial}: "
                f"{sol.status.value} in {sol.iterations} iterations; {elapsed:.0f} s so far, "
                f"about {left:.0f} s left" + (" (trial 1 builds the problems)"
                                              if trial == 1 else ""))


def run_planner(options, n_points: int, report=_silent) -> tuple[Planner, SolveProgress]:
    """The ``Planner`` of a run and its progress: every solve first and last re-raises an
    interrupt already received (``interrupts.reraise_pending``; a solver may have caught it
    and returned a result, e.g. IPOPT on an exception in a callback), so a receding horizon
    stops at its next solve instead of flying on; and it reports each solve
    (``SolveProgress``) to ``report``."""
    progress = SolveProgress(report)
    planner = Planner(options, n_points,
                      PlanCallbacks(interrupt=reraise_pending, solved=progress))
    return planner, progress


def plan_scene(cfg, scene: Scene, frames: list | None = None, report=_silent) -> dict:
    """Plan on ``scene`` and compare with the straight path (one run, no sweep); with
    ``receding.enabled`` also fly the receding horizon (``result["receding"]``, see
    ``options.receding_result``; ``frames`` collects its plans for figures). ``report``
    receives one progress line per stage (``progress.Reporter.note``).

    Floating-point overflow in the reported numbers (e.g. ``cost.q`` large enough that
    segment lengths^q overflow) raises no numpy warning: the non-finite number itself is
    reported (``experiment.check_result`` names it)."""
    with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
        return _plan_scene(cfg, scene, frames, report)


def _plan_scene(cfg, scene: Scene, frames, report) -> dict:
    t0 = time.perf_counter()
    report(f"building the problem: {scene.n_points} points, {cfg.path.waypoints} waypoints"
           + (f" (compiled: a new shape compiles once, about "
              f"{compile_estimate_s(cfg.path.waypoints, cfg.cost.poses):.0f} s on 2 cores, then "
              "loads from the cache in 0.1-0.2 s)" if cfg.solver.compiled is not False
              else ""))
    model = visibility_model(cfg, scene)
    planner, progress = run_planner(planner_options(cfg, model), scene.n_points, report)
    start = scene.history[-1]
    goal = np.asarray(cfg.path.goal, dtype=float)
    interest = interest_point(cfg.path.interest, scene.points)
    check_goal(cfg, goal, interest, start)
    # the start camera's real rotation (a COLMAP scene's start image's; look-at otherwise)
    data = planner.data(scene.points, scene.prior, start, goal, interest,
                        start_rotation=scene.history_rotations[-1], **scene.visibility_data())
    problem, _ = planner.problem_and_solver()
    build_s = time.perf_counter() - t0
    bounds = planner.bounds(data)
    w_straight = problem.straight_waypoints(start, goal)
    report(f"solving with {cfg.solver.name} (problem ready in {build_s:.1f} s)")
    sol = _solve_safely(planner, data, w_straight, bounds["L"])
    report(f"solved: {sol.status.value} in {sol.iterations} iterations, "
           f"{sol.solve_time_s:.2f} s")
    optimized = planner.evaluate(sol.w, data)
    optimized.update(
        status=sol.status.value, message=sol.message, iterations=sol.iterations,
        solve_time_s=sol.solve_time_s, smooth_cost=sol.cost, history=sol.history,
        inside_bound=bool(_inside_bound(optimized["path"], bounds["L"])),
        improved=bool(sol.improved), reason=sol.note,
        breaks=path_breaks(planner, sol.w, data, bounds["L"]),
    )
    if sol.multistart:  # every start's local minimum (cost, path, status), best first
        optimized["multistart"] = sol.multistart
    straight = planner.evaluate(w_straight, data)
    straight.update(status="straight", message="straight line, not optimized", iterations=0,
                    solve_time_s=0.0, breaks=path_breaks(planner, w_straight, data))
    result = {
        "name": cfg.name,
        "scene": {"kind": cfg.scene.kind, "n_points": scene.n_points, "notes": scene.notes},
        "visibility": scene.visibility_summary(model),
        "u_prior": prior_uncertainty(scene.prior),
        "criterion": cfg.cost.criterion,
        "bound": bounds,
        "build_time_s": build_s,
        "solver": cfg.solver.name,
        **({"subset": {"planned_points": planner.n_planned, "points": scene.n_points,
                       "rule": "largest prior trace(L0^-1), chosen per solve",
                       "note": "smooth_cost and history are the subset problem's (alpha "
                               "and beta scaled by N/K); the other numbers are over all "
                               "points"}}
           if planner.n_planned < scene.n_points else {}),
        "optimized": optimized,
        "straight": straight,
    }
    if cfg.receding.enabled:
        report(f"flying the receding horizon: {cfg.receding.trials} trial(s) of "
               f"{cfg.path.waypoints} solves each")
        progress.expect_receding(cfg.receding.trials, cfg.path.waypoints)
        result["receding"] = receding_result(cfg, scene, planner, frames)
    return result


def _solve_safely(planner, data, w0, bound: float):
    """``planner.plan`` that reports a numerical failure instead of raising it.

    A solver exception (CasADi raises ``RuntimeError`` on some evaluation errors) becomes
    status ``failed`` at ``w0``; a non-finite iterate becomes status ``nonfinite`` with
    ``w0``, the last path known to be finite. Either way ``result.json`` is written and its
    message says what happened. Configuration errors (``ValueError``) still propagate.
    """
    from nlpplan.solvers import SolveStatus

    problem, solver = planner.problem_and_solver()
    data = planner.planning_data(data)  # the cost.subset the solve sees (or data itself)
    p = problem.pack(data)
    t0 = time.perf_counter()
    try:
        sol = planner.plan(data, w0, bound=bound)
    except NlpplanError:
        raise  # bad input found while solving (e.g. a start inside a hard obstacle)
    except (RuntimeError, ArithmeticError, np.linalg.LinAlgError, TypeError) as err:
        reraise_pending()  # an interrupt CasADi turned into an error is not a failed solve
        if isinstance(err, TypeError):
            raise
        text = (str(err).strip().splitlines() or [""])[0]
        sol = solver.result(w0, data, p, SolveStatus.FAILED,
                            f"solver raised {type(err).__name__}: {text}; the initial path "
                            "is reported", 0, time.perf_counter() - t0, [])
        sol.improved, sol.note = False, "the solver failed: the initial path is reported"
        return sol
    reraise_pending()  # a solve a signal stopped early is not a result
    if not np.all(np.isfinite(sol.w)):
        sol = solver.result(w0, data, p, SolveStatus.NONFINITE,
                            f"{sol.message}; the solver's iterate is not finite, the initial "
                            "path is reported", sol.iterations, sol.solve_time_s, sol.history)
        sol.improved, sol.note = False, "the solver's iterate is not finite: the initial path "\
            "is reported"
    return sol


def _inside_bound(path, L: float) -> bool:
    P = np.asarray(path)
    s = np.linalg.norm(P[1:-1] - P[0], axis=1) + np.linalg.norm(P[1:-1] - P[-1], axis=1)
    return bool(np.all(s <= L * (1 + BOUND_RTOL))) if math.isfinite(L) else True


def run_one(cfg) -> dict:
    """Scene and plan of one grid point; an error becomes an ``error`` entry."""
    try:
        return plan_scene(cfg, build_scene(cfg))
    except (NlpplanError, ValueError, RuntimeError, ArithmeticError) as err:
        reraise_pending()  # an interrupt is never a failed grid point
        return {"error": f"{type(err).__name__}: {err}"}


