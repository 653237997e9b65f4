"""The planner: the problems and solver of typed ``PlannerOptions``, the bound, and
hard-visibility reports.

Ties ``problem`` (built once per shape and cached by waypoint count) to a ``solvers``
backend; ``nlpplan.app.options.planner_options`` builds the options from a config.
Everything a report needs (``evaluate``) uses the hard visibility test, while the solver
minimizes the smooth cost.

Feature subsets (``cost.subset: K``, the paper's section 6.1 suggestion for real time):
every solve plans on the K points whose prior is the most uncertain (largest
``trace(L0_i^-1)``), chosen afresh from the prior of that solve, so the problem is built for
K points whatever N is; ``evaluate`` still reports U over all N points. The subset's traces
keep their weight 1/N in the cost (the problem's U averages over its K points, so alpha and
beta are scaled by N/K instead): the subset problem approximates the full cost, whose
variable part the most uncertain points dominate, and alpha keeps its meaning. (Averaging
over the K points alone would weigh U by N/K against the path: a longer, more detoured path
the smaller K is.)
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from nlpplan.codegen import compile_problem
from nlpplan.model import constraints as cons
from nlpplan.model.camera import Intrinsics
from nlpplan.model.information import (
    look_at_information,
    sharpness_from_edge,
    trace_inv_sym3_array,
)
from nlpplan.problem import ProblemData, ProblemShape, ViewPathProblem
from nlpplan.solvers import SOLVERS, SolveResult, SolverOptions, make_solver

BOUND_KINDS = ("paper", "tight", "none")
# Sharpness continuation (``PlannerOptions.continuation``): at most this many warm re-solves,
# each this many times sharper than the one before.
CONTINUATION_STAGES = 4
CONTINUATION_FACTOR = 4.0


@dataclass(frozen=True)
class PlannerOptions:
    """Everything the planner reads (typed; ``nlpplan.app.options.planner_options`` builds
    it from a config).

    Attributes
    ----------
    intrinsics : the planning camera.
    up : world up direction of the look-at cameras.
    sigma : pixel noise [px].
    alpha, q, offset, beta : weights of ``C = U + alpha D + beta Phi``, the path exponent and
        the segment offset d [scene units].
    residual : path residual form, one of ``model.cost.RESIDUAL_FORMS``.
    subset : plan on this many most uncertain points (None: all), see the module notes.
    sharpness : visibility sharpness [1/px]; None (the default): from ``edge``.
    edge : ramp width of the smooth visibility as a fraction of the image diagonal [-]
        (``information.sharpness_from_edge``), used when ``sharpness`` is None.
    inset : centre of the logistic edges inside the image border [ramp widths]
        (``information.visibility_weight``).
    continuation : re-solve warm at sharper visibility (``CONTINUATION_FACTOR`` times, at
        most ``CONTINUATION_STAGES`` times) until the smooth cost of the plan is within
        ``gap_tol`` of its hard cost (see ``Planner.plan``).
    gap_tol : relative smooth-vs-hard cost gap ``|C_smooth - C_hard| / C_hard`` [-] that
        ends the continuation.
    segment_samples : obstacle samples per path segment.
    obstacles : the built obstacle objects (``model.obstacles.build_obstacles``).
    bound : ellipsoid bound applied, one of ``BOUND_KINDS``.
    solver : the solver's options.
    seed : seed of the multistart samples.
    waypoints : free waypoints K of a plan (when a call does not give ``n_free``).
    """

    intrinsics: Intrinsics
    up: tuple[float, float, float] = (0.0, 0.0, 1.0)
    sigma: float = 1.0
    alpha: float = 1e-7
    q: float = 2.0
    offset: float = 0.0
    beta: float = 1.0
    residual: str = "vector"
    subset: int | None = None
    sharpness: float | None = None
    edge: float = 0.05
    inset: float = 0.5
    continuation: bool = True
    gap_tol: float = 2e-3
    segment_samples: int = 4
    obstacles: tuple = ()
    bound: str = "tight"
    solver: SolverOptions = field(default_factory=SolverOptions)
    seed: int = 0
    waypoints: int = 4

    def __post_init__(self):
        if self.bound not in BOUND_KINDS:
            raise ValueError(f"bound must be one of {BOUND_KINDS}, got {self.bound!r}")
        if self.sharpness is not None and not self.sharpness > 0:
            raise ValueError(f"visibility.sharpness must be > 0, got {self.sharpness!r}")
        if not self.gap_tol > 0:
            raise ValueError(f"visibility.gap_tol must be > 0, got {self.gap_tol!r}")
        sharpness_from_edge(self.intrinsics, self.edge)  # validates edge
        object.__setattr__(self, "up", tuple(float(u) for u in self.up))
        object.__setattr__(self, "obstacles", tuple(self.obstacles))

    @property
    def sharpness_px(self) -> float:
        """The sharpness the solves start from [1/px]: ``sharpness`` if given, else the
        one of ``edge`` for this camera."""
        if self.sharpness is not None:
            return float(self.sharpness)
        return sharpness_from_edge(self.intrinsics, self.edge)


def prior_uncertainty(prior6: np.ndarray) -> float:
    """``U_0 = (1/N) sum_i trace(L0_i^-1)``: the uncertainty with the prior alone."""
    return float(np.mean(trace_inv_sym3_array(prior6)))


class Planner:
    """Plans view paths for one config and one number of points.

    Parameters
    ----------
    options : PlannerOptions
    n_points : N, points of the scene (planned on, or the ``subset`` of them).
    """

    def __init__(self, options: PlannerOptions, n_points: int):
        if not isinstance(options, PlannerOptions):
            raise TypeError("Planner takes PlannerOptions (nlpplan.app.options.planner_options "
                            f"builds them from a config), got {type(options).__name__}")
        self.options = options
        self.n_points = int(n_points)
        subset = options.subset
        # Points each solve plans on (the problems' N).
        self.n_planned = self.n_points if subset is None else min(int(subset), self.n_points)
        self._cache: dict[int, tuple[ViewPathProblem, object]] = {}
        self.obstacles = options.obstacles

    def shape(self, n_free: int) -> ProblemShape:
        o = self.options
        return ProblemShape(
            n_points=self.n_planned, n_free=int(n_free), intrinsics=o.intrinsics, up=o.up,
            residual_form=o.residual, obstacles=self.obstacles,
            segment_samples=o.segment_samples, edge_inset=float(o.inset),
        )

    def problem_and_solver(self, n_free: int | None = None):
        """The (problem, solver) pair for ``n_free`` free waypoints, built once."""
        K = int(self.options.waypoints if n_free is None else n_free)
        if K not in self._cache:
            # solver.compiled (None: wherever a C compiler is found): compiled C, cached; the
            # exact Hessian's library compiles alongside when the solver will use it.
            sc = self.options.solver
            default = getattr(SOLVERS.get(sc.name), "hessians", ("",))[0]
            problem = compile_problem(ViewPathProblem(self.shape(K)), sc.compiled,
                                      exact_hessian=(sc.hessian or default) == "exact")
            self._cache[K] = (problem, make_solver(sc.name, problem, sc))
        return self._cache[K]

    def data(self, points, prior6, start, goal, interest) -> ProblemData:
        """Parameter values for one solve, with the options' weights."""
        o = self.options
        return ProblemData(points=points, prior=prior6, start=start, goal=goal, interest=interest,
                           alpha=o.alpha, q=o.q, offset=o.offset, beta=o.beta,
                           sharpness=o.sharpness_px, sigma=o.sigma)

    def subset_indices(self, prior6: np.ndarray) -> np.ndarray:
        """Indices (sorted) of the ``n_planned`` points with the largest prior uncertainty
        ``trace(L0_i^-1)`` (ties by index); all points without ``subset``."""
        n = prior6.shape[0]
        if self.n_planned >= n:
            return np.arange(n)
        t = trace_inv_sym3_array(prior6)
        return np.sort(np.argsort(-t, kind="stable")[:self.n_planned])

    def planning_data(self, data: ProblemData) -> ProblemData:
        """What a solve sees: ``data``, or its ``cost.subset`` most uncertain points with
        alpha and beta scaled by N/K (see the module notes)."""
        n = data.points.shape[0]
        if self.n_planned >= n:
            return data
        idx = self.subset_indices(data.prior6)
        scale = n / self.n_planned
        return ProblemData(points=data.points[idx], prior=data.prior6[idx], start=data.start,
                           goal=data.goal, interest=data.interest, alpha=data.alpha * scale,
                           q=data.q, offset=data.offset, beta=data.beta * scale,
                           sharpness=data.sharpness, sigma=data.sigma)

    def bounds(self, data: ProblemData, n_free: int | None = None) -> dict:
        """Both ellipsoid bounds of the straight initial path and the selected one [scene
        units]: ``{"kind", "L", "paper", "tight"}``. The tight bound needs ``d = 0`` in the
        paper; with an offset both add ``(M-1) d`` (see ``constraints``). With
        ``cost.subset`` they bound the problem solved, the subset's."""
        data = self.planning_data(data)
        problem, _ = self.problem_and_solver(n_free)
        w0 = ca.DM(problem.straight_waypoints(data.start, data.goal))
        pd = ca.DM(problem.pack(data))  # packed and converted once for both calls below
        _, u0_path, d0, phi0 = (float(v) for v in problem.cost(w0, pd))
        kw = dict(n_cameras=problem.shape.n_cameras, q=data.q, alpha=data.alpha,
                  offset=data.offset, d_initial=d0, beta_phi_initial=data.beta * phi0)
        paper = cons.paper_bound(u_prior=prior_uncertainty(data.prior6), **kw)
        tight = cons.tight_bound(u_initial=u0_path, **kw)
        kind = self.options.bound
        L = {"paper": paper, "tight": tight, "none": math.inf}[kind]
        # Theorem 1 bounds C(P*) by C(P0) only for a feasible P0: when the straight path
        # violates a hard obstacle constraint no bound computed from it is valid.
        e, _ = problem.constraints(w0, pd)
        if np.any(np.asarray(e).ravel()[problem.shape.n_free:] > 0):
            return {"kind": kind, "L": math.inf, "paper": paper, "tight": tight,
                    "note": "the straight path violates a hard obstacle constraint, so the "
                            "ellipsoid bound is not applied (it could cut off every feasible "
                            "path)"}
        return {"kind": kind, "L": L, "paper": paper, "tight": tight}

    def plan(self, data: ProblemData, w0=None, warm: SolveResult | None = None,
             n_free: int | None = None, bound: float | None = None) -> SolveResult:
        """Solve from ``w0`` (default: the straight path) inside the configured bound.

        With ``solver.multistart: k > 0`` also from ``k`` initial paths sampled (seed
        ``options.seed``) inside the ellipsoid (the tight one when ``bound: none``); the best
        result is returned and every run is listed in its ``multistart`` field (see
        ``multistart.solve_multistart``). With ``cost.subset`` the solve (and its cost
        terms) is on the subset chosen from ``data``'s prior (``planning_data``). With
        ``continuation`` the (best) result is then sharpened (``sharpen``).
        """
        data = self.planning_data(data)
        problem, solver = self.problem_and_solver(n_free)
        if w0 is None:
            w0 = problem.straight_waypoints(data.start, data.goal)
        bounds = None
        if bound is None:
            bounds = self.bounds(data, n_free)
            bound = bounds["L"]
        k = int(self.options.solver.multistart or 0)
        if k <= 0:
            sol = solver.solve(data, w0, bound, warm)
        else:
            from nlpplan.solvers.multistart import solve_multistart

            sample_bound = bound
            if not math.isfinite(bound):
                sample_bound = (bounds or self.bounds(data, n_free))["tight"]
            sol = solve_multistart(solver, data, w0, bound, k, seed=int(self.options.seed),
                                   warm=warm, sample_bound=sample_bound,
                                   time_limit=self.options.solver.time_limit)
        return self.sharpen(sol, data, bound, n_free) if self.options.continuation else sol

    def smooth_hard_gap(self, sol: SolveResult, data: ProblemData,
                        n_free: int | None = None) -> dict:
        """The plan ``sol`` (solved on ``data``, already ``planning_data``) under both
        visibilities: ``{"sharpness", "smooth", "hard", "gap"}`` with the smooth cost at
        ``data.sharpness`` [1/px], the hard cost over the planned points and
        ``gap = |smooth - hard| / hard`` [-]."""
        problem, _ = self.problem_and_solver(n_free)
        U, _, D, Phi = problem.evaluate_hard(np.asarray(sol.w, float), problem.pack(data))
        hard = float(U) + data.alpha * float(D) + data.beta * float(Phi)
        return {"sharpness": float(data.sharpness), "smooth": float(sol.cost), "hard": hard,
                "gap": abs(float(sol.cost) - hard) / hard}

    def sharpen(self, sol: SolveResult, data: ProblemData, bound: float,
                n_free: int | None = None) -> SolveResult:
        """Continuation in the sharpness from the plan ``sol`` (solved on ``data``).

        While the smooth-vs-hard gap of the plan exceeds ``gap_tol``, re-solve from it with
        a ``CONTINUATION_FACTOR`` times sharper visibility (at most ``CONTINUATION_STAGES``
        times). Returns, among the stages within ``gap_tol``, the one of least hard cost
        (the last stage if none is), with the iterations, times and cost histories of all
        stages summed; ``extra["continuation"]`` lists every stage's ``smooth_hard_gap``
        and iterations; ``multistart`` stays the first solve's list.
        """
        _, solver = self.problem_and_solver(n_free)
        stages = [(sol, {**self.smooth_hard_gap(sol, data, n_free),
                         "iterations": sol.iterations})]
        for _ in range(CONTINUATION_STAGES):
            if stages[-1][1]["gap"] <= self.options.gap_tol:
                break
            data = dataclasses.replace(data, prior=data.prior6,
                                       sharpness=data.sharpness * CONTINUATION_FACTOR)
            nxt = solver.solve(data, stages[-1][0].w, bound, None)
            stages.append((nxt, {**self.smooth_hard_gap(nxt, data, n_free),
                                 "iterations": nxt.iterations}))
        within = [st for st in stages if st[1]["gap"] <= self.options.gap_tol]
        best = min(within, key=lambda st: st[1]["hard"])[0] if within else stages[-1][0]
        history = [c for st, _ in stages for c in st.history]
        return dataclasses.replace(
            best, iterations=sum(st.iterations for st, _ in stages),
            solve_time_s=sum(st.solve_time_s for st, _ in stages), history=history,
            extra={**best.extra, "continuation": [info for _, info in stages]},
            multistart=sol.multistart)

    def evaluate(self, w, data: ProblemData, n_free: int | None = None) -> dict:
        """Report of a path with the hard visibility test: ``uncertainty`` U,
        ``relative_uncertainty`` U/U_0, ``path_cost`` D, ``obstacle_cost`` Phi and
        ``cost`` C = U + alpha D + beta Phi; ``path`` (M x 3). Over all points of ``data``,
        also with ``cost.subset``."""
        problem, _ = self.problem_and_solver(n_free)
        w = np.asarray(w, float)
        if data.points.shape[0] == problem.shape.n_points:
            U, _, D, Phi = problem.evaluate_hard(w, problem.pack(data))
        else:
            U, D, Phi = self._evaluate_all(problem, w, data)
        U, D, Phi = float(U), float(D), float(Phi)
        u0 = prior_uncertainty(data.prior6)
        return {
            "path": problem.path(w, data.start, data.goal).tolist(),
            "uncertainty": U, "relative_uncertainty": U / u0, "path_cost": D,
            "obstacle_cost": Phi, "cost": U + data.alpha * D + data.beta * Phi,
        }

    def _evaluate_all(self, problem, w: np.ndarray, data: ProblemData):
        """``(U, D, Phi)`` over all points of ``data`` for a problem built on a subset: the
        same formulas (hard visibility, guarded look-at poses, the problem's path terms)
        evaluated point-vectorized instead of through the problem's fixed-size map."""
        cams = problem.path(w, data.start, data.goal)[1:]
        L = data.prior6 + look_at_information(problem.shape.intrinsics, data.points, cams,
                                              data.interest, problem.shape.up, data.sigma,
                                              "hard", check=False)
        terms = problem.path_terms.call({"w": w, "start": data.start, "goal": data.goal,
                                         "q": data.q, "offset": data.offset})
        return (float(np.mean(trace_inv_sym3_array(L))), float(terms["D"]),
                float(np.sum(np.square(np.asarray(terms["psi"])))))
