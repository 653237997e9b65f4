"""One planning run: plan a scene, compare with the straight path, report as a dict.

``plan_scene`` is what ``nlpplan run`` does for one config without a sweep; ``run_one``
is one grid point of a sweep (an error becomes an ``error`` entry); ``point_gains`` gives
the figures and exports the per-point numbers of the plans' reports (``PlanReport``).
"""

from __future__ import annotations

import math
import time

import numpy as np

from nlpplan.app import map_obstacles as maps
from nlpplan.app.config.keys import yaml_error, yaml_keys
from nlpplan.app.interrupts import reraise_pending
from nlpplan.app.options import planner_options, receding_result
from nlpplan.app.progress import compile_estimate_s
from nlpplan.app.scene import build_scene, visibility_model
from nlpplan.errors import NlpplanError
from nlpplan.model.camera import check_pose
from nlpplan.model.information import trace_inv_sym3_array
from nlpplan.planner import PlanCallbacks, Planner, prior_uncertainty
from nlpplan.planner.guard import path_breaks
from nlpplan.problem.terms.clearance import LOOK_AT_MODES
from nlpplan.scenes.scene import Scene, interest_point

__all__ = ["plan_scene", "point_gains", "run_one"]

# Relative slack of the check that the optimized waypoints lie inside the ellipsoid bound.
BOUND_RTOL = 1e-9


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


def point_gains(reports: dict, prior) -> tuple[np.ndarray, np.ndarray]:
    """Per map point, the plan's gain over the straight path, ``trace(posterior cov of the
    plan) / trace(posterior cov of the straight path)`` (the ``traces`` of the reports
    ``reports["optimized"]`` and ``reports["straight"]``, ``plan_scene``'s: hard
    visibility; < 1 where the plan does better), and the prior uncertainty ``trace(prior
    cov)`` of ``prior`` (N, 6) [units^2]."""
    return (np.asarray(reports["optimized"].traces) / np.asarray(reports["straight"].traces),
            trace_inv_sym3_array(np.asarray(prior)))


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


@yaml_keys()
def plan_scene(cfg, scene: Scene, frames: list | None = None, report=_silent,
               reports: dict | None = None) -> dict:
    """Plan on ``scene`` and compare with the straight path (one run, no sweep); with
    ``receding.enabled`` also fly the receding horizon (``result["receding"]``, see
    ``options.receding_result``; ``frames`` collects its plans for figures). ``report``
    receives one progress line per stage (``progress.Reporter.note``); ``reports``, when
    a dict, receives the ``PlanReport`` of the ``"optimized"`` and the ``"straight"`` path
    (their per-point numbers: the figures' and exports').

    Floating-point overflow in the reported numbers (e.g. ``cost.q`` large enough that
    segment lengths^q overflow) raises no numpy warning: the non-finite number itself is
    reported (``experiment.check_result`` names it)."""
    with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
        return _plan_scene(cfg, scene, frames, report, {} if reports is None else reports)


def _plan_scene(cfg, scene: Scene, frames, report, reports: dict) -> dict:
    t0 = time.perf_counter()
    start = scene.history[-1]
    goal = np.asarray(cfg.path.goal, dtype=float)
    interest = interest_point(cfg.path.interest, scene.points)
    check_goal(cfg, goal, interest, start)
    planner, progress, data, bounds, cull = _run_planner(cfg, scene, start, goal, interest,
                                                         report)
    problem, _ = planner.problem_and_solver()
    build_s = time.perf_counter() - t0
    w_straight = problem.straight_waypoints(start, goal)
    report(f"solving with {cfg.solver.name} (problem ready in {build_s:.1f} s)")
    sol = _solve_safely(planner, data, w_straight, bounds["L"])
    report(f"solved: {sol.status.value} in {sol.iterations} iterations, "
           f"{sol.solve_time_s:.2f} s")
    reports["optimized"] = planner.report(sol.w, data)
    reports["straight"] = planner.report(w_straight, data)
    optimized = reports["optimized"].to_dict()
    optimized.update(
        status=sol.status.value, message=sol.message, iterations=sol.iterations,
        solve_time_s=sol.solve_time_s, smooth_cost=sol.cost, history=sol.history,
        inside_bound=bool(_inside_bound(optimized["path"], bounds["L"])),
        improved=bool(sol.improved), reason=sol.note,
        breaks=path_breaks(planner, sol.w, data, bounds["L"]),
    )
    if sol.multistart:  # every start's local minimum (cost, path, status), best first
        optimized["multistart"] = sol.multistart
    straight = reports["straight"].to_dict()
    straight.update(status="straight", message="straight line, not optimized", iterations=0,
                    solve_time_s=0.0, breaks=path_breaks(planner, w_straight, data))
    if cull is not None:  # the map's clearance over every point, not the culled ones
        for entry in (optimized, straight):
            entry["segment_clearance"] = maps.segment_clearance(
                cfg, scene.points, entry["path"], start, goal, cull)
    result = {
        "name": cfg.name,
        "scene": {"kind": cfg.scene.kind, "n_points": scene.n_points, "notes": scene.notes},
        "visibility": scene.visibility_summary(planner.options.visibility.model),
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


def _run_planner(cfg, scene: Scene, start, goal, interest, report):
    """The run's planner and progress, its data (the start camera's real rotation: a
    COLMAP scene's start image's, look-at otherwise), its bounds and the ellipsoid bound
    the map obstacle was culled to (None without one; ``app.map_obstacles``)."""
    rotation = scene.history_rotations[-1]
    model = visibility_model(cfg, scene)
    cull, first = None, True
    if maps.has_map(cfg):
        maps.check_map_solver(cfg)
        cull = maps.culling_bound(cfg, scene, start, goal, interest, rotation, model)
    while True:
        options = (planner_options(cfg, visibility_model=model) if cull is None
                   else maps.map_options(cfg, scene, start, goal, cull, model))
        planner, progress = run_planner(options, scene.n_points, report)
        if first:
            report(_building_line(cfg, planner, scene.n_points))
            first = False
        data = planner.data(scene.points, scene.prior, start, goal, interest,
                            start_rotation=rotation, **scene.visibility_data())
        bounds = planner.bounds(data)
        if cull is None or not bounds["L"] > cull:
            return planner, progress, data, bounds, cull
        cull = math.inf  # the culled map's bound was smaller (module notes of map_obstacles)


def _building_line(cfg, planner, n_points: int) -> str:
    """The progress line before the problem's build, with the compile it may need (the
    backend ``planner`` will build: the point kernels, CasADi's code or none)."""
    K = int(cfg.path.waypoints)
    backend = planner.builder.backend(planner.shape(K), cfg.cost.poses)
    line = f"building the problem: {n_points} points, {K} waypoints"
    if backend == "vm":
        return line
    what = ("the point kernels: a new K compiles once for every point count"
            if backend == "kernels" else "compiled: a new shape compiles once")
    return (f"{line} ({what}, about {compile_estimate_s(K, cfg.cost.poses, backend):.0f} s "
            "on 2 cores, then loads from the cache in 0.1-0.2 s)")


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
        if isinstance(err, NlpplanError):
            err = yaml_error(err)
        return {"error": f"{type(err).__name__}: {err}"}


