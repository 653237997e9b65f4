"""The uncertainty term with the future camera poses estimated with the points.

The problem's other terms are those of the known-pose problem; this uncertainty term is the
marginal ``U`` of ``nlpplan.model.marginal`` (the points' block of the inverse joint
information of points and future poses, each future camera with an isotropic Gaussian
pose prior)::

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

Rigs (``shape.rig``): the future poses are the bodies', one pose prior per body; each
camera's pose and observation Jacobian are composed from the body's through its fixed
extrinsics inside ``model.marginal`` (its notes: "Rigs").

Derivatives (all exact). The per-point trace gradients in the 12F pose numbers
``z = [vec(Pf); vec(Rf)]`` are the known-pose term's mapped SX gradients; ``dV/dz`` is
``model.marginal.coupling_gradient_function`` (the adjoint identity: dense products and a
second map over the points, no reverse sweep through the mapped blocks; the ``gradient``
Function takes the whole weighted trace's gradient from it in one pass); both are chained
with the sparse pose Jacobian (``poses.future_poses``) ``dz/dx`` (look-at or oriented cameras: the
coupling functions see only the poses). The ``hessian`` Function is the known-pose
term's exact Hessian (with the path and turning terms) plus the Hessian of ``V`` by
differences of the exact ``dV/dx`` over all variables (``_coupling_hessian``: forward in
the waypoints, central in the orientation variables, one map).
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass

import casadi as ca
import numpy as np

from nlpplan.errors import ConfigError
from nlpplan.model import marginal as mg
from nlpplan.model import marginal_blas as blas
from nlpplan.model.visibility_model import GLOBAL_PARAMS, N_POINT_PARAMS
from nlpplan.problem.base import SOLVER_SCALARS, ParamLayout, ProblemData, ProblemShape
from nlpplan.problem.poses import future_poses
from nlpplan.problem.terms.base import Piece, Symbols
from nlpplan.problem.terms.known_poses import known_rows, known_uncertainty_hessian, point_maps

POSE_SCALARS = ("rotation_sigma", "position_sigma")
# Relative forward-difference step of the Hessian of V: about the square root of the
# exact gradient's relative rounding (the 6F x 6F solves), which limits the accuracy.
HESSIAN_STEP = 1e-5


class MarginalParamLayout(ParamLayout):
    """``ParamLayout`` with ``POSE_SCALARS`` after the base entries (``size`` grows by 2),
    then the solvers' ``SOLVER_SCALARS`` (the cost ``scale`` stays the last entry)."""

    def __init__(self, n_points: int, learned: bool = False):
        super().__init__(n_points, learned)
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
                              "(use MarginalProblemData or Planner.data with estimated poses)")
        sig = [float(getattr(values, s)) for s in POSE_SCALARS]
        if not all(np.isfinite(s) and s > 0 for s in sig):
            raise ConfigError(f"rotation_sigma and position_sigma must be positive numbers "
                              f"[rad, scene units], got {sig}", key=POSE_SCALARS)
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


def _layout(shape: ProblemShape) -> MarginalParamLayout:
    return MarginalParamLayout(shape.n_points, shape.learned)


def _coupling_args(shape: ProblemShape, p):
    """The inputs of ``model.marginal.coupling_function`` but the poses, from ``p``: the
    weights are ``rho / n_eff``, so that ``V`` is the normalized coupling; with the
    learned model its inputs (the points' parameters, the globals) last."""
    N, lay = shape.n_points, _layout(shape).slices
    X, L0 = ca.reshape(p[lay["X"]], 3, N), ca.reshape(p[lay["L0"]], 6, N)
    rho = p[lay["rho"]].T / p[lay["n_eff"]]
    detect = ((ca.reshape(p[lay["vis"]], N_POINT_PARAMS, N),
               *[p[lay[g]] for g in GLOBAL_PARAMS]) if shape.learned else ())
    return (X, L0, p[lay["sigma"]], p[lay["sharpness"]], p[lay["rotation_sigma"]],
            p[lay["position_sigma"]], rho, *detect)


