"""The parametric view-path NLP, built once per shape.

Variables: the K free waypoints ``w`` (3K, waypoint after waypoint). Parameters: one flat
vector ``p`` whose layout is ``ParamLayout``: structure estimate, prior information,
start, goal, interest point and the scalar weights. A re-solve with other parameter values
rebuilds nothing.

Construction (DESIGN.md section 5): the camera poses are computed once per evaluation by a
small SX function of the waypoints; the per-point uncertainty ``trace(L_i^-1)`` is an SX
function of one point and all future poses, ``map``-ped over the points inside an MX graph.
Derivatives are assembled explicitly: the mapped per-point gradient with respect to the
poses (12 numbers per camera) is chained with the sparse Jacobian of the poses, which keeps
the residual Jacobian O(MN) instead of the O(M^2 N) of differentiating through the map.

This module imports no solver.
"""

from __future__ import annotations

import hashlib
import time
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from . import constraints as cons
from . import cost as costs
from .camera import Intrinsics, look_at, pose_function
from .information import SYM3, sym3_from_matrix, trace_inv_sym3, view_information

SCALARS = ("alpha", "beta", "q", "offset", "sharpness", "sigma")


@dataclass(frozen=True)
class ProblemShape:
    """Everything that fixes the structure of the symbolic problem (and its compiled code).

    Parameters
    ----------
    n_points : N, points in the structure estimate.
    n_free : K, free waypoints between start and goal (M = K + 2 cameras).
    intrinsics : camera intrinsics (constants of the graph).
    up : world up vector.
    residual_form : "vector" (default) or "scalar" path residuals (see ``cost``).
    obstacles : obstacle objects (hashable). Soft ones (``hard`` false) add ``psi(x)`` to
        the cost (see ``cost.obstacle_residual``); hard ones add the constraints
        ``violation(x) <= 0`` at every sample point (``constraints.obstacle_constraints``).
    segment_samples : interior samples per segment for the obstacle potential.
    parallelization : CasADi map parallelization, "serial" or "openmp".
    """

    n_points: int
    n_free: int
    intrinsics: Intrinsics
    up: tuple[float, float, float] = (0.0, 0.0, 1.0)
    residual_form: str = "vector"
    obstacles: tuple = ()
    segment_samples: int = 4
    parallelization: str = "serial"

    def __post_init__(self):
        if self.n_points < 1:
            raise ValueError(f"n_points must be >= 1, got {self.n_points}")
        if self.n_free < 1:
            raise ValueError(f"path.waypoints must be >= 1, got {self.n_free}")
        if self.residual_form not in costs.RESIDUAL_FORMS:
            raise ValueError(
                f"cost.residual must be one of {costs.RESIDUAL_FORMS}, got {self.residual_form!r}"
            )

    @property
    def n_cameras(self) -> int:
        """M, cameras on the path including start and goal."""
        return self.n_free + 2

    @property
    def n_future(self) -> int:
        """F = K + 1 cameras whose images are still to be taken (free waypoints and goal)."""
        return self.n_free + 1

    def key(self) -> str:
        """Stable hash of the shape and the CasADi version (names generated code)."""
        text = repr((self, ca.__version__))
        return hashlib.sha256(text.encode()).hexdigest()[:16]


class ParamLayout:
    """Layout of the flat parameter vector: ``X`` (3N), ``L0`` (6N, SYM3 per point),
    ``start`` (3), ``goal`` (3), ``interest`` (3), then ``SCALARS``."""

    def __init__(self, n_points: int):
        self.n_points = n_points
        sizes = [("X", 3 * n_points), ("L0", 6 * n_points), ("start", 3), ("goal", 3),
                 ("interest", 3)] + [(s, 1) for s in SCALARS]
        self.slices: dict[str, slice] = {}
        k = 0
        for name, n in sizes:
            self.slices[name] = slice(k, k + n)
            k += n
        self.size = k

    def pack(self, values: ProblemData) -> np.ndarray:
        """Flat numeric parameter vector of ``values``."""
        p = np.empty(self.size)
        p[self.slices["X"]] = values.points.reshape(-1)
        p[self.slices["L0"]] = values.prior6.reshape(-1)
        for name in ("start", "goal", "interest"):
            p[self.slices[name]] = getattr(values, name)
        for name in SCALARS:
            p[self.slices[name]] = getattr(values, name)
        return p


