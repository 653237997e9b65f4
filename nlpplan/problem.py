"""The parametric view-path NLP, built once per shape.

Variables: the K free waypoints ``w`` (3K, waypoint after waypoint). Parameters: one flat
vector ``p`` whose layout is ``ParamLayout``: structure estimate, prior information,
start, goal, interest point and the scalar weights. A re-solve with other parameter values
rebuilds nothing.

Construction (see docs/architecture.md): the camera poses are computed once per evaluation by a
small SX function of the waypoints; the per-point uncertainty ``trace(L_i^-1)`` is an SX
function of one point and all future poses, ``map``-ped over the points inside an MX graph.
Derivatives are assembled explicitly: the mapped per-point gradient with respect to the
poses (12 numbers per camera) is chained with the sparse Jacobian of the poses, which keeps
the residual Jacobian O(MN) instead of the O(M^2 N) of differentiating through the map.

``Problem`` is the evaluation protocol the solvers use: ``ViewPathProblem`` implements it
with CasADi Functions run by CasADi's virtual machine, ``nlpplan.codegen.CompiledProblem``
with the same Functions compiled to C. ``BufferedFunction`` evaluates any of them through
one persistent buffer.

This module imports no solver.
"""

from __future__ import annotations

import hashlib
import time
from abc import ABC, abstractmethod
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from nlpplan.model import constraints as cons
from nlpplan.model import cost as costs
from nlpplan.model.camera import Intrinsics, pose_function
from nlpplan.model.information import SYM3, sym3_from_matrix, trace_inv_sym3, view_information

SCALARS = ("alpha", "beta", "q", "offset", "sharpness", "sigma")
# Entries of the solvers' parameter after the problem's: the cost scale 1 / C(w0) of the
# nlpsol-based solvers (IPOPT, SQP, the C export).
SOLVER_SCALARS = ("scale",)
# A prior is positive definite when its smallest eigenvalue exceeds this times its largest.
PRIOR_EIG_RTOL = 1e-12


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
    ``start`` (3), ``goal`` (3), ``interest`` (3), then ``SCALARS``, then the solvers' own
    ``SOLVER_SCALARS`` (the cost ``scale``).

    The problem's Functions take the first ``size`` entries (``p``); the nlpsol-based
    solvers and the C export take all ``solver_size`` (``[p; scale]``, see
    ``solver_symbols`` and ``solver_vector``). ``slices`` names every entry of both.
    """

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
        for name in SOLVER_SCALARS:
            self.slices[name] = slice(k, k + 1)
            k += 1
        self.solver_size = k

    def index(self, name: str) -> int:
        """Index of the one-entry parameter ``name`` (a scalar or a solver scalar)."""
        sl = self.slices[name]
        if sl.stop - sl.start != 1:
            raise KeyError(f"parameter {name!r} has {sl.stop - sl.start} entries, not one")
        return sl.start

    def pack(self, values: ProblemData) -> np.ndarray:
        """Flat numeric parameter vector of ``values`` (``size`` entries)."""
        p = np.empty(self.size)
        p[self.slices["X"]] = values.points.reshape(-1)
        p[self.slices["L0"]] = values.prior6.reshape(-1)
        for name in ("start", "goal", "interest"):
            p[self.slices[name]] = getattr(values, name)
        for name in SCALARS:
            p[self.slices[name]] = getattr(values, name)
        return p

    def solver_vector(self, p: np.ndarray, scale: float) -> np.ndarray:
        """The solvers' parameter ``[p; scale]`` (``solver_size`` entries) of ``p``."""
        out = np.empty(self.solver_size)
        out[: self.size] = p
        out[self.index("scale")] = scale
        return out

    def solver_symbols(self, p: ca.MX) -> tuple[ca.MX, ca.MX]:
        """``(ps, scale)``: the solvers' symbolic parameter ``[p; scale]`` of the problem's
        parameter symbol ``p`` (``p_sym``), and its scale entry."""
        if self.solver_size != self.size + 1 or self.index("scale") != self.size:
            raise AssertionError("the solver parameter is p followed by the scale")
        scale = ca.MX.sym("scale")
        return ca.vertcat(p, scale), scale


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


