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
from nlpplan.model.information import look_at_information, trace_inv_sym3_array
from nlpplan.problem import ProblemData, ProblemShape, ViewPathProblem
from nlpplan.problem.marginal import MarginalProblemData, MarginalViewPathProblem
from nlpplan.solvers import SOLVERS, SolveResult, SolverOptions, make_solver

BOUND_KINDS = ("paper", "tight", "none")
POSE_MODES = ("known", "estimated")  # PlannerOptions.poses (cost.poses)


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
    sharpness : visibility sharpness [1/px].
    segment_samples : obstacle samples per path segment.
    obstacles : the built obstacle objects (``model.obstacles.build_obstacles``).
    bound : ellipsoid bound applied, one of ``BOUND_KINDS``.
    solver : the solver's options.
    seed : seed of the multistart samples.
    waypoints : free waypoints K of a plan (when a call does not give ``n_free``).
    poses : ``"known"`` future camera poses (``ViewPathProblem``) or ``"estimated"`` with
        the points (``MarginalViewPathProblem``: U is the marginal mean trace).
    pose_prior_sigma : (rotation [rad], position [scene units]) prior standard deviations
        of every future camera's pose with ``poses: estimated``.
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
    sharpness: float = 0.1
    segment_samples: int = 4
    obstacles: tuple = ()
    bound: str = "tight"
    solver: SolverOptions = field(default_factory=SolverOptions)
    seed: int = 0
    waypoints: int = 4
    poses: str = "known"
    pose_prior_sigma: tuple[float, float] = (0.02, 0.2)

    def __post_init__(self):
        if self.bound not in BOUND_KINDS:
            raise ValueError(f"bound must be one of {BOUND_KINDS}, got {self.bound!r}")
        if self.poses not in POSE_MODES:
            raise ValueError(f"cost.poses must be one of {POSE_MODES}, got {self.poses!r}")
        sig = tuple(float(s) for s in self.pose_prior_sigma)
        if len(sig) != 2 or not all(math.isfinite(s) and s > 0 for s in sig):
            raise ValueError("cost.pose_prior_sigma must be two positive numbers [rad, scene "
                             f"units], got {self.pose_prior_sigma!r}")
        object.__setattr__(self, "pose_prior_sigma", sig)
        object.__setattr__(self, "up", tuple(float(u) for u in self.up))
        object.__setattr__(self, "obstacles", tuple(self.obstacles))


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
            segment_samples=o.segment_samples,
        )

    def problem_and_solver(self, n_free: int | None = None):
        """The (problem, solver) pair for ``n_free`` free waypoints, built once."""
        K = int(self.options.waypoints if n_free is None else n_free)
        if K not in self._cache:
            # solver.compiled (None: wherever a C compiler is found): compiled C, cached; the
            # exact Hessian's library compiles alongside when the solver will use it.
            sc = self.options.solver
            default = getattr(SOLVERS.get(sc.name), "hessians", ("",))[0]
            kind = MarginalViewPathProblem if self.pose_aware else ViewPathProblem
            problem = compile_problem(kind(self.shape(K)), sc.compiled,
                                      exact_hessian=(sc.hessian or default) == "exact")
            self._cache[K] = (problem, make_solver(sc.name, problem, sc))
        return self._cache[K]

    @property
    def pose_aware(self) -> bool:
        """Whether the future poses are estimated (``poses: estimated``)."""
        return self.options.poses == "estimated"

    def data(self, points, prior6, start, goal, interest) -> ProblemData:
        """Parameter values for one solve, with the options' weights (and the pose prior,
        a ``MarginalProblemData``, with ``poses: estimated``)."""
        o = self.options
        kw = dict(points=points, prior=prior6, start=start, goal=goal, interest=interest,
                  alpha=o.alpha, q=o.q, offset=o.offset, beta=o.beta, sharpness=o.sharpness,
                  sigma=o.sigma)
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

    def planning_data(self, data: ProblemData) -> ProblemData:
        """What a solve sees: ``data``, or its ``cost.subset`` most uncertain points with
        alpha and beta scaled by N/K (see the module notes)."""
        n = data.points.shape[0]
        if self.n_planned >= n:
            return data
        idx = self.subset_indices(data.prior6)
        scale = n / self.n_planned
        # replace keeps the data's type and its other fields (the pose prior)
        return dataclasses.replace(data, points=data.points[idx], prior=data.prior6[idx],
                                   alpha=data.alpha * scale, beta=data.beta * scale)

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
        terms) is on the subset chosen from ``data``'s prior (``planning_data``).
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
            return solver.solve(data, w0, bound, warm)
        from nlpplan.solvers.multistart import solve_multistart

        sample_bound = bound
        if not math.isfinite(bound):
            sample_bound = (bounds or self.bounds(data, n_free))["tight"]
        return solve_multistart(solver, data, w0, bound, k, seed=int(self.options.seed),
                                warm=warm, sample_bound=sample_bound,
                                time_limit=self.options.solver.time_limit)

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
        report = {
            "path": problem.path(w, data.start, data.goal).tolist(),
            "uncertainty": U, "relative_uncertainty": U / u0, "path_cost": D,
            "obstacle_cost": Phi, "cost": U + data.alpha * D + data.beta * Phi,
        }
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
        from nlpplan.model.camera import rotation_numeric
        from nlpplan.model.marginal import marginal_uncertainty

        o = self.options
        cams = problem.path(w, data.start, data.goal)[1:]
        rotations = [rotation_numeric(p, data.interest, o.up) for p in cams]
        m = marginal_uncertainty(o.intrinsics, data.points, data.prior6, rotations, list(cams),
                                 data.sigma, *o.pose_prior_sigma, visibility="hard")
        if data.points.shape[0] != problem.shape.n_points:
            U = m["U"]
        u0 = prior_uncertainty(data.prior6)
        return {"uncertainty": U, "relative_uncertainty": U / u0,
                "cost": U + data.alpha * D + data.beta * Phi,
                "uncertainty_known_poses": m["U_known"],
                "relative_uncertainty_known_poses": m["U_known"] / u0,
                "pose_prior_sigma": list(o.pose_prior_sigma)}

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