@dataclass
class ProblemData:
    """Numeric values of the parameters of one solve.

    Attributes
    ----------
    points : (N, 3) structure estimate [scene units].
    prior : (N, 3, 3) or (N, 6) prior information [1 / scene unit^2].
    start, goal, interest : (3,) positions [scene units].
    alpha : path weight [1 / scene unit^(q-2)]; beta : obstacle weight; q : path exponent;
    offset : path offset d [scene units]; sharpness : visibility sharpness [1/px];
    sigma : pixel noise [px].
    """

    points: np.ndarray
    prior: np.ndarray
    start: np.ndarray
    goal: np.ndarray
    interest: np.ndarray
    alpha: float
    q: float = 2.0
    offset: float = 0.0
    beta: float = 1.0
    sharpness: float = 0.1
    sigma: float = 1.0
    prior6: np.ndarray = field(init=False, repr=False)

    def __post_init__(self):
        self.points = np.asarray(self.points, dtype=float).reshape(-1, 3)
        prior = np.asarray(self.prior, dtype=float)
        is_matrix = prior.shape[-2:] == (3, 3)
        self.prior6 = sym3_from_matrix(prior) if is_matrix else prior.reshape(-1, 6)
        for name in ("start", "goal", "interest"):
            setattr(self, name, np.asarray(getattr(self, name), dtype=float).reshape(3))


def _future_poses(shape: ProblemShape) -> ca.Function:
    """``(Pf, Rf, J) = poses(w, start, goal, c)``: positions (3xF) and flattened rotations
    (9xF) of the future cameras and the sparse Jacobian of ``[vec(Pf); vec(Rf)]`` in ``w``."""
    K = shape.n_free
    w = ca.SX.sym("w", 3 * K)
    start = ca.SX.sym("start", 3)
    goal = ca.SX.sym("goal", 3)
    c = ca.SX.sym("c", 3)
    pose = pose_function(shape.up)
    Pf = ca.horzcat(ca.reshape(w, 3, K), goal)
    Rf = ca.horzcat(*[pose(Pf[:, j], c) for j in range(shape.n_future)])
    z = ca.vertcat(ca.vec(Pf), ca.vec(Rf))
    return ca.Function(
        "future_poses", [w, start, goal, c], [Pf, Rf, ca.jacobian(z, w)],
        ["w", "start", "goal", "c"], ["Pf", "Rf", "J"],
    )


def _point_functions(shape: ProblemShape, hard: bool = False):
    """Per-point SX functions of ``(X, L0, Pf, Rf, sigma, sharpness)``: the trace
    ``trace((L0 + sum_j L_ij)^-1)`` and (soft only) the trace with its gradient in
    ``[vec(Pf); vec(Rf)]``."""
    F = shape.n_future
    X = ca.SX.sym("X", 3)
    L0 = ca.SX.sym("L0", 6)
    Pf = ca.SX.sym("Pf", 3, F)
    Rf = ca.SX.sym("Rf", 9, F)
    sigma = ca.SX.sym("sigma")
    sharp = ca.SX.sym("sharpness")
    L = L0
    for j in range(F):
        R = ca.reshape(Rf[:, j], 3, 3)
        L = L + view_information(shape.intrinsics, R, Pf[:, j], X, sigma, None if hard else sharp)
    t = trace_inv_sym3(*[L[k] for k in range(6)])
    args = [X, L0, Pf, Rf, sigma, sharp]
    names = ["X", "L0", "Pf", "Rf", "sigma", "sharpness"]
    trace = ca.Function("point_trace_hard" if hard else "point_trace", args, [t], names, ["t"])
    if hard:
        return trace, None
    g = ca.gradient(t, ca.vertcat(ca.vec(Pf), ca.vec(Rf)))
    grad = ca.Function("point_trace_grad", args, [t, g], names, ["t", "dt"])
    return trace, grad


def _sym3_matrix(a):
    """3x3 symmetric CasADi matrix from its SYM3 entries."""
    return ca.vertcat(ca.horzcat(a[0], a[1], a[2]), ca.horzcat(a[1], a[3], a[4]),
                      ca.horzcat(a[2], a[4], a[5]))