def _point_curvature(shape: ProblemShape) -> ca.Function:
    """``(G, H) = f(X, L0, Pf, Rf, sigma, sharpness)``: gradient (6) and Hessian (6x6) of
    ``trace(L^-1)`` in the SYM3 entries of one point's total information ``L``."""
    F = shape.n_future
    X, L0 = ca.SX.sym("X", 3), ca.SX.sym("L0", 6)
    Pf, Rf = ca.SX.sym("Pf", 3, F), ca.SX.sym("Rf", 9, F)
    sigma, sharp = ca.SX.sym("sigma"), ca.SX.sym("sharpness")
    L = L0
    for j in range(F):
        L = L + view_information(shape.intrinsics, ca.reshape(Rf[:, j], 3, 3), Pf[:, j], X,
                                 sigma, sharp)
    l6 = ca.SX.sym("l6", 6)
    t = trace_inv_sym3(*ca.vertsplit(l6))
    derivs = ca.Function("trace_inv_derivs", [l6], [ca.gradient(t, l6), ca.hessian(t, l6)[0]])
    G, H = derivs(L)
    return ca.Function("point_trace_curvature", [X, L0, Pf, Rf, sigma, sharp], [G, H],
                       ["X", "L0", "Pf", "Rf", "sigma", "sharpness"], ["G", "H"])


def _view_curvature(shape: ProblemShape) -> ca.Function:
    """``(aT, HaT, S) = f(X, P, c, sigma, sharpness, G, H)`` for one point in one free
    camera at ``P``: ``a = dL/dP`` (6x3, the look-at pose included) transposed, ``(H a)^T``
    and the 3x3 Hessian of ``G . L(P)`` with ``G`` held fixed."""
    X, P, c = ca.SX.sym("X", 3), ca.SX.sym("P", 3), ca.SX.sym("c", 3)
    sigma, sharp = ca.SX.sym("sigma"), ca.SX.sym("sharpness")
    G, H = ca.SX.sym("G", 6), ca.SX.sym("H", 6, 6)
    R = ca.reshape(pose_function(shape.up)(P, c), 3, 3)
    L = view_information(shape.intrinsics, R, P, X, sigma, sharp)
    a = ca.jacobian(L, P)
    S = ca.hessian(ca.dot(G, L), P)[0]
    return ca.Function("view_curvature", [X, P, c, sigma, sharp, G, H],
                       [a.T, ca.mtimes(H, a).T, S],
                       ["X", "P", "c", "sigma", "sharpness", "G", "H"], ["aT", "HaT", "S"])


# Points per inner map of the exact Hessian (see _uncertainty_hessian).
HESSIAN_CHUNK = 64


def _uncertainty_hessian(shape: ProblemShape, X, L0, Pf, Rf, c, sigma, sharp):
    """Exact Hessian of ``U`` in the free waypoints (3K x 3K MX expression).

    Each camera's information depends on its own position only, so with ``G_i = dt/dL``
    and ``H_i = d2t/dL2`` (6 and 6x6 in the SYM3 entries of point i's total information)
    and ``a_ij = dL_ij/dP_j`` (6x3),
    ``d2 t_i / dP_j dP_k = a_ij^T H_i a_ik + [j = k] d2 (G_i . L_ij) / dP_j^2``.
    Only 6-dimensional curvature per point and 3x3 blocks per (point, camera) are
    differentiated. This is O(K N + K^2 N) and compiles fast: no generated function grows
    with K^2.

    Everything is computed point by point (curvature, the K views, the point's 3K x 3K
    coupling ``T_i T_h,i^T``) and summed by the maps' reductions, in maps of
    ``HESSIAN_CHUNK`` points inside a map over the chunks: a map materializes its reduced
    outputs before summing them, and over all N points that was kilobytes per point of work
    memory; one (3K x 6N)(6N x 3K) product over all points was slower, its cache misses
    growing faster than N (timings in benchmarks/README.md).
    """
    N, K, F = shape.n_points, shape.n_free, shape.n_future
    Xm, L0m = ca.MX.sym("X", 3), ca.MX.sym("L0", 6)
    Pm, Rm = ca.MX.sym("Pf", 3, F), ca.MX.sym("Rf", 9, F)
    cm, sm, km = ca.MX.sym("c", 3), ca.MX.sym("sigma"), ca.MX.sym("sharpness")
    G, H = _point_curvature(shape)(Xm, L0m, Pm, Rm, sm, km)
    views = _view_curvature(shape).map("view_curvature_cams", "serial", K, [0, 2, 3, 4, 5, 6],
                                       [])
    aT, HaT, S = views(Xm, Pm[:, :K], cm, sm, km, G, H)  # 3 x 6K, 3 x 6K, 3 x 3K
    # Rows of camera j: a_ij^T and (H_i a_ij)^T; T Th^T holds a_ij^T H_i a_ik in block (j, k).
    T = ca.vertcat(*ca.horzsplit(aT, 6))
    Th = ca.vertcat(*ca.horzsplit(HaT, 6))
    point = ca.Function("point_hessian", [Xm, L0m, Pm, Rm, cm, sm, km], [ca.mtimes(T, Th.T), S],
                        ["X", "L0", "Pf", "Rf", "c", "sigma", "sharpness"], ["coupling", "S"])
    shared = [2, 3, 4, 5, 6]
    n_chunks, rest = divmod(N, HESSIAN_CHUNK)
    parts = []
    if n_chunks:
        chunk = point.map("point_hessian_chunk", "serial", HESSIAN_CHUNK, shared, [0, 1])
        chunks = chunk.map("point_hessian_chunks", shape.parallelization, n_chunks, shared, [0, 1])
        m = n_chunks * HESSIAN_CHUNK
        parts.append(chunks(X[:, :m], L0[:, :m], Pf, Rf, c, sigma, sharp))
    if rest:
        tail = point.map("point_hessian_rest", "serial", rest, shared, [0, 1])
        parts.append(tail(X[:, N - rest:], L0[:, N - rest:], Pf, Rf, c, sigma, sharp))
    coupling, S_sum = parts[0]
    for more in parts[1:]:
        coupling, S_sum = coupling + more[0], S_sum + more[1]
    coupling = 0.5 * (coupling + coupling.T)  # exactly symmetric despite rounding
    own = ca.diagcat(*ca.horzsplit(S_sum, 3))  # camera j's block: sum_i S_ij
    return (coupling + own) / N


