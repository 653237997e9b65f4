"""The uncertainty term with known future poses: ``V = (1/n_eff) sum_i rho_i c_i``.

``c_i`` is the criterion's per-point measure (``model.criteria``, ``shape.measure``) of the
point's total information ``L_i = L0_i + sum_j L_ij`` (the views of every future waypoint,
``problem.views``). The per-point measure is an SX function of one point and all future
poses, ``map``-ped over the points inside an MX graph. Derivatives are assembled
explicitly: the mapped per-point gradient with respect to the poses (12 numbers per camera)
is chained with the sparse Jacobian of the poses, which keeps the residual Jacobian O(MN)
instead of the O(M^2 N) of differentiating through the map; the exact Hessian from
per-point and per-view curvature (``_uncertainty_hessian``).

Residual rows ``r_i = sqrt(rho_i c_i / n_eff)`` need ``c_i >= 0`` (``criteria.RESIDUAL``).
"""

from __future__ import annotations

import casadi as ca

from nlpplan.model.camera import oriented_rotation, pose_function
from nlpplan.model.criteria import point_measure
from nlpplan.problem.base import ParamLayout, ProblemShape
from nlpplan.problem.terms.base import Piece, Symbols
from nlpplan.problem.views import DETECT_NAMES, detection_symbols, waypoint_information

# Points per inner map of the exact Hessian (see _uncertainty_hessian).
HESSIAN_CHUNK = 64


def _point_functions(shape: ProblemShape, hard: bool = False):
    """Per-point SX functions of ``(X, L0, Pf, Rf, sigma, sharpness)`` with
    ``L = L0 + sum_j L_ij``: soft, the measure ``c = point_measure(shape.measure, L)``, and
    ``(rho c, rho dc)`` with the gradient in ``[vec(Pf); vec(Rf)]`` times a last input, the
    point's weight ``rho`` (so that a weight 0 adds exact zeros to the maps' sums); hard,
    ``(c, trace(L^-1))`` (the reports give both). With the learned visibility model every
    function takes the point's parameters and the two globals last
    (``views.detection_symbols``)."""
    F = shape.n_future
    lane, shared, detect = detection_symbols(shape.learned)
    X = ca.SX.sym("X", 3)
    L0 = ca.SX.sym("L0", 6)
    Pf = ca.SX.sym("Pf", 3, F)
    Rf = ca.SX.sym("Rf", 9, F)
    sigma = ca.SX.sym("sigma")
    sharp = ca.SX.sym("sharpness")
    L = L0
    for j in range(F):
        R = ca.reshape(Rf[:, j], 3, 3)
        L = L + waypoint_information(shape.intrinsics, R, Pf[:, j], X, sigma, shape.visibility,
                                     None if hard else sharp, shape.rig, detect)
    t = point_measure(shape.measure, L)
    args = [X, L0, Pf, Rf, sigma, sharp]
    names = ["X", "L0", "Pf", "Rf", "sigma", "sharpness"]
    extra, extra_names = lane + shared, list(DETECT_NAMES[:len(lane + shared)])
    if hard:
        return ca.Function("point_trace_hard", args + extra, [t, point_measure("trace", L)],
                           names + extra_names, ["c", "t"]), None
    trace = ca.Function("point_trace", args + extra, [t], names + extra_names, ["t"])
    rho = ca.SX.sym("rho")
    g = ca.gradient(t, ca.vertcat(ca.vec(Pf), ca.vec(Rf)))
    grad = ca.Function("point_trace_grad", args + [rho] + extra, [rho * t, rho * g],
                       names + ["rho"] + extra_names, ["t", "dt"])
    return trace, grad


