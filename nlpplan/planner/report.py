"""One report of a path: ``plan_report(problem, x, data, ...) -> PlanReport``.

Every reported number uses the hard visibility test over all points of ``data`` (also
when the problem was built on a ``cost.subset``), and the cost is composed by
``model.cost.total_cost`` (the one composition of ``C = V + alpha D + beta Phi + gamma
T``). The planner, its never-worse guard, the session, the receding loop and the app read
a ``PlanReport``; ``PlanReport.to_dict`` is what ``result.json`` holds.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import casadi as ca
import numpy as np

from nlpplan.model import cost as costs
from nlpplan.model import criteria, segments
from nlpplan.model.information import (
    information_from_views,
    look_at_information,
    trace_inv_sym3_array,
)
from nlpplan.model.rig import rig_information, rig_poses
from nlpplan.model.visibility_model import learned_information
from nlpplan.planner.prepare import criterion_data, criterion_prior, prior_uncertainty
from nlpplan.problem import ProblemData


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


def violation(problem, x, p) -> float:
    """Largest hard constraint value of ``x`` at the packed parameters ``p`` (<= 0:
    feasible; ``-inf`` without hard constraints, ``inf`` for a non-finite ``x``)."""
    if not np.all(np.isfinite(x)):
        return math.inf
    obst = hard_violations(problem, problem.evaluate("constraints", x, p)[0])
    return float(obst.max()) if obst.size else -math.inf


def turning_value(problem, x, data: ProblemData) -> float | None:
    """``T`` (``model.cost.turning_cost``) of the cameras of ``x``; None when the problem
    has no turning term."""
    if not problem.shape.turning:
        return None
    Rs = [ca.DM(R) for R in problem.rotations(problem.initial_variables(x, data), data)]
    return float(costs.turning_cost(Rs))


def hard_cost(V, D, Phi, T, data: ProblemData) -> float:
    """``model.cost.total_cost`` with ``data``'s weights."""
    return float(costs.total_cost(V, D, Phi, T, data.alpha, data.beta, data.gamma))


@dataclass
class PlanReport:
    """A path under the hard visibility test.

    path : (M, 3) start to goal; rotations : (M, 3, 3) world-to-camera.
    uncertainty : U, the mean trace of the point covariances (the marginal one with
        estimated poses) [scene unit^2]; relative_uncertainty : U / U_0.
    traces : (N,) per-point covariance traces (hard, every point of the data; the marginal
        ones with estimated poses) [scene unit^2].
    information : (N, 6) SYM3 information of every point after the path's future images
        with their poses known (``point_information``), where asked for (``plan_report``'s
        ``information``; the figures' ellipsoids), else None.
    criterion, criterion_value, criterion_prior, relative_criterion : the criterion's name,
        V, V_0 (the prior alone) and V / V_0.
    path_cost : D; obstacle_cost : Phi; turning_cost : T (None without the turning term);
        cost : hard C; smooth_cost : C at the smooth visibility of the solve, where known.
    turns : angles between consecutive cameras [rad] (with the turning term);
    segment_clearance : per obstacle the exact smallest signed distance over every segment.
    violation : the largest hard constraint value (obstacles, turns; <= 0 feasible; None
        for a problem built on a subset).
    uncertainty_known_poses, relative_uncertainty_known_poses, pose_prior_sigma : with
        estimated poses.
    rig_views : with a rig (``rotations`` are then the body's): per camera on the path a
        list over the rig's cameras of ``{"rotation": world-to-camera 3 x 3, "centre"}``.
    """

    path: np.ndarray
    rotations: np.ndarray
    uncertainty: float
    relative_uncertainty: float
    path_cost: float
    obstacle_cost: float
    cost: float
    criterion: str
    criterion_value: float
    criterion_prior: float
    relative_criterion: float
    traces: np.ndarray | None = None
    turning_cost: float | None = None
    turns: list | None = None
    segment_clearance: list | None = None
    violation: float | None = None
    smooth_cost: float | None = None
    uncertainty_known_poses: float | None = None
    relative_uncertainty_known_poses: float | None = None
    pose_prior_sigma: list | None = None
    rig_views: list | None = None
    information: np.ndarray | None = None

    def to_dict(self) -> dict:
        """The report as ``result.json`` holds it (plain lists; the optional entries only
        where they apply; no per-point arrays)."""
        out = {"path": np.asarray(self.path).tolist(),
               "rotations": np.asarray(self.rotations).tolist(),
               "uncertainty": self.uncertainty,
               "relative_uncertainty": self.relative_uncertainty,
               "path_cost": self.path_cost, "obstacle_cost": self.obstacle_cost,
               "cost": self.cost, "criterion": self.criterion,
               "criterion_value": self.criterion_value,
               "criterion_prior": self.criterion_prior,
               "relative_criterion": self.relative_criterion}
        if self.turning_cost is not None:
            out["turning_cost"], out["turns"] = self.turning_cost, self.turns
        if self.segment_clearance is not None:
            out["segment_clearance"] = self.segment_clearance
        if self.rig_views is not None:
            out["rig_views"] = self.rig_views
        if self.pose_prior_sigma is not None:
            out["uncertainty_known_poses"] = self.uncertainty_known_poses
            out["relative_uncertainty_known_poses"] = self.relative_uncertainty_known_poses
            out["pose_prior_sigma"] = self.pose_prior_sigma
        return out


