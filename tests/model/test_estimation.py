"""Tests of triangulation and structure-only bundle adjustment against independent numpy."""

from __future__ import annotations

import numpy as np
import pytest

from nlpplan.estimation import bundle_adjust, simulate_image, triangulate
from nlpplan.model import camera

UP = np.array([0.0, 0.0, 1.0])
PINHOLE = camera.Intrinsics(500, 500, 320, 240, 640, 480)
DISTORTED = camera.Intrinsics(500, 500, 320, 240, 640, 480, k1=-0.05, k2=0.01)
# the other models (their pixels are checked against pycolmap in test_camera_models.py)
OPENCV = camera.Intrinsics.of("opencv", 500, 510, 320, 240, 640, 480, (-0.1, 0.02, 2e-3, -1e-3))
FISHEYE = camera.Intrinsics.of("opencv_fisheye", 300, 300, 320, 240, 640, 480,
                               (0.05, -0.01, 2e-3, -3e-4))


def pinhole_project(intr: camera.Intrinsics, R, p, X) -> np.ndarray:
    """Independent distortion-free pinhole projection (N, 2) [px], plain numpy."""
    Y = (np.asarray(X, dtype=float) - p) @ np.asarray(R).T
    return np.stack(
        [intr.fx * Y[:, 0] / Y[:, 2] + intr.cx, intr.fy * Y[:, 1] / Y[:, 2] + intr.cy], axis=1
    )


def fd_jacobians(intr, R, p, X, h=1e-6) -> np.ndarray:
    """Central-difference d uv / d X of ``pinhole_project``, (N, 2, 3)."""
    J = np.empty((X.shape[0], 2, 3))
    for k in range(3):
        e = np.zeros(3)
        e[k] = h
        J[:, :, k] = (pinhole_project(intr, R, p, X + e) - pinhole_project(intr, R, p, X - e)) / (
            2 * h
        )
    return J


def reprojection_costs(intr, Rs, ps, obs, masks, X) -> np.ndarray:
    """Per-point sum of squared pixel residuals [px^2] over the observing views."""
    c = np.zeros(X.shape[0])
    for R, p, o, m in zip(Rs, ps, obs, masks, strict=True):
        r = pinhole_project(intr, R, p, X) - o
        c += np.where(m, np.sum(np.where(m[:, None], r, 0.0) ** 2, axis=1), 0.0)
    return c


def look_at_cameras(rng, n_views, target=(0.0, 0.0, 0.0), dist=(5.0, 7.0), radii=None):
    """Cameras spread over +-60 deg of azimuth around ``target``, looking at it, at random
    distances in ``dist`` or at the given ``radii``."""
    target = np.asarray(target, dtype=float)
    az = np.linspace(-1.0, 1.0, n_views) + rng.uniform(-0.1, 0.1, n_views)
    el = rng.uniform(-0.3, 0.5, n_views)
    r = rng.uniform(*dist, n_views) if radii is None else np.asarray(radii, dtype=float)
    ps = [
        target + ri * np.array([np.cos(a) * np.cos(e), np.sin(a) * np.cos(e), np.sin(e)])
        for a, e, ri in zip(az, el, r, strict=True)
    ]
    Rs = [camera.rotation_numeric(p, target, UP) for p in ps]
    return Rs, ps


def images(intr, Rs, ps, X, sigma, rng):
    obs, masks = zip(
        *(simulate_image(intr, R, p, X, sigma, rng) for R, p in zip(Rs, ps, strict=True)),
        strict=True,
    )
    return list(obs), list(masks)


@pytest.mark.parametrize("intr", [PINHOLE, DISTORTED, OPENCV, FISHEYE],
                         ids=["pinhole", "distorted", "opencv", "fisheye"])
@pytest.mark.parametrize("n_views", [2, 3, 4])
def test_noise_free_recovery(intr, n_views):
    rng = np.random.default_rng(10 + n_views)
    X = rng.uniform(-1.0, 1.0, (200, 3))
    Rs, ps = look_at_cameras(rng, n_views)
    obs, masks = images(intr, Rs, ps, X, 0.0, rng)
    assert all(m.all() for m in masks)  # the geometry is meant to see everything
    if n_views > 2:
        # Some points unseen by one view: NaN observations there must be ignored.
        masks[0] = masks[0].copy()
        masks[0][:50] = False
        obs[0] = obs[0].copy()
        obs[0][:50] = np.nan
    Xh = triangulate(intr, Rs, ps, obs, masks)
    assert np.max(np.abs(Xh - X)) < 1e-8