def _point_curvature(shape: ProblemShape) -> ca.Function:
    """``(G, H) = f(X, L0, Pf, Rf, sigma, sharpness)``: gradient (6) and Hessian (6x6) of
    the measure ``c(L)`` in the SYM3 entries of one point's total information ``L`` (the
    learned model's inputs last, as ``_point_functions``)."""
    F = shape.n_future
    lane, shared, detect = detection_symbols(shape.learned)
    X, L0 = ca.SX.sym("X", 3), ca.SX.sym("L0", 6)
    Pf, Rf = ca.SX.sym("Pf", 3, F), ca.SX.sym("Rf", 9, F)
    sigma, sharp = ca.SX.sym("sigma"), ca.SX.sym("sharpness")
    L = L0
    for j in range(F):
        L = L + waypoint_information(shape.intrinsics, ca.reshape(Rf[:, j], 3, 3), Pf[:, j],
                                     X, sigma, shape.visibility, sharp, shape.rig, detect)
    l6 = ca.SX.sym("l6", 6)
    t = point_measure(shape.measure, l6)
    derivs = ca.Function("trace_inv_derivs", [l6], [ca.gradient(t, l6), ca.hessian(t, l6)[0]])
    G, H = derivs(L)
    extra = lane + shared
    return ca.Function("point_trace_curvature", [X, L0, Pf, Rf, sigma, sharp] + extra, [G, H],
                       ["X", "L0", "Pf", "Rf", "sigma", "sharpness"]
                       + list(DETECT_NAMES[:len(extra)]), ["G", "H"])


def _view_curvature(shape: ProblemShape) -> ca.Function:
    """``(aT, HaT, S) = f(X, P, c, sigma, sharpness, G, H)`` for one point in one free
    camera at ``P``: ``a = dL/dP`` (6x3, the look-at pose included) transposed, ``(H a)^T``
    and the 3x3 Hessian of ``G . L(P)`` with ``G`` held fixed (the learned model's inputs
    last, as ``_point_functions``)."""
    lane, shared, detect = detection_symbols(shape.learned)
    X, P, c = ca.SX.sym("X", 3), ca.SX.sym("P", 3), ca.SX.sym("c", 3)
    sigma, sharp = ca.SX.sym("sigma"), ca.SX.sym("sharpness")
    G, H = ca.SX.sym("G", 6), ca.SX.sym("H", 6, 6)
    R = ca.reshape(pose_function(shape.up)(P, c), 3, 3)
    L = waypoint_information(shape.intrinsics, R, P, X, sigma, shape.visibility, sharp,
                             shape.rig, detect)
    a = ca.jacobian(L, P)
    S = ca.hessian(ca.dot(G, L), P)[0]
    extra = lane + shared
    return ca.Function("view_curvature", [X, P, c, sigma, sharp, G, H] + extra,
                       [a.T, ca.mtimes(H, a).T, S],
                       ["X", "P", "c", "sigma", "sharpness", "G", "H"]
                       + list(DETECT_NAMES[:len(extra)]), ["aT", "HaT", "S"])


def _detect_mx(shape: ProblemShape) -> tuple[list, list]:
    """MX twins of ``views.detection_symbols``: ``([V], [far_coef, axis_coef])`` or
    ``([], [])``."""
    lane, shared, _ = detection_symbols(shape.learned)
    return ([ca.MX.sym("vis", v.numel()) for v in lane],
            [ca.MX.sym(name) for name in DETECT_NAMES[1:1 + len(shared)]])


