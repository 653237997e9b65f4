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

Residual (``|r|^2 = C`` exactly)::

    r = [ sqrt(tr(A_i^-1) / N)  (N entries);  sqrt(V)  (1 entry);
          sqrt(alpha) r_D;  sqrt(beta) psi ]

The per-point entries are the known-pose ones (their Jacobian rows cost O(F) per point);
the pose coupling ``V`` is one entry, because its per-point split ``tr(W_i S^-1 W_i^T)``
depends on every point through ``S^-1`` and a per-point Jacobian would cost O(N F^3).
Gauss-Newton therefore approximates the curvature of ``V`` by the rank one
``(grad V)(grad V)^T / (2 V)``; the exact Hessian is exact.

Derivatives (all exact). The per-point trace gradients in the 12F pose numbers
``z = [vec(Pf); vec(Rf)]`` are viewpath's mapped SX gradients; ``dV/dz`` is one reverse
sweep through the mapped marginal point terms and the 6F x 6F solve (an MX gradient of a
Function of ``z`` only, so its cost is a constant times that of ``V``, independent of the
number of waypoints); both are chained with the sparse look-at pose Jacobian ``dz/dw``.
The ``hessian`` Function is viewpath's exact known-pose Hessian plus the Hessian of ``V``
by central differences of the exact ``dV/dw`` (step ``HESSIAN_STEP (1 + |w_k|)``, 6K
gradient sweeps in one map): CasADi's forward-over-reverse Jacobian of ``dV/dw`` is exact
but took 82 s to build at N = 100, K = 10 (and longer with N), so it is not used.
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
    SOLVER_SCALARS,
    ParamLayout,
    ProblemData,
    ProblemShape,
    SymbolicProblem,
)
from nlpplan.problem.viewpath import (
    _constraint_hessian,
    _future_poses,
    _initial_function,
    _path_terms,
    _point_functions,
    _uncertainty_hessian,
)

