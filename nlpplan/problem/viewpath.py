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

``ViewPathProblem`` implements the ``base.Problem`` protocol with CasADi Functions run by
CasADi's virtual machine (``nlpplan.codegen.CompiledProblem`` compiles the same Functions).

This module imports no solver.
"""

from __future__ import annotations

import time

import casadi as ca

from nlpplan.model import constraints as cons
from nlpplan.model import cost as costs
from nlpplan.model.camera import look_at_angles, oriented_rotation, pose_function
from nlpplan.model.criteria import point_measure
from nlpplan.model.information import view_information
from nlpplan.problem.base import (
    SCALARS,
    ParamLayout,
    ProblemShape,
    SymbolicProblem,
)


def _future_poses(shape: ProblemShape) -> ca.Function:
    """``(Pf, Rf, J) = poses(x, start, goal, c, goal_R)``: positions (3xF) and flattened
    rotations (9xF) of the future cameras and the sparse Jacobian of ``[vec(Pf); vec(Rf)]``
    in the variables ``x = [w; theta]`` (``w`` alone for look-at). A camera with
    orientation variables has ``camera.oriented_rotation``; the goal with
    ``goal_orientation: given`` has ``goal_R`` (``vec`` of its rotation, a parameter); the
    others (all for look-at, the goal unless its orientation is free or given) look at
    ``c``."""
    K, dof = shape.n_free, shape.orientation_dof
    x = ca.SX.sym("w", shape.n_variables)
    start = ca.SX.sym("start", 3)
    goal = ca.SX.sym("goal", 3)
    c = ca.SX.sym("c", 3)
    goal_R = ca.SX.sym("goal_R", 9)
    pose = pose_function(shape.up)
    Pf = ca.horzcat(ca.reshape(x[: 3 * K], 3, K), goal)
    cams = []
    for j in range(shape.n_future):
        if j == K and shape.goal_orientation == "given":
            cams.append(goal_R)
        elif j < shape.n_oriented:
            th = x[3 * K + dof * j: 3 * K + dof * (j + 1)]
            R = oriented_rotation(shape.orientation, Pf[:, j], c, th, ca.DM(shape.up),
                                  shape.pitch)
            cams.append(ca.reshape(R, 9, 1))
        else:
            cams.append(pose(Pf[:, j], c))
    Rf = ca.horzcat(*cams)
    z = ca.vertcat(ca.vec(Pf), ca.vec(Rf))
    return ca.Function(
        "future_poses", [x, start, goal, c, goal_R], [Pf, Rf, ca.jacobian(z, x)],
        ["w", "start", "goal", "c", "goal_R"], ["Pf", "Rf", "J"],
    )


def _initial_function(shape: ProblemShape) -> ca.Function:
    """``x = initial(w, start, goal, c)``: the waypoints ``w`` (3K) and the orientation
    variables closest to the look-at cameras there (``camera.look_at_angles``; the pitch of
    ``yaw-pitch`` clipped to ``shape.pitch_limits``); ``x = w`` for look-at."""
    K, dof = shape.n_free, shape.orientation_dof
    w = ca.SX.sym("w", 3 * K)
    start, goal, c = ca.SX.sym("start", 3), ca.SX.sym("goal", 3), ca.SX.sym("c", 3)
    P = ca.horzcat(ca.reshape(w, 3, K), goal)
    theta = [look_at_angles(shape.orientation, P[:, j], c, shape.up)
             for j in range(shape.n_oriented)]
    if shape.orientation == "yaw-pitch":
        lo, hi = shape.pitch_limits
        theta = [ca.vertcat(t[0], ca.fmin(ca.fmax(t[1], lo), hi)) for t in theta]
    x = ca.vertcat(w, *theta) if dof else w
    return ca.Function("initial_variables", [w, start, goal, c], [x],
                       ["w", "start", "goal", "c"], ["x"])


def _point_functions(shape: ProblemShape, hard: bool = False):
    """Per-point SX functions of ``(X, L0, Pf, Rf, sigma, sharpness)`` with
    ``L = L0 + sum_j L_ij``: soft, the measure ``c = point_measure(shape.measure, L)``, and
    ``(rho c, rho dc)`` with the gradient in ``[vec(Pf); vec(Rf)]`` times a last input, the
    point's weight ``rho`` (so that a weight 0 adds exact zeros to the maps' sums); hard,
    ``(c, trace(L^-1))`` (the reports give both)."""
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
        L = L + view_information(shape.intrinsics, R, Pf[:, j], X, sigma, None if hard else sharp,
                                 shape.edge_inset)
    t = point_measure(shape.measure, L)
    args = [X, L0, Pf, Rf, sigma, sharp]
    names = ["X", "L0", "Pf", "Rf", "sigma", "sharpness"]
    if hard:
        return ca.Function("point_trace_hard", args, [t, point_measure("trace", L)], names,
                           ["c", "t"]), None
    trace = ca.Function("point_trace", args, [t], names, ["t"])
    rho = ca.SX.sym("rho")
    g = ca.gradient(t, ca.vertcat(ca.vec(Pf), ca.vec(Rf)))
    grad = ca.Function("point_trace_grad", args + [rho], [rho * t, rho * g], names + ["rho"],
                       ["t", "dt"])
    return trace, grad


def _point_curvature(shape: ProblemShape) -> ca.Function:
    """``(G, H) = f(X, L0, Pf, Rf, sigma, sharpness)``: gradient (6) and Hessian (6x6) of
    the measure ``c(L)`` in the SYM3 entries of one point's total information ``L``."""
    F = shape.n_future
    X, L0 = ca.SX.sym("X", 3), ca.SX.sym("L0", 6)
    Pf, Rf = ca.SX.sym("Pf", 3, F), ca.SX.sym("Rf", 9, F)
    sigma, sharp = ca.SX.sym("sigma"), ca.SX.sym("sharpness")
    L = L0
    for j in range(F):
        L = L + view_information(shape.intrinsics, ca.reshape(Rf[:, j], 3, 3), Pf[:, j], X,
                                 sigma, sharp, shape.edge_inset)
    l6 = ca.SX.sym("l6", 6)
    t = point_measure(shape.measure, l6)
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
    L = view_information(shape.intrinsics, R, P, X, sigma, sharp, shape.edge_inset)
    a = ca.jacobian(L, P)
    S = ca.hessian(ca.dot(G, L), P)[0]
    return ca.Function("view_curvature", [X, P, c, sigma, sharp, G, H],
                       [a.T, ca.mtimes(H, a).T, S],
                       ["X", "P", "c", "sigma", "sharpness", "G", "H"], ["aT", "HaT", "S"])