def point_information(problem, x: np.ndarray, data: ProblemData) -> np.ndarray:
    """(N, 6) SYM3 information of every point of ``data`` after the future cameras of the
    variables ``x``: the prior plus each camera's (each rig camera's) hard-visibility
    information with the problem's rotations (guarded look-at poses), point-vectorized
    (any N: also the points a subset problem leaves out). With known poses its
    ``trace_inv_sym3_array`` is the problem's hard per-point traces."""
    sh = problem.shape
    cams = problem.path(x, data.start, data.goal)[1:]
    if sh.learned:  # every view's information times its detection probability
        params, (far, axis) = data.visibility()
        return data.prior6 + learned_information(sh.intrinsics, data.points,
                                                 problem.rotations(x, data)[1:], cams,
                                                 data.sigma, params, far, axis, sh.rig)
    if sh.rig:  # every camera of the rig at the body poses
        return data.prior6 + rig_information(sh.rig, data.points,
                                             problem.rotations(x, data)[1:], cams, data.sigma,
                                             "hard")
    if sh.n_theta or sh.goal_orientation == "given":  # the rotations of the problem
        return data.prior6 + information_from_views(sh.intrinsics, data.points,
                                                    problem.rotations(x, data)[1:], cams,
                                                    data.sigma, "hard")
    return data.prior6 + look_at_information(sh.intrinsics, data.points, cams, data.interest,
                                             sh.up, data.sigma, "hard", check=False)


def _all_points(problem, x: np.ndarray, data: ProblemData):
    """``(U, D, Phi, V, traces)`` over all points of ``data`` for a problem built on a
    subset: the same formulas (``point_information``, the problem's path terms,
    ``criteria``) evaluated point-vectorized instead of through the problem's fixed-size
    map."""
    sh = problem.shape
    L = point_information(problem, x, data)
    wp = np.asarray(x, dtype=float)[: 3 * sh.n_free]  # the waypoints
    terms = problem.path_terms.call({"w": wp, "start": data.start, "goal": data.goal,
                                     "q": data.q, "offset": data.offset})
    active = data.weights() > 0
    V = criteria.criterion_value(sh.measure, L, data.point_weights, data.n_effective)
    traces = trace_inv_sym3_array(L)
    return (float(np.mean(traces[active])), float(terms["D"]),
            float(np.sum(np.square(np.asarray(terms["psi"])))), V, traces)


def _estimated_poses(report: PlanReport, problem, x, data: ProblemData, pose_sigma,
                     subset: bool) -> None:
    """With estimated poses: ``uncertainty`` is the marginal U (the problem's hard
    evaluation, or ``model.marginal.marginal_uncertainty`` over all points with a subset),
    ``uncertainty_known_poses`` the known-pose U of the same path; U_0 is the same under
    both models (no future image: the poses do not touch the points)."""
    from nlpplan.model.marginal import marginal_uncertainty

    cams = problem.path(x, data.start, data.goal)[1:]
    rotations = list(problem.rotations(x, data)[1:])  # the planned ones (or look-at)
    m = marginal_uncertainty(problem.shape.intrinsics, data.points, data.prior6, rotations,
                             list(cams), data.sigma, *pose_sigma, visibility="hard",
                             rig=problem.shape.rig)
    U = m["U"] if subset else report.uncertainty
    if subset:  # every point's marginal trace (the problem's cover its subset only)
        report.traces = np.asarray(m["traces"], dtype=float)
    u0 = prior_uncertainty(data.prior6)
    T = turning_value(problem, x, data)
    report.uncertainty, report.relative_uncertainty = U, U / u0
    report.cost = hard_cost(U, report.path_cost, report.obstacle_cost,
                            0.0 if T is None else T, data)
    report.criterion_value, report.relative_criterion = U, U / u0
    report.uncertainty_known_poses = m["U_known"]
    report.relative_uncertainty_known_poses = m["U_known"] / u0
    report.pose_prior_sigma = list(pose_sigma)


