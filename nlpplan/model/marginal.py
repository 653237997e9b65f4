"""Marginal point uncertainty when the future camera poses are estimated with the points.

The known-pose criterion treats the future cameras as exactly known. In visual SLAM their
poses are estimated jointly with the points, which can only increase the points'
uncertainty. Each future camera ``j = 1..F`` gets a pose perturbation
``R_j exp([omega_j]x)`` (``R_j`` world-to-camera) and ``c_j + dc_j`` (centre, world
coordinates) with an independent isotropic Gaussian prior (``rotation_sigma`` [rad],
``position_sigma`` [scene units]). The joint information is ``H = [[A, B], [B^T, C]]``::

    A_i  = L0_i + sum_j w_ij Jx_ij^T Jx_ij / sigma^2            (3x3 per point)
    B_ij = w_ij Jx_ij^T Jp_ij / sigma^2                         (3x6)
    C    = blockdiag_j(prior_j + sum_i w_ij Jp_ij^T Jp_ij / sigma^2)  (6x6 per camera)

and the criterion reads the points' block of ``H^-1`` through the Schur complement of the
points, ``S = C - sum_i B_i^T A_i^-1 B_i`` (6F x 6F)::

    Sigma_i = A_i^-1 + W_i S^-1 W_i^T,   W_i = A_i^-1 B_i
    U       = (1/N) sum_i trace(Sigma_i) = (1/N) [sum_i tr(A_i^-1) + tr(S^-1 G)],
    G       = sum_i W_i^T W_i = sum_i B_i^T A_i^-2 B_i.

Everything is a sum over points of per-point terms plus one 6F x 6F solve: O(N F^2 + F^3).

CasADi construction (built once per number of cameras F): the O(N F^2) work is dense
products over the points' columns, never per-point F^2 SX code:

- ``point_blocks_function``: SX function of one point and the F poses returning
  ``tr(A^-1)``, ``B^T`` and ``W^T = (A^-1 B)^T`` (6F x 3 each), the cameras' ``Jp^T Jp``
  and ``A^-1``; mapped over the points side by side (6F x 3N).
- ``coupling_matrices``: ``M = Bt Wt^T`` and ``G = Wt diag(rho) Wt^T``, their 6x6 blocks
  ``j <= k`` only (``symmetric_products``), ``S = C - M``; ``coupling_function`` gives
  ``V = tr(S^-1 G)``.
- ``coupling_gradient_function``: the exact gradient of ``V`` from the adjoint identity
  ``dV = tr(P dG) - tr(Q dS)`` (``P = S^-1``, ``Q = P G P``): one product ``[P; Q] Bt``
  and a second map over the points (``point_adjoint_function``, O(F) per point).
- ``marginal_traces``: the per-point marginal traces ``tr(Sigma_i)``.

``rho`` is a per-point weight of the criterion: ``1/N`` gives the A-optimal mean trace,
``1 / (N tr(L0_i^-1))`` the relative criterion ``mean tr(Sigma_i) / tr(Sigma0_i)``. A
point of weight 0 is masked out of the estimate (it informs no pose: padding). ``inset``
is the smooth visibility's edge inset (``information.visibility_weight``).

Conventions of ``Jp`` (2x6): derivatives of the pixel in ``(omega, dc)`` at zero
perturbation. With ``d = X - c`` one has ``Y = R exp([omega]x) (d - dc)``, so
``dY/domega = -R [d]x`` and ``dY/ddc = -R``, and since ``Jx = du/dY R``::

    Jp = -Jx [[d]x, I]                                           (exact, distortion included)

Hence ``B_ij = -Lambda_ij E_ij`` and ``Jp^T Jp w / sigma^2 = E_ij^T Lambda_ij E_ij`` with
``Lambda_ij = w_ij Jx^T Jx / sigma^2`` (the known-pose view information) and
``E_ij = [[d_ij]x, I]``. Because the priors are isotropic, any other orthogonal choice of
the pose coordinates (left or right perturbation, world or body frame) changes ``H`` by an
orthogonal congruence of the pose block only, and the points' marginals are unchanged.

Rigs (``model.rig``): with several cameras fixed on one body, the estimated pose is the
body's (one 6-dof prior per waypoint, not per camera). Camera ``k`` is at
``R_k = Q_k R`` and ``c_k = p + R^T t_k`` (``Q_k``, ``t_k`` its extrinsics); the body
perturbation ``R exp([omega]x)``, ``p + dp`` moves it to ``Q_k R exp([omega]x)`` and
``c_k + dp + [R^T t_k]x omega`` (first order), so with ``d_k = X - c_k``
``dY_k/domega = -R_k [d_k + R^T t_k]x = -R_k [X - p]x`` and ``dY_k/ddp = -R_k``: the
chain through the extrinsics gives ``Jp_k = -Jx_k [[X - p]x, I]`` with the BODY's ``p``
for every camera. ``E`` is the same for all cameras of a body, so ``B`` and ``C`` take the
sum of the cameras' ``Lambda_k`` (each with its intrinsics, visibility and noise). A prior
on the body pose is not the one on a camera's pose when the camera is off the body's
origin (``dc_k = dp + [R^T t_k]x omega`` is a shear, not an orthogonal change).
"""

from __future__ import annotations

import functools

import casadi as ca
import numpy as np