def _constraint_hessian(shape: ProblemShape) -> ca.Function:
    """``H = f(w, start, goal, lam_g)``: Hessian of ``lam_g . e`` in SX (3K x 3K, dense).
    Differentiating ``e`` inside the MX graph would go through the whole path-term
    function (50x slower to evaluate)."""
    K = shape.n_free
    w = ca.SX.sym("w", 3 * K)
    start, goal = ca.SX.sym("start", 3), ca.SX.sym("goal", 3)
    P = ca.horzcat(start, ca.reshape(w, 3, K), goal)
    hard = [ob for ob in shape.obstacles if getattr(ob, "hard", False)]
    e = ca.vertcat(cons.ellipsoid_sums(P),
                   cons.obstacle_constraints(P, hard, shape.segment_samples))
    lam = ca.SX.sym("lam_g", e.shape[0])
    return ca.Function("constraint_hessian_sx", [w, start, goal, lam],
                       [ca.densify(ca.hessian(ca.dot(lam, e), w)[0])])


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


class BufferedFunction:
    """A CasADi Function of ``(w, p)`` evaluated through one persistent buffer.

    A plain call allocates the work memory on every call (the exact Hessian's is tens of MB
    at benchmark sizes, page-faulted each time: see benchmarks/README.md) and converts the
    arguments to DM; here ``w``, ``p`` and the outputs are numpy arrays the buffer reads and
    writes in place. Needs dense inputs and outputs (``usable``). The outputs are
    overwritten by the next call: copy what you keep.
    """

    def __init__(self, f: ca.Function):
        self.w = np.zeros(f.nnz_in(0))
        self.p = np.zeros(f.nnz_in(1))
        self.out = [np.zeros(f.nnz_out(i)) for i in range(f.n_out())]
        self._buf, self._eval = f.buffer()  # the buffer must outlive its trigger
        self._buf.set_arg(0, memoryview(self.w))
        self._buf.set_arg(1, memoryview(self.p))
        for i, o in enumerate(self.out):
            self._buf.set_res(i, memoryview(o))

    @staticmethod
    def usable(f: ca.Function) -> bool:
        """Whether ``f`` has the two dense inputs and dense outputs a buffer needs."""
        return (f.n_in() == 2 and all(f.sparsity_in(i).is_dense() for i in range(2))
                and all(f.sparsity_out(i).is_dense() for i in range(f.n_out())))

    def __call__(self, x) -> list[np.ndarray]:
        self.w[:] = x
        self._eval()
        if self._buf.ret():
            raise RuntimeError(f"evaluation failed (return code {self._buf.ret()})")
        return self.out


def numeric_evaluator(f: ca.Function, p: np.ndarray, buffer: BufferedFunction | None = None):
    """``x -> [outputs]`` of ``f(x, p)`` as flat numpy arrays (column-major): through
    ``buffer`` (a ``BufferedFunction`` of ``f``) when given, else plain DM calls."""
    if buffer is None:
        pd = ca.DM(p)
        return lambda x: [np.asarray(v).ravel(order="F") for v in f(ca.DM(x), pd)]
    buffer.p[:] = p
    return buffer


