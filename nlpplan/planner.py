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
the smaller K is.) In the problem's terms the subset keeps its points' weights ``rho_i`` and
takes the normalizer ``n_eff K / N`` (K by default).

Criteria (``cost.criterion``, ``model.criteria``): the problem minimizes
``U = (1/n_eff) sum_i rho_i c_i``; ``planning_data`` sets the weights of the criterion
from the prior of each solve (``relative-a``: ``rho_i = 1 / trace(L0_i^-1)`` times any
``point_weights`` of the data), ``evaluate`` reports the criterion (``criterion_value``)
beside the mean trace (``uncertainty``).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from nlpplan.codegen import compile_problem
from nlpplan.errors import ConfigError, SceneError
from nlpplan.model import constraints as cons
from nlpplan.model import cost as costs
from nlpplan.model import criteria, segments
from nlpplan.model.camera import Intrinsics
from nlpplan.model.information import (
    information_from_views,
    look_at_information,
    sharpness_from_edge,
    trace_inv_sym3_array,
)
from nlpplan.problem import ProblemData, ProblemShape, ViewPathProblem
from nlpplan.problem.marginal import MarginalProblemData, MarginalViewPathProblem
from nlpplan.solvers import SOLVERS, SolveResult, SolverOptions, SolveStatus, make_solver