def _call(fn: ca.Function, args, Pf, Rf):
    X, L0, sigma, sharp, rs, ps, rho = args[:7]
    return fn(X, L0, Pf, Rf, sigma, sharp, rs, ps, rho, *args[7:])


def _marginal_coupling(shape: ProblemShape, hard: bool) -> ca.Function:
    """``(V, S, t) = f(X, L0, Pf, Rf, sigma, sharpness, rs, ps, rho)`` (MX): the pose
    coupling ``V = tr(S^-1 G)`` of the weighted trace criterion, the Schur complement and
    the known-pose traces (``model.marginal.coupling_function``, the shape's inset)."""
    return mg.coupling_function(shape.intrinsics, shape.n_points, shape.n_future,
                                "hard" if hard else "soft", float(shape.edge_inset),
                                shape.parallelization, rig=shape.rig,
                                learned=shape.learned)


def _coupling_gradient(shape: ProblemShape, with_trace: bool = False) -> ca.Function:
    """``(V, dV/dz) = f(X, L0, Pf, Rf, sigma, sharpness, rs, ps, rho)``, ``z = [vec(Pf);
    vec(Rf)]`` (12F), exact (``model.marginal.coupling_gradient_function``; with the
    weighted known-pose traces added when ``with_trace``)."""
    return mg.coupling_gradient_function(shape.intrinsics, shape.n_points, shape.n_future,
                                         "soft", float(shape.edge_inset),
                                         shape.parallelization, with_trace=with_trace,
                                         rig=shape.rig, learned=shape.learned)


def _coupling_hessian(shape: ProblemShape, gradient: ca.Function | None = None,
                      parallelization: str | None = None) -> ca.Function:
    """``H = f(x, p)``: Hessian of ``V`` in the variables ``x = [w; theta]`` (``n`` =
    ``shape.n_variables``) by differences of the exact gradient ``(dz/dx)^T dV/dz`` (n x n,
    symmetrized), steps ``h_k = HESSIAN_STEP (1 + |x_k|)``, all in one map: forward in the
    3K waypoint coordinates (measured against the AD Hessian, forward at this step and
    central at 6e-6 both err by about 2e-5 relative, limited by the gradient's rounding;
    benchmarks/pose_aware.md), central in the orientation variables (forward ones erred by
    4e-4 there): 1 + 3K + 2 n_theta gradient evaluations. ``gradient``: the Function of
    ``(V, dV/dz)`` (``_coupling_gradient``'s inputs; default that CasADi one);
    ``parallelization`` of the map (default the shape's; "serial" for a gradient that calls
    Python, the numpy coupling).
    """
    n = shape.n_variables
    lay = _layout(shape).slices
    w, p = ca.MX.sym("w", n), ca.MX.sym("p", _layout(shape).size)
    start, goal, c = p[lay["start"]], p[lay["goal"]], p[lay["interest"]]
    Pf, Rf, Jpose = future_poses(shape)(w, start, goal, c, p[lay["goal_rotation"]])
    gradient = _coupling_gradient(shape) if gradient is None else gradient
    _, dz = _call(gradient, _coupling_args(shape, p), Pf, Rf)
    grad = ca.Function("coupling_grad_w", [w, p], [ca.mtimes(Jpose.T, dz)])
    h = HESSIAN_STEP * (1 + ca.fabs(w))
    m = 3 * shape.n_free  # waypoint coordinates first, then the orientation variables
    E = ca.diag(h)
    W = ca.horzcat(w, ca.repmat(w, 1, n) + E, ca.repmat(w, 1, n - m) - E[:, m:])
    par = shape.parallelization if parallelization is None else parallelization
    G = grad.map("coupling_grad_fd", par, 1 + 2 * n - m, [1], [])(W, p)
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
    lay = _layout(shape).slices
    Pf, Rf = ca.MX.sym("Pf", 3, F), ca.MX.sym("Rf", 9, F)
    p = ca.MX.sym("p", _layout(shape).size)
    args = _coupling_args(shape, p)
    fwd = mg.point_blocks_function(shape.intrinsics, F, "hard", rig=shape.rig,
                                   learned=shape.learned).map(
        "marginal_blocks_hard", shape.parallelization, N,
        [2, 3, 4, 5] + ([8, 9] if shape.learned else []), [3])
    X, L0, sigma, _, rs, ps, rho = args[:7]
    active = p[lay["rho"]].T > 0
    t, Bt, Wt, Cp, _ = fwd(X, L0, Pf, Rf, sigma, 0, ca.if_else(active, 1, 0), *args[7:])
    S, _ = mg.coupling_matrices(Bt, Wt, Cp, mg.triple_weights(rho, N), rs, ps, F)
    traces = mg.marginal_traces(t, Wt, S, N)
    U = ca.sum2(ca.if_else(active, traces, 0)) / ca.sum2(active)
    return ca.Function("marginal_hard", [Pf, Rf, p], [U, traces, ca.sum2(rho * traces)])