def _function_property(name: str, doc: str) -> property:
    def get(self) -> ca.Function:
        return self.function(name)

    get.__doc__ = doc
    return property(get)


class Problem(ABC):
    """The evaluation protocol of the view-path NLP, what every solver uses.

    Implemented by ``ViewPathProblem`` (CasADi Functions in the virtual machine) and by
    ``nlpplan.codegen.CompiledProblem`` (the same Functions compiled to C). Every
    evaluation is a CasADi Function of ``(w, p)`` (``w``: 3K free waypoints, ``p``:
    ``layout.size`` parameters), callable on numbers and on symbols alike; an
    implementation provides them through ``function(name)`` for every name in
    ``FUNCTIONS``.

    Attributes every implementation sets
    ------------------------------------
    shape : ProblemShape; layout : ParamLayout.
    n_residuals, n_constraints : lengths of ``r`` and of ``e``.
    w_sym, p_sym : the MX symbols the symbolic NLP is written in.
    C_expr, e_expr : the cost and the constraints in ``w_sym, p_sym`` (the symbolic NLP,
        for solvers that differentiate it).
    path_terms : SX Function ``(w, start, goal, q, offset)`` of the path terms.
    """

    # Evaluation Functions, by name: see the properties of the same names.
    FUNCTIONS = ("cost", "residual", "residual_jac", "gradient", "gn_hessian", "hessian",
                 "constraint_hessian", "constraints", "evaluate_hard")
    compiled = False  # whether the Functions run as compiled C

    shape: ProblemShape
    layout: ParamLayout
    n_residuals: int
    n_constraints: int
    w_sym: ca.MX
    p_sym: ca.MX
    C_expr: ca.MX
    e_expr: ca.MX
    path_terms: ca.Function

    @abstractmethod
    def function(self, name: str) -> ca.Function:
        """The evaluation Function ``name`` (one of ``FUNCTIONS``)."""

    @property
    @abstractmethod
    def objective(self) -> ca.MX:
        """The cost ``C`` as an nlpsol objective in ``w_sym, p_sym``."""

    @property
    @abstractmethod
    def nlpsol_options(self) -> dict:
        """Options an nlpsol on ``objective`` needs (merged into the solvers' own)."""

    cost = _function_property("cost", "``C, U, D, Phi = cost(w, p)`` (smooth visibility).")
    residual = _function_property("residual", "``r = residual(w, p)`` with ``|r|^2 = C``.")
    residual_jac = _function_property(
        "residual_jac", "``r, Jr = residual_jac(w, p)`` (``Jr`` dense ``len(r) x 3K``).")
    gradient = _function_property("gradient", "``C, g = gradient(w, p)``, ``g = 2 Jr^T r``.")
    gn_hessian = _function_property(
        "gn_hessian", "``H = gn_hessian(w, p)``: Gauss-Newton ``2 Jr^T Jr`` (3K x 3K).")
    hessian = _function_property("hessian", "``H = hessian(w, p)``: exact Hessian of ``C``.")
    constraint_hessian = _function_property(
        "constraint_hessian", "``H = constraint_hessian(w, p, lam_g)``: Hessian of "
        "``lam_g . e``.")
    constraints = _function_property(
        "constraints", "``e, Je = constraints(w, p)``: ellipsoid sums, then the hard "
        "obstacle constraints, and their Jacobian.")
    evaluate_hard = _function_property(
        "evaluate_hard", "``U, traces, D, Phi = evaluate_hard(w, p)``: hard visibility.")

    def buffered(self, name: str) -> BufferedFunction | None:
        """A new ``BufferedFunction`` of the Function ``name``, or None where a buffer
        cannot evaluate it (sparse inputs or outputs)."""
        f = self.function(name)
        return BufferedFunction(f) if BufferedFunction.usable(f) else None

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


