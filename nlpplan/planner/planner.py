"""The planner: prepare -> solve -> refine -> guard, for typed ``PlannerOptions``.

Ties ``problem`` (built once per shape and cached by waypoint count) to a ``solvers``
backend. A plan prepares the data (``prepare``: the criterion's weights, the subset),
solves (from one start or, with ``solver.multistart``, several), refines (``refine``: the
sharpness continuation) and guards (``guard``: never worse than its start under the hard
visibility test). Every reported number is ``report.plan_report``'s. ``PlanCallbacks``
let a caller follow and stop the solves without subclassing.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from nlpplan.codegen.backend import ProblemBuilder
from nlpplan.errors import ConfigError
from nlpplan.model import constraints as cons
from nlpplan.model import criteria
from nlpplan.planner import prepare as prep
from nlpplan.planner.guard import (
    Guarded,
    broken_constraints,
    check_endpoints,
    never_worse,
)
from nlpplan.planner.options import PlannerOptions
from nlpplan.planner.refine import CONTINUATION_STAGES, sharpen
from nlpplan.planner.report import PlanReport, plan_cost, plan_report, turning_value
from nlpplan.planner.staged import (
    carried_sharpness,
    simpler_planner,
    single_start,
    stages_of,
    with_single_start,
    with_stages,
)
from nlpplan.problem import ProblemData, ProblemShape
from nlpplan.problem.marginal import MarginalProblemData
from nlpplan.solvers import SOLVERS, IterationInfo, SolveResult, make_solver


def _nothing(*_args) -> None:
    """The default of every callback."""


@dataclass(frozen=True)
class PlanCallbacks:
    """What ``Planner.plan`` calls: ``interrupt()`` before and after every solve (raise
    there to stop, e.g. on a pending signal), ``solved(result)`` after every plan, and
    ``iteration(info)`` (``solvers.IterationInfo``: the solver, the iteration, the cost,
    step and gradient norms where the solver has them) at every iteration of every solve
    (the continuation's and the multistart's too); ``iteration`` returning True (or
    raising ``KeyboardInterrupt``) stops that solve with the status ``stopped`` and its
    last iterate (the guard still compares it with the start). None: not followed."""

    interrupt: Callable[[], None] = _nothing
    solved: Callable[[SolveResult], None] = _nothing
    iteration: Callable[[IterationInfo], bool | None] | None = None


def _visibility_data(model: str, params, globals_) -> dict:
    """``ProblemData``'s learned-model keywords for ``visibility.model`` (none for fov);
    ``ConfigError`` when ``learned`` has no parameters."""
    if model != "learned":
        return {}
    if params is None:
        raise ConfigError("visibility.model: learned needs the points' fitted visibility "
                          "parameters (Planner.data(visibility_params=(N, 7), "
                          "visibility_globals=(far_coef, axis_coef)), e.g. a COLMAP scene's "
                          "fit); a map without observations plans with visibility.model: fov")
    return {"visibility_params": params, "visibility_globals": globals_}


class Planner:
    """Plans view paths for one ``PlannerOptions`` and one number of points.

    Parameters
    ----------
    options : PlannerOptions
    n_points : N, points of the scene (planned on, or the ``cost.subset`` of them).
    callbacks : PlanCallbacks (default: none).
    builder : ``codegen.backend.ProblemBuilder`` (default: one of the solver options);
        planners sharing one share its point kernels (a session's, of every map size).
    """

    def __init__(self, options: PlannerOptions, n_points: int,
                 callbacks: PlanCallbacks | None = None,
                 builder: ProblemBuilder | None = None):
        if not isinstance(options, PlannerOptions):
            raise TypeError("Planner takes PlannerOptions (nlpplan.app.options.planner_options "
                            f"builds them from a config), got {type(options).__name__}")
        self.options = options
        self.callbacks = callbacks or PlanCallbacks()
        self.n_points = int(n_points)
        subset = options.cost.subset
        # Points each solve plans on (the problems' N).
        self.n_planned = self.n_points if subset is None else min(int(subset), self.n_points)
        self._cache: dict[int, tuple] = {}
        self.obstacles = options.obstacles.items
        self._simpler: Planner | None | bool = False  # simpler(): built when first asked
        self._single: Planner | None = None  # staged.single_start's, built when first needed
        sc = options.solver
        self.builder = builder or ProblemBuilder(sc.kernels, sc.compiled)

    # ------------------------------------------------------------------ problems
    def shape(self, n_free: int) -> ProblemShape:
        """The problem's shape for ``n_free`` waypoints (the options' groups)."""
        o, orient = self.options, self.options.orientation
        return ProblemShape(
            n_points=self.n_planned, n_free=int(n_free), intrinsics=o.intrinsics, up=o.up,
            residual_form=o.cost.residual, obstacles=self.obstacles,
            segment_samples=o.obstacles.segment_samples,
            measure=criteria.measure_of(o.cost.criterion),
            edge_inset=float(o.visibility.inset), orientation=orient.mode, pitch=orient.pitch,
            pitch_limits=tuple(orient.pitch_limits), goal_orientation=orient.goal,
            turning=o.turning, rig=o.rig, visibility_model=o.visibility.model,
            max_turn=float("inf") if orient.max_turn is None else float(orient.max_turn))

    def has_problem(self, n_free: int | None = None) -> bool:
        """Whether the problem of ``n_free`` free waypoints is built already."""
        return int(self.options.waypoints if n_free is None else n_free) in self._cache

    def problem_and_solver(self, n_free: int | None = None):
        """The (problem, solver) pair for ``n_free`` free waypoints, built once."""
        K = int(self.options.waypoints if n_free is None else n_free)
        if K not in self._cache:
            # codegen.backend: the kernels, CasADi's C (with the exact Hessian's if used), VM
            sc, shape = self.options.solver, self.shape(K)
            cls = SOLVERS.get(sc.name)
            default = cls.default_hessian(shape) if cls is not None else ""
            problem = self.builder.problem(shape, self.options.poses.mode,
                                           exact_hessian=(sc.hessian or default) == "exact")
            self._cache[K] = (problem, make_solver(sc.name, problem, sc))
            self._cache[K][1].on_iteration = self.callbacks.iteration
        return self._cache[K]

    @property
    def pose_aware(self) -> bool:
        """Whether the future poses are estimated (``poses.mode: estimated``)."""
        return self.options.poses.estimated

    # ------------------------------------------------------------------ prepare
    def data(self, points, prior6, start, goal, interest, start_rotation=None,
             goal_rotation=None, visibility_params=None, visibility_globals=None):
        """Parameter values for one solve, with the options' weights (and the pose prior,
        a ``MarginalProblemData``, with estimated poses); ``start_rotation`` the current
        camera's world-to-camera rotation (None: its look-at one), ``goal_rotation`` the
        goal's (None: ``orientation.goal_rotation``); ``visibility_params`` (N, 7),
        ``visibility_globals`` (2): the learned model's (needed by it, ignored by fov)."""
        o, c = self.options, self.options.cost
        if goal_rotation is None and o.orientation.goal_rotation is not None:
            goal_rotation = np.asarray(o.orientation.goal_rotation, dtype=float).reshape(3, 3)
        kw = dict(points=points, prior=prior6, start=start, goal=goal, interest=interest,
                  alpha=c.alpha, q=c.q, offset=c.offset, beta=c.beta,
                  sharpness=o.sharpness_px, sigma=o.sigma, gamma=c.gamma,
                  start_rotation=start_rotation, goal_rotation=goal_rotation,
                  **_visibility_data(o.visibility.model, visibility_params,
                                     visibility_globals))
        if self.pose_aware:
            rs, ps = o.poses.prior_sigma
            return MarginalProblemData(**kw, rotation_sigma=rs, position_sigma=ps)
        return ProblemData(**kw)

    def subset_indices(self, prior6: np.ndarray) -> np.ndarray:
        """``prepare.subset_indices`` for this planner's ``n_planned``."""
        return prep.subset_indices(prior6, self.n_planned)

    def criterion_data(self, data: ProblemData) -> ProblemData:
        """``prepare.criterion_data`` of the options' criterion."""
        return prep.criterion_data(self.options.cost.criterion, data)

    def planning_data(self, data: ProblemData) -> ProblemData:
        """``prepare.planning_data``: what a solve sees of ``data``."""
        return prep.planning_data(self.options.cost.criterion, self.n_planned, data)

    def criterion_prior(self, data: ProblemData) -> float:
        """``prepare.criterion_prior`` of the options' criterion."""
        return prep.criterion_prior(self.options.cost.criterion, data)

    def bounds(self, data: ProblemData, n_free: int | None = None) -> dict:
        """Both ellipsoid bounds of the straight initial path and the selected one [scene
        units]: ``{"kind", "L", "paper", "tight"}``. The tight bound needs ``d = 0`` in the
        paper; with an offset both add ``(M-1) d`` (see ``constraints``). With a subset they
        bound the problem solved, the subset's. A criterion without a lower bound
        (``d-opt``) has neither: both are ``inf``."""
        data = self.planning_data(data)
        problem, _ = self.problem_and_solver(n_free)
        w0 = np.asarray(problem.initial_variables(
            problem.straight_waypoints(data.start, data.goal), data), float).ravel()
        pd = problem.pack(data)  # packed once for both evaluations below
        _, u0_path, d0, phi0 = (float(v[0]) for v in problem.evaluate("cost", w0, pd))
        # Theorem 1 with the turning cost: every term of C is >= 0, so alpha D(P*) <= C(P0)
        # still holds with gamma T(P0) among the initial path's other terms.
        other0 = data.beta * phi0 + _turning_term(problem, w0, data)
        kw = dict(n_cameras=problem.shape.n_cameras, q=data.q, alpha=data.alpha,
                  offset=data.offset, d_initial=d0, beta_phi_initial=other0)
        paper, tight = math.inf, math.inf
        if criteria.has_lower_bound(self.options.cost.criterion):
            paper = cons.paper_bound(u_prior=self.criterion_prior(data), **kw)
            tight = cons.tight_bound(u_initial=u0_path, **kw)
        kind = self.options.bound
        L = {"paper": paper, "tight": tight, "none": math.inf}[kind]
        # Theorem 1 bounds C(P*) by C(P0) only for a feasible P0: when the straight path
        # violates a hard obstacle constraint no bound computed from it is valid.
        broken = broken_constraints(problem, w0, data, pd, math.inf)
        if broken:
            what = "; ".join(text for _, text in broken.values())
            return {"kind": kind, "L": math.inf, "paper": paper, "tight": tight,
                    "note": f"the straight path breaks {what}, so the ellipsoid bound is not "
                            "applied (it could cut off every feasible path)"}
        return {"kind": kind, "L": L, "paper": paper, "tight": tight}

    # ------------------------------------------------------------------ the pipeline
    def plan(self, data: ProblemData, w0=None, warm: SolveResult | None = None,
             n_free: int | None = None, bound: float | None = None,
             references=()) -> SolveResult:
        """Prepare, solve from ``w0`` (default: staged from the simpler model's plan,
        ``staged.stages_of``; the straight path for the simplest) inside the configured
        bound, refine and guard (``guard.never_worse``: against the start, the stages' plans
        and the ``references``, ``guard.Reference`` paths in this problem's variables).
        With ``solver.multistart: k > 0`` also from ``k`` paths sampled (seed
        ``options.seed``) in the ellipsoid (the tight one with ``bound: none``): the best
        is returned, every run listed in ``multistart``, each guarded against its start.
        With a subset the solve is on ``planning_data``, every report over all points."""
        self.check_endpoints(data)
        full = data
        data = self.planning_data(data)
        problem, solver = self.problem_and_solver(n_free)
        w0, stages, refs, plans, runs = stages_of(self, problem, solver, full, data, w0, warm,
                                                  n_free, bound)
        single, refs = single_start(self, full, stages, refs, n_free, bound)
        if w0 is None:
            w0 = problem.straight_waypoints(data.start, data.goal)
        bounds = None
        if bound is None:
            bounds = self.bounds(data, n_free)
            bound = bounds["L"]
        data, max_stages = carried_sharpness(data, stages, self.options)
        self.callbacks.interrupt()
        sol = with_stages(self._solve(problem, solver, full, data, w0, warm, bound, bounds,
                                      n_free, (*refs, *references), max_stages), stages,
                          self.options, plans, runs)
        sol = with_single_start(sol, single)
        self.callbacks.interrupt()
        self.callbacks.solved(sol)
        return sol

    def simpler(self) -> Planner | None:
        """``staged.simpler_planner`` of this planner, built once (None: simplest model)."""
        if self._simpler is False:
            self._simpler = simpler_planner(self)
        return self._simpler

    def _solve(self, problem, solver, full, data, w0, warm, bound, bounds, n_free, references,
               max_stages=CONTINUATION_STAGES):
        """Solve (one start or multistart), refine (at most ``max_stages`` re-solves) and
        guard (see ``plan``)."""
        o = self.options
        k = int(o.solver.multistart or 0)

        def hard(w):
            return self.hard_cost(w, full, n_free)

        def refine(s, d, b):
            return sharpen(problem, solver, s, d, b, o.visibility.gap_tol, max_stages)

        if k <= 0:
            sol = solver.solve(data, w0, bound, warm)
        else:
            from nlpplan.solvers.multistart import solve_multistart

            # multistart: every run is refined before the runs are ranked (a run that is
            # best before the continuation can end worse than another after it)
            guarded = Guarded(solver, hard, refine if o.visibility.continuation else None)
            sample_bound = bound
            if not math.isfinite(bound):
                sample_bound = (bounds or self.bounds(data, n_free))["tight"]
            if not math.isfinite(sample_bound):
                # No bound of the criterion (d-opt): sample within twice the straight length.
                sample_bound = 2.0 * float(np.linalg.norm(data.goal - data.start))
            sol = solve_multistart(guarded, data, w0, bound, k, seed=int(o.seed), warm=warm,
                                   sample_bound=sample_bound, time_limit=o.solver.time_limit)
        if o.visibility.continuation and k <= 0:
            sol = refine(sol, data, bound)
        return never_worse(solver, sol, data, solver.start_point(data, w0, warm), hard, bound,
                           references)

    # ------------------------------------------------------------------ reports
    def report(self, w, data: ProblemData, n_free: int | None = None,
               information: bool = False) -> PlanReport:
        """The ``PlanReport`` of a path (``report.plan_report``): hard visibility, over all
        points of ``data`` of positive weight; ``information``: with the per-point
        information (``PlanReport.information``, for figures)."""
        problem, _ = self.problem_and_solver(n_free)
        sigma = self.options.poses.prior_sigma if self.pose_aware else None
        return plan_report(problem, w, data, self.options.cost.criterion, self.obstacles,
                           sigma, information)

    def evaluate(self, w, data: ProblemData, n_free: int | None = None) -> dict:
        """``report(...).to_dict()``: the report as ``result.json`` holds it."""
        return self.report(w, data, n_free).to_dict()

    def hard_cost(self, w, data: ProblemData, n_free: int | None = None) -> float:
        """Hard-visibility ``C`` of the free waypoints ``w`` over all points of ``data``
        (the report's ``cost``, ``report.plan_cost``); ``inf`` for a non-finite ``w``."""
        w = np.asarray(w, float)
        if not np.all(np.isfinite(w)):
            return math.inf
        problem, _ = self.problem_and_solver(n_free)
        sigma = self.options.poses.prior_sigma if self.pose_aware else None
        c = plan_cost(problem, w, data, self.options.cost.criterion, sigma)
        return c if math.isfinite(c) else math.inf

    def sharpen(self, sol: SolveResult, data: ProblemData, bound: float,
                n_free: int | None = None) -> SolveResult:
        """``refine.sharpen``: the sharpness continuation from the plan ``sol``."""
        problem, solver = self.problem_and_solver(n_free)
        return sharpen(problem, solver, sol, data, bound, self.options.visibility.gap_tol)

    def check_endpoints(self, data: ProblemData) -> None:
        """``guard.check_endpoints`` of this planner's obstacles."""
        check_endpoints(self.obstacles, data)


def _turning_term(problem, w, data: ProblemData) -> float:
    """``gamma T`` of the cameras of ``w``; 0 when the problem has no turning term."""
    T = turning_value(problem, w, data)
    return 0.0 if T is None else float(data.gamma * T)