@pytest.mark.parametrize("n_views", [2, 3])
def test_covariance_matches_inverse_fisher(n_views):
    sigma = 1.0
    n_pts, n_seeds = 5, 500
    rng = np.random.default_rng(123 + n_views)
    X_true = rng.uniform(-0.8, 0.8, (n_pts, 3))
    # Unequal distances: the midpoint initialization alone (which weights rays by distance,
    # not by pixels) is then measurably less efficient than the bound.
    Rs, ps = look_at_cameras(rng, n_views, radii=np.linspace(3.0, 9.0, n_views))
    # Stack independent noise realizations as independent points: one vectorized call.
    X_rep = np.tile(X_true, (n_seeds, 1))
    obs, masks = images(PINHOLE, Rs, ps, X_rep, sigma, rng)
    assert all(m.all() for m in masks)
    e = (triangulate(PINHOLE, Rs, ps, obs, masks) - X_rep).reshape(n_seeds, n_pts, 3)

    info = np.zeros((n_pts, 3, 3))
    for R, p in zip(Rs, ps, strict=True):
        J = fd_jacobians(PINHOLE, R, p, X_true)
        info += np.einsum("nki,nkj->nij", J, J) / sigma**2
    cov_pred = np.linalg.inv(info)
    cov_emp = np.einsum("sni,snj->nij", e, e) / n_seeds

    tr_pred = np.trace(cov_pred, axis1=1, axis2=2)
    tr_emp = np.trace(cov_emp, axis1=1, axis2=2)
    # Std of a variance estimate from 500 samples is ~6%: 20% per point, 10% pooled.
    assert np.all(np.abs(tr_emp / tr_pred - 1) < 0.20), tr_emp / tr_pred
    assert abs(tr_emp.sum() / tr_pred.sum() - 1) < 0.10
    # e^T I e is chi-square with 3 dof: mean 3, std of the mean sqrt(6 / 2500) ~ 0.05.
    chi2 = np.einsum("sni,nij,snj->sn", e, info, e)
    assert abs(chi2.mean() - 3.0) < 0.25, chi2.mean()
    # Whitened errors have identity covariance in every direction, not just in trace.
    Lc = np.linalg.cholesky(info)  # info = L L^T, so L^T e has covariance I
    w = np.einsum("nij,sni->snj", Lc, e).reshape(-1, 3)
    eig = np.linalg.eigvalsh(w.T @ w / w.shape[0])
    assert np.all(np.abs(eig - 1) < 0.15), eig
    # Bias is second order in sigma: small against the spread.
    se = np.sqrt(np.einsum("nii->ni", cov_pred) / n_seeds)
    assert np.all(np.abs(e.mean(axis=0)) < 5 * se)


def test_simulate_image_mask_hand_made():
    # Camera at the origin looking along +x: image right is -y, image down is -z.
    R = camera.rotation_numeric(np.zeros(3), np.array([1.0, 0, 0]), UP)
    np.testing.assert_allclose(R, [[0, -1, 0], [0, 0, -1], [1, 0, 0]], atol=1e-15)
    X = np.array(
        [
            [5.0, 1.0, 0.5],  # inside: u = 320 - 100, v = 240 - 50
            [-5.0, 0.0, 0.0],  # behind the camera (its pixel would be the centre)
            [5.0, -10.0, 0.0],  # right of the image: u = 1320
            [5.0, 0.0, -3.0],  # below the image: v = 540
            [5.0, 3.1, 2.3],  # near the top-left corner, still inside: (10, 10)
            [5.0, 3.3, 0.0],  # just left of the image: u = -10
        ]
    )
    obs, mask = simulate_image(PINHOLE, R, np.zeros(3), X, 0.0, np.random.default_rng(0))
    np.testing.assert_array_equal(mask, [True, False, False, False, True, False])
    np.testing.assert_allclose(obs[0], [220.0, 190.0], atol=1e-12)
    np.testing.assert_allclose(obs[4], [10.0, 10.0], atol=1e-12)
    assert np.all(np.isnan(obs[~mask]))

    # Noise is iid with the requested std and does not change the mask (noise-free test).
    Xs = np.tile(X[:1], (4000, 1))
    obs, mask = simulate_image(PINHOLE, R, np.zeros(3), Xs, 2.0, np.random.default_rng(1))
    assert mask.all()
    r = obs - [220.0, 190.0]
    assert abs(r.std() - 2.0) < 0.1 and abs(np.corrcoef(r.T)[0, 1]) < 0.05


