"""Refine: the sharpness continuation of a plan.

While the smooth-vs-hard gap of the plan exceeds ``visibility.gap_tol``, re-solve from it
with a ``CONTINUATION_FACTOR`` times sharper visibility (at most ``CONTINUATION_STAGES``
times); keep, among the stages within ``gap_tol``, the one of least hard cost. The
schedule (``solvers.continuation``) is also the exported C planner's.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from nlpplan.planner.report import hard_cost, turning_value
from nlpplan.problem import ProblemData
from nlpplan.solvers import SolveResult, SolveStatus
from nlpplan.solvers.continuation import CONTINUATION_FACTOR, CONTINUATION_STAGES, stage_gap


def smooth_hard_gap(problem, sol: SolveResult, data: ProblemData) -> dict:
    """The plan ``sol`` (solved on ``data``, already prepared) under both visibilities:
    ``{"sharpness", "smooth", "hard", "gap"}`` with the smooth cost at ``data.sharpness``
    [1/px], the hard cost over the planned points and ``gap = |smooth - hard| / hard``."""
    x = np.asarray(sol.w, float)
    _, _, D, Phi, V, _ = problem.evaluate("evaluate_hard", x, problem.pack(data))
    T = turning_value(problem, x, data)
    hard = hard_cost(float(V[0]), float(D[0]), float(Phi[0]), 0.0 if T is None else T, data)
    return {"sharpness": float(data.sharpness), "smooth": float(sol.cost), "hard": hard,
            "gap": stage_gap(sol.cost, hard)}


def sharpen(problem, solver, sol: SolveResult, data: ProblemData, bound: float,
            gap_tol: float, max_stages: int = CONTINUATION_STAGES) -> SolveResult:
    """Continuation in the sharpness from the plan ``sol`` (solved on ``data``; at most
    ``max_stages`` re-solves): returns the chosen stage with the iterations, times and
    cost histories of all stages summed; ``extra["continuation"]`` lists every stage's
    ``smooth_hard_gap``, iterations and seconds, ``extra["kept"]`` the chosen stage's
    index in it; ``multistart`` stays the first solve's list."""
    stages = [(sol, _info(problem, sol, data))]
    for _ in range(max_stages):
        if stages[-1][1]["gap"] <= gap_tol or stages[-1][0].status == SolveStatus.STOPPED:
            break  # close enough, or the iteration callback asked to stop
        data = dataclasses.replace(data, prior=data.prior6,
                                   sharpness=data.sharpness * CONTINUATION_FACTOR)
        nxt = solver.solve(data, stages[-1][0].w, bound, None)
        stages.append((nxt, _info(problem, nxt, data)))
    within = [i for i, st in enumerate(stages) if st[1]["gap"] <= gap_tol]
    kept = min(within, key=lambda i: stages[i][1]["hard"]) if within else len(stages) - 1
    best = stages[kept][0]
    history = [c for st, _ in stages for c in st.history]
    return dataclasses.replace(
        best, iterations=sum(st.iterations for st, _ in stages),
        solve_time_s=sum(st.solve_time_s for st, _ in stages), history=history,
        extra={**best.extra, "continuation": [info for _, info in stages], "kept": kept},
        multistart=sol.multistart)


def _info(problem, sol: SolveResult, data: ProblemData) -> dict:
    """One continuation stage of ``extra["continuation"]``."""
    return {**smooth_hard_gap(problem, sol, data), "iterations": sol.iterations,
            "solve_time_s": float(sol.solve_time_s)}
