"""Multi-start: seeded initial paths inside the ellipsoid bound, each solved.

Theorem 1 confines every path with a cost below the initial path's to the ellipsoid
``|w - start| + |w - goal| <= L``, so that is where the paper suggests sampling initial paths
to find and compare several local minima (end of section 3.3). ``solve_multistart`` solves
from the given start and from ``count`` sampled ones, returns the best, and lists every run
in ``SolveResult.multistart`` (JSON-ready, for ``result.json``).
"""

from __future__ import annotations

import math
import time

import numpy as np

from nlpplan.errors import SolverError
from nlpplan.model.constraints import TINY, Ellipsoid
from nlpplan.solvers.base import Solver, SolveResult, SolveStatus

SAMPLINGS = ("detour", "uniform")
FEASIBILITY_RTOL = 1e-9  # a run is feasible when e <= ub + this max(1, |ub|)
SAME_TOL = 1e-4  # default same_tol: runs closer than this (relative) found one minimum
MIN_SCALE = 1e-12  # floor of the start-goal distance that scales same_tol [scene units]


def sample_initial_paths(start, goal, bound: float, n_free: int, count: int, seed: int = 0,
                         mode: str = "detour") -> np.ndarray:
    """``count`` initial paths with every waypoint inside the ellipsoid of ``bound``.

    Parameters
    ----------
    start, goal : (3,) path ends [scene units].
    bound : ellipsoid bound L [scene units], finite.
    n_free : K, free waypoints per path.
    count : number of paths.
    seed : seed of the random generator (same seed, same paths).
    mode : "detour" (default): the polyline start -> v -> goal through a point ``v``
        uniform in the ellipsoid, with the waypoints equally spaced along it (a plausible
        path: a detour towards some region); "uniform": every waypoint independently uniform
        in the ellipsoid (wilder, mostly zig-zag paths).

    Returns
    -------
    (count, 3K) free waypoints; inside the ellipsoid because it is convex.
    """
    if mode not in SAMPLINGS:
        raise SolverError(f"multistart sampling must be one of {SAMPLINGS}, got {mode!r}")
    if not math.isfinite(bound):
        raise SolverError("multistart samples inside the ellipsoid bound and needs a finite L "
                         "(bound: paper or tight)")
    ell = Ellipsoid(start, goal, bound)
    rng = np.random.default_rng(seed)
    if mode == "uniform":
        return ell.sample(rng, count * n_free).reshape(count, 3 * n_free)
    s, g = ell.start, ell.goal
    vias = ell.sample(rng, count)
    frac = np.arange(1, n_free + 1) / (n_free + 1)
    paths = np.empty((count, n_free, 3))
    for i, v in enumerate(vias):
        l1, l2 = np.linalg.norm(v - s), np.linalg.norm(g - v)
        total = max(l1 + l2, TINY)
        arc = frac * total
        first = arc <= l1
        t1 = np.where(first, arc / max(l1, TINY), 0.0)
        t2 = np.where(first, 0.0, (arc - l1) / max(l2, TINY))
        paths[i] = np.where(first[:, None], s + t1[:, None] * (v - s), v + t2[:, None] * (g - v))
    return ell.project(paths.reshape(-1, 3)).reshape(count, 3 * n_free)  # rounding only


