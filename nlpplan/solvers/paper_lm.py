"""The paper's method as described in its section 6.1: LM with a forward-difference Jacobian.

Numpy, vectorized over the points. The per-camera information comes from the package's one
formula (``information.view_information_function``, soft visibility) and the per-point
measure of the problem's criterion (``criteria.point_measure`` of ``shape.measure``). The
bookkeeping of section 6.1: with ``L_tot = L0 + sum_j L_j`` over the future cameras,
perturbing coordinate ``a`` of free camera ``j`` changes only its own term, so the perturbed
total is
``L_tot - L_j + L_j(p_j + h e_a)``. Per Jacobian that is 4 information evaluations per free
camera (the base and 3 forward perturbations) instead of ``3(M-2) + 1`` evaluations of all
of them: O(MN) instead of O(M^2 N). The goal camera is fixed, so its information is computed
once per solve. With a rig (``shape.rig``) a "camera" of this bookkeeping is a waypoint:
its information is the sum over the rig's views of the body pose
(``waypoint_information_function``), and a perturbed waypoint moves all its cameras.

The path (and soft obstacle) residuals are differenced the same way; they are cheap; so is
the turning residual ``sqrt(gamma) r_T`` (``cost.gamma``; the problem's exact residual
form, over the start camera's rotation ``start_rotation`` and the future cameras'),
differenced in every variable in one mapped call. The
residual form is the problem's (``cost.residual``): the paper's is "scalar", which makes
(Gauss-Newton and) LM crawl; "vector" is the default. The LM loop, its damping, the
ellipsoid projection and the stopping tests are those of ``lm`` (one implementation).

A pose-aware problem (``problem.pose_aware``, ``MarginalViewPathProblem``) has the residual
``[sqrt(rho_i tr(A_i^-1) / n_eff); sqrt(V); path; turning]`` (see
``nlpplan.problem.marginal``); here it is the problem's own ``residual`` Function (weights,
visibility inset, orientation and turning terms included: one formula), differenced
forward in every variable (n + 1 evaluations per Jacobian: the coupling ``V`` depends on
every camera at once, so the bookkeeping above does not apply).
"""

from __future__ import annotations

import functools
import math
import time
from dataclasses import dataclass

import casadi as ca
import numpy as np

from nlpplan.errors import SolverError
from nlpplan.model import cost as costs
from nlpplan.model.camera import oriented_rotation, pose_function
from nlpplan.model.constraints import Ellipsoid, PoseSet
from nlpplan.model.criteria import point_measure
from nlpplan.model.information import view_information_function
from nlpplan.problem import SCALARS, ProblemData
from nlpplan.problem.poses import camera_rotations
from nlpplan.problem.terms.clearance import clearance_function, has_clearance
from nlpplan.problem.viewpath import single_camera
from nlpplan.problem.views import detection_symbols, waypoint_information
from nlpplan.solvers.base import Solver, SolveResult, SolveStatus, positive, raise_if_interrupted
from nlpplan.solvers.lm import DampingOptions, levenberg_marquardt


@dataclass(frozen=True)
class PaperLMOptions(DampingOptions):
    """Options of ``paper-lm``: those of the damped loop and the difference step."""

    fd_step: float = positive(1.5e-8, "forward-difference step h = fd_step (1 + |x|) "
                              "[scene units]: ~sqrt(machine epsilon)")


@functools.lru_cache(maxsize=16)
def _clearance(shape):
    """``terms.clearance.clearance_function`` of ``shape`` (None without the term)."""
    return clearance_function(shape) if has_clearance(shape) else None


def _clearance_rows(shape, x, ctx):
    """The interest clearance's residual rows at the variables ``x`` and their exact
    Jacobian, only where they are not all zero (inside the margin): away from the interest
    point the residual is the one without them, bit for bit."""
    f = _clearance(shape)
    r, Jr = (np.zeros(0), None) if f is None else f(ca.DM(x), *ctx["path_args"][:2],
                                                     ctx["c"])[:2]
    r = np.asarray(r).ravel()
    if not r.any():
        return np.zeros(0), np.zeros((0, x.size))
    return r, np.asarray(Jr)