COUPLINGS = ("numpy", "casadi")  # where the dense products of the pose coupling run


class Leaves:
    """The mapped per-point SX Functions a numpy-coupling term calls (``used``, by name),
    each replaced by the Function of the same name in ``replace`` when given (their
    compiled twins: ``codegen.compiled.compile_leaves``)."""

    def __init__(self, replace: dict | None = None):
        self.replace = dict(replace or {})
        self.used: dict[str, ca.Function] = {}

    def __call__(self, fn: ca.Function) -> ca.Function:
        name = fn.name()
        self.used[name] = fn
        return self.replace.get(name, fn)


def _numpy_functions(shape: ProblemShape, leaf: Leaves) -> dict:
    """The coupling Functions of the numpy path (``model.marginal_blas``), with the inputs
    and outputs of the CasADi ones: ``value`` ``(V, t)``, ``gradient`` and
    ``gradient_trace`` ``(V, dV/dz)`` (the latter of the whole weighted trace) and
    ``hard`` ``(U, traces, criterion) = f(Pf, Rf, p)``."""
    N, F = shape.n_points, shape.n_future
    intr, inset, par = shape.intrinsics, float(shape.edge_inset), shape.parallelization
    names, syms = mg._coupling_symbols(N, F, shape.learned)
    blocks = leaf(blas.blocks_map(intr, N, F, "soft", inset, par, shape.rig, shape.learned))
    out = {"value": ca.Function("marginal_coupling_soft", syms,
                                list(blas.value_expressions(blocks, syms, N, F)), names,
                                ["V", "t"])}
    adjoint = leaf(blas.adjoint_map(intr, N, F, inset, par, shape.rig, shape.learned))
    for key, trace in (("gradient", False), ("gradient_trace", True)):
        out[key] = ca.Function(f"marginal_coupling_{key}", syms,
                               list(blas.gradient_expressions(blocks, adjoint, syms, N, F,
                                                              trace)), names, ["V", "dV"])
    hard = leaf(blas.blocks_map(intr, N, F, "hard", 0.0, par, shape.rig, shape.learned))
    Pf, Rf = ca.MX.sym("Pf", 3, F), ca.MX.sym("Rf", 9, F)
    p = ca.MX.sym("p", _layout(shape).size)
    args = _coupling_args(shape, p)
    X, L0, sigma, sharp, rs, ps, rho = args[:7]
    active = p[_layout(shape).slices["rho"]].T > 0
    traces = blas.hard_traces_expressions(
        hard, [X, L0, Pf, Rf, sigma, sharp, rs, ps, rho, *args[7:]], active, N, F)
    U = ca.sum2(ca.if_else(active, traces, 0)) / ca.sum2(active)
    out["hard"] = ca.Function("marginal_hard", [Pf, Rf, p],
                              [U, traces, ca.sum2(rho * traces)])
    return out


def _casadi_functions(shape: ProblemShape) -> dict:
    """The coupling Functions of ``model.marginal`` (CasADi's products: code-generates)."""
    value = _marginal_coupling(shape, hard=False)
    names, syms = mg._coupling_symbols(shape.n_points, shape.n_future, shape.learned)
    V, _, t = value(*syms)
    return {"value": ca.Function("marginal_coupling_soft", syms, [V, t], names, ["V", "t"]),
            "gradient": _coupling_gradient(shape),
            "gradient_trace": _coupling_gradient(shape, with_trace=True),
            "hard": _hard_traces(shape)}