from nlpplan.errors import ConfigError, SceneError
from nlpplan.model.camera import Intrinsics, project, project_points, projection_jacobians
from nlpplan.model.information import (
    SYM3,
    matrix_from_sym3,
    visibility_weight,
)
from nlpplan.model.rig import camera_pose, rig_poses
from nlpplan.model.visibility_model import N_POINT_PARAMS, detection_probability

POSE_DOF = 6
VISIBILITY = ("soft", "hard", "all")


# ----------------------------------------------------------------------------- helpers
def skew(v):
    """``[v]x`` (3x3) with ``[v]x a = v x a``; CasADi or numpy input."""
    if isinstance(v, np.ndarray):
        v = v.reshape(3)
        return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])
    z = 0 * v[0]
    return ca.vertcat(ca.horzcat(z, -v[2], v[1]), ca.horzcat(v[2], z, -v[0]),
                      ca.horzcat(-v[1], v[0], z))


def triu_indices(n: int) -> tuple[np.ndarray, np.ndarray]:
    """Rows and columns of the upper triangle of an n x n matrix, column after column
    (``(0,0), (0,1), (1,1), (0,2), ...``): the order of every ``*_triu`` vector here."""
    cols = np.concatenate([np.full(j + 1, j) for j in range(n)])
    rows = np.concatenate([np.arange(j + 1) for j in range(n)])
    return rows, cols


@functools.lru_cache(maxsize=32)
def _full_from_triu_index(n: int) -> tuple[int, ...]:
    """For each entry of an n x n matrix (column-major), its index in the triu vector."""
    rows, cols = triu_indices(n)
    k = np.empty((n, n), dtype=int)
    k[rows, cols] = np.arange(len(rows))
    k[cols, rows] = np.arange(len(rows))
    return tuple(int(v) for v in k.reshape(-1, order="F"))


def sym_from_triu(v, n: int):
    """Symmetric n x n matrix from its upper-triangle vector (CasADi or numpy, see
    ``triu_indices``); one indexing operation, so cheap inside an MX graph."""
    idx = list(_full_from_triu_index(n))
    if isinstance(v, np.ndarray):
        return v.reshape(-1)[idx].reshape(n, n, order="F")
    return ca.reshape(ca.vec(v)[idx], n, n)


def _upper(M, n: int):
    """Upper-triangle vector of a symmetric CasADi n x n matrix (no new operations)."""
    rows, cols = triu_indices(n)
    return ca.vertcat(*[M[int(r), int(c)] for r, c in zip(rows, cols, strict=True)])


def _sym3_inverse(a):
    """Inverse of a symmetric 3x3 matrix given by its SYM3 entries (CasADi), via the
    adjugate: no branching, so the same graph serves every point."""
    a11, a12, a13, a22, a23, a33 = (a[k] for k in range(6))
    c11 = a22 * a33 - a23 * a23
    c12 = a13 * a23 - a12 * a33
    c13 = a12 * a23 - a13 * a22
    c22 = a11 * a33 - a13 * a13
    c23 = a12 * a13 - a11 * a23
    c33 = a11 * a22 - a12 * a12
    det = a11 * c11 + a12 * c12 + a13 * c13
    adj = ca.vertcat(ca.horzcat(c11, c12, c13), ca.horzcat(c12, c22, c23),
                     ca.horzcat(c13, c23, c33))
    return adj / det, det


def _check_visibility(visibility: str) -> None:
    if visibility not in VISIBILITY:
        raise ConfigError(f"visibility must be one of {VISIBILITY}, got {visibility!r}")


# ----------------------------------------------------------------------------- Jacobians
@functools.lru_cache(maxsize=32)
def pose_jacobian_function(intr: Intrinsics) -> ca.Function:
    """``(uv, depth, cos, Jx, Jp) = f(X, R, p)`` for one point and one camera.

    ``Jx`` (2x3) [px / scene unit] is the CasADi derivative of ``camera.project`` in
    ``X``; ``Jp`` (2x6) is ``d uv / d(omega, dc)`` at zero perturbation, in [px / rad] and
    [px / scene unit], from the closed form ``Jp = -Jx [[X - p]x, I]`` (module docstring).
    """
    X, R, p = ca.SX.sym("X", 3), ca.SX.sym("R", 3, 3), ca.SX.sym("p", 3)
    uv, depth, cos = project(intr, R, p, X)
    Jx = ca.jacobian(uv, X)
    Jp = -ca.horzcat(ca.mtimes(Jx, skew(X - p)), Jx)
    return ca.Function("pose_jacobians", [X, R, p], [uv, depth, cos, Jx, Jp],
                       ["X", "R", "p"], ["uv", "depth", "cos", "Jx", "Jp"])



def _camera_information(intr, X, R, p, sigma, sharp, visibility, inset, detect=None):
    """Known-pose information ``w Jx^T Jx / sigma^2`` (3x3) of one camera at ``(R, p)``;
    ``detect`` (the learned model's point parameters and globals, ``_detect_symbols``)
    multiplies ``w`` by the detection probability (the expected information)."""
    uv, depth, cos, Jx, _ = pose_jacobian_function(intr)(X, R, p)
    if visibility == "all":
        w = 1
    else:
        w = visibility_weight(intr, uv, depth, cos, None if visibility == "hard" else sharp,
                              inset)
    if detect is not None:
        w = w * detection_probability(X, p, R, *detect)
    return ca.mtimes(Jx.T, Jx) * (w / sigma**2)