def _turn_residual(solver, x, args) -> np.ndarray:
    """The turning residual of ``solver`` at ``x`` (empty without the term: ``args``
    None; ``_turn_res_one`` exists only with it)."""
    return (np.zeros(0) if args is None else
            np.asarray(solver._turn_res_one(ca.DM(x), *args)).ravel())


def _visibility_args(shape, data: ProblemData) -> list:
    """The learned model's inputs of ``waypoint_information_function``: the points'
    parameters (7 x N) and the globals; none for the field-of-view model."""
    if not shape.learned:
        return []
    params, globals_ = data.visibility()
    return [ca.DM(params.T), *globals_]


def _path_residuals(problem, K: int):
    """The path and obstacle residuals ``[sqrt(alpha) rD; sqrt(beta) psi]`` of one path and
    of the ``3K + 1`` columns of a forward-difference batch (the problem's path terms)."""
    w = ca.SX.sym("w", 3 * K)
    start, goal = ca.SX.sym("start", 3), ca.SX.sym("goal", 3)
    q, offset, alpha, beta = (ca.SX.sym(n) for n in ("q", "offset", "alpha", "beta"))
    terms = problem.path_terms.call({"w": w, "start": start, "goal": goal, "q": q,
                                     "offset": offset})
    rD, psi = terms["rD"], terms["psi"]
    path_res = ca.Function("paper_path_res", [w, start, goal, q, offset, alpha, beta],
                           [ca.vertcat(ca.sqrt(alpha) * rD, ca.sqrt(beta) * psi)])
    return path_res, path_res.map("paper_path_res_map", "serial", 3 * K + 1,
                                  [1, 2, 3, 4, 5, 6], [])


def _information(fn, R: np.ndarray, P: np.ndarray, ctx) -> np.ndarray:
    """Information (n_cam, N, 6) of every point from the cameras at the rows of ``P`` with
    the rotations ``R`` (9 x n_cam, column-major 3 x 3 each)."""
    Rcat = ca.DM(R.T.reshape(-1, 3, 3).transpose(0, 2, 1).transpose(1, 0, 2).reshape(3, -1))
    L = np.asarray(fn(ctx["X"], Rcat, ca.DM(P.T), ctx["scal"]["sigma"],
                      ctx["scal"]["sharpness"], *ctx["vis"]))  # 6 x (N n_cam)
    return L.reshape(6, P.shape[0], ctx["N"]).transpose(1, 2, 0)


def _forward_jacobian(f, w: np.ndarray, step: float):
    """``f(w)`` and its forward-difference Jacobian, steps ``step (1 + |w_k|)``."""
    h = step * (1.0 + np.abs(w))
    r0 = f(w)
    J = np.empty((r0.size, w.size))
    for k in range(w.size):
        wk = w.copy()
        wk[k] += h[k]
        J[:, k] = (f(wk) - r0) / h[k]
    return r0, J


def waypoint_information_function(shape) -> tuple[ca.Function, list[int]]:
    """``L6 = info(X, R, p, sigma, sharpness[, vis, far_coef, axis_coef])``: the soft
    information of one point from every view of a waypoint at ``(R, p)`` (world-to-body
    rotation, position): the planning camera's (``information.view_information_function``),
    or with a rig or the learned visibility model ``views.waypoint_information`` (each
    camera's pose, visibility and noise; each view's weight times the point's detection
    probability, its parameters and the two globals last); and the indices of the inputs
    every point shares besides the pose, sigma and sharpness (the learned model's
    globals)."""
    if single_camera(shape) and not shape.learned:
        return view_information_function(shape.intrinsics, "soft", shape.edge_inset), []
    X, R, p = ca.SX.sym("X", 3), ca.SX.sym("R", 3, 3), ca.SX.sym("p", 3)
    sigma, sharp = ca.SX.sym("sigma"), ca.SX.sym("sharpness")
    lane, shared, detect = detection_symbols(shape.learned)
    L = waypoint_information(shape.intrinsics, R, p, X, sigma, shape.visibility, sharp,
                             shape.rig, detect)
    return (ca.Function("waypoint_info", [X, R, p, sigma, sharp, *lane, *shared], [L]),
            [6, 7] if shape.learned else [])