class EstimatedPoses:
    """The marginal uncertainty term (see the module notes): ``V = (1/n_eff) sum_i rho_i
    tr(A_i^-1) + V_pose``; residual rows the known-pose ones and ``sqrt(V_pose)``; the exact
    Hessian the known-pose one plus the differences of ``dV_pose/dx`` (a late piece); hard
    ``U`` (marginal mean trace), ``traces``, ``criterion`` and ``values`` (the traces)."""

    name = "uncertainty"
    pose_aware = True

    def __init__(self, coupling: str = "numpy", leaves: dict | None = None):
        if coupling not in COUPLINGS:
            raise ConfigError(f"coupling must be one of {COUPLINGS}, got {coupling!r}")
        self.coupling = coupling
        self.leaves = Leaves(leaves)
        # numpy callbacks (and compiled leaves) carry no derivatives: nlpsol must not
        # differentiate the objective (every solver supplies its own derivatives)
        self.nlpsol_options = ({"no_nlp_grad": True, "calc_lam_p": False}
                               if coupling == "numpy" else {})

    @staticmethod
    def layout(n_points: int, learned: bool = False) -> ParamLayout:
        return MarginalParamLayout(n_points, learned)

    @staticmethod
    def cache_key(shape: ProblemShape) -> str:
        """The shape's key marked pose-aware (the Function names are the known-pose
        problem's)."""
        return hashlib.sha256(f"marginal:{shape.key()}".encode()).hexdigest()[:16]

    def piece(self, sym: Symbols) -> Piece:
        shape, rho, n_eff = sym.shape, sym.rho, sym.n_eff
        cargs = _coupling_args(shape, sym.p)
        Pf, Rf = sym.Pf, sym.Rf
        fns = (_numpy_functions(shape, self.leaves) if self.coupling == "numpy"
               else _casadi_functions(shape))
        # the known-pose rows' map is a leaf too (compiled with the coupling's blocks)
        grad_map = point_maps(shape)[1]
        grad_map = self.leaves(grad_map) if self.coupling == "numpy" else grad_map
        # cost: the known-pose traces come with the coupling's blocks (one pass)
        V_only, t_only = _call(fns["value"], cargs, Pf, Rf)
        V, dVz = _call(fns["gradient"], cargs, Pf, Rf)
        U = ca.sum2(rho * t_only) / n_eff + V_only
        rU, JU = known_rows(shape, sym, grad_map)
        rV = ca.sqrt(V)
        gV = ca.mtimes(sym.Jpose.T, dVz)  # nx: dV/dz chained with the poses' Jacobian
        JV = ca.if_else(V > 0, 0.5 / rV, 0) * gV.T
        # the gradient alone: U and dU/dz in one pass of the adjoint (no per-point rows)
        U_g, dUz = _call(fns["gradient_trace"], cargs, Pf, Rf)
        U_hard, traces, crit = fns["hard"](Pf, Rf, sym.p)
        # the protocol's criterion outputs: the weighted trace criterion (a-opt, relative-a
        # through the weights) and the per-point traces
        hard = {"U": U_hard, "traces": traces, "criterion": crit, "values": traces}
        known_H = known_uncertainty_hessian(shape, sym)
        if self.coupling == "numpy":  # a leaf: compiled with the others
            known_H = self.leaves(ca.Function("known_uncertainty_hessian", [sym.w, sym.p],
                                              [known_H]))(sym.w, sym.p)
        return Piece(cost=U, r=[rU, rV], Jr=[JU, JV], grad_cost=U_g,
                     grad=ca.mtimes(sym.Jpose.T, dUz), hessian=known_H,
                     late_hessian=_coupling_hessian(
                         shape, fns["gradient"],
                         "serial" if self.coupling == "numpy" else None)(sym.w, sym.p),
                     hard=hard)