def _hard_terms(problem, x: np.ndarray, data: ProblemData, criterion: str):
    """``(problem, full, p, (U, D, Phi, V), traces)`` of the variables ``x`` on all points
    of ``data`` under the hard test: ``problem`` on all of them where it can be (the
    kernels' ``with_points``), ``full`` the criterion's data, ``p`` its packed parameters
    (None when only ``_all_points`` can evaluate them)."""
    full = criterion_data(criterion, data)
    subset = data.points.shape[0] != problem.shape.n_points
    if subset and problem.with_points(data.points.shape[0]) is not None:
        # the same formulas on all points, compiled (the kernels: nothing is built)
        problem, subset = problem.with_points(data.points.shape[0]), False
    if subset:
        U, D, Phi, V, traces = _all_points(problem, x, full)
        return problem, full, None, (float(U), float(D), float(Phi), float(V)), traces
    p = problem.pack(full)
    U, traces, D, Phi, V, _ = problem.evaluate("evaluate_hard", x, p)
    return problem, full, p, (float(U[0]), float(D[0]), float(Phi[0]), float(V[0])), traces


def plan_cost(problem, x, data: ProblemData, criterion: str, pose_sigma=None) -> float:
    """``plan_report(problem, x, data, criterion, pose_sigma=pose_sigma).cost`` (the same
    number) without the rest of the report: what the never-worse guard ranks paths by."""
    if pose_sigma is not None:  # the marginal U: the report's own composition
        return plan_report(problem, x, data, criterion, (), pose_sigma).cost
    x = problem.initial_variables(np.asarray(x, float), data)
    problem, _, _, (_, D, Phi, V), _ = _hard_terms(problem, x, data, criterion)
    return hard_cost(V, D, Phi, turning_value(problem, x, data), data)


def plan_report(problem, x, data: ProblemData, criterion: str, obstacles=(),
                pose_sigma=None, information: bool = False) -> PlanReport:
    """The ``PlanReport`` of the variables (or waypoints) ``x`` on ``data`` (all its points,
    the caller's data before any subset) for ``problem`` with ``criterion``; ``obstacles``
    for the segment clearances; ``pose_sigma`` (rotation, position) with estimated poses;
    ``information``: also the per-point information (``PlanReport.information``)."""
    x = problem.initial_variables(np.asarray(x, float), data)
    problem, full, p, (U, D, Phi, V), traces = _hard_terms(problem, x, data, criterion)
    subset = p is None
    active = full.weights() > 0
    u0 = prior_uncertainty(data.prior6 if active.all() else data.prior6[active])
    v0 = criterion_prior(criterion, full)
    path = problem.path(x, data.start, data.goal)
    rotations = problem.rotations(x, data)
    T = turning_value(problem, x, data)
    report = PlanReport(
        path=path, rotations=rotations, uncertainty=U, relative_uncertainty=U / u0,
        path_cost=D, obstacle_cost=Phi, cost=hard_cost(V, D, Phi, T, data),
        criterion=criterion, criterion_value=V, criterion_prior=v0,
        relative_criterion=V / v0, traces=traces, turning_cost=T,
        turns=None if T is None else turn_angles(rotations).tolist(),
        segment_clearance=(segments.path_segment_clearance(path, obstacles) if obstacles
                           else None),
        violation=violation(problem, x, p) if p is not None else None,
        information=point_information(problem, x, full) if information else None)
    if problem.shape.rig:  # every camera's pose, per waypoint (rotations are the body's)
        report.rig_views = [[{"rotation": R.tolist(), "centre": c.tolist()} for R, c in views]
                            for views in rig_poses(problem.shape.rig, rotations, path)]
    if pose_sigma is not None:
        _estimated_poses(report, problem, x, data, pose_sigma, subset)
    return report
