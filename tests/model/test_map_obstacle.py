"""The map as an obstacle: exact segment clearance against a dense check, the ellipsoid
culling never drops a point a path inside the ellipsoid can reach, the hard constraint's
smooth minimum within its proven bound (and its derivative by central differences), the
potential, the constraint rows, the clearance report and the config entry."""

from __future__ import annotations

import math

import casadi as ca
import numpy as np
import pytest

from nlpplan.app.config import ConfigError, config_from_dict
from nlpplan.model.constraints import Ellipsoid, obstacle_constraints
from nlpplan.model.map_obstacle import (
    MapObstacle,
    build_with_map,
    cull_to_ellipsoid,
    map_segment_clearance,
    segment_distance_expr,
    segment_distances_expr,
)
from nlpplan.model.obstacles import build_obstacles
from nlpplan.model.segments import path_segment_clearance


def dense_clearance(a, b, X, n=20001):
    t = np.linspace(0, 1, n)[:, None]
    S = a + t * (b - a)
    return np.min(np.linalg.norm(S[:, None, :] - X[None, :, :], axis=2)), np.linalg.norm(
        b - a) / (n - 1)


def test_exact_clearance_against_dense_sampling():
    rng = np.random.default_rng(0)
    X = rng.normal(size=(50, 3))
    A, B = rng.normal(size=(20, 3)) * 2, rng.normal(size=(20, 3)) * 2
    B[3] = A[3]  # a zero-length segment is its end point
    got, idx = map_segment_clearance(A, B, X)
    for k in range(20):
        dense, h = dense_clearance(A[k], B[k], X)
        # exact <= every sample's distance, and a sample lies within h/2 of the minimizer
        assert got[k] <= dense + 1e-12 and dense - got[k] <= h / 2 + 1e-12
        assert np.isclose(map_segment_clearance(A[k], B[k], X[idx[k]])[0][0], got[k])


def test_culling_keeps_every_point_a_path_in_the_ellipsoid_can_reach():
    rng = np.random.default_rng(1)
    start, goal, L, margin = np.zeros(3), np.array([4.0, 0, 0]), 5.0, 0.3
    X = rng.uniform(-3, 7, size=(4000, 3))
    keep = cull_to_ellipsoid(X, start, goal, L, margin)
    assert 0 < keep.sum() < X.shape[0]
    inside = Ellipsoid(start, goal, L).sample(rng, 20000)
    near = np.min(np.linalg.norm(X[~keep][:, None, :] - inside[None, ::10, :], axis=2),
                  axis=1)
    assert np.all(near > margin)
    # the bound is tight along the major axis: a point just beyond margin off the tip
    tip = goal + np.array([(L - 4) / 2 + margin * 0.999, 0, 0])
    assert cull_to_ellipsoid(tip[None], start, goal, L, margin)[0]


def test_segment_softmin_within_its_bound_and_differentiable():
    rng = np.random.default_rng(2)
    ob = MapObstacle(points=rng.normal(size=(30, 3)), margin=0.5, hard=True)
    a, b = ca.SX.sym("a", 3), ca.SX.sym("b", 3)
    s = ob.segment_softmin(a, b)
    f = ca.Function("f", [a, b], [s, ca.jacobian(s, ca.vertcat(a, b))])
    for _ in range(10):
        a0, b0 = rng.normal(size=3) * 3, rng.normal(size=3) * 3
        val, jac = (np.asarray(v).ravel() for v in f(a0, b0))
        exact = map_segment_clearance(a0, b0, ob.points)[0][0]
        assert exact - ob.tau * math.log(30) - 1e-12 <= val[0] <= exact + 1e-9
        x0, h = np.concatenate([a0, b0]), 1e-6
        num = [(float(f(*np.split(x0 + h * e, 2))[0]) - float(f(*np.split(x0 - h * e, 2))[0]))
               / (2 * h) for e in np.eye(6)]
        np.testing.assert_allclose(jac, num, rtol=1e-5, atol=1e-7)
    assert ob.tau * math.log(30) == pytest.approx(0.1 * 0.5)