BOUND_KINDS = ("paper", "tight", "none")
POSE_MODES = ("known", "estimated")  # PlannerOptions.poses (cost.poses)
HARD_TOL = cons.HARD_TOL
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
    criterion : uncertainty criterion U, one of ``model.criteria.CRITERIA`` (default
        ``a-opt``, the mean trace); ``d-opt`` needs ``bound: none``.
    poses : ``"known"`` future camera poses (``ViewPathProblem``) or ``"estimated"`` with
        the points (``MarginalViewPathProblem``: U is the marginal mean trace).
    pose_prior_sigma : (rotation [rad], position [scene units]) prior standard deviations
        of every future camera's pose with ``poses: estimated``.
    orientation, pitch, pitch_limits, goal_orientation : how the cameras turn (see
        ``ProblemShape``; angles [rad]).
    gamma : weight of the turning cost ``T`` (``model.cost.turning_cost``), >= 0: the cost
        is ``C = U + alpha D + beta Phi + gamma T``.
    max_turn : the largest rotation between consecutive cameras [rad] (IPOPT, SQP), or
        None.
    goal_rotation : the goal camera's world-to-camera rotation (3 x 3) with
        ``goal_orientation: given`` (``Planner.data``'s default), else None.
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
    criterion: str = "a-opt"
    poses: str = "known"
    pose_prior_sigma: tuple[float, float] = (0.02, 0.2)
    orientation: str = "look-at"
    pitch: float = 0.0
    pitch_limits: tuple[float, float] = (-1.2, 1.2)
    goal_orientation: str = "look-at"
    gamma: float = 0.0
    max_turn: float | None = None
    goal_rotation: tuple | None = None

    def __post_init__(self):
        if self.bound not in BOUND_KINDS:
            raise ConfigError(f"bound must be one of {BOUND_KINDS}, got {self.bound!r}")
        criteria.check_criterion(self.criterion)
        if self.bound != "none" and not criteria.LOWER_BOUND[self.criterion]:
            raise ConfigError(
                f"bound: {self.bound} needs a lower bound of the criterion (Theorem 1), and "
                f"cost.criterion {self.criterion!r} (mean log det of the covariances) has "
                "none: use bound: none, or a criterion with one (a-opt, relative-a)")
        if self.sharpness is not None and not self.sharpness > 0:
            raise ConfigError(f"visibility.sharpness must be > 0, got {self.sharpness!r}")
        if not self.gap_tol > 0:
            raise ConfigError(f"visibility.gap_tol must be > 0, got {self.gap_tol!r}")
        sharpness_from_edge(self.intrinsics, self.edge)  # validates edge
        if self.poses not in POSE_MODES:
            raise ConfigError(f"cost.poses must be one of {POSE_MODES}, got {self.poses!r}")
        sig = tuple(float(s) for s in self.pose_prior_sigma)
        if len(sig) != 2 or not all(math.isfinite(s) and s > 0 for s in sig):
            raise ConfigError("cost.pose_prior_sigma must be two positive numbers [rad, scene "
                              f"units], got {self.pose_prior_sigma!r}")
        object.__setattr__(self, "pose_prior_sigma", sig)
        if self.poses == "estimated" and self.criterion not in ("a-opt", "relative-a"):
            raise ConfigError(
                f"cost.criterion {self.criterion!r} with cost.poses: estimated: the marginal "
                "(pose-aware) problem has the criteria linear in the covariances only; use "
                "cost.criterion: a-opt or relative-a, or cost.poses: known")
        object.__setattr__(self, "up", tuple(float(u) for u in self.up))
        object.__setattr__(self, "obstacles", tuple(self.obstacles))

    @property
    def sharpness_px(self) -> float:
        """The sharpness the solves start from [1/px]: ``sharpness`` if given, else the
        one of ``edge`` for this camera."""
        if self.sharpness is not None:
            return float(self.sharpness)
        return sharpness_from_edge(self.intrinsics, self.edge)


def turn_angles(rotations) -> np.ndarray:
    """The rotation angle [rad] between consecutive cameras of ``rotations`` (M, 3, 3):
    ``2 asin(sqrt(phi) / 2)`` of ``cost.turn_measures`` (M - 1)."""
    Rs = [ca.DM(R) for R in np.asarray(rotations, dtype=float)]
    phi = np.asarray(costs.turn_measures(Rs)).ravel()
    return 2.0 * np.arcsin(np.clip(np.sqrt(np.maximum(phi, 0.0)) / 2.0, 0.0, 1.0))


def hard_violations(problem, e) -> np.ndarray:
    """The hard constraints' values minus their upper bounds (> 0: violated) from the
    constraint values ``e`` of ``problem``: the hard obstacle constraints and, with
    ``camera.max_turn``, the turns (the first K rows, the ellipsoid sums, are left out)."""
    e = np.asarray(e, dtype=float).ravel()
    K = problem.shape.n_free
    return e[K:] - problem.constraint_upper(0.0)[K:]


def prior_uncertainty(prior6: np.ndarray) -> float:
    """``U_0 = (1/N) sum_i trace(L0_i^-1)``: the uncertainty with the prior alone."""
    return float(np.mean(trace_inv_sym3_array(prior6)))


@dataclass
class PlanningData(ProblemData):
    """``ProblemData`` as a solve sees it (``Planner.planning_data``): the criterion's
    weights set, the subset chosen. A marker, so that preparing it again changes nothing."""


@dataclasses.dataclass
class MarginalPlanningData(MarginalProblemData, PlanningData):
    """``MarginalProblemData`` as a solve sees it (the marker of ``PlanningData``)."""


def _prepared(data: ProblemData, **changes) -> ProblemData:
    """``data`` with ``changes``, marked prepared; keeps the pose prior of a
    ``MarginalProblemData``."""
    cls = MarginalPlanningData if isinstance(data, MarginalProblemData) else PlanningData
    kw = {f.name: getattr(data, f.name) for f in dataclasses.fields(cls) if f.init}
    kw["prior"] = data.prior6
    return cls(**{**kw, **changes})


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
            segment_samples=o.segment_samples, measure=criteria.MEASURE[o.criterion],
            edge_inset=float(o.inset),
            orientation=o.orientation, pitch=o.pitch, pitch_limits=tuple(o.pitch_limits),
            goal_orientation=o.goal_orientation,
            turning=bool(o.gamma > 0 or o.max_turn is not None),
            max_turn=float("inf") if o.max_turn is None else float(o.max_turn),
        )

    def has_problem(self, n_free: int | None = None) -> bool:
        """Whether the problem of ``n_free`` free waypoints is built already."""
        return int(self.options.waypoints if n_free is None else n_free) in self._cache

    def problem_and_solver(self, n_free: int | None = None):
        """The (problem, solver) pair for ``n_free`` free waypoints, built once."""
        K = int(self.options.waypoints if n_free is None else n_free)
        if K not in self._cache:
            # solver.compiled (None: wherever a C compiler is found): compiled C, cached; the
            # exact Hessian's library compiles alongside when the solver will use it.
            sc = self.options.solver
            kind = MarginalViewPathProblem if self.pose_aware else ViewPathProblem
            base = kind(self.shape(K))
            cls = SOLVERS.get(sc.name)
            default = cls.default_hessian(base.shape) if cls is not None else ""
            problem = compile_problem(base, sc.compiled,
                                      exact_hessian=(sc.hessian or default) == "exact")
            self._cache[K] = (problem, make_solver(sc.name, problem, sc))
        return self._cache[K]

    @property
    def pose_aware(self) -> bool:
        """Whether the future poses are estimated (``poses: estimated``)."""
        return self.options.poses == "estimated"

    def data(self, points, prior6, start, goal, interest, start_rotation=None,
             goal_rotation=None) -> ProblemData:
        """Parameter values for one solve, with the options' weights (and the pose prior,
        a ``MarginalProblemData``, with ``poses: estimated``); ``start_rotation`` the
        current camera's world-to-camera rotation (None: its look-at one),
        ``goal_rotation`` the goal's (None: the options' ``goal_rotation``)."""
        o = self.options
        if goal_rotation is None and o.goal_rotation is not None:
            goal_rotation = np.asarray(o.goal_rotation, dtype=float).reshape(3, 3)
        kw = dict(points=points, prior=prior6, start=start, goal=goal, interest=interest,
                  alpha=o.alpha, q=o.q, offset=o.offset, beta=o.beta, sharpness=o.sharpness_px,
                  sigma=o.sigma, gamma=o.gamma, start_rotation=start_rotation,
                  goal_rotation=goal_rotation)
        if self.pose_aware:
            rs, ps = o.pose_prior_sigma
            return MarginalProblemData(**kw, rotation_sigma=rs, position_sigma=ps)
        return ProblemData(**kw)

    def subset_indices(self, prior6: np.ndarray) -> np.ndarray:
        """Indices (sorted) of the ``n_planned`` points with the largest prior uncertainty
        ``trace(L0_i^-1)`` (ties by index); all points without ``subset``."""
        n = prior6.shape[0]
        if self.n_planned >= n:
            return np.arange(n)
        t = trace_inv_sym3_array(prior6)
        return np.sort(np.argsort(-t, kind="stable")[:self.n_planned])

    def criterion_data(self, data: ProblemData) -> ProblemData:
        """``data`` with the criterion's weights (``criteria.criterion_weights`` of its
        prior times its ``point_weights``); ``data`` itself for ``a-opt`` and ``d-opt``."""
        if self.options.criterion != "relative-a" or isinstance(data, PlanningData):
            return data
        rho = criteria.criterion_weights("relative-a", data.prior6, data.point_weights)
        return _prepared(data, point_weights=rho)

    def planning_data(self, data: ProblemData) -> ProblemData:
        """What a solve sees: ``data`` with the criterion's weights, or its ``cost.subset``
        most uncertain points with alpha and beta scaled by N/K and the normalizer by K/N
        (see the module notes). Preparing it twice changes nothing."""
        if isinstance(data, PlanningData):
            return data
        data = self.criterion_data(data)
        n = data.points.shape[0]
        if self.n_planned >= n:
            return data
        idx = self.subset_indices(data.prior6)
        scale = n / self.n_planned
        rho = None if data.point_weights is None else data.point_weights[idx]
        n_eff = None if data.n_effective is None else data.n_effective * self.n_planned / n
        return _prepared(data, points=data.points[idx], prior=data.prior6[idx],
                         alpha=data.alpha * scale, beta=data.beta * scale, point_weights=rho,
                         n_effective=n_eff)

    def criterion_prior(self, data: ProblemData) -> float:
        """``U_0``: the criterion with the prior alone, at ``data``'s weights (the
        criterion's included: 1 for ``relative-a``)."""
        if self.options.criterion == "a-opt" and data.point_weights is None \
                and data.n_effective is None:
            return prior_uncertainty(data.prior6)  # the default, computed as it always was
        data = self.criterion_data(data)
        return criteria.criterion_value(criteria.MEASURE[self.options.criterion], data.prior6,
                                        data.point_weights, data.n_effective)

    def bounds(self, data: ProblemData, n_free: int | None = None) -> dict:
        """Both ellipsoid bounds of the straight initial path and the selected one [scene
        units]: ``{"kind", "L", "paper", "tight"}``. The tight bound needs ``d = 0`` in the
        paper; with an offset both add ``(M-1) d`` (see ``constraints``). With
        ``cost.subset`` they bound the problem solved, the subset's. A criterion without a
        lower bound (``d-opt``) has neither: both are ``inf``."""
        data = self.planning_data(data)
        problem, _ = self.problem_and_solver(n_free)
        w0 = ca.DM(problem.initial_variables(problem.straight_waypoints(data.start, data.goal),
                                             data))
        pd = ca.DM(problem.pack(data))  # packed and converted once for both calls below
        _, u0_path, d0, phi0 = (float(v) for v in problem.cost(w0, pd))
        # Theorem 1 with the turning cost: every term of C is >= 0, so alpha D(P*) <= C(P0)
        # still holds with gamma T(P0) among the initial path's other terms.
        other0 = data.beta * phi0 + self.turning_term(problem, np.asarray(w0).ravel(), data)
        kw = dict(n_cameras=problem.shape.n_cameras, q=data.q, alpha=data.alpha,
                  offset=data.offset, d_initial=d0, beta_phi_initial=other0)
        paper, tight = math.inf, math.inf
        if criteria.LOWER_BOUND[self.options.criterion]:
            paper = cons.paper_bound(u_prior=self.criterion_prior(data), **kw)
            tight = cons.tight_bound(u_initial=u0_path, **kw)
        kind = self.options.bound
        L = {"paper": paper, "tight": tight, "none": math.inf}[kind]
        # Theorem 1 bounds C(P*) by C(P0) only for a feasible P0: when the straight path
        # violates a hard obstacle constraint no bound computed from it is valid.
        e, _ = problem.constraints(w0, pd)
        if np.any(hard_violations(problem, e) > 0):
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
        terms) is on the subset chosen from ``data``'s prior (``planning_data``).

        Never worse than the start: the solver minimizes the smooth cost, so its path can be
        worse under the hard visibility test (``evaluate``, over all points) than the path it
        started from. Then that start path is returned, with ``improved`` False and a
        ``note`` giving both hard costs; this holds for each multistart run (against its own
        start) and for the chosen best (against ``w0``).
        With ``continuation`` the result is sharpened (``sharpen``) before that check; with
        multistart every run is, before the best is chosen.
        """
        self.check_endpoints(data)
        full = data
        data = self.planning_data(data)
        problem, solver = self.problem_and_solver(n_free)
        if w0 is None:
            w0 = problem.straight_waypoints(data.start, data.goal)
        bounds = None
        if bound is None:
            bounds = self.bounds(data, n_free)
            bound = bounds["L"]
        k = int(self.options.solver.multistart or 0)
        # multistart: every run is sharpened before the runs are ranked (a run that is best
        # before the continuation can end worse than another after it)
        guarded = _NeverWorse(self, solver, full, n_free,
                              sharpen=bool(self.options.continuation and k > 0))
        if k <= 0:
            sol = solver.solve(data, w0, bound, warm)
        else:
            from nlpplan.solvers.multistart import solve_multistart

            sample_bound = bound
            if not math.isfinite(bound):
                sample_bound = (bounds or self.bounds(data, n_free))["tight"]
            if not math.isfinite(sample_bound):
                # No bound of the criterion (d-opt): sample within twice the straight length.
                sample_bound = 2.0 * float(np.linalg.norm(data.goal - data.start))
            sol = solve_multistart(guarded, data, w0, bound, k, seed=int(self.options.seed),
                                   warm=warm, sample_bound=sample_bound,
                                   time_limit=self.options.solver.time_limit)
        if self.options.continuation and k <= 0:
            sol = self.sharpen(sol, data, bound, n_free)
        return guarded.check(sol, data, solver.start_point(data, w0, warm))

    def hard_cost(self, w, data: ProblemData, n_free: int | None = None) -> float:
        """Hard-visibility ``C`` of the free waypoints ``w`` over all points of ``data``
        (``evaluate``'s ``cost``); ``inf`` for a non-finite ``w``."""
        w = np.asarray(w, float)
        if not np.all(np.isfinite(w)):
            return math.inf
        c = self.evaluate(w, data, n_free)["cost"]
        return c if math.isfinite(c) else math.inf

    def check_endpoints(self, data: ProblemData) -> None:
        """Raise ``SceneError`` if the start or the goal is inside the margin of a hard
        obstacle: no path can then keep it (the constraints would make every solve
        infeasible). Soft obstacles may hold them: their potential there is a constant of
        the cost, and the path is still pushed out of them."""
        for i, ob in enumerate(self.obstacles):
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

    def smooth_hard_gap(self, sol: SolveResult, data: ProblemData,
                        n_free: int | None = None) -> dict:
        """The plan ``sol`` (solved on ``data``, already ``planning_data``) under both
        visibilities: ``{"sharpness", "smooth", "hard", "gap"}`` with the smooth cost at
        ``data.sharpness`` [1/px], the hard cost over the planned points and
        ``gap = |smooth - hard| / hard`` [-]."""
        problem, _ = self.problem_and_solver(n_free)
        _, _, D, Phi, V, _ = problem.evaluate_hard(np.asarray(sol.w, float),
                                                   problem.pack(data))
        hard = float(V) + data.alpha * float(D) + data.beta * float(Phi) \
            + self.turning_term(problem, np.asarray(sol.w, float), data)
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
        ``cost`` C = V + alpha D + beta Phi with V the criterion; ``criterion`` (its name),
        ``criterion_value`` V, ``criterion_prior`` V_0 (the prior alone) and
        ``relative_criterion`` V / V_0; ``path`` (M x 3). Over all points of ``data`` (also
        with ``cost.subset``) of positive weight; for ``a-opt`` V = U. With obstacles also
        ``segment_clearance``: per obstacle the exact smallest signed distance over every
        segment of the path (``segments.path_segment_clearance``)."""
        problem, _ = self.problem_and_solver(n_free)
        w = problem.initial_variables(np.asarray(w, float), data)
        full = self.criterion_data(data)
        if data.points.shape[0] == problem.shape.n_points:
            U, _, D, Phi, V, _ = problem.evaluate_hard(w, problem.pack(full))
        else:
            U, D, Phi, V = self._evaluate_all(problem, w, full)
        U, D, Phi, V = float(U), float(D), float(Phi), float(V)
        active = full.weights() > 0
        u0 = prior_uncertainty(data.prior6 if active.all() else data.prior6[active])
        v0 = self.criterion_prior(full)
        path = problem.path(w, data.start, data.goal)
        turning = self.turning_term(problem, w, data)
        report = {
            "path": path.tolist(),
            "rotations": problem.rotations(w, data).tolist(),
            "uncertainty": U, "relative_uncertainty": U / u0, "path_cost": D,
            "obstacle_cost": Phi,
            "cost": V + data.alpha * D + data.beta * Phi + turning if problem.shape.turning
            else V + data.alpha * D + data.beta * Phi,
            "criterion": self.options.criterion, "criterion_value": V,
            "criterion_prior": v0, "relative_criterion": V / v0,
        }
        if problem.shape.turning:
            report["turning_cost"] = self.turning_term(problem, w, data, weight=1.0)  # T
            report["turns"] = turn_angles(problem.rotations(w, data)).tolist()
        if self.obstacles:
            report["segment_clearance"] = segments.path_segment_clearance(path, self.obstacles)
        if self.pose_aware:
            report.update(self._pose_aware_report(problem, w, data, U, D, Phi))
        return report

    def _pose_aware_report(self, problem, w, data: ProblemData, U: float, D: float,
                           Phi: float) -> dict:
        """With ``poses: estimated``: ``uncertainty`` is the marginal U (the problem's hard
        evaluation, or ``model.marginal.marginal_uncertainty`` over all points with
        ``cost.subset``) and ``uncertainty_known_poses`` the known-pose U of the same path;
        U_0 is the same under both models (no future image: the poses do not touch the
        points)."""
        from nlpplan.model.marginal import marginal_uncertainty

        o = self.options
        cams = problem.path(w, data.start, data.goal)[1:]
        rotations = list(problem.rotations(w, data)[1:])  # the planned ones (or look-at)
        m = marginal_uncertainty(o.intrinsics, data.points, data.prior6, rotations, list(cams),
                                 data.sigma, *o.pose_prior_sigma, visibility="hard")
        if data.points.shape[0] != problem.shape.n_points:
            U = m["U"]
        u0 = prior_uncertainty(data.prior6)
        cost = U + data.alpha * D + data.beta * Phi + self.turning_term(problem, w, data)
        return {"uncertainty": U, "relative_uncertainty": U / u0,
                "cost": cost, "criterion_value": U,
                "relative_criterion": U / u0,
                "uncertainty_known_poses": m["U_known"],
                "relative_uncertainty_known_poses": m["U_known"] / u0,
                "pose_prior_sigma": list(o.pose_prior_sigma)}

    @staticmethod
    def turning_term(problem, w, data: ProblemData, weight: float | None = None) -> float:
        """``gamma T`` of the cameras of ``w`` (``model.cost.turning_cost``; ``weight``
        instead of ``data.gamma`` when given); 0 when the problem has no turning term."""
        if not problem.shape.turning:
            return 0.0
        g = data.gamma if weight is None else weight
        Rs = [ca.DM(R) for R in problem.rotations(problem.initial_variables(w, data), data)]
        return float(g * float(costs.turning_cost(Rs)))

    def _evaluate_all(self, problem, w: np.ndarray, data: ProblemData):
        """``(U, D, Phi, V)`` over all points of ``data`` for a problem built on a subset:
        the same formulas (hard visibility, guarded look-at poses, the problem's path
        terms, ``criteria``) evaluated point-vectorized instead of through the problem's
        fixed-size map."""
        cams = problem.path(w, data.start, data.goal)[1:]
        if problem.shape.n_theta:  # the rotations the problem optimized
            L = data.prior6 + information_from_views(
                problem.shape.intrinsics, data.points, problem.rotations(w, data)[1:], cams,
                data.sigma, "hard")
        else:
            L = data.prior6 + look_at_information(problem.shape.intrinsics, data.points, cams,
                                                  data.interest, problem.shape.up, data.sigma,
                                                  "hard", check=False)
        wp = np.asarray(w, dtype=float)[: 3 * problem.shape.n_free]  # the waypoints
        terms = problem.path_terms.call({"w": wp, "start": data.start, "goal": data.goal,
                                         "q": data.q, "offset": data.offset})
        active = data.weights() > 0
        V = criteria.criterion_value(problem.shape.measure, L, data.point_weights,
                                     data.n_effective)
        return (float(np.mean(trace_inv_sym3_array(L[active]))), float(terms["D"]),
                float(np.sum(np.square(np.asarray(terms["psi"])))), V)


class _NeverWorse:
    """A solver whose ``solve`` returns its start path when the solver's path is worse
    under the hard visibility test (``Planner.plan``); everything else is the solver's.
    With ``sharpen`` each solve is followed by the sharpness continuation
    (``Planner.sharpen``) before that check: multistart then ranks finished plans."""

    def __init__(self, planner: Planner, solver, full: ProblemData, n_free,
                 sharpen: bool = False):
        self._planner, self._solver, self._full, self._n_free = planner, solver, full, n_free
        self._sharpen = sharpen
        self.problem = solver.problem  # what multistart reads besides solve and start_point

    def start_point(self, data: ProblemData, w0=None, warm: SolveResult | None = None):
        """The solver's start point (``Solver.start_point``)."""
        return self._solver.start_point(data, w0, warm)

    def solve(self, data: ProblemData, w0=None, bound: float = math.inf,
              warm: SolveResult | None = None) -> SolveResult:
        w_start = self._solver.start_point(data, w0, warm)
        sol = self._solver.solve(data, w_start, bound, warm)
        if self._sharpen:
            sol = self._planner.sharpen(sol, data, bound, self._n_free)
        return self.check(sol, data, w_start)

    def check(self, sol: SolveResult, data: ProblemData, w_start) -> SolveResult:
        """``sol`` with ``improved`` set, or the start path if ``sol`` is worse: a path that
        violates a hard obstacle constraint is worse than one that does not, then the hard
        C decides. A start that violates one is no plan to fall back to: ``sol`` stays."""
        p = self._solver.problem.pack(data)
        c_start = self._planner.hard_cost(w_start, self._full, self._n_free)
        c_sol = self._planner.hard_cost(sol.w, self._full, self._n_free)
        v_start, v_sol = self._violation(w_start, p), self._violation(sol.w, p)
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
        out = self._solver.result(w_start, data, p, status, f"{sol.message}; {note}",
                                  sol.iterations, sol.solve_time_s, sol.history,
                                  extra=sol.extra)
        out.multistart, out.improved, out.note = sol.multistart, False, note
        out.extra["hard_cost"] = c_start
        return out

    def _violation(self, w, p) -> float:
        """Largest hard-obstacle constraint value of ``w`` (<= 0: feasible; ``inf`` for a
        non-finite ``w``) [scene units]."""
        problem = self._solver.problem
        if not np.all(np.isfinite(w)):
            return math.inf
        obst = hard_violations(problem, problem.constraints(np.asarray(w, float), p)[0])
        return float(obst.max()) if obst.size else -math.inf