# Points per inner map of the exact Hessian (see _uncertainty_hessian).
HESSIAN_CHUNK = 64


def _uncertainty_hessian(shape: ProblemShape, X, L0, Pf, Rf, c, sigma, sharp, rho, n_eff):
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
    """
    N, K, F = shape.n_points, shape.n_free, shape.n_future
    Xm, L0m, rm = ca.MX.sym("X", 3), ca.MX.sym("L0", 6), ca.MX.sym("rho")
    Pm, Rm = ca.MX.sym("Pf", 3, F), ca.MX.sym("Rf", 9, F)
    cm, sm, km = ca.MX.sym("c", 3), ca.MX.sym("sigma"), ca.MX.sym("sharpness")
    G, H = _point_curvature(shape)(Xm, L0m, Pm, Rm, sm, km)
    views = _view_curvature(shape).map("view_curvature_cams", "serial", K, [0, 2, 3, 4, 5, 6],
                                       [])
    aT, HaT, S = views(Xm, Pm[:, :K], cm, sm, km, G, H)  # 3 x 6K, 3 x 6K, 3 x 3K
    # Rows of camera j: a_ij^T and (H_i a_ij)^T; T Th^T holds a_ij^T H_i a_ik in block (j, k).
    T = ca.vertcat(*ca.horzsplit(aT, 6))
    Th = ca.vertcat(*ca.horzsplit(HaT, 6))
    # Times the weight (exact for 1; exact zeros for 0).
    point = ca.Function("point_hessian", [Xm, L0m, Pm, Rm, cm, sm, km, rm],
                        [rm * ca.mtimes(T, Th.T), rm * S],
                        ["X", "L0", "Pf", "Rf", "c", "sigma", "sharpness", "rho"],
                        ["coupling", "S"])
    coupling, S_sum = _sum_over_points(point, N, [X, L0], [Pf, Rf, c, sigma, sharp], [rho],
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
    (6 x (3 + dof)) with the rotation ``camera.oriented_rotation(P, c, th)``."""
    dof = shape.orientation_dof
    X, P, c = ca.SX.sym("X", 3), ca.SX.sym("P", 3), ca.SX.sym("c", 3)
    th = ca.SX.sym("th", dof)
    sigma, sharp = ca.SX.sym("sigma"), ca.SX.sym("sharpness")
    G, H = ca.SX.sym("G", 6), ca.SX.sym("H", 6, 6)
    R = oriented_rotation(shape.orientation, P, c, th, ca.DM(shape.up), shape.pitch)
    L = view_information(shape.intrinsics, R, P, X, sigma, sharp, shape.edge_inset)
    z = ca.vertcat(P, th)
    a = ca.jacobian(L, z)
    S = ca.hessian(ca.dot(G, L), z)[0]
    return ca.Function("view_curvature", [X, P, c, th, sigma, sharp, G, H],
                       [a.T, ca.mtimes(H, a).T, S],
                       ["X", "P", "c", "th", "sigma", "sharpness", "G", "H"],
                       ["aT", "HaT", "S"])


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
                                  rho, n_eff):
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
    G, H = _point_curvature(shape)(Xm, L0m, Pm, Rm, sm, km)
    views = _oriented_view_curvature(shape).map("view_curvature_cams", "serial", n_cam,
                                                [0, 2, 4, 5, 6, 7], [])
    aT, HaT, S = views(Xm, Pm[:, :n_cam], cm, tm, sm, km, G, H)
    T = ca.vertcat(*ca.horzsplit(aT, 6))
    Th = ca.vertcat(*ca.horzsplit(HaT, 6))
    point = ca.Function("point_hessian", [Xm, L0m, Pm, Rm, tm, cm, sm, km, rm],
                        [rm * ca.mtimes(T, Th.T), rm * S],
                        ["X", "L0", "Pf", "Rf", "theta", "c", "sigma", "sharpness", "rho"],
                        ["coupling", "S"])
    coupling, S_sum = _sum_over_points(point, shape.n_points, [X, L0],
                                       [Pf, Rf, ca.reshape(theta, dof, n_cam), c, sigma,
                                        sharp], [rho], shape.parallelization)
    coupling = 0.5 * (coupling + coupling.T)
    Hz = coupling + ca.diagcat(*ca.horzsplit(S_sum, nz))
    sel = _local_selection(shape)
    return ca.mtimes(sel, ca.mtimes(Hz, sel.T)) / n_eff