def _inverse_sym3(A):
    """Inverse of a symmetric 3x3 CasADi matrix by its adjugate."""
    a11, a12, a13, a22, a23, a33 = A[0, 0], A[0, 1], A[0, 2], A[1, 1], A[1, 2], A[2, 2]
    c11 = a22 * a33 - a23 * a23
    c12 = a13 * a23 - a12 * a33
    c13 = a12 * a23 - a13 * a22
    c22 = a11 * a33 - a13 * a13
    c23 = a12 * a13 - a11 * a23
    c33 = a11 * a22 - a12 * a12
    det = a11 * c11 + a12 * c12 + a13 * c13
    return _sym3_matrix([c11, c12, c13, c22, c23, c33]) / det


def _point_hessian_function(shape: ProblemShape) -> ca.Function:
    """Per-point exact Hessian of ``t = trace(L^-1)`` in the free waypoints (3K x 3K).

    With ``L = L0 + sum_j A_j(x_j)``, each camera's information depending only on its own
    position, ``d2t/dx_ja dx_kb = 2 tr(L^-1 dA_ja L^-1 dA_kb L^-1)
    - delta_jk tr(L^-2 d2A_j/dx_ja dx_jb)``. The first term needs only first derivatives of
    the per-view information; the second is block diagonal. This costs O(K^2) per point
    instead of differentiating the whole mapped graph twice. Poses are recomputed per point
    here because the second term needs second derivatives of the look-at rotation.
    """
    K = shape.n_free
    X = ca.SX.sym("X", 3)
    L0 = ca.SX.sym("L0", 6)
    W = ca.SX.sym("W", 3, K)
    goal = ca.SX.sym("goal", 3)
    c = ca.SX.sym("c", 3)
    sigma = ca.SX.sym("sigma")
    sharp = ca.SX.sym("sharpness")
    up = ca.DM(shape.up)
    cams = [W[:, j] for j in range(K)] + [goal]
    A = [view_information(shape.intrinsics, look_at(x, c, up), x, X, sigma, sharp) for x in cams]
    Li = _inverse_sym3(_sym3_matrix(L0 + sum(A[1:], A[0])))
    # First-order terms: G_ja = L^-1 dA_j/dx_ja.
    G = []
    for j in range(K):
        dA = ca.jacobian(A[j], cams[j])
        G.extend(ca.mtimes(Li, _sym3_matrix(dA[:, a])) for a in range(3))
    GLt = [ca.vec(ca.mtimes(g, Li).T) for g in G]
    n = 3 * K
    H = ca.SX(n, n)
    for u in range(n):
        for v in range(u, n):
            h = 2 * ca.dot(ca.vec(G[u]), GLt[v])  # 2 tr(G_u G_v L^-1), symmetric in u, v
            H[u, v] = h
            H[v, u] = h
    # Second-order term, block diagonal: -tr(M d2A_j) with M = L^-2 held fixed.
    M = ca.mtimes(Li, Li)
    Msym = ca.SX.sym("M", 6)
    weights = ca.DM([1, 2, 2, 1, 2, 1])  # <M, A> over the SYM3 entries of symmetric matrices
    Mvec = ca.vertcat(*[M[i, j] for i, j in SYM3])
    for j in range(K):
        s_j = ca.dot(Msym * weights, A[j])
        Hj = ca.substitute(ca.hessian(s_j, cams[j])[0], Msym, Mvec)
        H[3 * j:3 * j + 3, 3 * j:3 * j + 3] -= Hj
    return ca.Function("point_trace_hessian", [X, L0, W, goal, c, sigma, sharp], [H],
                       ["X", "L0", "W", "goal", "c", "sigma", "sharpness"], ["H"])


def _path_terms(shape: ProblemShape) -> ca.Function:
    """``(D, rD, JD, psi, Jpsi, e, Je) = path_terms(w, start, goal, q, offset)``: path cost,
    path residual and Jacobian, obstacle residual and Jacobian, ellipsoid sums and Jacobian.
    """
    K = shape.n_free
    w = ca.SX.sym("w", 3 * K)
    start = ca.SX.sym("start", 3)
    goal = ca.SX.sym("goal", 3)
    q = ca.SX.sym("q")
    d = ca.SX.sym("offset")
    P = ca.horzcat(start, ca.reshape(w, 3, K), goal)
    D = costs.path_cost(P, q, d)
    rD = costs.path_residual(P, q, d, shape.residual_form)
    soft = [ob for ob in shape.obstacles if not getattr(ob, "hard", False)]
    hard = [ob for ob in shape.obstacles if getattr(ob, "hard", False)]
    psi = costs.obstacle_residual(P, soft, shape.segment_samples)
    e = ca.vertcat(cons.ellipsoid_sums(P),
                   cons.obstacle_constraints(P, hard, shape.segment_samples))
    return ca.Function(
        "path_terms", [w, start, goal, q, d],
        [D, rD, ca.jacobian(rD, w), psi, ca.jacobian(psi, w), e, ca.jacobian(e, w),
         ca.hessian(D, w)[0], ca.hessian(ca.sumsqr(psi), w)[0]],
        ["w", "start", "goal", "q", "offset"],
        ["D", "rD", "JD", "psi", "Jpsi", "e", "Je", "HD", "HPhi"],
    )


