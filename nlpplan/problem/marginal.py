"""The pose-aware view-path NLP: the future camera poses are estimated with the points.

Same variables, path terms, constraints and solver protocol as ``viewpath.ViewPathProblem``;
the uncertainty term is the marginal ``U`` of ``nlpplan.model.marginal`` (the points' block
of the inverse joint information of points and future poses, each future camera with an
isotropic Gaussian pose prior)::

    U = (1/N) sum_i tr(A_i^-1) + V,     V = tr(S^-1 G) >= 0

where ``tr(A_i^-1)`` is exactly the known-pose trace of point i (``A_i = L0_i + sum_j
L_ij``) and ``V`` the increase caused by the pose uncertainty (``S``, ``G`` as in
``model.marginal``).

Parameters. ``MarginalParamLayout`` is ``ParamLayout`` with ``POSE_SCALARS``
(``rotation_sigma`` [rad], ``position_sigma`` [scene units]) appended after the base
entries and before the solvers' ``scale``; ``MarginalProblemData`` is ``ProblemData`` with
the two sigmas. One problem per shape serves every sigma.

Weights: ``U = (1/n_eff) [sum_i rho_i tr(A_i^-1)] + V`` with ``V = tr(S^-1 G)``, ``G`` the
``rho_i / n_eff``-weighted sum (``ProblemData.point_weights``, ``n_effective``; relative-a
through the planner's weights); a point of weight 0 is outside the estimate (padding).

Residual (``|r|^2 = C`` exactly)::

    r = [ sqrt(rho_i tr(A_i^-1) / n_eff)  (N entries);  sqrt(V)  (1 entry);
          sqrt(alpha) r_D;  sqrt(beta) psi;  sqrt(gamma) r_T  (with the turning cost) ]

The per-point entries are the known-pose ones (their Jacobian rows cost O(F) per point);
the pose coupling ``V`` is one entry, because its per-point split ``tr(W_i S^-1 W_i^T)``
depends on every point through ``S^-1`` and a per-point Jacobian would cost O(N F^3).
Gauss-Newton therefore approximates the curvature of ``V`` by the rank one
``(grad V)(grad V)^T / (2 V)``; the exact Hessian is exact.

Derivatives (all exact). The per-point trace gradients in the 12F pose numbers
``z = [vec(Pf); vec(Rf)]`` are viewpath's mapped SX gradients; ``dV/dz`` is
``model.marginal.coupling_gradient_function`` (the adjoint identity: dense products and a
second map over the points, no reverse sweep through the mapped blocks; the ``gradient``
Function takes the whole weighted trace's gradient from it in one pass); both are chained
with viewpath's sparse pose Jacobian ``dz/dx`` (look-at or oriented cameras: the
coupling functions see only the poses). The ``hessian`` Function is viewpath's exact
known-pose Hessian (with the path and turning terms) plus the Hessian of ``V`` by
differences of the exact ``dV/dx`` over all variables (``_coupling_hessian``: forward in
the waypoints, central in the orientation variables, one map).
"""

from __future__ import annotations

import hashlib
import time
from dataclasses import dataclass

import casadi as ca
import numpy as np

from nlpplan.errors import ConfigError
from nlpplan.model import marginal as mg
from nlpplan.problem.base import (
    SCALARS,
    SOLVER_SCALARS,
    ParamLayout,
    ProblemData,
    ProblemShape,
    SymbolicProblem,
)
from nlpplan.problem.viewpath import (
    _future_poses,
    _hessians,
    _initial_function,
    _pad_theta,
    _path_terms,
    _point_functions,
    _turning,
)

POSE_SCALARS = ("rotation_sigma", "position_sigma")
# Relative forward-difference step of the Hessian of V: about the square root of the
# exact gradient's relative rounding (the 6F x 6F solves), which limits the accuracy.
HESSIAN_STEP = 1e-5


