"""The learned visibility model: probabilities against an independent numpy reference,
numpy vs CasADi evaluation, derivatives vs central differences in every orientation mode,
expected information vs a finite-difference Jacobian reference, and the fit (leave-one-out
features by brute force, the maximum-likelihood weights by scipy)."""

import casadi as ca
import numpy as np
import pytest
from scipy.optimize import minimize

from nlpplan.errors import SceneError
from nlpplan.model.camera import ORIENTATION_DOF, ORIENTATIONS, Intrinsics, oriented_rotation
from nlpplan.model.visibility_model import (
    check_params,
    detection_probability,
    expected_information,
    hard_probabilities,
    point_probabilities,
    symbolic_probability_function,
)
from nlpplan.scenes.visibility_evidence import (
    collect_evidence,
    fit_visibility,
    logistic_fit,
    pair_features,
)

INTR = Intrinsics(500.0, 500.0, 320.0, 240.0, 640.0, 480.0)
UP = np.array([0.0, 0.0, 1.0])


def random_params(rng, n):
    d = rng.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    return np.column_stack([d, rng.normal(1, 1, n), rng.uniform(0.5, 4, n),
                            rng.normal(1.5, 0.3, n), rng.uniform(0, 3, n)])


def reference_probability(X, c, R, prm, g, h):
    """The model's formula written out independently (angles, distances by numpy)."""
    out = []
    for x, q in zip(X, prm, strict=True):
        ray = c - x
        dist = np.linalg.norm(ray)
        cos_n = ray @ q[:3] / dist
        cos_axis = R[2] @ (x - c) / dist
        dl = np.log(dist) - q[5]
        z = q[3] - q[4] * (1 - cos_n) - q[6] * dl**2 + g * dl - h * (1 - cos_axis)
        out.append(1 / (1 + np.exp(-z)))
    return np.array(out)


def rotation(rng):
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    return q * np.sign(np.linalg.det(q))


def test_probability_numpy_casadi_and_reference_agree():
    rng = np.random.default_rng(0)
    X = rng.normal(size=(40, 3))
    prm = random_params(rng, 40)
    c, R = np.array([3.0, 1.0, 2.0]), rotation(rng)
    p_np = point_probabilities(X, c, R, prm, 0.7, 1.3)
    f = symbolic_probability_function()
    p_ca = np.array([float(f(X[i], c, R, prm[i], 0.7, 1.3)) for i in range(40)])
    ref = reference_probability(X, c, R, prm, 0.7, 1.3)
    np.testing.assert_allclose(p_np, ref, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(p_ca, ref, rtol=1e-12, atol=1e-14)
    assert np.all((p_np > 0) & (p_np < 1))


@pytest.mark.parametrize("mode", ORIENTATIONS)
def test_derivatives_match_central_differences(mode):
    """d p / d (camera position, orientation variables) by CasADi vs central differences of
    the numpy reference, in each orientation mode."""
    rng = np.random.default_rng(1)
    X, prm = rng.normal(size=(5, 3)) * 0.5, random_params(rng, 5)
    interest = np.zeros(3)
    pos = ca.SX.sym("pos", 3)
    th = ca.SX.sym("th", ORIENTATION_DOF[mode])
    R = oriented_rotation(mode, pos, interest, th, UP, pitch=-0.2)
    f = symbolic_probability_function()
    x = ca.vertcat(pos, th)
    for i in range(5):
        p = f(X[i], pos, R, prm[i], 0.4, 0.9)
        jac = ca.Function("j", [x], [ca.jacobian(p, x)])
        rot = ca.Function("r", [x], [R])
        x0 = np.concatenate([[4.0, -1.0, 1.5], rng.normal(0, 0.2, ORIENTATION_DOF[mode])])

        def ref(xv, i=i, rot=rot):
            return reference_probability(X[i:i + 1], xv[:3], np.asarray(rot(xv)),
                                         prm[i:i + 1], 0.4, 0.9)[0]

        h = 1e-6
        num = [(ref(x0 + h * e) - ref(x0 - h * e)) / (2 * h) for e in np.eye(x0.size)]
        np.testing.assert_allclose(np.asarray(jac(x0)).ravel(), num, rtol=1e-6, atol=1e-9)


def test_hard_probability_is_zero_outside_the_image():
    rng = np.random.default_rng(2)
    c = np.zeros(3)
    R = np.eye(3)
    X = np.array([[0.0, 0.0, 5.0], [0.0, 0.0, -5.0], [100.0, 0.0, 5.0]])
    prm = random_params(rng, 3)
    p = hard_probabilities(INTR, X, c, R, prm, 0.0, 0.0)
    assert p[0] > 0 and p[1] == 0 and p[2] == 0


def test_expected_information_matches_numpy_reference():
    rng = np.random.default_rng(3)
    X = rng.normal(size=(30, 3)) * 0.5 + [0, 0, 6]
    prm = random_params(rng, 30)
    a = 0.1
    rots = [np.eye(3), np.array([[np.cos(a), 0, -np.sin(a)], [0, 1, 0],
                                 [np.sin(a), 0, np.cos(a)]])]
    cents = [np.zeros(3), np.array([0.5, 0.2, -0.3])]
    sigma = 0.7
    got = expected_information(INTR, X, rots, cents, sigma, prm, 0.3, 0.5)
    ref = np.zeros((30, 3, 3))
    for R, c in zip(rots, cents, strict=True):
        def uv(x, R=R, c=c):
            y = R @ (x - c)
            return np.array([INTR.fx * y[0] / y[2] + INTR.cx, INTR.fy * y[1] / y[2] + INTR.cy])

        p = reference_probability(X, c, R, prm, 0.3, 0.5)
        for i, x in enumerate(X):
            u = uv(x)
            inside = (R @ (x - c))[2] > 0 and 0 <= u[0] <= 640 and 0 <= u[1] <= 480
            J = np.column_stack([(uv(x + 1e-6 * e) - uv(x - 1e-6 * e)) / 2e-6
                                 for e in np.eye(3)])
            ref[i] += inside * p[i] * J.T @ J / sigma**2
    ref6 = np.stack([ref[:, a, b] for a, b in ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2),
                                                  (2, 2))], axis=1)
    np.testing.assert_allclose(got, ref6, rtol=1e-6, atol=1e-9 * np.abs(ref6).max())