POSE_SCALARS = ("rotation_sigma", "position_sigma")
# Relative central-difference step of the Hessian of V (cube root of machine epsilon).
HESSIAN_STEP = 6e-6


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
        ``rotations`` as ``ParamLayout.pack``."""
        missing = [s for s in POSE_SCALARS if not hasattr(values, s)]
        if missing:
            raise ConfigError(f"the pose-aware problem needs {missing} in its data "
                              "(use MarginalProblemData or Planner.data with cost.poses: "
                              "estimated)")
        if values.point_weights is not None or values.n_effective is not None:
            raise ConfigError("the pose-aware problem weighs every point 1/N (its pose term "
                              "couples all points): point weights and n_effective are not "
                              "supported with cost.poses: estimated")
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


def _marginal_coupling(shape: ProblemShape, hard: bool) -> ca.Function:
    """``(V, S) = f(X, L0, Pf, Rf, sigma, sharpness, rs, ps)`` (MX): the pose coupling
    ``V = tr(S^-1 G)`` of the mean-trace criterion and the Schur complement ``S``."""
    N, F = shape.n_points, shape.n_future
    X, L0 = ca.MX.sym("X", 3, N), ca.MX.sym("L0", 6, N)
    Pf, Rf = ca.MX.sym("Pf", 3, F), ca.MX.sym("Rf", 9, F)
    sigma, sharp = ca.MX.sym("sigma"), ca.MX.sym("sharpness")
    rs, ps = ca.MX.sym("rotation_sigma"), ca.MX.sym("position_sigma")
    vis = "hard" if hard else "soft"
    terms = mg.point_terms_function(shape.intrinsics, F, vis).map(
        f"marginal_terms_{vis}", shape.parallelization, N, [2, 3, 4, 5], [0, 1, 2, 3])
    _, M, G, Cp = terms(X, L0, Pf, Rf, sigma, sharp, 1.0 / N)
    # the assembly with t = 0 returns tr(S^-1 G) alone
    V, S = mg.assembly_function(F)(0, M, G, Cp, rs, ps)
    return ca.Function(f"marginal_coupling_{vis}", [X, L0, Pf, Rf, sigma, sharp, rs, ps],
                       [V, S], ["X", "L0", "Pf", "Rf", "sigma", "sharpness", "rs", "ps"],
                       ["V", "S"])


def _coupling_gradient(shape: ProblemShape, coupling: ca.Function) -> ca.Function:
    """``(V, dV/dz) = f(X, L0, Pf, Rf, sigma, sharpness, rs, ps)``, ``z = [vec(Pf);
    vec(Rf)]`` (12F): one reverse sweep of ``coupling``."""
    N, F = shape.n_points, shape.n_future
    args = [ca.MX.sym("X", 3, N), ca.MX.sym("L0", 6, N), ca.MX.sym("Pf", 3, F),
            ca.MX.sym("Rf", 9, F), ca.MX.sym("sigma"), ca.MX.sym("sharpness"),
            ca.MX.sym("rs"), ca.MX.sym("ps")]
    V, _ = coupling(*args)
    dz = ca.gradient(V, ca.vertcat(ca.vec(args[2]), ca.vec(args[3])))
    return ca.Function("marginal_coupling_grad", args, [V, dz],
                       ["X", "L0", "Pf", "Rf", "sigma", "sharpness", "rs", "ps"], ["V", "dV"])


def _coupling_hessian(shape: ProblemShape, coupling: ca.Function) -> ca.Function:
    """``H = f(w, p)``: Hessian of ``V`` in the free waypoints by central differences of
    the exact gradient ``(dz/dw)^T dV/dz`` (3K x 3K, symmetrized), all 6K gradients in one
    map."""
    N, K = shape.n_points, shape.n_free
    lay = MarginalParamLayout(N).slices
    w, p = ca.MX.sym("w", 3 * K), ca.MX.sym("p", lay["scale"].start)
    X, L0 = ca.reshape(p[lay["X"]], 3, N), ca.reshape(p[lay["L0"]], 6, N)
    start, goal, c = p[lay["start"]], p[lay["goal"]], p[lay["interest"]]
    Pf, Rf, Jpose = _future_poses(shape)(w, start, goal, c, p[lay["goal_rotation"]])
    _, dz = _coupling_gradient(shape, coupling)(X, L0, Pf, Rf, p[lay["sigma"]],
                                                p[lay["sharpness"]], p[lay["rotation_sigma"]],
                                                p[lay["position_sigma"]])
    grad = ca.Function("coupling_grad_w", [w, p], [ca.mtimes(Jpose.T, dz)])
    h = HESSIAN_STEP * (1 + ca.fabs(w))
    E = ca.diag(h)
    W = ca.horzcat(ca.repmat(w, 1, 3 * K) + E, ca.repmat(w, 1, 3 * K) - E)
    G = grad.map("coupling_grad_fd", shape.parallelization, 6 * K, [1], [])(W, p)
    H = (G[:, :3 * K] - G[:, 3 * K:]) / ca.repmat(2 * h.T, 3 * K, 1)
    return ca.Function("coupling_hessian", [w, p], [0.5 * (H + H.T)])


def _hard_traces(shape: ProblemShape) -> ca.Function:
    """``(U, traces) = f(X, L0, Pf, Rf, sigma, rs, ps)``: the marginal mean trace and the
    per-point ``tr(Sigma_i)`` (1 x N) with the hard visibility test (for reports)."""
    N, F = shape.n_points, shape.n_future
    X, L0 = ca.MX.sym("X", 3, N), ca.MX.sym("L0", 6, N)
    Pf, Rf = ca.MX.sym("Pf", 3, F), ca.MX.sym("Rf", 9, F)
    sigma, rs, ps = ca.MX.sym("sigma"), ca.MX.sym("rs"), ca.MX.sym("ps")
    _, S = _marginal_coupling(shape, hard=True)(X, L0, Pf, Rf, sigma, 0, rs, ps)
    cov = mg.point_covariance_function(shape.intrinsics, F, "hard").map(
        "marginal_cov_hard", shape.parallelization, N, [2, 3, 4, 5, 6], [])
    Sig, _ = cov(X, L0, Pf, Rf, sigma, 0, ca.inv(S))
    traces = Sig[0, :] + Sig[3, :] + Sig[5, :]  # SYM3 order: 11 12 13 22 23 33
    return ca.Function("marginal_hard", [X, L0, Pf, Rf, sigma, rs, ps],
                       [ca.sum2(traces) / N, traces])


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
        if shape.n_theta or shape.turning:
            raise ConfigError("the marginal (pose-aware) problem (cost.poses: estimated) has no "
                              "orientation variables and no turning cost: use "
                              "camera.orientation: look-at, cost.gamma 0 and camera.max_turn "
                              "null, or cost.poses: known")
        self.shape = shape
        self.layout = MarginalParamLayout(shape.n_points)
        N, K = shape.n_points, shape.n_free
        lay = self.layout.slices
        w = ca.MX.sym("w", 3 * K)
        p = ca.MX.sym("p", self.layout.size)
        X = ca.reshape(p[lay["X"]], 3, N)
        L0 = ca.reshape(p[lay["L0"]], 6, N)
        start, goal, c = p[lay["start"]], p[lay["goal"]], p[lay["interest"]]
        # (SCALARS also holds gamma: no turning cost here, PlannerOptions refuses it)
        alpha, beta, q, offset, sharp, sigma = (
            p[lay[s]] for s in ("alpha", "beta", "q", "offset", "sharpness", "sigma"))
        rs, ps = (p[lay[s]] for s in POSE_SCALARS)

        trace_fn, grad_fn = _point_functions(shape)
        par = shape.parallelization
        grad_map = grad_fn.map("point_trace_grad_map", par, N, [2, 3, 4, 5], [])
        grad_sum = grad_fn.map("point_trace_grad_sum", par, N, [2, 3, 4, 5], [0, 1])
        trace_map = trace_fn.map("point_trace_map", par, N, [2, 3, 4, 5], [])
        self.path_terms = _path_terms(shape)
        poses = _future_poses(shape)  # look-at only: the variables are the waypoints
        self.future_poses, self.initial_function = poses, _initial_function(shape)
        Pf, Rf, Jpose = poses(w, start, goal, c, p[lay["goal_rotation"]])
        D, rD, JD, psi, Jpsi, e, Je, HD, HPhi = self.path_terms(w, start, goal, q, offset)
        Phi = ca.sumsqr(psi)
        pt = (X, L0, Pf, Rf, sigma, sharp)
        ones = ca.DM.ones(1, N)  # the per-point weights of viewpath's functions: 1 here
        coupling = _marginal_coupling(shape, hard=False)
        V_only, _ = coupling(*pt, rs, ps)
        V, dVz = _coupling_gradient(shape, coupling)(*pt, rs, ps)

        U = ca.sum2(trace_map(*pt)) / N + V_only
        C = U + alpha * D + beta * Phi
        # Residual: the known-pose traces, sqrt(V), the path and obstacle residuals.
        t_vals, dt = grad_map(*pt, ones)  # 1 x N, 12F x N
        rV = ca.sqrt(V)
        r = ca.vertcat(ca.sqrt(t_vals.T / N), rV, ca.sqrt(alpha) * rD, ca.sqrt(beta) * psi)
        JU = ca.mtimes(dt.T, Jpose) * ca.repmat(0.5 / ca.sqrt(N * t_vals.T), 1, 3 * K)
        gV = ca.mtimes(Jpose.T, dVz)  # 3K
        JV = (0.5 / rV) * gV.T
        Jr = ca.vertcat(JU, JV, ca.sqrt(alpha) * JD, ca.sqrt(beta) * Jpsi)
        t_sum, dt_sum = grad_sum(*pt, ones)
        g = (ca.mtimes(Jpose.T, dt_sum) / N + gV + 2 * alpha * ca.mtimes(JD.T, rD)
             + 2 * beta * ca.mtimes(Jpsi.T, psi))
        Cr = t_sum / N + V + alpha * ca.sumsqr(rD) + beta * Phi
        # Hessian: exact known-pose part, central differences of the exact dV/dw.
        HV = _coupling_hessian(shape, coupling)(w, p)
        HU = _uncertainty_hessian(shape, X, L0, Pf, Rf, c, sigma, sharp, ones, N)
        H_exact = ca.densify(HU + 0.5 * (HV + HV.T) + alpha * HD + beta * HPhi)
        lam_g = ca.MX.sym("lam_g", int(e.shape[0]))
        Hg = _constraint_hessian(shape)(w, start, goal, lam_g)
        U_hard, traces_hard = _hard_traces(shape)(X, L0, Pf, Rf, sigma, rs, ps)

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
            # the protocol's criterion outputs: a-opt only, so the criterion is U itself
            ca.Function("evaluate_hard", [w, p],
                        [U_hard, traces_hard, D, Phi, U_hard, traces_hard], *io,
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

