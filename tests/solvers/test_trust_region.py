"""The trust-region Newton solver: its subproblem against the global optimality conditions
and a dense sampling of the ball, its minima against IPOPT's (look-at with the bound
inactive and active, the oriented modes with the pitch box)."""

from __future__ import annotations

import numpy as np
import pytest
from test_solvers import INTR, K, cloud, solver_config, sums, tight

from nlpplan.app.config import SOLVER_NAMES
from nlpplan.model import constraints as cons
from nlpplan.problem import ProblemShape, ViewPathProblem
from nlpplan.solvers import SOLVERS, SolveStatus, make_solver
from nlpplan.solvers.trust_region import TrustRegionSolver, null_space, subproblem


def model(g, H, d):
    return float(g @ d + 0.5 * d @ H @ d)


def optimality(g, H, d, radius):
    """Moré-Sorensen: ``d`` minimizes the model over the ball iff ``(H + lam I) d = -g``
    for some ``lam >= 0`` with ``H + lam I`` positive semi-definite and ``lam`` zero unless
    ``|d| = radius``. Returns ``lam`` (least squares from the first condition)."""
    lam = float(-(g + H @ d) @ d / (d @ d))
    assert np.linalg.norm(H @ d + lam * d + g) <= 1e-8 * max(np.linalg.norm(g), 1.0)
    assert lam >= -1e-10
    assert np.linalg.eigvalsh(H + lam * np.eye(g.size))[0] >= -1e-8 * np.abs(H).max()
    assert np.linalg.norm(d) <= radius * (1 + 1e-9)
    if lam > 1e-9:
        assert np.linalg.norm(d) == pytest.approx(radius, rel=1e-8)
    return lam


def sampled_minimum(g, H, radius, rng, n=20000):
    """The least model value over ``n`` random points of the ball and its sphere."""
    u = rng.normal(size=(n, g.size))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    pts = np.vstack([u * radius, u * radius * rng.uniform(0, 1, (n, 1)) ** (1 / g.size)])
    vals = pts @ g + 0.5 * np.einsum("ij,jk,ik->i", pts, H, pts)
    return float(vals.min())


@pytest.mark.parametrize("kind", ["convex-inside", "convex-boundary", "indefinite", "hard",
                                  "saddle"])
def test_subproblem_is_the_global_minimum_of_the_model(kind):
    rng = np.random.default_rng(3)
    n = 5
    Q = np.linalg.qr(rng.normal(size=(n, n)))[0]
    lam = {"convex-inside": [1, 2, 3, 4, 5], "convex-boundary": [1, 2, 3, 4, 5],
           "indefinite": [-2, -0.5, 1, 3, 4], "hard": [-2, -0.5, 1, 3, 4],
           "saddle": [-1, 1, 2, 3, 4]}[kind]
    H = Q @ np.diag(lam) @ Q.T
    g = Q @ rng.normal(size=n)
    radius = 10.0 if kind == "convex-inside" else 0.5
    if kind == "hard":
        g = Q @ np.array([0.0, 0.1, 0.2, -0.1, 0.3])  # orthogonal to the lowest eigenvector
        radius = 2.0
    if kind == "saddle":
        g = np.zeros(n)  # a stationary point with negative curvature: leave it
    d = subproblem(g, H, radius)
    lam_d = optimality(g, H, d, radius)
    if kind == "convex-inside":
        assert lam_d == pytest.approx(0.0, abs=1e-9)
        np.testing.assert_allclose(d, np.linalg.solve(H, -g), rtol=1e-10)
    if kind in ("hard", "saddle"):
        assert np.linalg.norm(d) == pytest.approx(radius, rel=1e-9)
        assert model(g, H, d) < 0.0
    assert model(g, H, d) <= sampled_minimum(g, H, radius, rng) + 1e-12


def test_null_space_is_orthonormal_and_annihilated():
    rng = np.random.default_rng(0)
    A = rng.normal(size=(2, 6))
    Z = null_space(A, 6)
    assert Z.shape == (6, 4)
    np.testing.assert_allclose(A @ Z, 0.0, atol=1e-12)
    np.testing.assert_allclose(Z.T @ Z, np.eye(4), atol=1e-12)
    assert null_space(np.zeros((0, 6)), 6) is None