def _detect_symbols(learned: bool, n_points: int = 1, kind=ca.SX):
    """The learned model's inputs, appended last to the per-point (``n_points`` 1) and the
    mapped functions: ``(names, symbols)``, the points' parameters ``vis`` (7 x n) and the
    globals ``far_coef``, ``axis_coef``; empty for the field-of-view test."""
    if not learned:
        return [], []
    names = ["vis", "far_coef", "axis_coef"]
    return names, [kind.sym("vis", N_POINT_PARAMS, n_points), kind.sym("far_coef"),
                   kind.sym("axis_coef")]


def _view_terms(intr, X, R, p, sigma, sharp, visibility, inset, rig=(), detect=None):
    """Known-pose view information ``Lambda`` (3x3) and ``E = [[X - p]x, I]`` (3x6) of one
    pose; with a ``rig`` the pose ``(R, p)`` is the body's and ``Lambda`` the sum over its
    cameras (module notes: "Rigs"), camera ``k`` at ``rig.camera_pose`` with the noise
    ``sigma * rig[k].sigma / rig[0].sigma``; ``detect`` as ``_camera_information``."""
    if not rig:
        Lam = _camera_information(intr, X, R, p, sigma, sharp, visibility, inset, detect)
    else:
        Lam = 0
        for cam in rig:
            Rc, pc = camera_pose(cam, R, p)
            s = sigma if cam.sigma == rig[0].sigma else sigma * (cam.sigma / rig[0].sigma)
            Lam = Lam + _camera_information(cam.intrinsics, X, Rc, pc, s, sharp, visibility,
                                            inset, detect)
    E = ca.horzcat(skew(X - p), ca.SX.eye(3))
    return Lam, E


def _point_blocks(intr, F, X, L0, Pf, Rf, sigma, sharp, visibility, inset, rig=(),
                  detect=None):
    """``A^-1`` (3x3), ``B`` (3x6F) and the cameras' full ``E^T Lambda E`` (6 x 6F) of one
    point."""
    A6 = L0
    B, Cp = [], []
    for j in range(F):
        Lam, E = _view_terms(intr, X, ca.reshape(Rf[:, j], 3, 3), Pf[:, j], sigma, sharp,
                             visibility, inset, rig, detect)
        A6 = A6 + ca.vertcat(*[Lam[r, c] for r, c in SYM3])
        LE = ca.mtimes(Lam, E)
        B.append(-LE)
        Cp.append(ca.mtimes(E.T, LE))
    Ainv, _ = _sym3_inverse(A6)
    return Ainv, ca.horzcat(*B), ca.horzcat(*Cp)


def _point_symbols(F):
    names = ["X", "L0", "Pf", "Rf", "sigma", "sharpness"]
    shapes = [(3, 1), (6, 1), (3, F), (9, F), (1, 1), (1, 1)]
    return names, [ca.SX.sym(n, *s) for n, s in zip(names, shapes, strict=True)]


def _block_outputs(intr, F, visibility, inset, rig=(), learned=False):
    """Symbols, ``tr(A^-1)``, ``B^T``, ``W^T`` and the upper triangles of the cameras'
    ``E^T Lambda E`` of one point, the last three times the mask ``m`` (the learned
    model's inputs after ``m``)."""
    names, syms = _point_symbols(F)
    X, L0, Pf, Rf, sigma, sharp = syms
    m = ca.SX.sym("m")
    dn, ds = _detect_symbols(learned)
    Ainv, B, Cp = _point_blocks(intr, F, X, L0, Pf, Rf, sigma, sharp, visibility, inset, rig,
                                tuple(ds) or None)
    Bt = m * B.T
    Wt = ca.mtimes(Bt, Ainv)  # (A^-1 B)^T, A^-1 symmetric
    Cp21 = ca.horzcat(*[_upper(Cp[:, POSE_DOF * j:POSE_DOF * (j + 1)], POSE_DOF)
                        for j in range(F)])
    Ainv6 = ca.vertcat(*[Ainv[r, c] for r, c in SYM3])
    return names + ["m"] + dn, syms + [m] + ds, ca.trace(Ainv), Bt, Wt, m * Cp21, Ainv6


