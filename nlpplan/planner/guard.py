"""Guard: the one never-worse check of a plan against the paths it could be replaced by.

The solver minimizes the smooth cost under constraints it may fail to meet (at
``max_iter``, on an infeasible problem, far outside any bound), so its plan is compared
with reference paths: the path the solve started from, and any others a caller passes
(the straight path, a warm start, a simpler mode's plan). Each candidate is assessed
(``assess``) for

- validity: finite variables and hard cost, rotations that are rotations (a camera on the
  interest point gives a look-at "rotation" of determinant < 1), no camera farther than
  ``FAR_FACTOR`` times the scene's size from the start;
- every hard constraint it was asked to keep: the ellipsoid bound of the solve, the hard
  obstacles (each named), ``camera.max_turn``, ``camera.pitch_limits``;
- its hard cost (``report.plan_report``'s ``C``, over all points: ``report.plan_cost``).

``choose`` picks the best (``better``): a valid path beats an invalid one, a feasible one
an infeasible one, and among feasible paths the least hard cost wins; among paths that
break constraints one replaces another only if it breaks none by more and some by less
(or all equally at a lower cost). Ties and incomparable pairs keep the earlier
candidate: the start first, the solver's plan last, so the plan must be strictly better.
A returned path that breaks a hard constraint has status ``infeasible`` and a note naming
each constraint with the amount.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from nlpplan.errors import SceneError
from nlpplan.model import constraints as cons
from nlpplan.model import cost as costs
from nlpplan.problem import ProblemData
from nlpplan.problem.base import ROTATION_ATOL, constraint_groups
from nlpplan.solvers import SolveResult, SolveStatus

HARD_TOL = cons.HARD_TOL
FAR_FACTOR = cons.FAR_FACTOR
START = "start path"  # the name of the first candidate, the path the solve started from
PLAN = "optimizer's path"


@dataclass(frozen=True)
class Reference:
    """A path the guard may return instead of the solver's plan.

    name : how notes call it ("straight path", "warm start", "look-at plan", ...).
    w : the variables of the guarded problem (or its 3K waypoints, completed with the
        look-at orientation variables by ``Problem.initial_variables``).
    """

    name: str
    w: np.ndarray


@dataclass
class Assessment:
    """One candidate under the guard's rules.

    name, x : the candidate and its full variables.
    invalid : why it is no plan at all ("" for a valid one).
    broken : each hard constraint it breaks -> ``(excess, text)``: the amount over the
        limit (its own units: scene units, rad, or the turn measure) and a sentence.
    cost : hard C (``inf`` for an invalid candidate).
    """

    name: str
    x: np.ndarray
    invalid: str = ""
    broken: dict = field(default_factory=dict)
    cost: float = math.inf

    @property
    def feasible(self) -> bool:
        return not self.invalid and not self.broken

    def describe(self) -> str:
        """The reasons it is invalid or breaks constraints, one sentence ("" if none)."""
        if self.invalid:
            return self.invalid
        return "; ".join(text for _, text in self.broken.values())


def better(a: Assessment, b: Assessment) -> bool:
    """Whether ``a`` is strictly better than ``b`` (the module's rules)."""
    if bool(a.invalid) != bool(b.invalid):
        return not a.invalid
    if a.invalid:
        return False
    if a.feasible != b.feasible:
        return a.feasible
    if a.feasible:
        return a.cost < b.cost
    names = set(a.broken) | set(b.broken)
    ea = [a.broken.get(n, (0.0, ""))[0] for n in names]
    eb = [b.broken.get(n, (0.0, ""))[0] for n in names]
    if any(x > y for x, y in zip(ea, eb, strict=True)):
        return False
    return any(x < y for x, y in zip(ea, eb, strict=True)) or a.cost < b.cost


def choose(assessments: list[Assessment]) -> int:
    """Index of the best of ``assessments`` (``better``; the earliest among equals)."""
    best = 0
    for i in range(1, len(assessments)):
        if better(assessments[i], assessments[best]):
            best = i
    return best


def _scene_size(data: ProblemData) -> float:
    """The scene's size from the start [scene units]: the farthest of the goal, the
    interest point and the points (at least 1)."""
    pts = np.vstack([np.asarray(data.points, float).reshape(-1, 3),
                     np.reshape(data.goal, (1, 3)), np.reshape(data.interest, (1, 3))])
    return max(1.0, float(np.max(np.linalg.norm(pts - np.reshape(data.start, (1, 3)),
                                                axis=1))))


def _invalid(problem, x: np.ndarray, data: ProblemData) -> str:
    """Why the variables ``x`` are no plan ("" when they are one)."""
    if not np.all(np.isfinite(x)):
        return "its variables are not finite"
    P = problem.path(x, data.start, data.goal)
    far = float(np.max(np.linalg.norm(P - P[0], axis=1)))
    size = _scene_size(data)
    if far > FAR_FACTOR * size:
        return (f"a camera is {far:.3g} from the start, more than {FAR_FACTOR:g} times the "
                f"scene's size ({size:.3g})")
    R = np.asarray(problem.rotations(x, data), float)
    dev = np.max(np.abs(R @ R.transpose(0, 2, 1) - np.eye(3)), axis=(1, 2))
    det = np.linalg.det(R)
    bad = np.flatnonzero(~(dev <= ROTATION_ATOL) | ~(det > 0))
    if bad.size:
        j = int(bad[0])
        gap = float(np.linalg.norm(P[j] - np.asarray(data.interest, float)))
        return (f"camera {j}'s rotation is degenerate (det {det[j]:.3g}, |R R^T - I| "
                f"{dev[j]:.3g}; it is {gap:.3g} from the interest point)")
    return ""


def broken_constraints(problem, x: np.ndarray, data: ProblemData, p, bound: float) -> dict:
    """Each hard constraint the variables ``x`` break (see ``Assessment.broken``): the
    ellipsoid bound ``bound`` (when finite), every hard obstacle, ``camera.max_turn``
    (``problem.base.constraint_groups``), ``camera.pitch_limits``; ``x`` must be valid
    (``_invalid``)."""
    sh = problem.shape
    e = problem.evaluate("constraints", x, p)[0]
    out: dict = {}
    for key, label, rows in constraint_groups(sh):
        if rows.stop <= rows.start:
            continue
        top = float(np.max(e[rows]))
        if key == "bound":
            over = top - bound
            if over > HARD_TOL * max(1.0, bound):
                out[key] = (over, f"{label} (L = {bound:.6g}) by {over:.3g}")
        elif key == "max_turn":
            over = top - costs.turn_measure_of_angle(sh.max_turn)
            if over > HARD_TOL:
                turns = 2.0 * np.arcsin(np.clip(np.sqrt(np.maximum(e[rows], 0.0)) / 2.0,
                                                0.0, 1.0))
                j = int(np.argmax(turns))
                out[key] = (over, f"{label} ({sh.max_turn:.6g} rad): the turn from camera "
                                  f"{j} to {j + 1} is {turns[j]:.6g} rad")
        elif top > HARD_TOL:
            out[key] = (top, f"{label} by {top:.3g} inside its margin")
    lo, hi = problem.variable_bounds()
    if np.any(np.isfinite(lo) | np.isfinite(hi)):
        over_v = np.maximum(lo - x, x - hi)
        j = int(np.argmax(over_v))
        if over_v[j] > HARD_TOL:
            out["pitch_limits"] = (float(over_v[j]), "camera.pitch_limits "
                                   f"[{sh.pitch_limits[0]:.6g}, {sh.pitch_limits[1]:.6g}] rad "
                                   f"by {over_v[j]:.3g} rad (a pitch of {x[j]:.6g})")
    return out


def path_breaks(planner, w, data: ProblemData, bound: float = math.inf,
                n_free: int | None = None) -> dict:
    """``broken_constraints`` of the path ``w`` of ``planner`` (a ``Planner``) on ``data``
    (the data it was planned on) within the ellipsoid ``bound``: constraint -> a sentence;
    empty when it keeps every hard constraint (or is not finite)."""
    problem, _ = planner.problem_and_solver(n_free)
    data = planner.planning_data(data)
    x = np.asarray(problem.initial_variables(np.asarray(w, float), data), float).ravel()
    if not np.all(np.isfinite(x)):
        return {}
    found = broken_constraints(problem, x, data, problem.pack(data), bound)
    return {name: text for name, (_, text) in found.items()}


def assess(problem, name: str, w, data: ProblemData, p, hard_cost,
           bound: float = math.inf) -> Assessment:
    """The ``Assessment`` of the path ``w`` named ``name`` (``hard_cost(w)``: its hard C;
    ``p`` the packed parameters of the solve on ``data``, ``bound`` its ellipsoid bound)."""
    x = np.asarray(problem.initial_variables(np.asarray(w, float), data), float).ravel()
    with np.errstate(all="ignore"):
        why = _invalid(problem, x, data)
        if why:
            return Assessment(name, x, invalid=why)
        c = float(hard_cost(x))
        if not math.isfinite(c):
            return Assessment(name, x, invalid=f"its hard cost is not finite ({c})")
        return Assessment(name, x, broken=broken_constraints(problem, x, data, p, bound),
                          cost=c)


def _note(chosen: Assessment, plan: Assessment, start: Assessment) -> str:
    """Why the guard returned ``chosen`` (not the plan), or what it breaks."""
    parts = []
    if chosen is not plan:
        if plan.invalid:
            parts.append(f"the {PLAN} is no plan: {plan.invalid}")
        elif plan.broken and not (chosen.broken and set(plan.broken) <= set(chosen.broken)):
            parts.append(f"the {PLAN} breaks {plan.describe()}")
        elif not chosen.broken and chosen.cost == plan.cost:
            parts.append(f"the plan's hard-visibility cost equals the {chosen.name}'s "
                         f"({chosen.cost:.6e})")
        elif not plan.broken:
            parts.append(f"the {PLAN} is worse under the hard visibility test (C "
                         f"{plan.cost:.6e} > {chosen.cost:.6e} of the {chosen.name})")
        else:
            parts.append(f"the {PLAN} breaks {plan.describe()}, no less than the "
                         f"{chosen.name}")
        parts.append(f"the {chosen.name} is returned")
    if chosen.broken:
        also = " (the start path breaks it too)" if set(chosen.broken) <= set(start.broken) \
            else ""
        parts.append(f"the returned path breaks {chosen.describe()}{also}")
    return "; ".join(parts)


def never_worse(solver, sol: SolveResult, data: ProblemData, w_start, hard_cost,
                bound: float = math.inf, references=()) -> SolveResult:
    """``sol`` (solved by ``solver`` on ``data`` from ``w_start`` within the ellipsoid
    ``bound``) or the best of the references if ``sol`` is not better (``choose``), with
    ``improved``, ``note`` and, when the returned path breaks a hard constraint, status
    ``infeasible``.

    ``hard_cost(w)`` is the reported hard C of a path; ``references`` further
    ``Reference`` candidates after the start (``w_start``, named ``START``).
    ``extra["guard"]`` lists every candidate: ``{"name", "cost", "breaks", "invalid",
    "chosen"}``; ``extra["hard_cost"]`` is the returned path's C.
    """
    problem = solver.problem
    p = problem.pack(data)
    cands = [Reference(START, w_start), *references]
    assessed = [assess(problem, r.name, r.w, data, p, hard_cost, bound) for r in cands]
    plan = assess(problem, PLAN, sol.w, data, p, hard_cost, bound)
    assessed.append(plan)
    best = choose(assessed)
    chosen, start = assessed[best], assessed[0]
    guard = [{"name": a.name, "cost": a.cost if math.isfinite(a.cost) else None,
              "breaks": sorted(a.broken), "invalid": a.invalid, "chosen": i == best}
             for i, a in enumerate(assessed)]
    extra = {**sol.extra, "hard_cost": chosen.cost, "start_hard_cost": start.cost,
             "guard": guard}
    note = _note(chosen, plan, start)
    status = SolveStatus.INFEASIBLE if chosen.broken else sol.status
    if chosen is plan:
        sol.extra, sol.note = extra, note
        sol.improved, sol.status = True, status  # chosen over the start: strictly better
        return sol
    if plan.invalid and not np.all(np.isfinite(plan.x)):
        status = SolveStatus.NONFINITE if not chosen.broken else status
    out = solver.result(chosen.x, data, p, status, f"{sol.message}; {note}", sol.iterations,
                        sol.solve_time_s, sol.history, extra=extra)
    out.multistart, out.note = sol.multistart, note
    out.improved = best > 0  # a reference strictly better than the start
    return out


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
        return never_worse(self._solver, sol, data, w_start, self._hard_cost, bound)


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
