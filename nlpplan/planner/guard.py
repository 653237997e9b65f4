"""Guard: the one never-worse check of a plan against the path it started from.

The solver minimizes the smooth cost, so its path can be worse under the hard visibility
test (``report.plan_report``, over all points) than its start; then the start is
returned (``SolveResult.improved`` False, a ``note`` giving both hard costs). A path that
violates a hard constraint is worse than one that does not; a start that violates one is
no plan to fall back to.
"""

from __future__ import annotations

import math

import numpy as np

from nlpplan.errors import SceneError
from nlpplan.model import constraints as cons
from nlpplan.planner.report import violation
from nlpplan.problem import ProblemData
from nlpplan.solvers import SolveResult, SolveStatus

HARD_TOL = cons.HARD_TOL


def never_worse(solver, sol: SolveResult, data: ProblemData, w_start, hard_cost,
                reference=None) -> SolveResult:
    """``sol`` (solved by ``solver`` on ``data`` from ``w_start``) with ``improved`` set, or
    the start path if ``sol`` is worse; ``hard_cost(w)`` is the reported hard C of a path
    (``inf`` for a non-finite one). ``reference``: another path (the full variables) the
    plan must not be worse than either (the straight path when ``w_start`` is the simpler
    model's plan): the better of the two is the one compared and fallen back to."""
    p = solver.problem.pack(data)
    if reference is not None:
        w_start = better_path(solver.problem, p, w_start, reference, hard_cost)
    c_start, c_sol = hard_cost(w_start), hard_cost(sol.w)
    v_start = violation(solver.problem, w_start, p)
    v_sol = violation(solver.problem, sol.w, p)
    sol.extra = {**sol.extra, "hard_cost": c_sol, "start_hard_cost": c_start}
    if v_start > HARD_TOL and np.all(np.isfinite(sol.w)):
        sol.improved = v_sol < v_start
        sol.note = ("" if sol.improved else "the start path violates a hard obstacle "
                    "constraint and the optimizer's path does not violate it less")
        return sol
    if v_sol <= HARD_TOL and c_sol < c_start:
        sol.improved, sol.note = True, ""
        return sol
    if v_sol <= HARD_TOL and c_sol == c_start:
        sol.improved = False
        sol.note = f"the plan's hard-visibility cost equals the start's ({c_start:.6e})"
        return sol
    status = sol.status
    if not np.all(np.isfinite(sol.w)):
        status = SolveStatus.NONFINITE
        note = "the solver's iterate is not finite: the initial path is reported"
    elif v_sol > HARD_TOL:
        note = (f"the optimizer's path violates a hard obstacle constraint by {v_sol:.3g} "
                "and the start path does not: the start path is returned")
    else:
        note = (f"the optimizer's path is worse under the hard visibility test (C "
                f"{c_sol:.6e} > {c_start:.6e} of the start path): the start path is "
                "returned")
    out = solver.result(w_start, data, p, status, f"{sol.message}; {note}", sol.iterations,
                        sol.solve_time_s, sol.history, extra=sol.extra)
    out.multistart, out.improved, out.note = sol.multistart, False, note
    out.extra["hard_cost"] = c_start
    return out


def better_path(problem, p, a, b, hard_cost):
    """Of the paths ``a`` and ``b``: the one violating the hard constraints less (beyond
    ``HARD_TOL``), else the one of lower hard C; ``a`` on a tie."""
    va, vb = max(violation(problem, a, p), HARD_TOL), max(violation(problem, b, p), HARD_TOL)
    if va != vb:
        return a if va < vb else b
    return b if hard_cost(b) < hard_cost(a) else a


class Guarded:
    """A solver whose ``solve`` is followed by ``refine`` (the continuation, when given)
    and the never-worse check: what multistart runs, so that it ranks finished plans."""

    def __init__(self, solver, hard_cost, refine=None):
        self._solver, self._hard_cost, self._refine = solver, hard_cost, refine
        self.problem = solver.problem  # what multistart reads besides solve and start_point

    def start_point(self, data: ProblemData, w0=None, warm: SolveResult | None = None):
        """The solver's start point (``Solver.start_point``)."""
        return self._solver.start_point(data, w0, warm)

    def solve(self, data: ProblemData, w0=None, bound: float = math.inf,
              warm: SolveResult | None = None) -> SolveResult:
        w_start = self._solver.start_point(data, w0, warm)
        sol = self._solver.solve(data, w_start, bound, warm)
        if self._refine is not None:
            sol = self._refine(sol, data, bound)
        return never_worse(self._solver, sol, data, w_start, self._hard_cost)


def check_endpoints(obstacles, data: ProblemData) -> None:
    """Raise ``SceneError`` if the start or the goal is inside the margin of a hard
    obstacle: no path can then keep it (the constraints would make every solve
    infeasible). Soft obstacles may hold them: their potential there is a constant of
    the cost, and the path is still pushed out of them."""
    for i, ob in enumerate(obstacles):
        if not ob.hard:
            continue
        for what, x in (("start", data.start), ("goal", data.goal)):
            sd = float(ob.distance(np.asarray(x, dtype=float))[0])
            if not sd >= ob.margin:
                where = "inside" if sd < 0 else "within the margin of"
                pos = ", ".join(f"{float(v):.6g}" for v in x)
                raise SceneError(
                    f"the path's {what} ({pos}) is {where} hard obstacles[{i}] ({ob.kind}): "
                    f"signed distance {sd:.6g}, margin {ob.margin:g}, short by "
                    f"{ob.margin - sd:.6g}; move the {what} or the obstacle, or make it "
                    "soft (hard: false)")