@functools.lru_cache(maxsize=32)
def point_blocks_function(intr: Intrinsics, n_future: int, visibility: str = "soft",
                          inset: float = 0.0, rig: tuple = (),
                          learned: bool = False) -> ca.Function:
    """Per-point blocks of the marginal criterion, to be mapped over the points.

    ``(t, Bt, Wt, Cp) = f(X, L0, Pf, Rf, sigma, sharpness, m)``

    Parameters (inputs)
    -------------------
    X : (3) point [scene units]; L0 : (6) prior information, SYM3 [1 / scene unit^2].
    Pf : (3, F) future camera centres; Rf : (9, F) their world-to-camera rotations,
        column-major flattened (the layout of ``problem._future_poses``).
    sigma : pixel noise [px]; sharpness : visibility sharpness [1/px] (``"soft"`` only).
    m : mask, 1 for a point of the estimate, 0 for none (padding: its views then inform
        no pose and it adds exact zeros to every sum).
    ``inset`` (a constant of the graph): the smooth visibility's edge inset [ramp widths],
    ``information.visibility_weight``. ``rig`` (``model.rig.RigCamera``, ``()`` for none):
    the poses are the bodies' and every camera of the rig sees the point (``_view_terms``).
    ``learned``: three more inputs after ``m``, the point's visibility parameters (7) and
    the globals ``far_coef``, ``axis_coef`` (``model.visibility_model``): every weight times
    the detection probability.

    Returns (outputs)
    -----------------
    t : ``tr(A^-1)`` [scene unit^2] (unmasked: weigh it with the criterion).
    Bt : (6F, 3) ``m B^T``; Wt : (6F, 3) ``m (A^-1 B)^T``.
    Cp : (21, F), upper triangle (``triu_indices(6)``) of each camera's
        ``m w Jp^T Jp / sigma^2``.
    Ainv : (6) ``A^-1``, SYM3 (unmasked; ``point_adjoint_function``'s input).

    Map with ``f.map("blocks", "serial", N, [2, 3, 4, 5], [3])``: ``Bt`` and ``Wt`` of all
    points side by side (6F x 3N, point i in columns 3i..3i+2), ``Cp`` summed; the O(N F^2)
    work is then dense products over the 3N columns (``coupling_matrices``).
    """
    _check_visibility(visibility)
    names, syms, t, Bt, Wt, Cp, Ainv6 = _block_outputs(intr, int(n_future), visibility,
                                                       float(inset), tuple(rig), learned)
    return ca.Function("marginal_point_blocks", syms, [t, Bt, Wt, Cp, Ainv6], names,
                       ["t", "Bt", "Wt", "Cp", "Ainv"])


def _adjoint_psi(intr, F, X, Pf, Rf, sigma, sharp, visibility, inset, rig, ds, Abar, Rbar,
                 Qd):
    """``psi = sum_j <Abar - E_j Rbar_j - E_j Qd_j E_j^T, Lambda_j>`` of one point (the bars
    held fixed: its gradient in the poses is the point's part of ``dV``, see
    ``point_adjoint_function``) and the point's unmasked ``B^T`` (6F x 3)."""
    psi, Bt = 0, []
    for j in range(F):
        Lam, E = _view_terms(intr, X, ca.reshape(Rf[:, j], 3, 3), Pf[:, j], sigma, sharp,
                             visibility, inset, tuple(rig), tuple(ds) or None)
        k = slice(POSE_DOF * j, POSE_DOF * (j + 1))
        Lbar = Abar - ca.mtimes(E, Rbar[k, :]) - ca.mtimes(E, ca.mtimes(Qd[:, k], E.T))
        psi = psi + ca.dot(Lbar, Lam)
        Bt.append(-ca.mtimes(E.T, Lam))
    return psi, ca.vertcat(*Bt)


@functools.lru_cache(maxsize=32)
def point_bars_adjoint_function(intr: Intrinsics, n_future: int, visibility: str = "soft",
                                inset: float = 0.0, rig: tuple = (),
                                learned: bool = False) -> ca.Function:
    """``dz = f(X, Pf, Rf, sigma, sharpness, m, Abar, Rbar, Qd)``: one point's part of the
    gradient of ``V`` (or of the whole weighted trace) in ``z = [vec(Pf); vec(Rf)]`` (12F),
    ``point_adjoint_function`` with its bars given: ``Abar`` (6, SYM3; with the trace's
    ``- rho A^-2`` for the whole weighted trace) and ``Rbar`` (6F x 3), as computed there
    from ``P``, ``Q`` and ``A^-1`` (``model.marginal_blas`` does that in numpy), ``Qd``
    (6 x 6F) the diagonal blocks of ``Q``; ``m`` the mask. ``rig``, ``learned`` (its inputs
    last): as ``point_blocks_function``.
    """
    _check_visibility(visibility)
    F = int(n_future)
    n = POSE_DOF * F
    _, (X, _, Pf, Rf, sigma, sharp) = _point_symbols(F)
    m, a6 = ca.SX.sym("m"), ca.SX.sym("Abar", 6)
    Rbar, Qd = ca.SX.sym("Rbar", n, 3), ca.SX.sym("Qd", POSE_DOF, n)
    dn, ds = _detect_symbols(learned)
    psi, _ = _adjoint_psi(intr, F, X, Pf, Rf, sigma, sharp, visibility, inset, rig, ds,
                          matrix_from_sym3_sx(a6), Rbar, Qd)
    dz = m * ca.gradient(psi, ca.vertcat(ca.vec(Pf), ca.vec(Rf)))
    return ca.Function("marginal_point_bars_adjoint",
                       [X, Pf, Rf, sigma, sharp, m, a6, Rbar, Qd] + ds, [dz],
                       ["X", "Pf", "Rf", "sigma", "sharpness", "m", "Abar", "Rbar", "Qd"] + dn,
                       ["dz"])