def _constraint_hessian(shape: ProblemShape) -> ca.Function:
    """``H = f(w, start, goal, lam_g)``: Hessian of ``lam_g . e`` in SX (3K x 3K, dense).
    Differentiating ``e`` inside the MX graph would go through the whole path-term
    function (50x slower to evaluate)."""
    K = shape.n_free
    w = ca.SX.sym("w", 3 * K)
    start, goal = ca.SX.sym("start", 3), ca.SX.sym("goal", 3)
    P = ca.horzcat(start, ca.reshape(w, 3, K), goal)
    hard = [ob for ob in shape.obstacles if ob.hard]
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
    soft = [ob for ob in shape.obstacles if not ob.hard]
    hard = [ob for ob in shape.obstacles if ob.hard]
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


def _pad_theta(n_theta: int, JD, Jpsi, Je, HD, HPhi):
    """The path terms' Jacobians and Hessians in ``x = [w; theta]``: they do not depend on
    the orientation variables (zero columns and blocks); unchanged without them."""
    if not n_theta:
        return JD, Jpsi, Je, HD, HPhi
    JD, Jpsi, Je = (ca.horzcat(J, ca.MX(J.shape[0], n_theta)) for J in (JD, Jpsi, Je))
    HD, HPhi = (ca.diagcat(Hm, ca.MX(n_theta, n_theta)) for Hm in (HD, HPhi))
    return JD, Jpsi, Je, HD, HPhi