class ViewPathProblem(Problem):
    """The view-path NLP of one shape, as CasADi Functions of ``(w, p)``.

    Functions (all with inputs ``w`` (3K) and ``p`` (``layout.size``)):

    - ``cost``: ``C, U, D, Phi`` (smooth visibility, what is minimized).
    - ``residual``: ``r`` with ``|r|^2 = C``.
    - ``residual_jac``: ``r, Jr`` (dense ``len(r) x 3K``).
    - ``gradient``: ``C, g`` with ``g = 2 Jr^T r``, summed over the points before the
      chain rule through the poses (no N x 3K Jacobian; timings in
      benchmarks/README.md).
    - ``gn_hessian``: ``H = 2 Jr^T Jr`` (full symmetric 3K x 3K).
    - ``hessian``: the exact Hessian of ``C`` (full symmetric 3K x 3K), assembled from
      per-point and per-view curvature (see ``_uncertainty_hessian``).
    - ``constraint_hessian``: ``(w, p, lam_g) -> H``, the Hessian of ``lam_g . e``.
    - ``constraints``: ``e`` (K ellipsoid sums, then the hard obstacle constraints) and its
      Jacobian ``Je``; upper bounds from ``constraint_upper(L)``.
    - ``evaluate_hard``: ``U, traces`` with the hard visibility test (for reports).

    ``w_sym``, ``p_sym`` and the expressions ``C_expr``, ``e_expr`` give solvers the
    symbolic NLP (for exact Hessians). ``build_time_s``: seconds the construction took.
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
        grad_sum = grad_fn.map("point_trace_grad_sum", par, N, [2, 3, 4, 5], [0, 1])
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
        # The gradient alone: 2 Jr^T r = (sum_i dt_i/dz) dz/dw / N + the path terms'.
        t_sum, dt_sum = grad_sum(X, L0, Pf, Rf, sigma, sharp)
        g = (ca.mtimes(Jpose.T, dt_sum) / N + 2 * alpha * ca.mtimes(JD.T, rD)
             + 2 * beta * ca.mtimes(Jpsi.T, psi))
        Cr = t_sum / N + alpha * ca.sumsqr(rD) + beta * Phi

        U_hard_traces = hard_map(X, L0, Pf, Rf, sigma, sharp)

        # Exact Hessian of C (see _uncertainty_hessian).
        HU = _uncertainty_hessian(shape, X, L0, Pf, Rf, c, sigma, sharp)
        H_exact = ca.densify(HU + alpha * HD + beta * HPhi)
        lam_g = ca.MX.sym("lam_g", int(e.shape[0]))
        Hg = _constraint_hessian(shape)(w, start, goal, lam_g)

        io = (["w", "p"],)
        functions = [
            ca.Function("cost", [w, p], [C, U, D, Phi], *io, ["C", "U", "D", "Phi"]),
            ca.Function("residual", [w, p], [r], *io, ["r"]),
            ca.Function("residual_jac", [w, p], [r, Jr], *io, ["r", "Jr"]),
            ca.Function("gradient", [w, p], [Cr, g], *io, ["C", "g"]),
            ca.Function("gn_hessian", [w, p], [2 * JtJ], *io, ["H"]),
            ca.Function("cost_hessian", [w, p], [H_exact], *io, ["H"]),
            ca.Function("constraint_hessian", [w, p, lam_g], [Hg], ["w", "p", "lam_g"], ["H"]),
            ca.Function("constraints", [w, p], [e, Je], *io, ["e", "Je"]),
            ca.Function("evaluate_hard", [w, p],
                        [ca.sum2(U_hard_traces) / N, U_hard_traces, D, Phi], *io,
                        ["U", "traces", "D", "Phi"]),
        ]
        self._functions = dict(zip(self.FUNCTIONS, functions, strict=True))
        self.w_sym, self.p_sym = w, p
        self.C_expr, self.e_expr = C, e
        self.n_residuals = int(r.shape[0])
        self.n_constraints = int(e.shape[0])
        self.build_time_s = time.perf_counter() - t0

    def function(self, name: str) -> ca.Function:
        return self._functions[name]

    @property
    def objective(self) -> ca.MX:
        """The symbolic cost ``C_expr`` (CasADi differentiates it where asked)."""
        return self.C_expr

    @property
    def nlpsol_options(self) -> dict:
        return {}


def sym3_prior_check(prior6: np.ndarray) -> None:
    """Raise ``ValueError`` if any prior is not positive definite (naming the first point)."""
    A = np.zeros(prior6.shape[:-1] + (3, 3))
    for k, (i, j) in enumerate(SYM3):
        A[..., i, j] = prior6[..., k]
        A[..., j, i] = prior6[..., k]
    ev = np.linalg.eigvalsh(A)
    bad = np.flatnonzero(~(ev[:, 0] > PRIOR_EIG_RTOL * np.maximum(ev[:, -1], cons.TINY)))
    if bad.size:
        i = int(bad[0])
        raise ValueError(
            f"prior information of point {i} (and {bad.size - 1} more) is singular or not "
            f"positive definite (eigenvalues {ev[i].tolist()}): the point is seen by fewer "
            "than two history cameras; add history cameras, drop the point, or set "
            "scene.regularization > 0"
        )