@functools.lru_cache(maxsize=32)
def point_adjoint_function(intr: Intrinsics, n_future: int, visibility: str = "soft",
                           inset: float = 0.0, with_trace: bool = False,
                           rig: tuple = (), learned: bool = False) -> ca.Function:
    """``dz = f(X, L0, Pf, Rf, sigma, sharpness, m, rho, Ainv, PB, QB, Qd)``: one point's
    part of the gradient of the pose coupling ``V = tr(S^-1 G)`` in ``z = [vec(Pf);
    vec(Rf)]`` (12F); ``with_trace`` (a constant of the graph) adds that of
    ``rho tr(A^-1)``, so that the mapped sum is the gradient of the whole weighted trace.

    ``Ainv`` (6, SYM3) is the point's ``A^-1``, ``PB = P Bt``, ``QB = Q Bt`` (6F x 3, its
    columns of the products with the whole-problem ``P = S^-1``, ``Q = P G P``) and ``Qd``
    (6 x 6F) the diagonal 6x6 blocks of ``Q`` side by side; all held fixed. Since
    ``dV = tr(P dG) - tr(Q dS)`` and ``Wt = Bt A^-1``, the point's part is
    ``<Rbar, dBt> + <Abar, dA> - sum_j <Qd_j, dCp_j>`` with ``Rbar = 2 rho PB A^-2 +
    2 QB A^-1`` and ``Abar = -A^-1 Bt^T (2 rho PB A^-1 + QB) A^-1``; with
    ``Bt_j = -E_j^T Lambda_j`` and ``Cp_j = E_j^T Lambda_j E_j`` it is the gradient of
    ``sum_j <Abar - E_j Rbar_j - E_j Qd_j E_j^T, Lambda_j>`` with the bars fixed: the cost
    of the known-pose gradient plus O(F) products of 3x6 blocks. ``rig``, ``learned`` (its
    inputs last): as ``point_blocks_function``.
    """
    _check_visibility(visibility)
    F = int(n_future)
    n = POSE_DOF * F
    names, (X, L0, Pf, Rf, sigma, sharp) = _point_symbols(F)
    m, rho, a6 = ca.SX.sym("m"), ca.SX.sym("rho"), ca.SX.sym("Ainv", 6)
    PB, QB = ca.SX.sym("PB", n, 3), ca.SX.sym("QB", n, 3)
    Qd = ca.SX.sym("Qd", POSE_DOF, n)
    Ainv = matrix_from_sym3_sx(a6)
    Abar_s, Rbar_s = ca.SX.sym("Abar", 3, 3), ca.SX.sym("Rbar", n, 3)
    dn, ds = _detect_symbols(learned)
    psi, Bt = _adjoint_psi(intr, F, X, Pf, Rf, sigma, sharp, visibility, inset, rig, ds,
                           Abar_s, Rbar_s, Qd)
    dz = ca.gradient(psi, ca.vertcat(ca.vec(Pf), ca.vec(Rf)))
    PBA = ca.mtimes(PB, Ainv)
    Rbar = 2 * ca.mtimes(rho * PBA + QB, Ainv)
    Abar = -ca.mtimes(Ainv, ca.mtimes(ca.mtimes(Bt.T, 2 * rho * PBA + QB), Ainv))
    Abar = 0.5 * (Abar + Abar.T)
    if with_trace:
        Abar = Abar - rho * ca.mtimes(Ainv, Ainv)
    dz = m * ca.substitute(dz, ca.vertcat(ca.vec(Abar_s), ca.vec(Rbar_s)),
                           ca.vertcat(ca.vec(Abar), ca.vec(Rbar)))
    return ca.Function("marginal_point_adjoint",
                       [X, L0, Pf, Rf, sigma, sharp, m, rho, a6, PB, QB, Qd] + ds, [dz],
                       names + ["m", "rho", "Ainv", "PB", "QB", "Qd"] + dn, ["dz"])


def matrix_from_sym3_sx(a):
    """Symmetric 3x3 CasADi matrix of its SYM3 entries ``11 12 13 22 23 33``."""
    return ca.vertcat(ca.horzcat(a[0], a[1], a[2]), ca.horzcat(a[1], a[3], a[4]),
                      ca.horzcat(a[2], a[4], a[5]))


def pose_prior_information(rotation_sigma, position_sigma):
    """Diagonal (6) of one camera's prior information ``(1/rs^2 x3, 1/ps^2 x3)``."""
    r, q = 1 / rotation_sigma**2, 1 / position_sigma**2
    return ca.vertcat(r, r, r, q, q, q)


def triple_weights(rho, n_points: int):
    """``rho`` (1 x N) repeated for the three columns of each point (1 x 3N, MX)."""
    return ca.reshape(ca.repmat(rho, 3, 1), 1, 3 * n_points)


def symmetric_products(lefts, R, n_future: int):
    """Products ``L R^T`` (6F x 6F, MX) known to be symmetric, from their 6x6 blocks
    ``j <= k`` only: block row ``j`` of every ``L`` (stacked, one product per block row)
    times the columns ``6j..6F`` of ``R^T``, mirrored, the diagonal blocks symmetrized.

    ``lefts``: the ``L`` (6F x 3N each), ``R`` (6F x 3N) shared: ``F`` products of
    ``6 len(lefts) x 3N x 6(F - j)``, ``(F + 1) / (2F)`` of the full products'
    multiply-adds. Returns the list of the products.
    """
    F = int(n_future)
    b = POSE_DOF
    RT = R.T  # 3N x 6F: column slices are contiguous
    m = len(lefts)
    upper = [[] for _ in range(m)]
    for j in range(F):
        Lj = ca.vertcat(*[L[b * j:b * (j + 1), :] for L in lefts])
        row = ca.mtimes(Lj, RT[:, b * j:])  # 6m x 6(F - j): the blocks (j, k >= j)
        for q in range(m):
            upper[q].append(ca.horzcat(ca.MX(b, b * j), row[b * q:b * (q + 1), :]))
    out = []
    for q in range(m):
        U = ca.vertcat(*upper[q])
        D = ca.diagcat(*[U[b * j:b * (j + 1), b * j:b * (j + 1)] for j in range(F)])
        out.append(U + U.T - 0.5 * (D + D.T))
    return out