def _hessians(shape: ProblemShape, w, p, point_args, H_path, turn, n_e: int):
    """``(H_exact, Hg, lam_g)``: the exact Hessian of ``C`` (the uncertainty's, see
    ``_uncertainty_hessian``, plus alpha HD + beta HPhi of ``H_path = (alpha, HD, beta,
    HPhi)``, plus gamma times the
    turning term's) and the Hessian of ``lam_g . e`` with its multiplier symbol (``n_e``
    constraints: the ellipsoid sums and hard obstacles, then the max_turn rows)."""
    K, n_theta = shape.n_free, shape.n_theta
    lay = ParamLayout(shape.n_points).slices
    start, goal, c = p[lay["start"]], p[lay["goal"]], p[lay["interest"]]
    X, L0, Pf, Rf, c, sigma, sharp, rho, n_eff = point_args
    if n_theta:
        HU = _oriented_uncertainty_hessian(shape, X, L0, Pf, Rf, w[3 * K:], c, sigma, sharp,
                                           rho, n_eff)
    else:
        HU = _uncertainty_hessian(shape, X, L0, Pf, Rf, c, sigma, sharp, rho, n_eff)
    alpha, HD, beta, HPhi = H_path
    H = HU + alpha * HD + beta * HPhi  # (this order: the look-at numbers as they were)
    if turn is not None:
        H = H + p[lay["gamma"]] * turn["H"]
    n_turn = 0 if turn is None else int(turn["tau"].shape[0])
    lam_g = ca.MX.sym("lam_g", n_e)
    wp = w[: 3 * K] if n_theta else w
    Hg = _constraint_hessian(shape)(wp, start, goal, lam_g[: n_e - n_turn])
    if n_theta:
        Hg = ca.densify(ca.diagcat(Hg, ca.MX(n_theta, n_theta)))
    if n_turn:
        Hg = Hg + turn["Htau"](w, start, goal, c, p[lay["start_rotation"]],
                               p[lay["goal_rotation"]], lam_g[n_e - n_turn:])
    return ca.densify(H), Hg, lam_g


def camera_rotations(shape: ProblemShape, x, start, goal, c, start_R, goal_R) -> list:
    """The M cameras' rotations (3 x 3 each, start to goal) of the variables ``x``: the
    start's ``start_R`` (its 9 entries, ``vec``), the future ones as ``_future_poses``
    (``goal_R`` the given goal's). Symbolic (SX) or numeric alike; what the turning cost
    sums over (``_turning``; ``paper-lm`` differences the same residual)."""
    _, Rf, _ = _future_poses(shape)(x, start, goal, c, goal_R)
    return [ca.reshape(start_R, 3, 3)] + [ca.reshape(Rf[:, j], 3, 3)
                                         for j in range(shape.n_future)]


def _turning(shape: ProblemShape, x, start, goal, c, rotations, gamma):
    """The turning term (``cost.turning_cost``) over the M cameras (the start's rotation
    the parameter ``start_rotation``, the others as ``_future_poses``; ``rotations`` the
    MX parameters ``(start_rotation, goal_rotation)``, 9 each) as MX pieces in ``x``: ``T``, the
    residual ``r = sqrt(gamma) r_T`` and its Jacobian ``Jr``, the gradient ``g`` of
    ``gamma T``, the Hessian ``H`` of ``T``; with ``shape.max_turn`` the turn measures
    ``tau`` (M - 1 constraints) with ``Jtau`` and ``Htau`` (an SX Function of
    ``(x, start, goal, c, start_R, goal_R, lam)``: the Hessian of ``lam . tau``). None
    without ``turning``."""
    if not shape.turning:
        return None
    xs = ca.SX.sym("w", shape.n_variables)
    ss, gs, cs = ca.SX.sym("start", 3), ca.SX.sym("goal", 3), ca.SX.sym("c", 3)
    R0s, RGs = ca.SX.sym("start_R", 9), ca.SX.sym("goal_R", 9)
    Rs = camera_rotations(shape, xs, ss, gs, cs, R0s, RGs)
    T, rT = costs.turning_cost(Rs), costs.turning_residual(Rs)
    tau = costs.turn_measures(Rs) if shape.max_turn != float("inf") else ca.SX(0, 1)
    lam = ca.SX.sym("lam", tau.shape[0])
    args = [xs, ss, gs, cs, R0s, RGs]
    f = ca.Function("turning_terms", args, [T, rT, ca.jacobian(rT, xs), ca.hessian(T, xs)[0],
                                            tau, ca.jacobian(tau, xs)])
    Htau = ca.Function("turn_constraint_hessian", args + [lam],
                       [ca.densify(ca.hessian(ca.dot(lam, tau), xs)[0])])
    T, rT, JT, HT, tau, Jtau = f(x, start, goal, c, *rotations)
    k = ca.sqrt(gamma)
    return {"T": T, "r": k * rT, "Jr": k * JT, "g": 2 * gamma * ca.mtimes(JT.T, rT), "H": HT,
            "tau": tau, "Jtau": Jtau, "Htau": Htau}