def _uncertainty_hessian(shape: ProblemShape, X, L0, Pf, Rf, c, sigma, sharp, rho, n_eff,
                         detect=()):
    """Exact Hessian of ``U = (1/n_eff) sum_i rho_i c_i`` in the free waypoints (3K x 3K MX
    expression; ``rho`` 1 x N).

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

    ``detect``: the learned model's values (``Symbols.detect_args``), empty for the
    field-of-view test.
    """
    N, K, F = shape.n_points, shape.n_free, shape.n_future
    Xm, L0m, rm = ca.MX.sym("X", 3), ca.MX.sym("L0", 6), ca.MX.sym("rho")
    Pm, Rm = ca.MX.sym("Pf", 3, F), ca.MX.sym("Rf", 9, F)
    cm, sm, km = ca.MX.sym("c", 3), ca.MX.sym("sigma"), ca.MX.sym("sharpness")
    dl, dg = _detect_mx(shape)
    G, H = _point_curvature(shape)(Xm, L0m, Pm, Rm, sm, km, *dl, *dg)
    views = _view_curvature(shape).map("view_curvature_cams", "serial", K,
                                       [0, 2, 3, 4, 5, 6] + list(range(7, 7 + len(dl + dg))),
                                       [])
    aT, HaT, S = views(Xm, Pm[:, :K], cm, sm, km, G, H, *dl, *dg)  # 3 x 6K, 3 x 6K, 3 x 3K
    # Rows of camera j: a_ij^T and (H_i a_ij)^T; T Th^T holds a_ij^T H_i a_ik in block (j, k).
    T = ca.vertcat(*ca.horzsplit(aT, 6))
    Th = ca.vertcat(*ca.horzsplit(HaT, 6))
    # Times the weight (exact for 1; exact zeros for 0).
    point = ca.Function("point_hessian", [Xm, L0m, *dl, Pm, Rm, cm, sm, km, *dg, rm],
                        [rm * ca.mtimes(T, Th.T), rm * S])
    coupling, S_sum = _sum_over_points(point, N, [X, L0, *detect[:1]],
                                       [Pf, Rf, c, sigma, sharp, *detect[1:]], [rho],
                                       shape.parallelization)
    coupling = 0.5 * (coupling + coupling.T)  # exactly symmetric despite rounding
    own = ca.diagcat(*ca.horzsplit(S_sum, 3))  # camera j's block: sum_i S_ij
    return (coupling + own) / n_eff


def _sum_over_points(point: ca.Function, N: int, per_point, shared, last,
                     parallelization: str):
    """``sum_i point(per_point_i, *shared, last_i)`` over the N points (two outputs), in
    serial maps of ``HESSIAN_CHUNK`` points inside a map over the chunks (see
    ``_uncertainty_hessian``)."""
    n_per, n_sh = len(per_point), len(shared)
    idx_shared = list(range(n_per, n_per + n_sh))
    n_chunks, rest = divmod(N, HESSIAN_CHUNK)
    parts = []
    if n_chunks:
        chunk = point.map("point_hessian_chunk", "serial", HESSIAN_CHUNK, idx_shared, [0, 1])
        chunks = chunk.map("point_hessian_chunks", parallelization, n_chunks, idx_shared,
                           [0, 1])
        m = n_chunks * HESSIAN_CHUNK
        parts.append(chunks(*[a[:, :m] for a in per_point], *shared,
                            *[a[:, :m] for a in last]))
    if rest:
        tail = point.map("point_hessian_rest", "serial", rest, idx_shared, [0, 1])
        parts.append(tail(*[a[:, N - rest:] for a in per_point], *shared,
                          *[a[:, N - rest:] for a in last]))
    coupling, S_sum = parts[0]
    for more in parts[1:]:
        coupling, S_sum = coupling + more[0], S_sum + more[1]
    return coupling, S_sum


def _oriented_view_curvature(shape: ProblemShape) -> ca.Function:
    """``(aT, HaT, S) = f(X, P, c, th, sigma, sharpness, G, H)``: ``_view_curvature`` of
    one oriented camera in its local variables ``z = [P; th]`` (3 + dof): ``a = dL/dz``
    (6 x (3 + dof)) with the rotation ``camera.oriented_rotation(P, c, th)`` (the learned
    model's inputs last)."""
    dof = shape.orientation_dof
    lane, shared, detect = detection_symbols(shape.learned)
    X, P, c = ca.SX.sym("X", 3), ca.SX.sym("P", 3), ca.SX.sym("c", 3)
    th = ca.SX.sym("th", dof)
    sigma, sharp = ca.SX.sym("sigma"), ca.SX.sym("sharpness")
    G, H = ca.SX.sym("G", 6), ca.SX.sym("H", 6, 6)
    R = oriented_rotation(shape.orientation, P, c, th, ca.DM(shape.up), shape.pitch)
    L = waypoint_information(shape.intrinsics, R, P, X, sigma, shape.visibility, sharp,
                             shape.rig, detect)
    z = ca.vertcat(P, th)
    a = ca.jacobian(L, z)
    S = ca.hessian(ca.dot(G, L), z)[0]
    extra = lane + shared
    return ca.Function("view_curvature", [X, P, c, th, sigma, sharp, G, H] + extra,
                       [a.T, ca.mtimes(H, a).T, S],
                       ["X", "P", "c", "th", "sigma", "sharpness", "G", "H"]
                       + list(DETECT_NAMES[:len(extra)]), ["aT", "HaT", "S"])