def coupling_matrices(Bt, Wt, Cp, rho3, rotation_sigma, position_sigma, n_future: int):
    """``(S, G)`` (6F x 6F, MX) from the mapped blocks: ``M = sum_i B_i^T A_i^-1 B_i =
    Bt Wt^T`` and ``G = sum_i rho_i W_i^T W_i = (Wt diag(rho3)) Wt^T``, both symmetric, so
    their upper 6x6 blocks only (``symmetric_products``: F products over the 3N columns),
    ``S = blockdiag_j(prior + Cp_j) - M``."""
    F = int(n_future)
    n = POSE_DOF * F
    M, G = symmetric_products([Bt, Wt * ca.repmat(rho3, n, 1)], Wt, F)
    prior = ca.diag(pose_prior_information(rotation_sigma, position_sigma))
    blocks = [sym_from_triu(Cp[:, j], POSE_DOF) + prior for j in range(F)]
    return ca.diagcat(*blocks) - M, G


def _coupling_symbols(N, F, learned=False):
    names = ["X", "L0", "Pf", "Rf", "sigma", "sharpness", "rotation_sigma", "position_sigma",
             "rho"]
    shapes = [(3, N), (6, N), (3, F), (9, F), (1, 1), (1, 1), (1, 1), (1, 1), (1, N)]
    dn, ds = _detect_symbols(learned, N, ca.MX)
    return names + dn, [ca.MX.sym(n, *s) for n, s in zip(names, shapes, strict=True)] + ds


def _coupling_forward(intr, N, F, visibility, inset, parallelization, syms, rig=()):
    """Mapped blocks and ``(t, Bt, Wt, S, G, Ainv)`` of the symbols of ``_coupling_symbols``
    (with the learned model's three last)."""
    X, L0, Pf, Rf, sigma, sharp, rs, ps, rho = syms[:9]
    detect = syms[9:]
    blocks = point_blocks_function(intr, F, visibility, inset, rig, bool(detect)).map(
        f"marginal_blocks_{visibility}", parallelization, N, [2, 3, 4, 5] + ([8, 9] if detect
                                                                            else []), [3])
    mask = ca.if_else(rho > 0, 1, 0)  # exact zeros for the points of weight 0
    t, Bt, Wt, Cp, Ainv6 = blocks(X, L0, Pf, Rf, sigma, sharp, mask, *detect)
    S, G = coupling_matrices(Bt, Wt, Cp, triple_weights(rho, N), rs, ps, F)
    return t, Bt, Wt, S, G, Ainv6


@functools.lru_cache(maxsize=32)
def coupling_function(intr: Intrinsics, n_points: int, n_future: int,
                      visibility: str = "soft", inset: float = 0.0,
                      parallelization: str = "serial",
                      linear_solver: str = "qr", rig: tuple = (),
                      learned: bool = False) -> ca.Function:
    """``(V, S, t) = f(X, L0, Pf, Rf, sigma, sharpness, rotation_sigma, position_sigma,
    rho)`` (MX; ``learned``: then ``vis`` (7, N), ``far_coef``, ``axis_coef``): the pose
    coupling ``V = tr(S^-1 G)``, ``G = sum_i rho_i W_i^T W_i``, of
    the weighted trace criterion ``sum_i rho_i tr(Sigma_i) = sum_i rho_i tr(A_i^-1) + V``,
    the Schur complement ``S`` (6F x 6F) and the known-pose traces ``t`` (1 x N).

    ``X`` (3, N), ``L0`` (6, N) SYM3, ``Pf`` (3, F), ``Rf`` (9, F) column-major rotations,
    ``rho`` (1, N) the criterion weights (a point of weight 0 is not in the estimate: it
    changes nothing). ``linear_solver``: CasADi linsol plugin of the 6F x 6F solve ("qr",
    "ldl" code-generate). ``rig``: the poses are the bodies' (``point_blocks_function``).
    """
    _check_visibility(visibility)
    N, F = int(n_points), int(n_future)
    names, syms = _coupling_symbols(N, F, learned)
    t, _, _, S, G, _ = _coupling_forward(intr, N, F, visibility, inset, parallelization, syms,
                                         tuple(rig))
    V = ca.trace(ca.solve(S, G, linear_solver))
    return ca.Function(f"marginal_coupling_{visibility}", syms, [V, S, t], names,
                       ["V", "S", "t"])