class ViewPathProblem(SymbolicProblem):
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
    - ``evaluate_hard``: with the hard visibility test (for reports): ``U`` the mean trace
      over the points of positive weight, the per-point ``traces``, ``D``, ``Phi``, the
      ``criterion`` ``(1/n_eff) sum_i rho_i c_i`` and the per-point measures ``values``.

    The criterion is ``U = (1/n_eff) sum_i rho_i c_i`` (``model.criteria``; ``rho`` and
    ``n_eff`` are parameters, the measure ``c_i`` is ``shape.measure``). ``cost``,
    ``gradient`` and the Hessians are exact for every measure; the residual Functions
    need ``c_i >= 0`` and are NaN for a negative ``log det`` (the solvers that use them
    refuse ``d-opt``).

    ``w_sym``, ``p_sym`` and the expressions ``C_expr``, ``e_expr`` give solvers the
    symbolic NLP (for exact Hessians). ``build_time_s``: seconds the construction took.
    """

    def __init__(self, shape: ProblemShape):
        t0 = time.perf_counter()
        self.shape = shape
        self.layout = ParamLayout(shape.n_points)
        N, K = shape.n_points, shape.n_free
        lay = self.layout.slices

        nx, n_theta = shape.n_variables, shape.n_theta
        w = ca.MX.sym("w", nx)  # x = [w (3K); theta]: w itself for look-at
        p = ca.MX.sym("p", self.layout.size)
        X = ca.reshape(p[lay["X"]], 3, N)
        L0 = ca.reshape(p[lay["L0"]], 6, N)
        start, goal, c = p[lay["start"]], p[lay["goal"]], p[lay["interest"]]
        alpha, beta, q, offset, sharp, sigma, gamma = (p[lay[s]] for s in SCALARS)
        rho, n_eff = p[lay["rho"]].T, p[lay["n_eff"]]  # 1 x N weights, normalizer

        poses = _future_poses(shape)
        trace_fn, grad_fn = _point_functions(shape)
        hard_fn, _ = _point_functions(shape, hard=True)
        par = shape.parallelization
        trace_map = trace_fn.map("point_trace_map", par, N, [2, 3, 4, 5], [])
        grad_map = grad_fn.map("point_trace_grad_map", par, N, [2, 3, 4, 5], [])
        grad_sum = grad_fn.map("point_trace_grad_sum", par, N, [2, 3, 4, 5], [0, 1])
        ones = ca.DM.ones(1, N)  # the per-point residual uses rho apart (see below)
        hard_map = hard_fn.map("point_trace_hard_map", par, N, [2, 3, 4, 5], [])
        self.path_terms = path_terms = _path_terms(shape)  # SX: (w, start, goal, q, offset)
        self.future_poses, self.initial_function = poses, _initial_function(shape)

        rotations = (p[lay["start_rotation"]], p[lay["goal_rotation"]])
        Pf, Rf, Jpose = poses(w, start, goal, c, rotations[1])
        wp = w[: 3 * K] if n_theta else w  # the waypoints (what the path terms depend on)
        D, rD, JD, psi, Jpsi, e, Je, HD, HPhi = path_terms(wp, start, goal, q, offset)
        JD, Jpsi, Je, HD, HPhi = _pad_theta(n_theta, JD, Jpsi, Je, HD, HPhi)
        Phi = ca.sumsqr(psi)
        turn = _turning(shape, w, start, goal, c, rotations, gamma)  # None without the turning term
        if turn is not None:  # the max_turn rows last
            e, Je = ca.vertcat(e, turn["tau"]), ca.vertcat(Je, turn["Jtau"])

        # Cost: only the measures c_i (no gradient work); U = (1/n_eff) sum_i rho_i c_i.
        # (With rho = 1 and n_eff = N every product and quotient below is exact, so the
        # default criterion's numbers are those of the unweighted mean.)
        t_only = trace_map(X, L0, Pf, Rf, sigma, sharp)
        U = ca.sum2(rho * t_only) / n_eff
        C = U + alpha * D + beta * Phi
        C = C if turn is None else C + gamma * turn["T"]

        # Residual r_i = sqrt(rho_i c_i / n_eff) and its Jacobian from the mapped per-point
        # gradients (c_i >= 0 for the "trace" measure; "logdet" has no residual form, see
        # model.criteria). A weight 0 gives r_i = 0 and a zero row: the guard avoids 0/0.
        t_vals, dt = grad_map(X, L0, Pf, Rf, sigma, sharp, ones)  # 1xN, (12F)xN
        rt = rho * t_vals
        rU = ca.sqrt(rt.T / n_eff)
        r = ca.vertcat(rU, ca.sqrt(alpha) * rD, ca.sqrt(beta) * psi,
                       *([turn["r"]] if turn is not None else []))
        dt_dw = ca.mtimes(dt.T, Jpose)  # N x 3K
        factor = ca.if_else(rho > 0, 0.5 * rho / ca.sqrt(n_eff * rt), 0)
        JU = dt_dw * ca.repmat(factor.T, 1, nx)
        Jr = ca.vertcat(JU, ca.sqrt(alpha) * JD, ca.sqrt(beta) * Jpsi,
                        *([turn["Jr"]] if turn is not None else []))
        JtJ = ca.mtimes(Jr.T, Jr)
        # The gradient alone: 2 Jr^T r = (sum_i rho_i dc_i/dz) dz/dw / n_eff + the path
        # terms'.
        t_sum, dt_sum = grad_sum(X, L0, Pf, Rf, sigma, sharp, rho)
        g = (ca.mtimes(Jpose.T, dt_sum) / n_eff + 2 * alpha * ca.mtimes(JD.T, rD)
             + 2 * beta * ca.mtimes(Jpsi.T, psi))
        Cr = t_sum / n_eff + alpha * ca.sumsqr(rD) + beta * Phi
        if turn is not None:  # gamma T = |r_T|^2 (r_T carries sqrt(gamma))
            g, Cr = g + turn["g"], Cr + ca.sumsqr(turn["r"])

        # Hard visibility: the criterion and, for the reports, the mean trace over the
        # points of positive weight (all of them by default: then exactly sum / N).
        c_hard, t_hard = hard_map(X, L0, Pf, Rf, sigma, sharp)
        active = rho > 0
        U_hard = ca.sum2(ca.if_else(active, t_hard, 0)) / ca.sum2(active)
        crit_hard = ca.sum2(rho * c_hard) / n_eff

        # Exact Hessian of C (see _uncertainty_hessian) and of lam_g . e.
        H_exact, Hg, lam_g = _hessians(shape, w, p, (X, L0, Pf, Rf, c, sigma, sharp, rho,
                                                     n_eff), (alpha, HD, beta, HPhi), turn,
                                       int(e.shape[0]))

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
            ca.Function("evaluate_hard", [w, p], [U_hard, t_hard, D, Phi, crit_hard, c_hard],
                        *io, ["U", "traces", "D", "Phi", "criterion", "values"]),
        ]
        self._functions = dict(zip(self.FUNCTIONS, functions, strict=True))
        self.w_sym, self.p_sym = w, p
        self.C_expr, self.e_expr = C, e
        self.n_residuals = int(r.shape[0])
        self.n_constraints = int(e.shape[0])
        self.build_time_s = time.perf_counter() - t0