class MarginalParamLayout(ParamLayout):
    """``ParamLayout`` with ``POSE_SCALARS`` after the base entries (``size`` grows by 2),
    then the solvers' ``SOLVER_SCALARS`` (the cost ``scale`` stays the last entry)."""

    def __init__(self, n_points: int):
        super().__init__(n_points)
        k = self.size
        for name in POSE_SCALARS:
            self.slices[name] = slice(k, k + 1)
            k += 1
        self.size = k
        for name in SOLVER_SCALARS:
            self.slices[name] = slice(k, k + 1)
            k += 1
        self.solver_size = k

    def pack(self, values: ProblemData, rotations) -> np.ndarray:
        """Flat parameter vector; ``values`` must carry the pose sigmas (both > 0);
        ``rotations`` as ``ParamLayout.pack``. The point weights and ``n_effective`` are the
        known-pose problem's (a point of weight 0 is not in the estimate: it informs no pose
        either)."""
        missing = [s for s in POSE_SCALARS if not hasattr(values, s)]
        if missing:
            raise ConfigError(f"the pose-aware problem needs {missing} in its data "
                              "(use MarginalProblemData or Planner.data with cost.poses: "
                              "estimated)")
        sig = [float(getattr(values, s)) for s in POSE_SCALARS]
        if not all(np.isfinite(s) and s > 0 for s in sig):
            raise ConfigError(f"cost.pose_prior_sigma must be two positive numbers [rad, "
                              f"scene units], got {sig}")
        p = super().pack(values, rotations)
        for name, v in zip(POSE_SCALARS, sig, strict=True):
            p[self.slices[name]] = v
        return p


@dataclass
class MarginalProblemData(ProblemData):
    """``ProblemData`` plus the future cameras' pose prior.

    Attributes
    ----------
    rotation_sigma : prior standard deviation of each rotation axis [rad], > 0.
    position_sigma : prior standard deviation of each centre coordinate [scene units], > 0.
    """

    rotation_sigma: float = 0.02
    position_sigma: float = 0.2


def _coupling_args(shape: ProblemShape, p):
    """The inputs of ``model.marginal.coupling_function`` but the poses, from ``p``: the
    weights are ``rho / n_eff``, so that ``V`` is the normalized coupling."""
    N, lay = shape.n_points, MarginalParamLayout(shape.n_points).slices
    X, L0 = ca.reshape(p[lay["X"]], 3, N), ca.reshape(p[lay["L0"]], 6, N)
    rho = p[lay["rho"]].T / p[lay["n_eff"]]
    return (X, L0, p[lay["sigma"]], p[lay["sharpness"]], p[lay["rotation_sigma"]],
            p[lay["position_sigma"]], rho)


def _call(fn: ca.Function, args, Pf, Rf):
    X, L0, sigma, sharp, rs, ps, rho = args
    return fn(X, L0, Pf, Rf, sigma, sharp, rs, ps, rho)


def _marginal_coupling(shape: ProblemShape, hard: bool) -> ca.Function:
    """``(V, S, t) = f(X, L0, Pf, Rf, sigma, sharpness, rs, ps, rho)`` (MX): the pose
    coupling ``V = tr(S^-1 G)`` of the weighted trace criterion, the Schur complement and
    the known-pose traces (``model.marginal.coupling_function``, the shape's inset)."""
    return mg.coupling_function(shape.intrinsics, shape.n_points, shape.n_future,
                                "hard" if hard else "soft", float(shape.edge_inset),
                                shape.parallelization)


def _coupling_gradient(shape: ProblemShape, with_trace: bool = False) -> ca.Function:
    """``(V, dV/dz) = f(X, L0, Pf, Rf, sigma, sharpness, rs, ps, rho)``, ``z = [vec(Pf);
    vec(Rf)]`` (12F), exact (``model.marginal.coupling_gradient_function``; with the
    weighted known-pose traces added when ``with_trace``)."""
    return mg.coupling_gradient_function(shape.intrinsics, shape.n_points, shape.n_future,
                                         "soft", float(shape.edge_inset),
                                         shape.parallelization, with_trace=with_trace)