@functools.lru_cache(maxsize=32)
def coupling_gradient_function(intr: Intrinsics, n_points: int, n_future: int,
                               visibility: str = "soft", inset: float = 0.0,
                               parallelization: str = "serial",
                               linear_solver: str = "qr", with_trace: bool = False,
                               rig: tuple = (), learned: bool = False) -> ca.Function:
    """``(V, dV) = f(...)`` with the inputs of ``coupling_function``: ``V`` and its exact
    gradient in ``z = [vec(Pf); vec(Rf)]`` (12F); ``with_trace``: of the whole weighted
    trace ``sum_i rho_i tr(A_i^-1) + V`` instead (one pass for the cost's gradient).

    With ``P = S^-1`` and ``Q = P G P``, ``dV = tr(P dG) - tr(Q dS)``, so the adjoints of
    the mapped blocks are dense products, ``Wbar = 2 P Wt diag(rho3) + Q Bt``,
    ``Bbar = Q Wt`` and ``-Q_jj`` for each camera's ``Cp_j``; with ``Wt_i = Bt_i A_i^-1``
    both come from the one product ``[P; Q] Bt`` and a second map over the points
    (``point_adjoint_function``) chains them to ``z``. No reverse sweep through the map:
    two passes over the points, the forward products (upper blocks of ``M`` and ``G``) and
    the backward one (12F x 3N x 6F) in all. ``rig``: the poses are the bodies'.
    ``learned``: the inputs of ``coupling_function`` with the learned model.
    """
    _check_visibility(visibility)
    N, F = int(n_points), int(n_future)
    n = POSE_DOF * F
    names, syms = _coupling_symbols(N, F, learned)
    X, L0, Pf, Rf, sigma, sharp, _, _, rho = syms[:9]
    detect = syms[9:]
    t, Bt, _, S, G, Ainv6 = _coupling_forward(intr, N, F, visibility, inset,
                                              parallelization, syms, tuple(rig))
    P = ca.solve(S, ca.MX.eye(n), linear_solver)
    P = 0.5 * (P + P.T)
    Q = ca.mtimes(P, ca.mtimes(G, P))
    V = ca.dot(P, G)
    PQB = ca.mtimes(ca.vertcat(P, Q), Bt)  # the one backward product, 12F x 3N
    Qd = ca.horzcat(*[Q[POSE_DOF * j:POSE_DOF * (j + 1), POSE_DOF * j:POSE_DOF * (j + 1)]
                      for j in range(F)])
    adjoint = point_adjoint_function(intr, F, visibility, inset, with_trace, rig,
                                     learned).map(
        f"marginal_adjoint_{visibility}", parallelization, N,
        [2, 3, 4, 5, 11] + ([13, 14] if learned else []), [0])
    mask = ca.if_else(rho > 0, 1, 0)
    dz = adjoint(X, L0, Pf, Rf, sigma, sharp, mask, rho, Ainv6, PQB[:n, :], PQB[n:, :], Qd,
                 *detect)
    value = V + ca.sum2(rho * t) if with_trace else V
    return ca.Function(f"marginal_coupling_grad_{visibility}", syms, [value, dz], names,
                       ["V", "dV"])


@functools.lru_cache(maxsize=32)

def marginal_traces(t, Wt, S, n_points: int):
    """Per-point marginal traces ``tr(Sigma_i) = t_i + tr(W_i S^-1 W_i^T)`` (1 x N, MX)
    from the mapped blocks (``Wt`` unmasked rows give the points' own values)."""
    quad = ca.sum1(Wt * ca.solve(S, Wt))  # 1 x 3N
    return t + ca.sum1(ca.reshape(quad, 3, n_points))



def _numeric_views(intr, X, rotations, centres, sigma, visibility, sharpness):
    """Weights (F, N), view information Lambda (F, N, 3, 3) and E (F, N, 3, 6)."""
    F, N = len(rotations), len(X)
    if isinstance(visibility, str):
        _check_visibility(visibility)
        weights = np.ones((F, N))
        if visibility != "all":
            for j, (R, p) in enumerate(zip(rotations, centres, strict=True)):
                uv, depth = project_points(intr, R, p, X)
                Y = (X - p) @ np.asarray(R).T
                cos = Y[:, 2] / np.linalg.norm(Y, axis=1)
                s = None if visibility == "hard" else sharpness
                weights[j] = visibility_weight(intr, uv.T, depth, cos, s)
    else:
        weights = np.asarray(visibility, dtype=float).reshape(F, N)
    Lam = np.empty((F, N, 3, 3))
    for j, (R, p) in enumerate(zip(rotations, centres, strict=True)):
        J = projection_jacobians(intr, R, p, X)
        Lam[j] = weights[j][:, None, None] * np.einsum("nai,naj->nij", J, J) / sigma**2
    return weights, Lam, _numeric_E(X, centres)


def _numeric_E(X, centres) -> np.ndarray:
    """``E = [[X - p]x, I]`` (F, N, 3, 6) of the points from each pose's centre ``p``."""
    E = np.zeros((len(centres), len(X), 3, 6))
    for j, p in enumerate(centres):
        d = X - np.asarray(p, dtype=float).reshape(3)
        E[j, :, 0, 1], E[j, :, 0, 2], E[j, :, 1, 2] = -d[:, 2], d[:, 1], -d[:, 0]
        E[j, :, 1, 0], E[j, :, 2, 0], E[j, :, 2, 1] = d[:, 2], -d[:, 1], d[:, 0]
        E[j, :, :, 3:] = np.eye(3)
    return E


def _numeric_rig_views(rig, X, rotations, centres, sigma, visibility, sharpness):
    """Weights (F, n_cameras, N) and summed view information Lambda (F, N, 3, 3) of the
    cameras of ``rig`` on the bodies at ``rotations`` (world-to-body), ``centres``."""
    if not isinstance(visibility, str):
        raise ConfigError("marginal_uncertainty with a rig takes visibility 'hard', 'soft' "
                          "or 'all' (the weights come from each camera's pose)")
    poses = rig_poses(rig, rotations, centres)
    weights = np.empty((len(poses), len(rig), len(X)))
    Lam = 0.0
    for k, cam in enumerate(rig):
        w, L, _ = _numeric_views(cam.intrinsics, X, [v[k][0] for v in poses],
                                 [v[k][1] for v in poses], sigma * cam.sigma / rig[0].sigma,
                                 visibility, sharpness)
        weights[:, k], Lam = w, Lam + L
    return weights, Lam