def test_potential_zero_outside_margin_and_single_point_form():
    ob = MapObstacle(points=[[0.0, 0, 0], [5.0, 0, 0]], margin=1.0, weight=4.0)
    x = ca.SX.sym("x", 3)
    psi = ca.Function("p", [x], [ob.psi(x)])
    assert float(psi([2.5, 0, 0])) == 0.0
    # 0.4 from the first point only: sqrt(w) (m - d)^2 / m^2
    assert float(psi([0.4, 0, 0])) == pytest.approx(2.0 * 0.6**2)
    assert ob.potential(np.array([[0.4, 0, 0]]))[0] == pytest.approx((2.0 * 0.6**2) ** 2)


def test_constraint_rows_and_clearance_report():
    rng = np.random.default_rng(3)
    ob = MapObstacle(points=rng.normal(size=(10, 3)) + [2, 2, 0], margin=0.2, hard=True)
    P = np.array([[0.0, 0, 0], [1, 0, 0], [2, 1, 0], [4, 4, 0]])
    g = ca.Function("g", [], [obstacle_constraints(ca.DM(P.T), [ob], 3)])()["o0"]
    g = np.asarray(g).ravel()
    exact = map_segment_clearance(P[:-1], P[1:], ob.points)[0]
    assert g.size == 3
    assert np.all(g >= 0.2 - exact - 1e-9) and np.all(g <= 0.2 - exact + ob.tau * np.log(10))
    rep = path_segment_clearance(P, [ob])[0]
    assert rep["kind"] == "map" and rep["clearance"] == pytest.approx(exact.min())
    assert rep["segment"] == int(np.argmin(exact))


def test_config_entry_and_build():
    cfg = config_from_dict({"name": "m", "obstacles": [{"kind": "map", "margin": 0.5,
                                                        "hard": True}]})
    entry = cfg.obstacles[0]
    assert entry["kind"] == "map" and entry["margin"] == 0.5 and entry["weight"] == 1.0
    with pytest.raises(ConfigError, match="unknown key 'obstacles\\[0\\].radius'"):
        config_from_dict({"name": "m", "obstacles": [{"kind": "map", "radius": 1}]})
    with pytest.raises(ConfigError, match="kind 'map'.*needs them"):
        build_obstacles(cfg.obstacles)
    X = np.array([[0.0, 0, 0], [100.0, 0, 0]])
    ell = (np.array([-1.0, 0, 0]), np.array([1.0, 0, 0]), 3.0)
    (ob,) = build_with_map(cfg.obstacles, X, ell)
    assert ob.points.shape == (1, 3) and ob.hard
    assert build_with_map(cfg.obstacles, X[1:], ell) == ()
    both = build_with_map([{"kind": "sphere", "center": [0, 0, 0], "radius": 1.0},
                           *cfg.obstacles], X)
    assert [o.kind for o in both] == ["sphere", "map"] and both[1].points.shape == (2, 3)
    assert hash(ob) == hash(MapObstacle(points=X[:1], margin=0.5, hard=True))


def test_matrix_distances_equal_the_one_point_form():
    rng = np.random.default_rng(4)
    X = rng.normal(size=(25, 3))
    a, b = ca.SX.sym("a", 3), ca.SX.sym("b", 3)
    f = ca.Function("f", [a, b], [segment_distances_expr(a, b, X),
                                  ca.vertcat(*[segment_distance_expr(a, b, p) for p in X])])
    for a0, b0 in [(rng.normal(size=3), rng.normal(size=3)), (np.ones(3), np.ones(3))]:
        many, one = (np.asarray(v).ravel() for v in f(a0, b0))
        np.testing.assert_allclose(many, one, rtol=1e-14, atol=1e-15)
        exact = [map_segment_clearance(a0, b0, x[None])[0][0] for x in X]
        np.testing.assert_allclose(many, exact, rtol=1e-12)