def _coupling_hessian(shape: ProblemShape) -> ca.Function:
    """``H = f(x, p)``: Hessian of ``V`` in the variables ``x = [w; theta]`` (``n`` =
    ``shape.n_variables``) by differences of the exact gradient ``(dz/dx)^T dV/dz`` (n x n,
    symmetrized), steps ``h_k = HESSIAN_STEP (1 + |x_k|)``, all in one map: forward in the
    3K waypoint coordinates (measured against the AD Hessian, forward at this step and
    central at 6e-6 both err by about 2e-5 relative, limited by the gradient's rounding;
    benchmarks/pose_aware.md), central in the orientation variables (forward ones erred by
    4e-4 there): 1 + 3K + 2 n_theta gradient evaluations.
    """
    N, n = shape.n_points, shape.n_variables
    lay = MarginalParamLayout(N).slices
    w, p = ca.MX.sym("w", n), ca.MX.sym("p", MarginalParamLayout(N).size)
    start, goal, c = p[lay["start"]], p[lay["goal"]], p[lay["interest"]]
    Pf, Rf, Jpose = _future_poses(shape)(w, start, goal, c, p[lay["goal_rotation"]])
    _, dz = _call(_coupling_gradient(shape), _coupling_args(shape, p), Pf, Rf)
    grad = ca.Function("coupling_grad_w", [w, p], [ca.mtimes(Jpose.T, dz)])
    h = HESSIAN_STEP * (1 + ca.fabs(w))
    m = 3 * shape.n_free  # waypoint coordinates first, then the orientation variables
    E = ca.diag(h)
    W = ca.horzcat(w, ca.repmat(w, 1, n) + E, ca.repmat(w, 1, n - m) - E[:, m:])
    G = grad.map("coupling_grad_fd", shape.parallelization, 1 + 2 * n - m, [1], [])(W, p)
    plus = G[:, 1:n + 1]
    H = ca.horzcat((plus[:, :m] - ca.repmat(G[:, 0], 1, m)) / ca.repmat(h[:m].T, n, 1),
                   (plus[:, m:] - G[:, n + 1:]) / ca.repmat(2 * h[m:].T, n, 1))
    return ca.Function("coupling_hessian", [w, p], [0.5 * (H + H.T)])


def _hard_traces(shape: ProblemShape) -> ca.Function:
    """``(U, traces, criterion) = f(Pf, Rf, p)`` with the hard visibility test (for
    reports): the mean of the per-point marginal ``tr(Sigma_i)`` over the points of
    positive weight, the traces (1 x N; a point of weight 0 gets its known-pose trace) and
    the criterion ``(1/n_eff) sum_i rho_i tr(Sigma_i)``."""
    N, F = shape.n_points, shape.n_future
    lay = MarginalParamLayout(N).slices
    Pf, Rf = ca.MX.sym("Pf", 3, F), ca.MX.sym("Rf", 9, F)
    p = ca.MX.sym("p", MarginalParamLayout(N).size)
    args = _coupling_args(shape, p)
    fwd = mg.point_blocks_function(shape.intrinsics, F, "hard").map(
        "marginal_blocks_hard", shape.parallelization, N, [2, 3, 4, 5], [3])
    X, L0, sigma, _, rs, ps, rho = args
    active = p[lay["rho"]].T > 0
    t, Bt, Wt, Cp, _ = fwd(X, L0, Pf, Rf, sigma, 0, ca.if_else(active, 1, 0))
    S, _ = mg.coupling_matrices(Bt, Wt, Cp, mg.triple_weights(rho, N), rs, ps, F)
    traces = mg.marginal_traces(t, Wt, S, N)
    U = ca.sum2(ca.if_else(active, traces, 0)) / ca.sum2(active)
    return ca.Function("marginal_hard", [Pf, Rf, p], [U, traces, ca.sum2(rho * traces)])


