"""The one planning step of both receding loops (``receding.RecedingHorizon`` and
``session.Session``): the one warm start from the previous plan (``warm_start``), the plan
from it with the planner's pipeline (``plan_step``: its guard is the one never-worse
check) and the report of the path to fly."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from nlpplan.planner import Planner, PlanReport
from nlpplan.problem import ProblemData
from nlpplan.solvers import SolveResult


def plan_step(planner: Planner, data: ProblemData, w0: np.ndarray, n_free: int,
              optimize: bool = True, solve_data: ProblemData | None = None,
              information: bool = False, warm: SolveResult | None = None
              ) -> tuple[SolveResult | None, np.ndarray, PlanReport]:
    """``(sol, w, report)``: with ``optimize`` the plan of ``planner`` from ``w0`` on
    ``solve_data`` (default ``data``; e.g. the session's padded data), its variables ``w``
    (``w0`` if the solve's are not finite: a failed solve flies its start) and the report
    of ``w`` on ``data`` (``information``: with the per-point information, for figures);
    without, ``(None, w0, report of w0)`` (the straight run). ``warm``: a previous plan of
    the same shape whose damping and last Hessian (LM) or multipliers (IPOPT) the solve
    reuses (``Solver.solve``'s ``warm``)."""
    sol, w = None, np.asarray(w0, dtype=float).reshape(-1)
    if optimize:
        sol = planner.plan(data if solve_data is None else solve_data, w.copy(), warm=warm,
                           n_free=n_free)
        if np.all(np.isfinite(sol.w)):
            w = np.asarray(sol.w, dtype=float)
    return sol, w, planner.report(w, data, n_free, information)


@dataclass(frozen=True)
class Previous:
    """What the next step's warm start reads of the previous plan: its ``path`` (M, 3),
    orientation variables ``theta`` (None without), free waypoints ``n_free`` and
    ``target`` (3,) (a ``session.Plan`` has the same attributes)."""

    path: np.ndarray
    theta: np.ndarray | None
    n_free: int
    target: np.ndarray


def resample(polyline: np.ndarray, K: int) -> np.ndarray:
    """K interior points (3K) equally spaced by arc length along ``polyline`` (P, 3)."""
    seg = np.linalg.norm(np.diff(polyline, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    t = s[-1] * np.arange(1, K + 1) / (K + 1)
    return np.stack([np.interp(t, s, polyline[:, i]) for i in range(3)], axis=1).reshape(-1)


def warm_positions(previous, current, target, K: int) -> np.ndarray:
    """The next plan's initial free waypoints (3K) from ``previous`` (``Previous`` or a
    ``session.Plan``; None: the equally spaced straight path from ``current`` to
    ``target``): its waypoints without the first (flown) one when the target is the same
    and one waypoint fewer is left (the shrinking horizon), all of them when nothing was
    flown, else its path resampled from ``current`` to ``target``."""
    current, target = np.asarray(current, float), np.asarray(target, float)
    if previous is None or previous.n_free == 0:
        t = np.arange(1, K + 1) / (K + 1)
        return (current[None, :] + t[:, None] * (target - current)[None, :]).reshape(-1)
    w = previous.path[1:-1]
    same_target = np.allclose(previous.target, target)
    if same_target and K == previous.n_free - 1:
        return w[1:].reshape(-1)
    if same_target and K == previous.n_free and np.allclose(previous.path[0], current):
        return w.reshape(-1)
    return resample(np.vstack([current, w, target]), K)


def warm_start(planner: Planner, previous, current, target, K: int) -> np.ndarray:
    """The next plan's initial variables: ``warm_positions``, then the previous plan's
    orientation variables where its waypoints are reused as they are (the first camera's
    dropped after it was flown); the positions alone otherwise (the solve then starts
    from the look-at cameras). The one warm start of both receding loops."""
    w0 = warm_positions(previous, current, target, K)
    problem, _ = planner.problem_and_solver(K)
    sh = problem.shape
    if not sh.n_theta or previous is None or previous.theta is None:
        return w0
    same_target = np.allclose(previous.target, np.asarray(target, float))
    theta = None
    if same_target and K == previous.n_free - 1:
        theta = previous.theta[sh.orientation_dof:]
    elif (same_target and K == previous.n_free
          and np.allclose(previous.path[0], np.asarray(current, float))):
        theta = previous.theta
    if theta is None or theta.size != sh.n_theta:
        return w0
    return np.concatenate([w0, theta])
