"""Staged starts: a richer model's solve starts from the simpler model's optimum.

Each orientation mode contains the one before it in ``SIMPLER_MODE`` when they share the
pitch settings (``yaw`` at ``camera.pitch`` is ``yaw-pitch`` with that pitch; ``yaw-pitch``
is ``free`` without roll; ``look-at`` is ``yaw`` where the look-at pitch is
``camera.pitch``), and estimated poses plan the same variables as known poses. So the
simpler model's plan, written in the richer model's variables (``convert_variables``), is
a feasible start of the richer solve, and the guard compares the richer plan with it under
the richer model's hard cost: the richer plan is never worse by construction.

The chain is ``look-at -> yaw -> yaw-pitch -> free`` (``yaw-pitch`` starts from ``look-at``
when ``camera.pitch`` is outside ``camera.pitch_limits``), and estimated poses start from
the known-pose plan of the same orientation mode (itself staged).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from nlpplan.errors import SceneError
from nlpplan.model.camera import heading_pitch_roll, rotation_numeric
from nlpplan.planner.guard import Reference
from nlpplan.planner.options import PlannerOptions
from nlpplan.planner.prepare import PlanningData
from nlpplan.problem import ProblemData
from nlpplan.problem.marginal import MarginalProblemData
from nlpplan.solvers.continuation import CONTINUATION_FACTOR, CONTINUATION_STAGES

# The mode each oriented mode starts from (see the module notes).
SIMPLER_MODE = {"yaw": "look-at", "yaw-pitch": "yaw", "free": "yaw-pitch"}


def simpler_options(options: PlannerOptions) -> PlannerOptions | None:
    """The options of the simpler model a plan of ``options`` starts from, or None (the
    simplest model, or staging switched off): known poses for estimated ones (the same
    orientation), else ``SIMPLER_MODE``'s orientation with the same pitch settings. The
    goal camera keeps its setting where the simpler mode takes it (``look-at`` has no
    orientation variables, so its goal looks at the interest point; a given goal rotation,
    which the yaw modes may not take, makes their goal free: a start only, the plan is
    compared with it under the given goal)."""
    o = options.orientation
    if options.poses.estimated and options.poses.staged:
        return dataclasses.replace(
            options, poses=dataclasses.replace(options.poses, mode="known"))
    if o.mode not in SIMPLER_MODE or not o.staged:
        return None
    mode = SIMPLER_MODE[o.mode]
    lo, hi = o.pitch_limits
    if mode == "yaw" and not lo <= o.pitch <= hi:
        mode = "look-at"  # yaw at camera.pitch is no yaw-pitch camera
    goal, goal_rotation = o.goal, o.goal_rotation
    if mode == "look-at" and goal == "free":
        goal = "look-at"
    if goal == "given" and mode in ("yaw", "yaw-pitch"):
        # a given rotation the yaw modes may not take (roll, pitch): their goal is free
        goal, goal_rotation = "free", None
    orient = dataclasses.replace(o, mode=mode, goal=goal, goal_rotation=goal_rotation)
    return dataclasses.replace(options, orientation=orient)


def simpler_data(data: ProblemData, options: PlannerOptions) -> ProblemData:
    """``data`` for the simpler model of ``simpler_options``: without the pose prior when
    the simpler model has known poses (the same class of preparation)."""
    if options.poses.estimated or not isinstance(data, MarginalProblemData):
        return data
    cls = PlanningData if isinstance(data, PlanningData) else ProblemData
    kw = {f.name: getattr(data, f.name) for f in dataclasses.fields(ProblemData) if f.init}
    kw["prior"] = data.prior6
    return cls(**kw)


def convert_variables(problem, rotations: np.ndarray, w: np.ndarray,
                      data: ProblemData) -> np.ndarray:
    """The variables ``x = [w; theta]`` of ``problem`` whose cameras at the waypoints ``w``
    (3K) take the world-to-camera ``rotations`` (M, 3, 3; start to goal, as
    ``SolveResult.rotations``) as closely as the mode allows: ``yaw`` their heading,
    ``yaw-pitch`` heading and pitch (clipped to the limits), ``free`` the rotation vector
    ``v`` with ``exp([v]x)^T look_at = R`` (exact)."""
    sh = problem.shape
    w = np.asarray(w, dtype=float).reshape(-1)[: 3 * sh.n_free]
    if sh.n_theta == 0:
        return w
    P = problem.path(w, data.start, data.goal)
    theta = []
    for j in range(sh.n_oriented):
        R, p = np.asarray(rotations[j + 1], dtype=float), P[j + 1]
        if sh.orientation == "free":
            # imported here: scipy.spatial is a third of the CLI's import time
            from scipy.spatial.transform import Rotation

            La = rotation_numeric(p, data.interest, sh.up)
            theta.append(Rotation.from_matrix(La @ R.T).as_rotvec())
            continue
        psi, pitch, _ = heading_pitch_roll(R, sh.up)
        if sh.orientation == "yaw":
            theta.append([psi])
        else:
            theta.append([psi, float(np.clip(pitch, *sh.pitch_limits))])
    x = np.concatenate([w, np.concatenate(theta)])
    if not np.all(np.isfinite(x)):
        raise SceneError("the simpler model's plan has non-finite rotations")
    return x


def stage_entry(options: PlannerOptions, sol) -> dict:
    """One stage of ``extra["stages"]``: the model, its hard C, its cost in time and its
    continuation stages (``refine.sharpen``'s ``extra["continuation"]``)."""
    return {"orientation": options.orientation.mode, "poses": options.poses.mode,
            "hard_cost": float(sol.extra.get("hard_cost", np.nan)),
            "iterations": int(sol.iterations), "solve_time_s": float(sol.solve_time_s),
            "continuation": [dict(c) for c in sol.extra.get("continuation", [])],
            "kept": int(sol.extra.get("kept", 0))}


def staged_start(sub, problem, full: ProblemData, data: ProblemData, n_free, bound):
    """The plan of the simpler model's planner ``sub`` of ``full`` (inside ``bound``; None:
    the simpler planner's own, so that it is that planner's plan exactly) as the
    variables of ``problem`` (prepared ``data``), the stages so far (``extra["stages"]``,
    simplest first, each with its own iterations and time) and every stage's plan as a
    ``guard.Reference`` in ``problem``'s variables (the guard compares with each of them:
    a richer mode may reach a simpler mode's cameras that the next simpler one cannot,
    e.g. look-at's pitched cameras from free past a pitch-0 yaw stage)."""
    sol = sub.plan(simpler_data(full, sub.options), n_free=n_free, bound=bound)
    stages = [dict(st) for st in sol.extra.get("stages") or [stage_entry(sub.options, sol)]]
    plans = sol.extra.get("stage_plans") or [(_label(sub.options), sol.rotations, sol.w)]
    runs = list(sol.extra.get("stage_runs", []))
    refs = [Reference(f"{name} plan", convert_variables(problem, R, w, data))
            for name, R, w in plans]
    # a stage's multistart plan is its best run by its own C, not by this model's: every
    # other run (the single-start plan among them) is a reference too
    runs_refs = [Reference(name, convert_variables(problem, R, w, data)) for name, R, w in runs]
    return refs[-1].w, stages, [*refs, *runs_refs], plans, runs


def stages_of(planner, problem, solver, full: ProblemData, data: ProblemData, w0, warm,
              n_free, bound):
    """``(w0, stages, references, plans, runs)`` of ``Planner.plan``: without a start (``w0``
    and ``warm`` None) and with a simpler model, the simpler plan as the start
    (``staged_start``) and the straight path, every stage's plan and every stage's other
    multistart runs as the guard's references; else ``w0`` as given and nothing more."""
    if w0 is not None or warm is not None or planner.simpler() is None:
        return w0, [], [], [], []
    start, stages, refs, plans, runs = staged_start(planner.simpler(), problem, full, data,
                                                    n_free, bound)
    straight = Reference("straight path", solver.start_point(data, None, None))
    return start, stages, [straight, *refs], plans, runs


def single_start(planner, full: ProblemData, stages: list, refs: list, n_free, bound):
    """``(single, refs)``: with ``solver.multistart`` and simpler stages (``stages``), the
    plan of ``planner``'s options without multistart (staged, every stage from one start;
    the same variables) and ``refs`` with it as ``Reference("single-start plan")``; else
    ``(None, refs)``. A stage's multistart run 0 starts from the simpler stage's best run,
    not from its single-start plan, so the single-start chain is no run of any stage: as
    a reference it makes the multistart plan never worse than it."""
    if not planner.options.solver.multistart or not stages:
        return None, refs
    if planner._single is None:
        planner._single = single_start_planner(planner)
    single = planner._single.plan(full, n_free=n_free, bound=bound)
    return single, [*refs, Reference("single-start plan", single.w)]


def single_start_planner(planner):
    """A planner (``planner``'s class, its point count, interrupt callback and problem
    builder) of ``planner``'s options without multistart."""
    opts = planner.options
    opts = dataclasses.replace(opts, solver=dataclasses.replace(opts.solver, multistart=0))
    callbacks = type(planner.callbacks)(interrupt=planner.callbacks.interrupt,
                                        iteration=planner.callbacks.iteration)
    return type(planner)(opts, planner.n_points, callbacks, planner.builder)


def with_single_start(sol, single):
    """``sol`` with the ``single_start`` plan ``single`` (None: ``sol``) in its totals of
    iterations and seconds and as ``extra["single_start"]`` (its hard C, iterations,
    seconds)."""
    if single is None:
        return sol
    sol.iterations += int(single.iterations)
    sol.solve_time_s += float(single.solve_time_s)
    sol.extra = {**sol.extra, "single_start": {
        "hard_cost": float(single.extra.get("hard_cost", np.nan)),
        "iterations": int(single.iterations), "solve_time_s": float(single.solve_time_s)}}
    return sol


def carried_sharpness(data: ProblemData, stages: list, options: PlannerOptions):
    """``(data, max_stages)`` of the richer solve: with ``orientation.carry_sharpness`` and
    a simpler stage, ``data`` at the sharpness of the simpler plan's kept continuation
    stage (that plan's smooth cost is within ``gap_tol`` of its hard cost there, so the
    richer solve need not re-run the smoother stages from it) and the continuation's
    re-solves left after the simpler plan's (so that the sharpest stage is a plan's alone);
    else ``data`` and ``CONTINUATION_STAGES``."""
    if not stages or not options.orientation.carry_sharpness:
        return data, CONTINUATION_STAGES
    last = stages[-1]
    cont = last.get("continuation") or []
    if not cont:
        return data, CONTINUATION_STAGES
    sharp = float(cont[min(int(last.get("kept", 0)), len(cont) - 1)]["sharpness"])
    done = max(0, round(math.log(sharp / float(data.sharpness), CONTINUATION_FACTOR)))
    if done == 0:
        return data, CONTINUATION_STAGES
    data = dataclasses.replace(data, prior=data.prior6,
                               sharpness=float(data.sharpness) * CONTINUATION_FACTOR**done)
    return data, max(0, CONTINUATION_STAGES - done)


def _label(options: PlannerOptions) -> str:
    """The model of a stage, as notes name it (``yaw``, ``look-at, estimated poses``)."""
    o = options
    return o.orientation.mode + (", estimated poses" if o.poses.mode == "estimated" else "")


def simpler_planner(planner):
    """A planner (``planner``'s class, its point count, interrupt callback and problem
    builder) of
    ``simpler_options(planner.options)``, or None."""
    opts = simpler_options(planner.options)
    if opts is None:
        return None
    callbacks = type(planner.callbacks)(interrupt=planner.callbacks.interrupt,
                                        iteration=planner.callbacks.iteration)
    return type(planner)(opts, planner.n_points, callbacks, planner.builder)


def with_stages(sol, stages: list, options: PlannerOptions, plans=(), runs=()):
    """``sol`` (the last stage's plan) with ``extra["stages"]``, every stage's plan
    (``extra["stage_plans"]``: the earlier ``plans`` and this one, ``(model, rotations,
    w)``, for a richer planner's guard), every stage's distinct multistart runs
    (``extra["stage_runs"]``: the earlier ``runs`` and this solve's
    ``extra["multistart_runs"]``, ``(name, rotations, w)``, named ``"<model> run <i>"``)
    and the totals of all stages' iterations and seconds; ``sol`` itself without earlier
    stages."""
    own = [(f"{_label(options)} run {i}", R, w)
           for i, w, R in sol.extra.get("multistart_runs", ())]
    sol.extra = {**sol.extra, "stage_plans": [*plans, (_label(options), sol.rotations,
                                                       sol.w)],
                 "stage_runs": [*runs, *own]}
    if stages:
        sol.extra = {**sol.extra, "stages": [*stages, stage_entry(options, sol)]}
        sol.iterations += sum(st["iterations"] for st in stages)
        sol.solve_time_s += sum(st["solve_time_s"] for st in stages)
    return sol