def marginal_uncertainty(intr: Intrinsics, X, prior6, rotations, centres, sigma: float,
                         rotation_sigma: float, position_sigma: float,
                         visibility="hard", sharpness: float = 0.1, rig=()) -> dict:
    """Numeric marginal uncertainty of the points with jointly estimated future poses.

    Parameters
    ----------
    intr : Intrinsics
    X : (N, 3) points [scene units].
    prior6 : (N, 6) SYM3 or (N, 3, 3) prior information L0 [1 / scene unit^2].
    rotations, centres : F world-to-camera rotations (3, 3) and centres (3,) of the future
        cameras (free waypoints and goal).
    sigma : pixel noise [px].
    rotation_sigma, position_sigma : isotropic pose prior standard deviations [rad],
        [scene units]; both > 0.
    visibility : "hard" (default), "soft" (logistic, with ``sharpness`` [1/px]), "all", or
        an (F, N) array of weights.
    rig : the cameras of a rig (``model.rig.RigCamera``; ``()``: the one camera
        ``intr``): ``rotations`` and ``centres`` are then the bodies' (world-to-body), one
        pose prior per body, ``sigma`` the first camera's noise (module notes: "Rigs").

    Returns
    -------
    dict with ``U`` (mean tr Sigma_i), ``U_known`` (known-pose mean tr A_i^-1),
    ``traces`` / ``traces_known`` (N,), ``logdets`` / ``logdets_known`` (N,) [log scene
    unit^6], ``relative_a`` (mean tr Sigma_i / tr L0_i^-1, nan with a singular prior),
    ``d_opt`` (mean log det Sigma_i), ``Sigma`` (N, 3, 3), ``S`` (6F, 6F) and ``weights``
    (F, N; with a rig (F, n_cameras, N)).
    """
    if not (rotation_sigma > 0 and position_sigma > 0):
        raise ConfigError(f"rotation_sigma and position_sigma must be > 0, got "
                          f"{rotation_sigma!r} and {position_sigma!r}")
    X = np.asarray(X, dtype=float).reshape(-1, 3)
    L0 = np.asarray(prior6, dtype=float)
    L0 = L0 if L0.shape[-2:] == (3, 3) else matrix_from_sym3(L0.reshape(-1, 6))
    F, N = len(rotations), len(X)
    if rig:  # the bodies' poses: E at the body, Lambda summed over the cameras
        weights, Lam = _numeric_rig_views(rig, X, rotations, centres, sigma, visibility,
                                          sharpness)
        E = _numeric_E(X, centres)
    else:
        weights, Lam, E = _numeric_views(intr, X, rotations, centres, sigma, visibility,
                                         sharpness)
    A = L0 + Lam.sum(0)
    eig_min = np.linalg.eigvalsh(A)[:, 0]
    if np.any(eig_min <= 1e-12 * np.abs(A).max(axis=(1, 2))):
        bad = np.flatnonzero(eig_min <= 1e-12 * np.abs(A).max(axis=(1, 2)))
        raise SceneError(f"points {bad[:10].tolist()} have singular information "
                         "(not constrained by the prior and the future views)")
    Ainv = np.linalg.inv(A)
    B = -np.einsum("jnab,jnbc->najc", Lam, E).reshape(N, 3, POSE_DOF * F)  # (N, 3, 6F)
    W = Ainv @ B
    C = np.zeros((POSE_DOF * F, POSE_DOF * F))
    prior = np.diag([rotation_sigma**-2] * 3 + [position_sigma**-2] * 3)
    for j in range(F):
        k = slice(POSE_DOF * j, POSE_DOF * (j + 1))
        C[k, k] = prior + np.einsum("nba,nbc,ncd->ad", E[j], Lam[j], E[j])
    S = C - np.einsum("nai,naj->ij", B, W)
    S = 0.5 * (S + S.T)
    chol = np.linalg.cholesky(S)
    # Z_i = W_i L^-T: Sigma_i = A_i^-1 + Z_i Z_i^T
    Z = np.linalg.solve(chol, W.transpose(2, 0, 1).reshape(POSE_DOF * F, 3 * N))
    Z = Z.reshape(POSE_DOF * F, N, 3).transpose(1, 2, 0)
    Sigma = Ainv + Z @ Z.transpose(0, 2, 1)
    traces = np.trace(Sigma, axis1=1, axis2=2)
    traces_known = np.trace(Ainv, axis1=1, axis2=2)
    logdets = np.linalg.slogdet(Sigma)[1]
    logdets_known = -np.linalg.slogdet(A)[1]
    # the relative criterion needs every history prior invertible (Sigma0_i = L0_i^-1)
    if np.all(np.linalg.matrix_rank(L0) == 3):
        relative = float(np.mean(traces / np.trace(np.linalg.inv(L0), axis1=1, axis2=2)))
    else:
        relative = float("nan")
    return {
        "U": float(traces.mean()), "U_known": float(traces_known.mean()),
        "traces": traces, "traces_known": traces_known,
        "logdets": logdets, "logdets_known": logdets_known,
        "relative_a": relative, "d_opt": float(logdets.mean()),
        "Sigma": Sigma, "S": S, "weights": weights,
    }