def test_check_params_rejects_bad_rows():
    rng = np.random.default_rng(4)
    prm = random_params(rng, 3)
    check_params(prm, 3)
    prm[1, 0] += 0.5
    with pytest.raises(SceneError, match="point 1"):
        check_params(prm)
    with pytest.raises(SceneError, match="rows"):
        check_params(random_params(rng, 3), 4)


# ------------------------------------------------------------------------------ the fit


def ring_map(rng, n_img=10, n_pts=60):
    """Cameras on a circle around a cloud, looking at its centre, random observations."""
    ang = np.linspace(0, 2 * np.pi, n_img, endpoint=False)
    centres = np.column_stack([6 * np.cos(ang), 6 * np.sin(ang), np.zeros(n_img)])
    rots = []
    for c in centres:
        z = -c / np.linalg.norm(c)
        x = np.cross(z, UP)
        x /= np.linalg.norm(x)
        rots.append(np.vstack([x, np.cross(z, x), z]))
    X = rng.normal(size=(n_pts, 3)) * 0.8
    return X, centres, np.array(rots), [INTR] * n_img


def test_leave_one_out_features_equal_brute_force():
    rng = np.random.default_rng(5)
    X, C, Rs, intr = ring_map(rng)
    img = rng.integers(0, 10, 400)
    pt = rng.integers(0, 60, 400)
    ev, (image, point, observed) = collect_evidence(X, C, Rs, intr, img, pt)
    F, keep = pair_features(ev, X, C, Rs, image, point, observed, min_track=1)
    for k in rng.choice(np.flatnonzero(keep), 25, replace=False):
        j, i = image[k], point[k]
        others = np.flatnonzero(np.arange(10) != j)
        sel = img != j
        pos = np.full(10, -1)
        pos[others] = np.arange(9)
        ev2, _ = collect_evidence(X, C[others], Rs[others], intr[:9], pos[img[sel]], pt[sel])
        ray = C[j] - X[i]
        d, logd = ray / np.linalg.norm(ray), np.log(np.linalg.norm(ray))
        n, m = ev2.n_observed[i], ev2.n_missed[i]
        normal = ev2.ray_sum[i] / np.linalg.norm(ev2.ray_sum[i])
        spread = 1 - np.linalg.norm(ev2.ray_sum[i]) / n
        mean_log = ev2.log_sum[i] / n
        var = max(ev2.log_sq_sum[i] / n - mean_log**2, 0)
        dl = logd - mean_log
        angle = 1 - d @ normal
        expect = [1, np.log((n + 0.5) / (m + 0.5)), np.log(n / 9), angle,
                  angle / (spread + 1 - np.cos(np.radians(10))), dl, dl**2,
                  dl**2 / (var + np.log(1.25) ** 2), 1 + Rs[j, 2] @ d]
        np.testing.assert_allclose(F[np.flatnonzero(keep) == k][0], expect, rtol=1e-9,
                                   atol=1e-12)