def _local_selection(shape: ProblemShape) -> ca.DM:
    """0/1 matrix (n_variables x (3 + dof) n_oriented) that maps the oriented cameras'
    local variables ``[P_j; th_j]`` (camera after camera) to ``x = [w; theta]``; the free
    goal's position is no variable (its columns are zero)."""
    K, dof, n_cam = shape.n_free, shape.orientation_dof, shape.n_oriented
    nz = 3 + dof
    sel = ca.DM.zeros(shape.n_variables, nz * n_cam)
    for j in range(n_cam):
        for k in range(3 if j < K else 0):
            sel[3 * j + k, nz * j + k] = 1
        for k in range(dof):
            sel[3 * K + dof * j + k, nz * j + 3 + k] = 1
    return ca.sparsify(sel)


def _oriented_uncertainty_hessian(shape: ProblemShape, X, L0, Pf, Rf, theta, c, sigma, sharp,
                                  rho, n_eff, detect=()):
    """``_uncertainty_hessian`` with orientation variables: camera j's information
    depends on its local variables ``z_j = [P_j; th_j]`` only, so the same assembly holds
    in the z's (``a_ij = dL_ij/dz_j``, 6 x (3 + dof)); ``_local_selection`` then maps the
    z's Hessian to ``x = [w; theta]`` (n_variables x n_variables MX)."""
    F, dof, n_cam = shape.n_future, shape.orientation_dof, shape.n_oriented
    nz = 3 + dof
    Xm, L0m, rm = ca.MX.sym("X", 3), ca.MX.sym("L0", 6), ca.MX.sym("rho")
    Pm, Rm = ca.MX.sym("Pf", 3, F), ca.MX.sym("Rf", 9, F)
    tm = ca.MX.sym("theta", dof, n_cam)
    cm, sm, km = ca.MX.sym("c", 3), ca.MX.sym("sigma"), ca.MX.sym("sharpness")
    dl, dg = _detect_mx(shape)
    G, H = _point_curvature(shape)(Xm, L0m, Pm, Rm, sm, km, *dl, *dg)
    views = _oriented_view_curvature(shape).map(
        "view_curvature_cams", "serial", n_cam,
        [0, 2, 4, 5, 6, 7] + list(range(8, 8 + len(dl + dg))), [])
    aT, HaT, S = views(Xm, Pm[:, :n_cam], cm, tm, sm, km, G, H, *dl, *dg)
    T = ca.vertcat(*ca.horzsplit(aT, 6))
    Th = ca.vertcat(*ca.horzsplit(HaT, 6))
    point = ca.Function("point_hessian", [Xm, L0m, *dl, Pm, Rm, tm, cm, sm, km, *dg, rm],
                        [rm * ca.mtimes(T, Th.T), rm * S])
    coupling, S_sum = _sum_over_points(point, shape.n_points, [X, L0, *detect[:1]],
                                       [Pf, Rf, ca.reshape(theta, dof, n_cam), c, sigma,
                                        sharp, *detect[1:]], [rho], shape.parallelization)
    coupling = 0.5 * (coupling + coupling.T)
    Hz = coupling + ca.diagcat(*ca.horzsplit(S_sum, nz))
    sel = _local_selection(shape)
    return ca.mtimes(sel, ca.mtimes(Hz, sel.T)) / n_eff


def known_uncertainty_hessian(shape: ProblemShape, sym: Symbols):
    """Exact Hessian of the known-pose ``V`` in ``x`` (``_uncertainty_hessian``, or its
    oriented form with orientation variables)."""
    K = shape.n_free
    s = sym.s
    args = (sym.X, sym.L0, sym.Pf, sym.Rf)
    if shape.n_theta:
        return _oriented_uncertainty_hessian(shape, *args, sym.w[3 * K:], sym.c, s["sigma"],
                                             s["sharpness"], sym.rho, sym.n_eff,
                                             sym.detect_args())
    return _uncertainty_hessian(shape, *args, sym.c, s["sigma"], s["sharpness"], sym.rho,
                                sym.n_eff, sym.detect_args())