class ViewPathProblem:
    """The view-path NLP of one shape, as CasADi Functions of ``(w, p)``.

    Functions (all with inputs ``w`` (3K) and ``p`` (``layout.size``)):

    - ``cost``: ``C, U, D, Phi`` (smooth visibility, what is minimized).
    - ``residual``: ``r`` with ``|r|^2 = C``.
    - ``residual_jac``: ``r, Jr`` (dense ``len(r) x 3K``).
    - ``gradient``: ``C, g`` with ``g = 2 Jr^T r``.
    - ``gn_hessian``: ``H = 2 Jr^T Jr`` (full symmetric 3K x 3K).
    - ``hessian``: the exact Hessian of ``C`` (full symmetric 3K x 3K), assembled per point
      (see ``_point_hessian_function``).
    - ``constraints``: ``e`` (K ellipsoid sums, then the hard obstacle constraints) and its
      Jacobian ``Je``; upper bounds from ``constraint_upper(L)``.
    - ``evaluate_hard``: ``U, traces`` with the hard visibility test (for reports).

    ``w_sym``, ``p_sym`` and the expressions ``C_expr``, ``g_expr`` give solvers the
    symbolic NLP (for exact Hessians).
    """

    def __init__(self, shape: ProblemShape):
        t0 = time.perf_counter()
        self.shape = shape
        self.layout = ParamLayout(shape.n_points)
        N, K = shape.n_points, shape.n_free
        lay = self.layout.slices

        w = ca.MX.sym("w", 3 * K)
        p = ca.MX.sym("p", self.layout.size)
        X = ca.reshape(p[lay["X"]], 3, N)
        L0 = ca.reshape(p[lay["L0"]], 6, N)
        start, goal, c = p[lay["start"]], p[lay["goal"]], p[lay["interest"]]
        alpha, beta, q, offset, sharp, sigma = (p[lay[s]] for s in SCALARS)

        poses = _future_poses(shape)
        trace_fn, grad_fn = _point_functions(shape)
        hard_fn, _ = _point_functions(shape, hard=True)
        par = shape.parallelization
        trace_map = trace_fn.map("point_trace_map", par, N, [2, 3, 4, 5], [])
        grad_map = grad_fn.map("point_trace_grad_map", par, N, [2, 3, 4, 5], [])
        hard_map = hard_fn.map("point_trace_hard_map", par, N, [2, 3, 4, 5], [])
        path_terms = _path_terms(shape)
        self.path_terms = path_terms  # SX Function of (w, start, goal, q, offset), see above

        Pf, Rf, Jpose = poses(w, start, goal, c)
        D, rD, JD, psi, Jpsi, e, Je, HD, HPhi = path_terms(w, start, goal, q, offset)
        Phi = ca.sumsqr(psi)

        # Cost: only the traces (no gradient work).
        t_only = trace_map(X, L0, Pf, Rf, sigma, sharp)
        U = ca.sum2(t_only) / N
        C = U + alpha * D + beta * Phi

        # Residual and its Jacobian from the mapped per-point gradients.
        t_vals, dt = grad_map(X, L0, Pf, Rf, sigma, sharp)  # 1xN, (12F)xN
        rU = ca.sqrt(t_vals.T / N)
        r = ca.vertcat(rU, ca.sqrt(alpha) * rD, ca.sqrt(beta) * psi)
        dt_dw = ca.mtimes(dt.T, Jpose)  # N x 3K
        JU = dt_dw * ca.repmat(0.5 / ca.sqrt(N * t_vals.T), 1, 3 * K)
        Jr = ca.vertcat(JU, ca.sqrt(alpha) * JD, ca.sqrt(beta) * Jpsi)
        JtJ = ca.mtimes(Jr.T, Jr)
        g = 2 * ca.mtimes(Jr.T, r)
        Cr = ca.sumsqr(r)

        U_hard_traces = hard_map(X, L0, Pf, Rf, sigma, sharp)

        # Exact Hessian of C: mapped per-point Hessians summed by the map's reduction.
        hess_map = _point_hessian_function(shape).map(
            "point_trace_hessian_map", par, N, [2, 3, 4, 5, 6], [0])
        HU = hess_map(X, L0, ca.reshape(w, 3, K), goal, c, sigma, sharp) / N
        H_exact = HU + alpha * HD + beta * HPhi

        io = (["w", "p"],)
        self.cost = ca.Function("cost", [w, p], [C, U, D, Phi], *io, ["C", "U", "D", "Phi"])
        self.residual = ca.Function("residual", [w, p], [r], *io, ["r"])
        self.residual_jac = ca.Function("residual_jac", [w, p], [r, Jr], *io, ["r", "Jr"])
        self.gradient = ca.Function("gradient", [w, p], [Cr, g], *io, ["C", "g"])
        self.gn_hessian = ca.Function("gn_hessian", [w, p], [2 * JtJ], *io, ["H"])
        self.hessian = ca.Function("cost_hessian", [w, p], [H_exact], *io, ["H"])
        self.constraints = ca.Function("constraints", [w, p], [e, Je], *io, ["e", "Je"])
        self.evaluate_hard = ca.Function(
            "evaluate_hard", [w, p], [ca.sum2(U_hard_traces) / N, U_hard_traces, D, Phi],
            *io, ["U", "traces", "D", "Phi"],
        )
        self.w_sym, self.p_sym = w, p
        self.C_expr, self.e_expr = C, e
        self.n_residuals = int(r.shape[0])
        self.n_constraints = int(e.shape[0])
        self.build_time_s = time.perf_counter() - t0

    # ----------------------------------------------------------------- helpers
    def pack(self, data: ProblemData) -> np.ndarray:
        """Flat parameter vector; checks that ``data`` has this problem's size."""
        n = self.shape.n_points
        if data.points.shape[0] != n or data.prior6.shape[0] != n:
            raise ValueError(
                f"problem built for {self.shape.n_points} points, got points "
                f"{data.points.shape} and prior {data.prior6.shape}"
            )
        return self.layout.pack(data)

    def constraint_upper(self, bound: float) -> np.ndarray:
        """Upper bounds of ``constraints``: ``L`` for the ellipsoid sums, 0 for the hard
        obstacle constraints (lower bounds are all ``-inf``)."""
        ub = np.zeros(self.n_constraints)
        ub[: self.shape.n_free] = bound
        return ub

    def straight_waypoints(self, start, goal) -> np.ndarray:
        """Free waypoints of the equally spaced straight path (3K)."""
        t = np.arange(1, self.shape.n_free + 1) / (self.shape.n_free + 1)
        start, goal = np.asarray(start, float), np.asarray(goal, float)
        return (start[None, :] + t[:, None] * (goal - start)[None, :]).reshape(-1)

    def path(self, w, start, goal) -> np.ndarray:
        """Full path (M, 3), start to goal, from the free waypoints ``w``."""
        return np.vstack([np.asarray(start, float).reshape(1, 3),
                          np.asarray(w, float).reshape(-1, 3),
                          np.asarray(goal, float).reshape(1, 3)])


def sym3_prior_check(prior6: np.ndarray) -> None:
    """Raise ``ValueError`` if any prior is not positive definite (naming the first point)."""
    A = np.zeros(prior6.shape[:-1] + (3, 3))
    for k, (i, j) in enumerate(SYM3):
        A[..., i, j] = prior6[..., k]
        A[..., j, i] = prior6[..., k]
    ev = np.linalg.eigvalsh(A)
    bad = np.flatnonzero(~(ev[:, 0] > 1e-12 * np.maximum(ev[:, -1], 1e-300)))
    if bad.size:
        i = int(bad[0])
        raise ValueError(
            f"prior information of point {i} (and {bad.size - 1} more) is singular or not "
            f"positive definite (eigenvalues {ev[i].tolist()}): the point is seen by fewer "
            "than two history cameras; add history cameras, drop the point, or set "
            "scene.regularization > 0"
        )