def test_logistic_fit_is_the_penalized_maximum_likelihood():
    rng = np.random.default_rng(6)
    F = np.column_stack([np.ones(500), rng.normal(size=(500, 3)) * [1, 3, 0.2] + [0, 2, 1]])
    w_true = np.array([-0.5, 1.0, -0.4, 2.0])
    y = (rng.uniform(size=500) < 1 / (1 + np.exp(-F @ w_true))).astype(float)
    w, _ = logistic_fit(F, y, ridge=1e-3)
    mu, sd = F[:, 1:].mean(0), F[:, 1:].std(0)

    def nll(v):
        # v are standardized weights; the same objective written independently
        z = v[0] + ((F[:, 1:] - mu) / sd) @ v[1:]
        return np.sum(np.logaddexp(0, z) - y * z) + 0.5 * 1e-3 * 500 * np.sum(v[1:] ** 2)

    v = minimize(nll, np.zeros(4), method="BFGS", options={"gtol": 1e-10}).x
    w_ref = np.concatenate([[v[0] - mu @ (v[1:] / sd)], v[1:] / sd])
    np.testing.assert_allclose(w, w_ref, rtol=1e-5, atol=1e-6)


def test_logistic_fit_from_a_start_reaches_the_same_optimum():
    """A start (a growing map's last fit, in F's units) changes the iterations only: the
    optimum is the BFGS reference's of the full objective, from any start."""
    rng = np.random.default_rng(8)
    F = np.column_stack([np.ones(800), rng.normal(size=(800, 3)) * [1, 3, 0.2] + [0, 2, 1]])
    y = (rng.uniform(size=800) < 1 / (1 + np.exp(-F @ [-0.5, 1.0, -0.4, 2.0]))).astype(float)
    cold, ll = logistic_fit(F, y, ridge=1e-3)
    near, _ = logistic_fit(F[:600], y[:600], ridge=1e-3)  # the fit of a smaller map
    for start in (near, np.array([3.0, -2.0, 1.0, 5.0]), np.full(4, np.nan)):
        w, ll2 = logistic_fit(F, y, ridge=1e-3, start=start)
        np.testing.assert_allclose(w, cold, rtol=1e-9, atol=1e-10)
        assert ll2 == pytest.approx(ll, rel=1e-12)
    # fewer Newton iterations from the near start than from zero
    assert _newton_iterations(F, y, near) < _newton_iterations(F, y, None)


def _newton_iterations(F, y, start) -> int:
    iterations = 0
    for n in range(1, 51):
        w, _ = logistic_fit(F, y, ridge=1e-3, max_iter=n, start=start)
        iterations = n
        if np.allclose(w, logistic_fit(F, y, ridge=1e-3)[0], rtol=1e-12, atol=1e-13):
            break
    return iterations


def test_fit_recovers_a_far_side():
    """Observations drawn from 'seen from the front half only': the fitted model gives a
    camera in front of a point a high probability and one behind it a low one."""
    rng = np.random.default_rng(7)
    X, C, Rs, intr = ring_map(rng, n_img=16, n_pts=200)
    normals = rng.normal(size=(200, 3))
    normals[:, 2] = 0
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    img, pt = [], []
    for j, c in enumerate(C):
        d = (c - X) / np.linalg.norm(c - X, axis=1, keepdims=True)
        seen = (np.einsum("ij,ij->i", d, normals) > 0.3) & (rng.uniform(size=200) < 0.9)
        img += [j] * int(seen.sum())
        pt += list(np.flatnonzero(seen))
    fit = fit_visibility(X, C, Rs, intr, np.array(img), np.array(pt))
    # one camera per point (columns of c), the optical axis ignored (axis_coef 0)
    front = detection_probability(X.T, (X + 5 * normals).T, Rs[0], fit.params.T,
                                  fit.far_coef, 0.0)
    back = detection_probability(X.T, (X - 5 * normals).T, Rs[0], fit.params.T,
                                 fit.far_coef, 0.0)
    assert np.median(front) > 0.7 and np.median(back) < 0.1
    assert fit.n_positive > 0 and fit.n_pairs > fit.n_positive