class MarginalViewPathProblem(SymbolicProblem):
    """The pose-aware view-path NLP of one shape (see the module notes).

    Functions and their outputs are those of ``ViewPathProblem`` (the ``Problem``
    protocol); ``U`` is the marginal mean trace [scene unit^2], ``evaluate_hard``'s
    ``traces`` the per-point marginal ``tr(Sigma_i)``. The residual has ``N + 1`` entries
    before the path terms (``N`` known-pose traces, then ``sqrt(V)``). ``p`` follows
    ``MarginalParamLayout``; ``pose_aware`` is True. ``build_time_s``: construction seconds.
    """

    pose_aware = True

    def __init__(self, shape: ProblemShape):
        t0 = time.perf_counter()
        self.shape = shape
        self.layout = MarginalParamLayout(shape.n_points)
        N, K = shape.n_points, shape.n_free
        nx, n_theta = shape.n_variables, shape.n_theta
        lay = self.layout.slices
        w = ca.MX.sym("w", nx)  # x = [w (3K); theta]: w itself for look-at
        p = ca.MX.sym("p", self.layout.size)
        X = ca.reshape(p[lay["X"]], 3, N)
        L0 = ca.reshape(p[lay["L0"]], 6, N)
        start, goal, c = p[lay["start"]], p[lay["goal"]], p[lay["interest"]]
        alpha, beta, q, offset, sharp, sigma, gamma = (p[lay[s]] for s in SCALARS)

        _, grad_fn = _point_functions(shape)
        grad_map = grad_fn.map("point_trace_grad_map", shape.parallelization, N, [2, 3, 4, 5],
                               [])
        self.path_terms = _path_terms(shape)
        # viewpath's poses of x (orientation-aware) and their Jacobian in x (12F x nx)
        poses = _future_poses(shape)
        self.future_poses, self.initial_function = poses, _initial_function(shape)
        Pf, Rf, Jpose = poses(w, start, goal, c, p[lay["goal_rotation"]])
        wp = w[: 3 * K] if n_theta else w  # the waypoints (what the path terms depend on)
        D, rD, JD, psi, Jpsi, e, Je, HD, HPhi = self.path_terms(wp, start, goal, q, offset)
        JD, Jpsi, Je, HD, HPhi = _pad_theta(n_theta, JD, Jpsi, Je, HD, HPhi)
        Phi = ca.sumsqr(psi)
        rotations = (p[lay["start_rotation"]], p[lay["goal_rotation"]])
        turn = _turning(shape, w, start, goal, c, rotations, gamma)  # None without it
        if turn is not None:  # the max_turn rows last (as viewpath)
            e, Je = ca.vertcat(e, turn["tau"]), ca.vertcat(Je, turn["Jtau"])
        extra_r = [turn["r"]] if turn is not None else []
        extra_J = [turn["Jr"]] if turn is not None else []
        rho, n_eff = p[lay["rho"]].T, p[lay["n_eff"]]  # 1 x N weights, normalizer
        pt = (X, L0, Pf, Rf, sigma, sharp)
        ones = ca.DM.ones(1, N)  # the per-point residual uses rho apart (as viewpath)
        cargs = _coupling_args(shape, p)
        # cost: the known-pose traces come with the coupling's blocks (one pass)
        V_only, _, t_only = _call(_marginal_coupling(shape, hard=False), cargs, Pf, Rf)
        V, dVz = _call(_coupling_gradient(shape), cargs, Pf, Rf)

        U = ca.sum2(rho * t_only) / n_eff + V_only
        C = U + alpha * D + beta * Phi
        C = C if turn is None else C + gamma * turn["T"]
        # Residual: the known-pose r_i = sqrt(rho_i t_i / n_eff) (a weight 0 gives r_i = 0
        # and a zero row: the guard avoids 0/0), sqrt(V), the path, obstacle and turning
        # residuals.
        t_vals, dt = grad_map(*pt, ones)  # 1 x N, 12F x N
        rt = rho * t_vals
        rV = ca.sqrt(V)
        r = ca.vertcat(ca.sqrt(rt.T / n_eff), rV, ca.sqrt(alpha) * rD, ca.sqrt(beta) * psi,
                       *extra_r)
        factor = ca.if_else(rho > 0, 0.5 * rho / ca.sqrt(n_eff * rt), 0)
        JU = ca.mtimes(dt.T, Jpose) * ca.repmat(factor.T, 1, nx)
        gV = ca.mtimes(Jpose.T, dVz)  # nx: dV/dz chained with the poses' Jacobian
        JV = ca.if_else(V > 0, 0.5 / rV, 0) * gV.T
        Jr = ca.vertcat(JU, JV, ca.sqrt(alpha) * JD, ca.sqrt(beta) * Jpsi, *extra_J)
        # the gradient alone: U and dU/dz in one pass of the adjoint (no per-point rows)
        U_g, dUz = _call(_coupling_gradient(shape, with_trace=True), cargs, Pf, Rf)
        g = (ca.mtimes(Jpose.T, dUz) + 2 * alpha * ca.mtimes(JD.T, rD)
             + 2 * beta * ca.mtimes(Jpsi.T, psi))
        Cr = U_g + alpha * ca.sumsqr(rD) + beta * Phi
        if turn is not None:  # gamma T = |r_T|^2 (r_T carries sqrt(gamma))
            g, Cr = g + turn["g"], Cr + ca.sumsqr(turn["r"])
        # Hessian: viewpath's exact one of the known-pose, path and turning terms (and of
        # lam_g . e), plus differences of the exact dV/dx.
        H_known, Hg, lam_g = _hessians(shape, w, p,
                                       (X, L0, Pf, Rf, c, sigma, sharp, rho, n_eff),
                                       (alpha, HD, beta, HPhi), turn, int(e.shape[0]))
        H_exact = ca.densify(H_known + _coupling_hessian(shape)(w, p))
        U_hard, traces_hard, crit_hard = _hard_traces(shape)(Pf, Rf, p)

        io = (["w", "p"],)
        functions = [
            ca.Function("cost", [w, p], [C, U, D, Phi], *io, ["C", "U", "D", "Phi"]),
            ca.Function("residual", [w, p], [r], *io, ["r"]),
            ca.Function("residual_jac", [w, p], [r, Jr], *io, ["r", "Jr"]),
            ca.Function("gradient", [w, p], [Cr, g], *io, ["C", "g"]),
            ca.Function("gn_hessian", [w, p], [2 * ca.mtimes(Jr.T, Jr)], *io, ["H"]),
            ca.Function("cost_hessian", [w, p], [H_exact], *io, ["H"]),
            ca.Function("constraint_hessian", [w, p, lam_g], [Hg], ["w", "p", "lam_g"], ["H"]),
            ca.Function("constraints", [w, p], [e, Je], *io, ["e", "Je"]),
            # the protocol's criterion outputs: the weighted trace criterion (a-opt,
            # relative-a through the weights) and the per-point traces
            ca.Function("evaluate_hard", [w, p],
                        [U_hard, traces_hard, D, Phi, crit_hard, traces_hard], *io,
                        ["U", "traces", "D", "Phi", "criterion", "values"]),
        ]
        self._functions = dict(zip(self.FUNCTIONS, functions, strict=True))
        self.w_sym, self.p_sym = w, p
        self.C_expr, self.e_expr = C, e
        self.n_residuals = int(r.shape[0])
        self.n_constraints = int(e.shape[0])
        self.build_time_s = time.perf_counter() - t0

    @property
    def cache_key(self) -> str:
        """Key of the compiled code: the shape's, marked pose-aware (the Function names
        are the known-pose problem's)."""
        return hashlib.sha256(f"marginal:{self.shape.key()}".encode()).hexdigest()[:16]