def point_maps(shape: ProblemShape):
    """``(trace_map, grad_map, grad_sum, hard_map)``: the per-point functions mapped over
    the N points (the poses, sigma and sharpness shared; ``grad_sum`` sums the weighted
    measure and gradient)."""
    trace_fn, grad_fn = _point_functions(shape)
    hard_fn, _ = _point_functions(shape, hard=True)
    N, par = shape.n_points, shape.parallelization
    # the learned model's globals (the last inputs, after its per-point parameters) shared
    g = [trace_fn.n_in() - 2, trace_fn.n_in() - 1] if shape.learned else []
    gg = [k + 1 for k in g]  # the gradient's (after rho)
    return (trace_fn.map("point_trace_map", par, N, [2, 3, 4, 5] + g, []),
            grad_fn.map("point_trace_grad_map", par, N, [2, 3, 4, 5] + gg, []),
            grad_fn.map("point_trace_grad_sum", par, N, [2, 3, 4, 5] + gg, [0, 1]),
            hard_fn.map("point_trace_hard_map", par, N, [2, 3, 4, 5] + g, []))


def known_rows(shape: ProblemShape, sym: Symbols, grad_map):
    """The per-point residual rows ``r_i = sqrt(rho_i c_i / n_eff)`` (N x 1) and their
    Jacobian in ``x`` from the mapped per-point gradients (a weight 0 gives ``r_i = 0`` and
    a zero row: the guard avoids 0/0)."""
    rho, n_eff = sym.rho, sym.n_eff
    ones = ca.DM.ones(1, shape.n_points)  # the residual uses rho apart
    t_vals, dt = grad_map(*sym.point_args(), ones, *sym.detect_args())  # 1 x N, (12F) x N
    rt = rho * t_vals
    rU = ca.sqrt(rt.T / n_eff)
    factor = ca.if_else(rho > 0, 0.5 * rho / ca.sqrt(n_eff * rt), 0)
    JU = ca.mtimes(dt.T, sym.Jpose) * ca.repmat(factor.T, 1, shape.n_variables)
    return rU, JU


class KnownPoses:
    """The uncertainty term with known future poses (the paper's): ``V`` as above; its hard
    evaluation ``U`` (the mean trace over the points of positive weight), the per-point
    ``traces``, the ``criterion`` V and the per-point measures ``values``."""

    name = "uncertainty"
    pose_aware = False

    @staticmethod
    def layout(n_points: int, learned: bool = False) -> ParamLayout:
        return ParamLayout(n_points, learned)

    @staticmethod
    def cache_key(shape: ProblemShape) -> str:
        return shape.key()

    def piece(self, sym: Symbols) -> Piece:
        shape = sym.shape
        trace_map, grad_map, grad_sum, hard_map = point_maps(shape)
        rho, n_eff = sym.rho, sym.n_eff
        pt = sym.point_args()
        dv = sym.detect_args()
        # (with rho = 1 and n_eff = N every product and quotient is exact: the default
        # criterion's numbers are those of the unweighted mean)
        U = ca.sum2(rho * trace_map(*pt, *dv)) / n_eff
        rU, JU = known_rows(shape, sym, grad_map)
        t_sum, dt_sum = grad_sum(*pt, rho, *dv)
        # hard visibility: the criterion and the mean trace over the points of positive
        # weight (all of them by default: then exactly sum / N)
        c_hard, t_hard = hard_map(*pt, *dv)
        active = rho > 0
        hard = {"U": ca.sum2(ca.if_else(active, t_hard, 0)) / ca.sum2(active),
                "traces": t_hard, "criterion": ca.sum2(rho * c_hard) / n_eff,
                "values": c_hard}
        return Piece(cost=U, r=[rU], Jr=[JU], grad_cost=t_sum / n_eff,
                     grad=ca.mtimes(sym.Jpose.T, dt_sum) / n_eff,
                     hessian=known_uncertainty_hessian(shape, sym), hard=hard)