class PaperLMSolver(Solver):
    """The paper's LM: forward differences with O(MN) information bookkeeping.

    Options (``PaperLMOptions``) as ``lm`` (``damping``, ``tau``, ``tau_warm``,
    ``acceptable_tol``, ``xtol``) and ``fd_step``; ``solver.hessian`` must be
    "gauss-newton" (or unset). Hard obstacle constraints, rigs and the learned visibility
    model are not supported.
    """

    name = "paper-lm"
    handles_constraints = False

    def __init__(self, problem, config):
        super().__init__(problem, config)
        self.options = PaperLMOptions.of(self.name, self.config.options)
        if problem.n_constraints > problem.shape.n_free:
            raise SolverError(f"solver {self.name} handles only the ellipsoid bound, not hard "
                              "obstacle constraints or ProblemShape.max_turn: use solver ipopt "
                              "or sqp, soft obstacles, or no ProblemShape.max_turn",
                              key="ProblemShape.max_turn")
        shape = problem.shape
        N, K = shape.n_points, shape.n_free
        self._pose = pose_function(tuple(float(u) for u in shape.up))
        info, glob = waypoint_information_function(shape)
        # One call evaluates every point in every waypoint of a batch: map over the points
        # (pose, sigma, sharpness shared), then over the waypoints (points shared; the
        # learned model's parameters are the points').
        per_cam = info.map("paper_info_points", "serial", N, [1, 2, 3, 4, *glob], [])
        self._shared = [0, 3, 4, *range(5, info.n_in())]
        self._info_jac = per_cam.map("paper_info_jac", "serial", 4 * K, self._shared, [])
        self._info_cost = per_cam.map("paper_info_cost", "serial", K, self._shared, [])
        self._info_one = per_cam
        self._path_res_one, self._path_res = _path_residuals(problem, K)
        if shape.n_theta:
            self._oriented_functions(shape, per_cam)
        if shape.turning:
            self._turning_functions(shape)

    def _turning_functions(self, shape) -> None:
        """The turning residual ``sqrt(gamma) r_T`` (``cost.turning_residual`` over
        ``poses.camera_rotations``, the problem's exact residual form) of one variable
        vector and of the ``n_variables + 1`` columns of a forward-difference batch."""
        x = ca.SX.sym("x", shape.n_variables)
        args = [ca.SX.sym(n, k) for n, k in (("start", 3), ("goal", 3), ("c", 3),
                                               ("start_R", 9), ("goal_R", 9))]
        gamma = ca.SX.sym("gamma")
        rT = ca.sqrt(gamma) * costs.turning_residual(camera_rotations(shape, x, *args))
        f = ca.Function("paper_turn_res", [x, *args, gamma], [rT])
        self._turn_res_one = f
        self._turn_res = f.map("paper_turn_res_map", "serial", shape.n_variables + 1,
                               [1, 2, 3, 4, 5, 6], [])

    def _turn_rows(self, x, h, ctx):
        """``(r, J)``: ``_clearance_rows`` and the turning rows at ``x`` with their forward
        differences with steps ``h`` (one per variable); empty without either."""
        rB, JB = _clearance_rows(self.problem.shape, x, ctx)
        if ctx["turn_args"] is None:
            return rB, JB
        X = np.tile(x[:, None], (1, x.size + 1))
        X[np.arange(x.size), np.arange(1, x.size + 1)] += h
        rt = np.asarray(self._turn_res(ca.DM(X), *ctx["turn_args"]))
        return np.concatenate([rB, rt[:, 0]]), np.vstack([JB, (rt[:, 1:] - rt[:, :1]) / h])

    def _oriented_functions(self, shape, per_cam) -> None:
        """With orientation variables: the rotation of a camera from its position and its
        angles (``camera.oriented_rotation``), and the information maps over the ``n_c``
        cameras with variables and over the ``n_variables`` perturbed ones."""
        P, th, c = ca.SX.sym("P", 3), ca.SX.sym("th", shape.orientation_dof), ca.SX.sym("c", 3)
        R = oriented_rotation(shape.orientation, P, c, th, ca.DM(shape.up), shape.pitch)
        self._oriented_pose = ca.Function("paper_pose", [P, th, c], [ca.reshape(R, 9, 1)])
        self._n_cams = shape.n_oriented  # the waypoints, and the goal when it is oriented
        self._info_cams = per_cam.map("paper_info_cams", "serial", self._n_cams,
                                      self._shared, [])
        self._info_vars = per_cam.map("paper_info_vars", "serial", shape.n_variables,
                                      self._shared, [])

    # ------------------------------------------------------------------ numerics
    def _setup(self, data: ProblemData):
        """Per-solve constants: DM copies of the points, the prior plus the goal's
        information, the scalars."""
        shape = self.problem.shape
        c = ca.DM(data.interest)
        X = ca.DM(data.points.T)
        vis = _visibility_args(shape, data)
        # the problem's start and goal cameras (the goal's the mode's, or the given one)
        Rs = self.problem.rotations(self.problem.straight_waypoints(data.start, data.goal), data)
        R_start, R_goal = (ca.DM(R.ravel(order="F")) for R in (Rs[0], Rs[-1]))
        L_goal = np.asarray(self._info_one(X, ca.reshape(R_goal, 3, 3), ca.DM(data.goal),
                                           data.sigma, data.sharpness, *vis)).T
        oriented = bool(shape.n_theta)
        if oriented and shape.n_oriented > shape.n_free:  # the goal's orientation is a variable
            L_goal = np.zeros_like(L_goal)
        scal = {s: float(getattr(data, s)) for s in SCALARS}
        return {"X": X, "c": c, "L_fixed": data.prior6 + L_goal, "scal": scal, "vis": vis,
                "path_args": [ca.DM(data.start), ca.DM(data.goal), scal["q"], scal["offset"],
                              scal["alpha"], scal["beta"]],
                "N": shape.n_points, "K": shape.n_free, "oriented": oriented,
                "goal": np.asarray(data.goal, dtype=float),
                # U = (1/n_eff) sum_i rho_i t_i (ParamLayout): r_i = sqrt(rho_i t_i / n_eff)
                "rho": data.weights(), "n_eff": data.normalizer(),
                "pose_aware": self.problem.pose_aware,
                "turn_args": ([ca.DM(data.start), ca.DM(data.goal), c, R_start, R_goal,
                               scal["gamma"]] if shape.turning else None)}

    def _infos(self, fn, P: np.ndarray, ctx) -> np.ndarray:
        """Information (n_cam, N, 6) of every point in the cameras at the rows of ``P``."""
        return _information(fn, np.asarray(self._pose(ca.DM(P.T), ctx["c"])), P, ctx)

    def _oriented_infos(self, fn, P: np.ndarray, TH: np.ndarray, ctx) -> np.ndarray:
        """``_infos`` of cameras at the rows of ``P`` with the angles at the rows of ``TH``."""
        R = np.asarray(self._oriented_pose(ca.DM(P.T), ca.DM(TH.T), ctx["c"]))
        return _information(fn, R, P, ctx)

    def _marginal_residual(self, w, ctx) -> np.ndarray:
        """Pose-aware residual: the problem's ``residual`` Function (see the module notes)."""
        return np.asarray(self.problem.function("residual")(ca.DM(w), ctx["p"])).ravel()

    def _cameras(self, x, ctx):
        """Positions (n_c, 3) and angles (n_c, dof) of the cameras with variables."""
        K, n_c = ctx["K"], self._n_cams
        P = np.vstack([x[: 3 * K].reshape(K, 3), ctx["goal"][None, :]])[:n_c]
        return P, x[3 * K:].reshape(n_c, -1)

    def _oriented_residual_jac(self, x, ctx, step: float):
        """``_residual_jac`` with orientation variables: a variable moves one camera (its
        position or one of its angles), so each perturbed camera's information replaces
        that camera's in the total (the same bookkeeping)."""
        K = ctx["K"]
        P, TH = self._cameras(x, ctx)
        h = step * (1.0 + np.abs(x))
        cam = np.concatenate([np.repeat(np.arange(K), 3),
                              np.repeat(np.arange(self._n_cams), TH.shape[1])])
        Pp, THp = P[cam].copy(), TH[cam].copy()
        i = np.arange(3 * K)
        Pp[i, i % 3] += h[:3 * K]
        j = np.arange(x.size - 3 * K)
        THp[3 * K + j, j % TH.shape[1]] += h[3 * K:]
        L_base = self._oriented_infos(self._info_cams, P, TH, ctx)
        L_pert = self._oriented_infos(self._info_vars, Pp, THp, ctx)
        L_tot = ctx["L_fixed"] + L_base.sum(0)
        t0 = self._measure(L_tot)
        t1 = self._measure(L_tot[None] - L_base[cam] + L_pert)  # n_variables, N
        rho, n_eff = ctx["rho"], ctx["n_eff"]
        rU0 = np.sqrt(rho * t0 / n_eff)
        JU = (np.sqrt(rho * t1 / n_eff) - rU0).T / h
        w = x[: 3 * K]
        Wp = np.tile(w[:, None], (1, 3 * K + 1))
        Wp[np.arange(3 * K), np.arange(1, 3 * K + 1)] += h[:3 * K]
        rp = np.asarray(self._path_res(ca.DM(Wp), *ctx["path_args"]))
        Jp = np.hstack([(rp[:, 1:] - rp[:, :1]) / h[:3 * K],
                        np.zeros((rp.shape[0], x.size - 3 * K))])  # no path term in theta
        rT, JT = self._turn_rows(x, h, ctx)
        return np.concatenate([rU0, rp[:, 0], rT]), np.vstack([JU, Jp, JT])

    def _measure(self, L6: np.ndarray) -> np.ndarray:
        """The criterion's per-point measure (``shape.measure``) of informations (..., 6)."""
        return point_measure(self.problem.shape.measure, L6)

    def _residual(self, w, ctx) -> np.ndarray:
        if ctx["pose_aware"]:
            return self._marginal_residual(w, ctx)
        rT = np.concatenate([_clearance_rows(self.problem.shape, w, ctx)[0], _turn_residual(
            self, w, ctx["turn_args"])])
        if ctx["oriented"]:
            P, TH = self._cameras(w, ctx)
            L = self._oriented_infos(self._info_cams, P, TH, ctx)
            w = w[: 3 * ctx["K"]]
        else:
            L = self._infos(self._info_cost, w.reshape(-1, 3), ctx)
        t = self._measure(ctx["L_fixed"] + L.sum(0))
        rp = np.asarray(self._path_res_one(ca.DM(w), *ctx["path_args"])).ravel()
        return np.concatenate([np.sqrt(ctx["rho"] * t / ctx["n_eff"]), rp, rT])

    def _residual_jac(self, w, ctx, step: float):
        """Residual and its forward-difference Jacobian with the section 6.1 bookkeeping."""
        if ctx["pose_aware"]:
            return _forward_jacobian(lambda v: self._marginal_residual(v, ctx), w, step)
        N, K = ctx["N"], ctx["K"]
        W = w.reshape(K, 3)
        h = step * (1.0 + np.abs(W))  # (K, 3) per-coordinate steps
        # Cameras: K base positions, then 3 perturbed copies of each (j, axis a).
        pert = np.repeat(W, 3, axis=0) + (np.eye(3)[None] * h[:, :, None]).reshape(3 * K, 3)
        L = self._infos(self._info_jac, np.vstack([W, pert]), ctx)
        L_base, L_pert = L[:K], L[K:].reshape(K, 3, N, 6)
        L_tot = ctx["L_fixed"] + L_base.sum(0)
        t0 = self._measure(L_tot)
        t1 = self._measure(L_tot[None, None] - L_base[:, None] + L_pert)  # K, 3, N
        rho, n_eff = ctx["rho"], ctx["n_eff"]
        rU0 = np.sqrt(rho * t0 / n_eff)  # a weight 0 gives exact zeros (residual and row)
        JU = (np.sqrt(rho * t1 / n_eff) - rU0).reshape(3 * K, N).T / h.reshape(-1)
        # Path residuals: the base path and the 3K perturbed paths in one call.
        Wp = np.tile(w[:, None], (1, 3 * K + 1))
        Wp[np.arange(3 * K), np.arange(1, 3 * K + 1)] += h.reshape(-1)
        rp = np.asarray(self._path_res(ca.DM(Wp), *ctx["path_args"]))
        Jp = (rp[:, 1:] - rp[:, :1]) / h.reshape(-1)
        rT, JT = self._turn_rows(w, h.reshape(-1), ctx)
        return np.concatenate([rU0, rp[:, 0], rT]), np.vstack([JU, Jp, JT])

    def _feasible_set(self, data: ProblemData, bound: float):
        """The ellipsoid on the waypoints (times the pitch box with orientation)."""
        ell = Ellipsoid(data.start, data.goal, bound)
        if not self.problem.shape.n_theta:
            return ell
        lo, hi = self.problem.variable_bounds()
        n = 3 * self.problem.shape.n_free
        return PoseSet(ell, n, lo[n:], hi[n:])

    def solve(self, data: ProblemData, w0=None, bound: float = math.inf,
              warm: SolveResult | None = None) -> SolveResult:
        w0 = self.start_point(data, w0, warm)
        p = ca.DM(self.problem.pack(data))
        opts = self.options
        t0 = time.perf_counter()
        try:
            ctx = self._setup(data)
            ctx["p"] = p

            # _residual_jac takes the pose-aware route first (any orientation)
            oriented = ctx["oriented"] and not ctx["pose_aware"]
            jac = self._oriented_residual_jac if oriented else self._residual_jac

            def normal(x):
                r, J = jac(x, ctx, opts.fd_step)
                return float(r @ r), J.T @ r, J.T @ J

            def cost(x):
                r = self._residual(x, ctx)
                return float(r @ r)

            with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
                out = levenberg_marquardt(
                    normal, cost, w0, self._feasible_set(data, bound),
                    max_iter=int(self.config.max_iter), tol=float(self.config.tol),
                    time_limit=self.config.time_limit, tau=opts.initial_tau(warm),
                    acceptable_tol=opts.acceptable_tol, xtol=opts.xtol, damping=opts.damping,
                    callback=self.on_iteration, name=self.name)
        except (RuntimeError, np.linalg.LinAlgError, FloatingPointError) as err:
            raise_if_interrupted(err)  # Ctrl-C inside a CasADi evaluation
            return self.result(w0, data, p, SolveStatus.FAILED, str(err).splitlines()[0], 0,
                               time.perf_counter() - t0, [])
        extra = {"tau": out.tau, "jacobians": out.evaluations, "damping": opts.damping,
                 "warm": warm is not None}
        return self.result(out.w, data, p, out.status, out.message, out.iterations,
                           time.perf_counter() - t0, out.history, extra)