def test_registered_with_the_other_solvers():
    assert SOLVERS["trust-region"] is TrustRegionSolver
    assert "trust-region" in SOLVER_NAMES  # the config's choices
    pr = ViewPathProblem(ProblemShape(40, K, INTR, edge_inset=0.0))
    unset = solver_config(name="trust-region", hessian=None)
    assert make_solver("trust-region", pr, unset).hessian == "exact"
    with pytest.raises(ValueError, match=r"SolverOptions.hessian.*trust-region"):
        make_solver("trust-region", pr, solver_config(name="trust-region"))  # gauss-newton
    with pytest.raises(ValueError, match=r"SolverOptions.options.radius must be a number > 0"):
        make_solver("trust-region", pr, solver_config(name="trust-region", hessian=None,
                                                      options={"radius": 0}))
    data = cloud()
    r = make_solver("trust-region", pr, solver_config(name="trust-region", hessian=None,
                                                      max_iter=2)).solve(data)
    assert r.status == SolveStatus.MAX_ITER and r.iterations == 2
    assert r.cost <= r.history[0]


@pytest.mark.parametrize("case", ["inactive", "active"])
def test_look_at_minimum_is_ipopts(case):
    pr = ViewPathProblem(ProblemShape(40, K, INTR, edge_inset=0.0))
    data = cloud()
    L = tight(pr, data) if case == "inactive" else 10.2  # 10.2: the bound is active
    w0 = pr.straight_waypoints(data.start, data.goal)
    ip = make_solver("ipopt", pr, solver_config(hessian="exact")).solve(data, w0, L)
    tr = make_solver("trust-region", pr, solver_config(name="trust-region", hessian=None))
    res = tr.solve(data, w0, L)
    assert ip.status.converged and res.status.converged, (res.status, res.message)
    assert res.cost == pytest.approx(ip.cost, rel=1e-6)
    assert np.max(np.abs(res.w - ip.w)) < 1e-3
    assert np.all(sums(data, res.w) <= L * (1 + 1e-9))
    assert "radius" in res.extra
    # a warm start from the optimum stops at once
    again = tr.solve(data, None, L, res)
    assert again.iterations <= 2 and again.cost == pytest.approx(res.cost, rel=1e-9)


@pytest.mark.slow
@pytest.mark.parametrize("mode", ["yaw", "yaw-pitch", "free"])
def test_oriented_minimum_is_ipopts(mode):
    """The oriented modes have many local minima (from the straight path IPOPT and the trust
    region end in different ones), so each solver is checked in the other's basin: from
    IPOPT's minimum perturbed (a small first radius) the trust region returns to it when it
    is strict (else it may only descend further), and
    IPOPT started at the trust region's minimum from the straight path stays there; that
    minimum is a second-order point (the exact Hessian positive semi-definite)."""
    shape = ProblemShape(40, K, INTR, orientation=mode, pitch_limits=(-0.3, 0.3),
                         goal_orientation="free", edge_inset=0.0)
    pr = ViewPathProblem(shape)
    data = cloud()
    p = pr.pack(data)
    x0 = pr.initial_variables(pr.straight_waypoints(data.start, data.goal), data)
    _, U0, D0, _ = (float(v) for v in pr.cost(x0, p))
    L = cons.tight_bound(K + 2, data.q, data.alpha, data.offset, U0, D0)
    ipopt = make_solver("ipopt", pr, solver_config(hessian="exact", max_iter=500))
    ip = ipopt.solve(data, None, L)
    assert ip.status.converged, ip.message
    lo, hi = pr.variable_bounds()
    small = make_solver("trust-region", pr, solver_config(
        name="trust-region", hessian=None, max_iter=500, options={"radius": 1e-2}))
    rng = np.random.default_rng(5)
    res = small.solve(data, np.clip(ip.w + rng.normal(0, 0.01, ip.w.size), lo, hi), L)
    assert res.status.converged, res.message
    assert res.cost <= ip.cost * (1 + 1e-7)
    Hip = np.asarray(pr.hessian(ip.w, p))
    if np.linalg.eigvalsh(0.5 * (Hip + Hip.T))[0] > 1e-8 * np.abs(Hip).max():
        # a strict minimum (yaw here; IPOPT's yaw-pitch and free points have a flat
        # direction, a zero eigenvalue, from which a descent can lead away)
        assert res.cost == pytest.approx(ip.cost, rel=1e-7)
        assert np.max(np.abs(res.w - ip.w)) < 1e-3
    tr = make_solver("trust-region", pr, solver_config(name="trust-region", hessian=None,
                                                       max_iter=500))
    own = tr.solve(data, None, L)
    assert own.status.converged, own.message
    assert np.all(own.w >= lo - 1e-12) and np.all(own.w <= hi + 1e-12)
    back = ipopt.solve(data, own.w, L)
    assert back.cost == pytest.approx(own.cost, rel=1e-7)
    assert np.max(np.abs(back.w - own.w)) < 1e-3
    H = np.asarray(pr.hessian(own.w, p))
    assert np.linalg.eigvalsh(0.5 * (H + H.T))[0] >= -1e-8 * np.abs(H).max()