def random_headings(problem, data, x: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """``x`` (the full variables) with every oriented camera turned to a heading uniform in
    [-pi, pi) about the world up: for ``yaw`` and ``yaw-pitch`` the heading itself (the
    pitch kept), for ``free`` the rotation vector ``a R_j u`` (a turn by ``a`` about the
    up vector ``u``, in the camera's axes, from its current rotation ``R_j``; exact from
    the look-at start where ``v = 0``)."""
    sh = problem.shape
    x = np.array(x, dtype=float)
    n, dof = 3 * sh.n_free, sh.orientation_dof
    a = rng.uniform(-math.pi, math.pi, sh.n_oriented)
    if sh.orientation in ("yaw", "yaw-pitch"):
        x[n::dof] = a
    elif sh.orientation == "free":
        up = np.asarray(sh.up, dtype=float) / np.linalg.norm(sh.up)
        R = problem.rotations(x, data)[1:1 + sh.n_oriented]
        x[n:] = (a[:, None] * (R @ up)).ravel()
    return x


def _feasible(solver: Solver, w: np.ndarray, p, bound: float) -> bool:
    e = np.asarray(solver.problem.constraints(w, p)[0]).ravel()
    ub = solver.problem.constraint_upper(bound)
    return bool(np.all(e <= ub + FEASIBILITY_RTOL * np.maximum(1.0, np.abs(ub))))


def _rank(r: SolveResult) -> float:
    """What the best run minimizes: the hard-visibility cost where the solver reports it
    (a smooth cost can rank a run first whose plan is worse under the hard test)."""
    c = r.extra.get("hard_cost") if r.extra else None
    return float(c) if c is not None and math.isfinite(c) else float(r.cost)


def _starts(solver, data, w0, L_sample: float, count: int, seed: int, mode: str) -> list:
    """``w0`` and ``count`` initial paths sampled inside ``L_sample`` (with random headings
    when the cameras have orientation variables)."""
    problem = solver.problem
    starts = [w0]
    if count > 0:
        starts += list(sample_initial_paths(data.start, data.goal, L_sample,
                                            problem.shape.n_free, count, seed, mode))
    if count > 0 and problem.shape.n_theta:  # sampled starts also sample the headings
        rng = np.random.default_rng([seed, 1])
        starts[1:] = [random_headings(problem, data, problem.initial_variables(ws, data), rng)
                      for ws in starts[1:]]
    return starts


def _same_as(problem, results: list, entries: list, tol: float):
    """The index of the first earlier run that reached the last run's minimum (the same
    waypoints within ``tol``, max-norm), or None."""
    r = results[-1]
    n = 3 * problem.shape.n_free
    for j, other in enumerate(results[:-1]):
        if other is not None and np.max(np.abs(other.w[:n] - r.w[:n])) <= tol:
            return entries[j]["same_as"] if entries[j]["same_as"] is not None else j
    return None


def _entry(entry: dict, r: SolveResult, same) -> dict:
    """``entry`` of one run completed from its result ``r``."""
    entry.update(status=r.status.value, cost=r.cost, uncertainty=r.uncertainty,
                 path_cost=r.path_cost, iterations=r.iterations,
                 solve_time_s=r.solve_time_s, path=r.path.tolist(), same_as=same,
                 best=False, improved=r.improved, **({"note": r.note} if r.note else {}),
                 **({"hard_cost": r.extra["hard_cost"]} if "hard_cost" in r.extra else {}))
    return entry


def solve_multistart(solver: Solver, data, w0, bound: float, count: int, seed: int = 0,
                     warm: SolveResult | None = None, sample_bound: float | None = None,
                     time_limit: float | None = None, mode: str = "detour",
                     same_tol: float = SAME_TOL) -> SolveResult:
    """Solve from ``w0`` and from ``count`` sampled initial paths; return the best.

    Parameters
    ----------
    solver : any ``Solver``.
    data : ``ProblemData`` of the solve.
    w0 : (3K,) the primary start (warm-started with ``warm``); sampled starts are cold.
    bound : ellipsoid bound L the solves respect [scene units] (``inf`` for none).
    count : K_ms, extra starts.
    seed : sampling seed.
    sample_bound : L to sample in when ``bound`` is infinite (e.g. the tight bound).
    time_limit : total wall time [s]; starts not begun by then are reported as skipped
        (each solve also obeys the solver's own ``time_limit``).
    mode : sampling mode, see ``sample_initial_paths``.
    same_tol : two runs found the same minimum when their waypoints differ by at most
        ``same_tol`` times the start-goal distance (max-norm).

    Returns
    -------
    The best run's ``SolveResult`` (lowest cost among the runs with a finite cost whose path
    satisfies the constraints; the primary run if none does; the cost is the hard-visibility
    ``extra["hard_cost"]`` where the solver reports it, as the planner's never-worse guard
    does, else the solver's smooth cost), with ``solve_time_s`` the total
    wall time, ``extra["multistart_best"]`` its index, ``extra["multistart_runs"]`` every
    distinct minimum's ``(index, w, rotations)`` (the run's variables and
    ``SolveResult.rotations``, for a richer model's guard; not JSON) and ``multistart`` one
    entry per run:
    ``{"start", "cost", "uncertainty", "path_cost", "status", "iterations", "solve_time_s",
    "path" (M x 3), "initial_path" (M x 3), "same_as", "best", "improved"}`` (and "note"
    when the solver's result says why it is its start) where ``same_as`` is the
    index of the first run that reached the same minimum (``None`` for a new one) and
    ``path``/``cost`` are ``None`` for a skipped start. The runs' distinct minima are the
    entries with ``same_as`` ``None``.
    """
    t0 = time.perf_counter()
    problem = solver.problem
    p = problem.pack(data)
    L_sample = bound if math.isfinite(bound) else sample_bound
    if L_sample is None or not math.isfinite(L_sample):
        raise SolverError("multistart needs a finite bound to sample in: pass sample_bound")
    starts = _starts(solver, data, solver.start_point(data, w0, warm), L_sample, count, seed,
                     mode)
    scale = max(float(np.linalg.norm(data.goal - data.start)), MIN_SCALE)
    results: list[SolveResult | None] = []
    entries: list[dict] = []
    for i, ws in enumerate(starts):
        entry = {"start": i, "initial_path": problem.path(ws, data.start, data.goal).tolist()}
        if i > 0 and time_limit is not None and time.perf_counter() - t0 >= time_limit:
            results.append(None)
            entry.update(status="skipped", cost=None, uncertainty=None, path_cost=None,
                         iterations=0, solve_time_s=0.0, path=None, same_as=None, best=False)
            entries.append(entry)
            continue
        r = solver.solve(data, ws, bound, warm if i == 0 else None)
        results.append(r)
        entries.append(_entry(entry, r, _same_as(problem, results, entries, same_tol * scale)))
    eligible = [i for i, r in enumerate(results)
                if r is not None and math.isfinite(r.cost) and r.status != SolveStatus.NONFINITE
                and _feasible(solver, r.w, p, bound)]
    best = min(eligible, key=lambda i: _rank(results[i])) if eligible else 0
    entries[best]["best"] = True
    out = results[best]
    out.solve_time_s = time.perf_counter() - t0
    out.message = f"multistart: best of {len(starts)} starts is start {best}; {out.message}"
    runs = [(i, r.w, r.rotations) for i, (r, e) in enumerate(zip(results, entries, strict=True))
            if r is not None and e["same_as"] is None]
    out.extra = {**out.extra, "multistart_best": best, "multistart_runs": runs}
    out.multistart = entries
    return out
