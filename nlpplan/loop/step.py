"""The one planning step of both receding loops (``receding.RecedingHorizon`` and
``session.Session``): plan from a warm start with the planner's pipeline (its guard is the
one never-worse check) and report the path to fly."""

from __future__ import annotations

import numpy as np

from nlpplan.planner import Planner, PlanReport
from nlpplan.problem import ProblemData
from nlpplan.solvers import SolveResult


def plan_step(planner: Planner, data: ProblemData, w0: np.ndarray, n_free: int,
              optimize: bool = True, solve_data: ProblemData | None = None,
              information: bool = False
              ) -> tuple[SolveResult | None, np.ndarray, PlanReport]:
    """``(sol, w, report)``: with ``optimize`` the plan of ``planner`` from ``w0`` on
    ``solve_data`` (default ``data``; e.g. the session's padded data), its variables ``w``
    (``w0`` if the solve's are not finite: a failed solve flies its start) and the report
    of ``w`` on ``data`` (``information``: with the per-point information, for figures);
    without, ``(None, w0, report of w0)`` (the straight run)."""
    sol, w = None, np.asarray(w0, dtype=float).reshape(-1)
    if optimize:
        sol = planner.plan(data if solve_data is None else solve_data, w.copy(), n_free=n_free)
        if np.all(np.isfinite(sol.w)):
            w = np.asarray(sol.w, dtype=float)
    return sol, w, planner.report(w, data, n_free, information)
