"""Marginal point uncertainty with jointly estimated future poses (``model.marginal``)
against a dense inverse of the joint information, gtsam's marginals, finite differences and
the known-pose limit."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest
from marginal_functions import marginal_uncertainty_function, pose_jacobians

import reference as ref
import reference_marginal as refm
from nlpplan.model.camera import Intrinsics, look_at, project
from nlpplan.model.information import sym3_from_matrix, visibility_weight
from nlpplan.model.marginal import (
    coupling_function,
    coupling_gradient_function,
    marginal_uncertainty,
    sym_from_triu,
    symmetric_products,
    triu_indices,
)

UP = np.array([0.0, 0.0, 1.0])
INTR = Intrinsics(520.0, 480.0, 310.0, 250.0, 640.0, 480.0, k1=-0.05, k2=0.01)


def scene(rng, n_points, n_future, intr=INTR):
    """Points in a box, two history cameras giving L0, F future cameras looking at the
    centroid from random positions (some points fall outside some images)."""
    X = rng.uniform([-1.5, 3.0, -0.8], [1.5, 5.0, 0.8], (n_points, 3))
    c = X.mean(0)
    K = intr.matrix()
    L0 = np.zeros((n_points, 3, 3))
    for h in (np.array([3.0, 0.0, 0.2]), np.array([-2.0, 0.0, 0.0])):
        R = ref.look_at(h, c, UP)
        w = refm.weights_hard(K, intr.k1, intr.k2, intr.width, intr.height, R, h, X)
        Jx, _ = refm.jacobians(K, intr.k1, intr.k2, R, h, X)
        L0 += w[:, None, None] * np.einsum("nai,naj->nij", Jx, Jx) / 1.3**2
    L0 += 1e-2 * np.eye(3)  # a weak absolute prior keeps every point's block regular
    centres = [c + np.array([rng.uniform(-3, 3), rng.uniform(-3.0, -1.5), rng.uniform(-1, 1)])
               for _ in range(n_future)]
    rotations = [ref.look_at(p, c, UP) for p in centres]
    return X, L0, rotations, centres, c


def reference_result(intr, X, L0, rotations, centres, weights, sigma, rs, ps):
    K = intr.matrix()
    H = refm.joint_information(K, intr.k1, intr.k2, X, L0, rotations, centres, weights, sigma,
                               rs, ps)
    return refm.point_marginals(H, len(X))


def test_pose_jacobians_against_differences_and_ad():
    rng = np.random.default_rng(11)
    X, _, rotations, centres, _ = scene(rng, 12, 2)
    K = INTR.matrix()
    R, p = rotations[0], centres[0]
    Jx_fd, Jp_fd = refm.jacobians_fd(K, INTR.k1, INTR.k2, R, p, X)
    Jx_hand, Jp_hand = refm.jacobians(K, INTR.k1, INTR.k2, R, p, X)
    np.testing.assert_allclose(Jp_hand, Jp_fd, rtol=1e-6, atol=1e-5)  # the reference itself
    # CasADi AD of the perturbed projection at zero perturbation
    om, dc, Xs = ca.SX.sym("om", 3), ca.SX.sym("dc", 3), ca.SX.sym("X", 3)
    Rp = ca.mtimes(ca.DM(R), ca.SX.eye(3) + ca.skew(om))
    uv, _, _ = project(INTR, Rp, ca.DM(p) + dc, Xs)
    ad = ca.Function("ad", [Xs, om, dc], [ca.jacobian(uv, ca.vertcat(om, dc))])
    for i in range(len(X)):
        Jx, Jp = pose_jacobians(INTR, ca.DM(R), ca.DM(p), ca.DM(X[i]))
        np.testing.assert_allclose(np.asarray(Jp), Jp_fd[i], rtol=1e-6, atol=1e-5)
        np.testing.assert_allclose(np.asarray(Jx), Jx_fd[i], rtol=1e-6, atol=1e-5)
        np.testing.assert_allclose(np.asarray(Jp), np.asarray(ad(X[i], 0, 0)), rtol=1e-12,
                                   atol=1e-9)
        np.testing.assert_allclose(np.asarray(Jp), Jp_hand[i], rtol=1e-10, atol=1e-9)
    # symbolic inputs give symbolic outputs of the same type
    Jx_mx, Jp_mx = pose_jacobians(INTR, ca.MX.sym("R", 3, 3), ca.MX.sym("p", 3),
                                  ca.MX.sym("X", 3))
    assert isinstance(Jp_mx, ca.MX) and Jp_mx.shape == (2, 6) and Jx_mx.shape == (2, 3)


def test_triu_round_trip():
    A = np.random.default_rng(0).standard_normal((7, 7))
    A = A + A.T
    r, c = triu_indices(7)
    np.testing.assert_array_equal(sym_from_triu(A[r, c], 7), A)
    np.testing.assert_array_equal(np.asarray(sym_from_triu(ca.DM(A[r, c]), 7)), A)


@pytest.mark.parametrize("seed, n_points, n_future", [(1, 5, 2), (2, 17, 3), (3, 30, 4)])
def test_marginal_matches_dense_inverse(seed, n_points, n_future):
    rng = np.random.default_rng(seed)
    X, L0, rotations, centres, _ = scene(rng, n_points, n_future)
    sigma, rs, ps = 1.2, 0.02, 0.1
    K = INTR.matrix()
    weights = np.array([refm.weights_hard(K, INTR.k1, INTR.k2, INTR.width, INTR.height, R, p,
                                          X) for R, p in zip(rotations, centres, strict=True)])
    if n_points > 10:
        assert 0 < weights.mean() < 1, "the scene should have points outside some images"
    Sigma_ref = reference_result(INTR, X, L0, rotations, centres, weights, sigma, rs, ps)
    out = marginal_uncertainty(INTR, X, sym3_from_matrix(L0), rotations, centres, sigma, rs,
                               ps, visibility="hard")
    np.testing.assert_array_equal(out["weights"], weights)
    U_ref = np.trace(Sigma_ref, axis1=1, axis2=2).mean()
    assert out["U"] == pytest.approx(U_ref, rel=1e-9)
    np.testing.assert_allclose(out["Sigma"], Sigma_ref, rtol=1e-9,
                               atol=1e-9 * np.abs(Sigma_ref).max())
    known = refm.known_pose_covariances(K, INTR.k1, INTR.k2, X, L0, rotations, centres,
                                        weights, sigma)
    assert out["U_known"] == pytest.approx(np.trace(known, axis1=1, axis2=2).mean(), rel=1e-9)
    np.testing.assert_allclose(out["logdets"], np.linalg.slogdet(Sigma_ref)[1], rtol=1e-9)
    tr0 = np.trace(np.linalg.inv(L0), axis1=1, axis2=2)
    ratio = np.trace(Sigma_ref, axis1=1, axis2=2) / tr0
    assert out["relative_a"] == pytest.approx(ratio.mean(), rel=1e-9)

    # the CasADi graph gives the same numbers, for every criterion
    Pf = np.column_stack(centres)
    Rf = np.column_stack([R.reshape(-1, order="F") for R in rotations])
    args = (X.T, sym3_from_matrix(L0).T, Pf, Rf, sigma, 0.0, rs, ps)
    expect = {"a": U_ref, "relative-a": ratio.mean(),
              "d-opt": np.linalg.slogdet(Sigma_ref)[1].mean()}
    for crit, value in expect.items():
        f = marginal_uncertainty_function(INTR, n_points, n_future, "hard", crit)
        U, S = f(*args)
        assert float(U) == pytest.approx(value, rel=1e-9), crit
    S = np.asarray(S)
    np.testing.assert_allclose(S, out["S"], rtol=1e-9, atol=1e-9 * np.abs(S).max())


def test_explicit_weights_and_all():
    rng = np.random.default_rng(5)
    X, L0, rotations, centres, _ = scene(rng, 10, 2)
    w = rng.uniform(0.2, 1.0, (2, 10))
    out = marginal_uncertainty(INTR, X, L0, rotations, centres, 1.0, 0.05, 0.2, visibility=w)
    Sigma_ref = reference_result(INTR, X, L0, rotations, centres, w, 1.0, 0.05, 0.2)
    np.testing.assert_allclose(out["traces"], np.trace(Sigma_ref, axis1=1, axis2=2),
                               rtol=1e-9)
    out_all = marginal_uncertainty(INTR, X, L0, rotations, centres, 1.0, 0.05, 0.2, "all")
    Sigma_all = reference_result(INTR, X, L0, rotations, centres, np.ones((2, 10)), 1.0, 0.05,
                                 0.2)
    np.testing.assert_allclose(out_all["Sigma"], Sigma_all, rtol=1e-9, atol=1e-12)


def test_matches_gtsam_marginals():
    gtsam = pytest.importorskip("gtsam")
    rng = np.random.default_rng(7)
    N, F = 12, 3
    X, L0, rotations, centres, _ = scene(rng, N, F)
    sigma, rs, ps = 1.5, 0.03, 0.15
    cal = gtsam.Cal3DS2(INTR.fx, INTR.fy, 0.0, INTR.cx, INTR.cy, INTR.k1, INTR.k2, 0.0, 0.0)
    graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
    pixel_noise = gtsam.noiseModel.Isotropic.Sigma(2, sigma)
    # gtsam's tangent of Pose3 is (rotation, translation), on the right in the body frame
    pose_noise = gtsam.noiseModel.Diagonal.Sigmas(np.array([rs] * 3 + [ps] * 3))
    for i in range(N):
        values.insert(gtsam.symbol("l", i), gtsam.Point3(*X[i]))
        graph.add(gtsam.PriorFactorPoint3(gtsam.symbol("l", i), gtsam.Point3(*X[i]),
                                          gtsam.noiseModel.Gaussian.Information(L0[i])))
    out = marginal_uncertainty(INTR, X, L0, rotations, centres, sigma, rs, ps, "hard")
    for j, (R, c) in enumerate(zip(rotations, centres, strict=True)):
        pose = gtsam.Pose3(gtsam.Rot3(R.T), gtsam.Point3(*c))  # camera-to-world
        key = gtsam.symbol("x", j)
        values.insert(key, pose)
        graph.add(gtsam.PriorFactorPose3(key, pose, pose_noise))
        camera = gtsam.PinholeCameraCal3DS2(pose, cal)
        for i in np.flatnonzero(out["weights"][j]):
            uv = camera.project(gtsam.Point3(*X[i]))  # exact measurement: zero residual
            graph.add(gtsam.GenericProjectionFactorCal3DS2(uv, pixel_noise, key,
                                                           gtsam.symbol("l", i), cal))
    marginals = gtsam.Marginals(graph, values)
    for i in range(N):
        cov = marginals.marginalCovariance(gtsam.symbol("l", i))
        np.testing.assert_allclose(out["Sigma"][i], cov, rtol=1e-6, atol=1e-9 * np.abs(cov).max())


def _casadi_U_of_positions(n_points, n_future, interest, crit="a"):
    """U as a CasADi function of the future camera positions, rotations by look-at."""
    f = marginal_uncertainty_function(INTR, n_points, n_future, "soft", crit)
    Pf = ca.MX.sym("Pf", 3, n_future)
    Rf = ca.horzcat(*[ca.vec(look_at(Pf[:, j], ca.DM(interest), ca.DM(UP)))
                      for j in range(n_future)])
    X, L0 = ca.MX.sym("X", 3, n_points), ca.MX.sym("L0", 6, n_points)
    sig, sharp, rs, ps = (ca.MX.sym(n) for n in ("sigma", "sharp", "rs", "ps"))
    U, _ = f(X, L0, Pf, Rf, sig, sharp, rs, ps)
    ins = [Pf, X, L0, sig, sharp, rs, ps]
    return ca.Function("U", ins, [U, ca.gradient(U, Pf)])


@pytest.mark.parametrize("crit", ["a", "d-opt"])
def test_gradient_against_central_differences(crit):
    rng = np.random.default_rng(9)
    N, F = 14, 3
    X, L0, _, centres, c = scene(rng, N, F)
    g_fn = _casadi_U_of_positions(N, F, c, crit)
    P0 = np.column_stack(centres)
    rest = (X.T, sym3_from_matrix(L0).T, 1.0, 0.05, 0.02, 0.1)
    _, grad = g_fn(P0, *rest)
    grad = np.asarray(grad)
    assert np.abs(grad).max() > 0
    h = 1e-5
    fd = np.zeros_like(P0)
    for a in range(3):
        for j in range(F):
            E = np.zeros_like(P0)
            E[a, j] = h
            fd[a, j] = (float(g_fn(P0 + E, *rest)[0]) - float(g_fn(P0 - E, *rest)[0])) / (2 * h)
    np.testing.assert_allclose(grad, fd, rtol=1e-5, atol=1e-7 * np.abs(fd).max())


def test_casadi_soft_matches_numpy_and_mapped_terms():
    rng = np.random.default_rng(4)
    N, F = 9, 2
    X, L0, rotations, centres, _ = scene(rng, N, F)
    Pf = np.column_stack(centres)
    Rf = np.column_stack([R.reshape(-1, order="F") for R in rotations])
    L06 = sym3_from_matrix(L0).T
    sharp = 0.05
    out = marginal_uncertainty(INTR, X, L06.T, rotations, centres, 1.0, 0.02, 0.1, "soft",
                               sharpness=sharp)
    f = marginal_uncertainty_function(INTR, N, F, "soft")
    assert float(f(X.T, L06, Pf, Rf, 1.0, sharp, 0.02, 0.1)[0]) == pytest.approx(out["U"],
                                                                                 rel=1e-9)
    # the building blocks with explicit weights: sum_i rho_i tr(A_i^-1) + V
    rho = rng.uniform(0.1, 2.0, (1, N))
    V, S, t = coupling_function(INTR, N, F, "soft")(X.T, L06, Pf, Rf, 1.0, sharp, 0.02, 0.1,
                                                    rho)
    expect = float(rho.ravel() @ out["traces"])
    assert float(V) + float((rho @ np.asarray(t).T).item()) == pytest.approx(expect, rel=1e-9)
    np.testing.assert_allclose(np.asarray(t).ravel(), out["traces_known"], rtol=1e-12)


def test_coupling_gradient_against_central_differences():
    """The explicit adjoint gradient of V (and of the whole weighted trace) in
    z = [vec(Pf); vec(Rf)] against central differences of V itself."""
    rng = np.random.default_rng(12)
    N, F = 11, 3
    X, L0, rotations, centres, _ = scene(rng, N, F)
    Pf = np.column_stack(centres)
    Rf = np.column_stack([R.reshape(-1, order="F") for R in rotations])
    L06 = sym3_from_matrix(L0).T
    rho = rng.uniform(0.1, 2.0, (1, N))
    rho[0, 4] = 0.0  # a point outside the estimate
    rest = (1.0, 0.05, 0.02, 0.1, rho)
    coupling = coupling_function(INTR, N, F, "soft", 0.5)
    z0 = np.concatenate([Pf.ravel(order="F"), Rf.ravel(order="F")])

    def value(z, trace):
        P, R = z[:3 * F].reshape(3, F, order="F"), z[3 * F:].reshape(9, F, order="F")
        V, _, t = coupling(X.T, L06, P, R, *rest)
        return float(V) + (float((rho @ np.asarray(t).T).item()) if trace else 0.0)

    h = 1e-6
    for trace in (False, True):
        grad = coupling_gradient_function(INTR, N, F, "soft", 0.5, with_trace=trace)
        Vg, dz = grad(X.T, L06, Pf, Rf, *rest)
        assert float(Vg) == pytest.approx(value(z0, trace), rel=1e-12)
        dz = np.asarray(dz).ravel()
        fd = np.array([(value(z0 + h * e, trace) - value(z0 - h * e, trace)) / (2 * h)
                       for e in np.eye(z0.size)])
        np.testing.assert_allclose(dz, fd, rtol=1e-5, atol=1e-6 * np.abs(fd).max())


def test_soft_visibility_uses_the_edge_inset():
    """The graph's smooth weights are information.visibility_weight's with the inset: the
    numpy marginal with those weights given explicitly (dense-inverse-checked elsewhere)."""
    rng = np.random.default_rng(13)
    N, F = 12, 2
    X, L0, rotations, centres, _ = scene(rng, N, F)
    Pf = np.column_stack(centres)
    Rf = np.column_stack([R.reshape(-1, order="F") for R in rotations])
    sharp, inset = 0.05, 0.5
    weights = np.zeros((F, N))
    for j, (R, p) in enumerate(zip(rotations, centres, strict=True)):
        uv, depth = project_points_np(R, p, X)
        Y = (X - p) @ R.T
        weights[j] = visibility_weight(INTR, uv.T, depth, Y[:, 2] / np.linalg.norm(Y, axis=1),
                                       sharp, inset)
    Sigma_ref = reference_result(INTR, X, L0, rotations, centres, weights, 1.0, 0.02, 0.1)
    f = marginal_uncertainty_function(INTR, N, F, "soft", inset=inset)
    U = float(f(X.T, sym3_from_matrix(L0).T, Pf, Rf, 1.0, sharp, 0.02, 0.1)[0])
    assert U == pytest.approx(np.trace(Sigma_ref, axis1=1, axis2=2).mean(), rel=1e-9)
    U0 = float(marginal_uncertainty_function(INTR, N, F, "soft")(
        X.T, sym3_from_matrix(L0).T, Pf, Rf, 1.0, sharp, 0.02, 0.1)[0])
    assert abs(U0 - U) > 1e-6 * U, "the inset should change the smooth weights here"


def project_points_np(R, p, X):
    from nlpplan.model.camera import project_points

    return project_points(INTR, R, p, X)


def test_marginal_never_below_known_pose():
    rng = np.random.default_rng(21)
    for _ in range(6):
        N, F = int(rng.integers(5, 25)), int(rng.integers(1, 5))
        X, L0, rotations, centres, _ = scene(rng, N, F)
        sigma = rng.uniform(0.5, 2)
        out = marginal_uncertainty(INTR, X, L0, rotations, centres, sigma,
                                   10 ** rng.uniform(-3, -1), 10 ** rng.uniform(-2, 0), "hard")
        assert out["U"] >= out["U_known"]
        assert np.all(out["traces"] >= out["traces_known"] * (1 - 1e-12))
        assert np.all(out["logdets"] >= out["logdets_known"] - 1e-9)
        # Sigma_i - A_i^-1 = W_i S^-1 W_i^T is positive semidefinite
        A_inv = refm.known_pose_covariances(INTR.matrix(), INTR.k1, INTR.k2, X, L0, rotations,
                                            centres, out["weights"], sigma)
        gap = np.linalg.eigvalsh(out["Sigma"] - A_inv)
        assert np.all(gap >= -1e-9 * np.abs(A_inv).max())


def test_tends_to_known_pose_as_prior_sigma_vanishes():
    rng = np.random.default_rng(13)
    X, L0, rotations, centres, _ = scene(rng, 20, 3)
    gaps = []
    scales = [1e-1, 1e-2, 1e-3, 1e-4, 1e-5, 1e-6]
    for s in scales:
        out = marginal_uncertainty(INTR, X, L0, rotations, centres, 1.0, 0.05 * s, 0.5 * s,
                                   "hard")
        gaps.append(out["U"] / out["U_known"] - 1)
    gaps = np.array(gaps)
    assert np.all(gaps > 0) and np.all(np.diff(gaps) < 0)
    # ratio - 1 ~ s^2 once the priors dominate: a factor 10 in sigma, 100 in the gap
    np.testing.assert_allclose(gaps[3:] / gaps[2:-1], 1e-2, rtol=0.05)
    assert gaps[-1] < 1e-8


def test_rejects_bad_input():
    from nlpplan.errors import ConfigError, SceneError

    rng = np.random.default_rng(3)
    X, L0, rotations, centres, _ = scene(rng, 6, 2)
    with pytest.raises(ConfigError, match="position_sigma"):
        marginal_uncertainty(INTR, X, L0, rotations, centres, 1.0, 0.1, 0.0)
    L0[2] = 0.0
    far = [c + np.array([0, -1e3, 0]) for c in centres]  # nothing constrains point 2
    with pytest.raises(SceneError, match="singular"):
        marginal_uncertainty(INTR, X, L0, rotations, far, 1.0, 0.1, 0.1,
                             visibility=np.zeros((2, 6)))
    with pytest.raises(ConfigError, match="criterion"):
        marginal_uncertainty_function(INTR, 6, 2, criterion="e-opt")


def test_symmetric_products_mirror_the_upper_blocks():
    """``symmetric_products`` against numpy: a symmetric product (``Bt A^-1 Bt^T`` with
    per-point 3x3 blocks, as M) is reproduced; a non-symmetric one gives the mirror of its
    upper 6x6 blocks with the diagonal blocks symmetrized (only j <= k is computed)."""
    rng = np.random.default_rng(21)
    F, N = 4, 7
    n = 6 * F
    Bt = rng.normal(size=(n, 3 * N))
    blocks = [(lambda a: a @ a.T + np.eye(3))(rng.normal(size=(3, 3))) for _ in range(N)]
    Wt = Bt @ _blockdiag(blocks)  # Wt_i = Bt_i A_i^-1: Bt Wt^T is symmetric
    Other = rng.normal(size=(n, 3 * N))
    L1, L2, R = (ca.MX.sym(k, n, 3 * N) for k in "abr")
    f = ca.Function("sym", [L1, L2, R], symmetric_products([L1, L2], R, F))
    M, P = (np.asarray(v) for v in f(Bt, Other, Wt))
    np.testing.assert_allclose(M, Bt @ Wt.T, rtol=0, atol=1e-12 * np.abs(M).max())
    full = Other @ Wt.T
    expect = np.zeros_like(full)
    for j in range(F):
        for k in range(j, F):
            b = full[6 * j:6 * j + 6, 6 * k:6 * k + 6]
            if j == k:
                expect[6 * j:6 * j + 6, 6 * j:6 * j + 6] = 0.5 * (b + b.T)
            else:
                expect[6 * j:6 * j + 6, 6 * k:6 * k + 6] = b
                expect[6 * k:6 * k + 6, 6 * j:6 * j + 6] = b.T
    np.testing.assert_allclose(P, expect, rtol=0, atol=1e-12 * np.abs(full).max())


def _blockdiag(blocks):
    n = 3 * len(blocks)
    out = np.zeros((n, n))
    for i, b in enumerate(blocks):
        out[3 * i:3 * i + 3, 3 * i:3 * i + 3] = b
    return out