def test_fewer_than_two_views_raise():
    rng = np.random.default_rng(3)
    X = rng.uniform(-1, 1, (12, 3))
    Rs, ps = look_at_cameras(rng, 3)
    obs, masks = images(PINHOLE, Rs, ps, X, 0.5, rng)
    for j in range(3):
        masks[j] = masks[j].copy()
    masks[0][4] = masks[1][4] = False  # point 4: one view
    masks[0][7] = masks[1][7] = masks[2][7] = False  # point 7: none
    with pytest.raises(ValueError, match=r"2 point\(s\).*fewer than 2 views.*indices 4, 7"):
        triangulate(PINHOLE, Rs, ps, obs, masks)
    with pytest.raises(ValueError, match="fewer than 2 views"):
        bundle_adjust(PINHOLE, Rs, ps, obs, masks, X)
    # Opt-in: keep them where they are and say so.
    X0 = X + 0.05
    Xb, info = bundle_adjust(PINHOLE, Rs, ps, obs, masks, X0, underdetermined="keep")
    np.testing.assert_array_equal(info["held"], [4, 7])
    np.testing.assert_array_equal(Xb[[4, 7]], X0[[4, 7]])
    assert np.all(np.abs(np.delete(Xb - X, [4, 7], axis=0)) < 0.05)


@pytest.mark.parametrize("perturbation", [0.3, 2.0])
def test_bundle_adjust_monotone_and_optimal(perturbation):
    rng = np.random.default_rng(7)
    X = rng.uniform(-1.0, 1.0, (300, 3))
    Rs, ps = look_at_cameras(rng, 4)
    obs, masks = images(PINHOLE, Rs, ps, X, 1.0, rng)
    X0 = X + perturbation * rng.standard_normal(X.shape)
    # The package guards the depth (camera.positive_depth) where the plain pinhole flips sign:
    # the two costs agree only in front of every camera, so compare there.
    front = np.all([(X0 - p) @ R[2] > 0.1 for R, p in zip(Rs, ps, strict=True)], axis=0)
    X, X0 = X[front], X0[front]
    obs, masks = [o[front] for o in obs], [m[front] for m in masks]

    prev = reprojection_costs(PINHOLE, Rs, ps, obs, masks, X0)
    start = prev
    for k in range(1, 12):
        Xk, info = bundle_adjust(PINHOLE, Rs, ps, obs, masks, X0, max_iter=k)
        cost = reprojection_costs(PINHOLE, Rs, ps, obs, masks, Xk)
        assert np.all(cost <= prev * (1 + 1e-12) + 1e-18), k
        prev = cost
    assert np.all(prev < start)
    if perturbation > 1:
        return  # far starts: only monotonicity is promised

    Xb, info = bundle_adjust(PINHOLE, Rs, ps, obs, masks, X0)
    cost = reprojection_costs(PINHOLE, Rs, ps, obs, masks, Xb)
    assert info["converged"] and info["iterations"] < 10
    n_obs = sum(int(m.sum()) for m in masks)
    assert info["rms_px"] == pytest.approx(np.sqrt(cost.sum() / n_obs), rel=1e-9)
    assert info["initial_rms_px"] == pytest.approx(np.sqrt(start.sum() / n_obs), rel=1e-9)
    # The estimate is a least-squares minimizer: cheaper than the truth, zero gradient.
    assert np.all(cost <= reprojection_costs(PINHOLE, Rs, ps, obs, masks, X) + 1e-9)

    def grad(Xe, h=1e-6):
        G = np.empty_like(Xe)
        for i in range(3):
            e = np.zeros(3)
            e[i] = h
            G[:, i] = (
                reprojection_costs(PINHOLE, Rs, ps, obs, masks, Xe + e)
                - reprojection_costs(PINHOLE, Rs, ps, obs, masks, Xe - e)
            ) / (2 * h)
        return np.linalg.norm(G, axis=1)

    assert np.all(grad(Xb) < 1e-4 * grad(X))
