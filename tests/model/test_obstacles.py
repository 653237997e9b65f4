"""Obstacles: validation, the potential's and constraint's properties against exact numpy
distances, sampling along segments, and avoidance of a sphere on the straight line (soft
potential and hard constraint, IPOPT and SQP), measured densely along the segments."""

from __future__ import annotations

import json
import math
from pathlib import Path

import casadi as ca
import matplotlib
import numpy as np
import pytest

from nlpplan.app.cli import main
from nlpplan.app.config import ConfigError, config_from_dict, load_config
from nlpplan.app.experiment import plan_scene
from nlpplan.app.options import planner_options
from nlpplan.app.scene import build_scene
from nlpplan.model.obstacles import (
    Box,
    HalfSpace,
    Sphere,
    build_obstacles,
    max_sample_spacing,
)
from nlpplan.model.segments import path_segment_clearance
from nlpplan.planner import Planner
from nlpplan.problem import ProblemShape, ViewPathProblem
from reference import dense_clearance

matplotlib.use("Agg")

ROOT = Path(__file__).resolve().parents[2]
OBSTACLES = [
    {"kind": "sphere", "center": [0, 2, 0], "radius": 0.5, "margin": 0.2, "weight": 2.0},
    {"kind": "box", "lower": [1, 1, -1], "upper": [2, 3, 1], "margin": 0.3},
    {"kind": "halfspace", "point": [0, 0, -1], "normal": [0, 0, 2], "margin": 0.25},
]


def functions(ob):
    x = ca.SX.sym("x", 3)
    return ca.Function("f", [x], [ob.signed_distance(x), ob.psi(x), ob.violation(x),
                                  ca.gradient(ob.psi(x), x)])


@pytest.mark.parametrize("entry", OBSTACLES)
def test_potential_and_constraint_against_exact_distance(entry):
    (ob,) = build_obstacles([entry])
    rng = np.random.default_rng(0)
    X = rng.uniform([-1, 0, -2], [3, 4, 2], (4000, 3))
    sd, psi, vio, _ = (np.asarray(v) for v in functions(ob).map(len(X))(X.T))
    sd, psi, vio = sd.ravel(), psi.ravel(), vio.ravel()
    exact = ob.distance(X)
    outside = exact > 0
    np.testing.assert_allclose(sd[outside], exact[outside], atol=2e-9)
    assert np.all(sd[~outside] >= exact[~outside] - 1e-12)  # never deeper than the truth
    assert np.all(sd[~outside] <= 1e-12)
    # zero beyond the margin, the weight on the surface, the numpy potential outside
    assert np.all(psi[exact >= ob.margin + 1e-8] == 0)
    assert np.all(psi[exact < ob.margin - 1e-8] > 0)
    np.testing.assert_allclose(psi[outside] ** 2, ob.potential(X)[outside], rtol=1e-6,
                               atol=1e-12)
    # violation <= 0 exactly when the point keeps the margin
    far = np.abs(exact - ob.margin) > 1e-8
    assert np.all((vio[far] <= 0) == (exact[far] >= ob.margin))
    surface = ob.bounding_points()[0] if ob.kind == "sphere" else None
    if surface is not None:  # a point on the sphere's surface: phi = weight
        p = np.array(ob.center) + np.array([ob.radius, 0, 0])
        assert float(functions(ob)(p)[1]) ** 2 == pytest.approx(ob.weight, rel=1e-9)


@pytest.mark.parametrize("entry", OBSTACLES)
def test_psi_gradient_is_continuous_and_matches_differences(entry):
    """C1: the CasADi gradient agrees with central differences everywhere, inside the box
    included (where an exact distance would have creases)."""
    (ob,) = build_obstacles([entry])
    f = functions(ob)
    rng = np.random.default_rng(1)
    lo, hi = ob.bounding_points().min(0) - 0.4, ob.bounding_points().max(0) + 0.4
    if ob.kind == "halfspace":
        lo, hi = np.array([-1.0, -1, -1.5]), np.array([1.0, 1, -0.6])
    h = 1e-6
    for x in rng.uniform(lo, hi, (200, 3)):
        g = np.asarray(f(x)[3]).ravel()
        fd = np.array([(float(f(x + e)[1]) - float(f(x - e)[1])) / (2 * h)
                       for e in np.eye(3) * h])
        np.testing.assert_allclose(g, fd, rtol=1e-4, atol=1e-5 * max(1.0, np.abs(g).max()))
    # across a box's medial plane x = 1.5 (equally near both x faces; the nearest face, and
    # so the exact distance's gradient, flips there) the gradient changes continuously
    if ob.kind == "box":
        c = (np.array(ob.lower) + np.array(ob.upper)) / 2
        a = np.asarray(f(c + [1e-7, 0, 0])[3]).ravel()
        b = np.asarray(f(c - [1e-7, 0, 0])[3]).ravel()
        scale = np.abs(np.asarray(f(c + [0.3, 0, 0])[3])).max()
        assert np.abs(a - b).max() < 1e-4 * scale


def test_obstacles_are_hashable_and_part_of_the_shape_key():
    a = build_obstacles(OBSTACLES)
    b = build_obstacles(OBSTACLES)
    assert a == b and hash(a) == hash(b)
    from nlpplan.model.camera import Intrinsics

    intr = Intrinsics(500, 500, 320, 240, 640, 480)
    keys = {ProblemShape(5, 2, intr, obstacles=obs, edge_inset=0.0).key()
            for obs in ((), a, a[:1], build_obstacles([{**OBSTACLES[0], "hard": True}]))}
    assert len(keys) == 4
    assert isinstance(a[2], HalfSpace) and a[2].normal == (0.0, 0.0, 1.0)
    assert isinstance(a[0], Sphere) and isinstance(a[1], Box)


@pytest.mark.parametrize(("entry", "message"), [
    ({"center": [0, 0, 0]}, "obstacles[0].kind: required, one of 'sphere', 'box', 'halfspace'"),
    ({"kind": "cube"}, "obstacles[0].kind: expected one of 'sphere', 'box', 'halfspace', 'map', "
                       "got 'cube'"),
    ({"kind": "sphere", "center": [0, 0, 0]},
     "obstacles[0].radius: required for a sphere (a sphere needs center, radius)"),
    ({"kind": "sphere", "center": [0, 0], "radius": 1},
     "obstacles[0].center: expected 3 finite numbers, got [0, 0]"),
    ({"kind": "sphere", "center": [0, 0, 0], "radius": -1},
     "obstacles[0].radius: expected a number > 0, got -1"),
    ({"kind": "sphere", "center": [0, 0, 0], "radius": 1, "margin": 0},
     "obstacles[0].margin: expected a number > 0, got 0"),
    ({"kind": "sphere", "center": [0, 0, 0], "radius": 1, "weight": "heavy"},
     "obstacles[0].weight: expected a number > 0, got 'heavy'"),
    ({"kind": "sphere", "center": [0, 0, 0], "radius": 1, "hard": "yes"},
     "obstacles[0].hard: expected true or false, got 'yes'"),
    ({"kind": "sphere", "center": [0, 0, 0], "radius": 1, "lower": [0, 0, 0]},
     "unknown key 'obstacles[0].lower'; valid keys in 'obstacles[0]': center, hard, kind, "
     "margin, radius, weight"),
    ({"kind": "box", "lower": [0, 0, 0], "upper": [1, 0, 1]},
     "obstacles[0].upper: expected 3 numbers each > the lower corner [0.0, 0.0, 0.0], got "
     "[1, 0, 1]"),
    ({"kind": "halfspace", "point": [0, 0, 0], "normal": [0, 0, 0]},
     "obstacles[0].normal: expected 3 finite numbers, not all zero, got [0, 0, 0]"),
    ({"kind": "halfspace", "point": [0, 0, math.nan], "normal": [0, 0, 1]},
     "obstacles[0].point: expected 3 finite numbers, got [0, 0, nan]"),
])
def test_obstacle_validation_names_the_field(entry, message):
    with pytest.raises(ConfigError) as info:
        config_from_dict({"obstacles": [entry]})
    assert str(info.value).startswith(message)
    with pytest.raises(ConfigError):  # the library entry point validates the same way
        build_obstacles([entry])


def test_defaults_are_filled_in_and_round_trip():
    cfg = config_from_dict({"obstacles": [{"kind": "sphere", "center": [0, 2, 0],
                                           "radius": 0.5}]})
    assert dict(cfg.obstacles[0]) == {"kind": "sphere", "center": (0.0, 2.0, 0.0),
                                      "radius": 0.5, "margin": 0.1, "weight": 1.0,
                                      "hard": False}
    assert config_from_dict(json.loads(json.dumps(cfg.to_dict()))) == cfg


def test_sample_spacing_bound_keeps_segments_out():
    """Two points that keep the margin and are at most ``max_sample_spacing`` apart never
    have the segment between them enter the obstacle; slightly farther apart they can."""
    rng = np.random.default_rng(2)
    for ob in (Sphere(center=(0, 0, 0), radius=0.5, margin=0.2),
               Box(lower=(-1, -1, -1), upper=(1, 1, 1), margin=0.2)):
        s = max_sample_spacing(ob)
        worst = math.inf
        for _ in range(4000):
            d = rng.standard_normal(3)
            d /= np.linalg.norm(d)
            a = rng.uniform(-2, 2, 3)
            b = a + d * s * rng.uniform(0.5, 1.0)
            if min(ob.distance(np.array([a, b]))) < ob.margin:
                continue
            worst = min(worst, dense_clearance(np.array([a, b]), [ob], 400)[0])
        assert worst >= -1e-9
    # the tangent chord: both ends exactly on the margin, 1.01 x the spacing apart
    ob = Sphere(center=(0, 0, 0), radius=0.5, margin=0.2)
    half = 1.01 * max_sample_spacing(ob) / 2
    y = math.sqrt(0.7**2 - half**2)
    assert dense_clearance(np.array([[-half, y, 0], [half, y, 0]]), [ob])[0] < 0
    assert max_sample_spacing(HalfSpace(point=(0, 0, 0), normal=(0, 0, 1))) == math.inf


def _sphere_case(hard: bool, solver: str, **over):
    """configs/obstacles.yaml reduced to its ball on the straight line (60 points)."""
    cfg = load_config(ROOT / "configs/obstacles.yaml")
    ball = {**cfg.obstacles[0].to_dict(), "hard": hard}
    # the virtual machine: the compiled obstacle terms are test_codegen's (a compile here
    # costs ten times the solve)
    return cfg.with_overrides({"obstacles": [ball], "scene.n_points": 60, "solver.name": solver,
                               "path.waypoints": 4, "output.figures": False,
                               "solver.compiled": False, **over})


@pytest.mark.parametrize(("hard", "solver"), [(False, "ipopt"), (False, "lm"), (True, "ipopt"),
                                              (True, "sqp")])
def test_sphere_on_the_straight_line_is_avoided(hard, solver):
    cfg = _sphere_case(hard, solver, **({"solver.hessian": "exact"} if solver == "ipopt" and
                                        hard else {}))
    scene = build_scene(cfg)
    result = plan_scene(cfg, scene)
    obstacles = build_obstacles(cfg.obstacles)
    straight = path_segment_clearance(result["straight"]["path"], obstacles)[0]
    assert straight["clearance"] < -0.5  # the straight line goes through the ball
    P = np.array(result["optimized"]["path"])
    assert np.all(np.isfinite(P))
    clear = path_segment_clearance(P, obstacles)[0]
    assert clear["clearance"] > 0, clear  # no segment cuts through
    assert dense_clearance(P, obstacles)[0] >= clear["clearance"] - 1e-12
    planner = Planner(planner_options(cfg), scene.n_points)
    problem, _ = planner.problem_and_solver()
    data = planner.data(scene.points, scene.prior, scene.history[-1], cfg.path.goal,
                        scene.points.mean(0))
    e = np.asarray(problem.constraints(np.asarray(P[1:-1]).ravel(), problem.pack(data))[0])
    if hard:
        # every sample point keeps the margin, and no bound from the infeasible straight
        # path was applied
        assert np.all(e.ravel()[cfg.path.waypoints:] <= 1e-6)
        assert math.isinf(result["bound"]["L"]) and "hard obstacle" in result["bound"]["note"]
        assert result["optimized"]["obstacle_cost"] == 0.0
    else:
        assert result["straight"]["obstacle_cost"] > 1.0
        assert result["optimized"]["obstacle_cost"] < 1e-4
        assert result["optimized"]["status"] in ("success", "acceptable")
        # the soft potential may enter the margin a little, never the ball
        assert clear["clearance"] > 0.5 * cfg.obstacles[0]["margin"]
    assert result["optimized"]["cost"] < result["straight"]["cost"] or hard


def test_soft_obstacle_term_is_in_the_bound():
    cfg = _sphere_case(False, "ipopt")
    scene = build_scene(cfg)
    planner = Planner(planner_options(cfg), scene.n_points)
    data = planner.data(scene.points, scene.prior, scene.history[-1], cfg.path.goal,
                        scene.points.mean(0))
    with_ball = planner.bounds(data)
    free = Planner(planner_options(cfg.with_overrides({"obstacles": []})),
                   scene.n_points).bounds(data)
    problem, _ = planner.problem_and_solver()
    w0 = problem.straight_waypoints(data.start, data.goal)
    phi0 = float(problem.cost(w0, problem.pack(data))[3])
    q = cfg.cost.q
    assert with_ball["tight"] ** q - free["tight"] ** q == pytest.approx(
        cfg.cost.beta * phi0 / cfg.cost.alpha, rel=1e-6)


def test_segment_samples_are_configurable():
    cfg = _sphere_case(False, "ipopt", **{"path.segment_samples": 9})
    problem = ViewPathProblem(Planner(planner_options(cfg), 10).shape(3))
    assert problem.shape.segment_samples == 9
    # one residual per obstacle and sample point: 4 segments x 10 + the goal
    # (4-vector path residual per segment; the interest clearance's K = 3 rows)
    assert problem.n_residuals == 10 + 4 * 4 + (4 * 10 + 1) + 3
    with pytest.raises(ConfigError, match=r"path\.segment_samples: expected an integer >= 1"):
        cfg.with_overrides({"path.segment_samples": 0})


def test_obstacles_config_end_to_end_with_figure(tmp_path):
    out = tmp_path / "obs"
    # the virtual machine: the compiles of this shape cost ten times its solves
    assert main(["run", str(ROOT / "configs/obstacles.yaml"), "--out", str(out),
                 "--set", "scene.n_points=60", "--set", "solver.compiled=false"]) == 0
    result = json.loads((out / "result.json").read_text())
    assert (out / "plan.png").stat().st_size > 1000
    cfg = result["config"]
    assert [o["kind"] for o in cfg["obstacles"]] == ["sphere", "box", "halfspace"]
    obstacles = build_obstacles(cfg["obstacles"])
    for c, dense in zip(result["optimized"]["segment_clearance"],
                        dense_clearance(result["optimized"]["path"], obstacles), strict=True):
        assert c["clearance"] > 0, c
        assert dense == pytest.approx(c["clearance"], abs=1e-4)  # exact <= sampled
    assert result["optimized"]["obstacle_cost"] < 1e-4 < result["straight"]["obstacle_cost"]


def test_draw_all_kinds():
    import matplotlib.pyplot as plt

    from nlpplan.app.plotting import plot_obstacles

    fig = plt.figure()
    ax = fig.add_subplot(projection="3d")
    ax.set_xlim(-2, 2)
    ax.set_ylim(0, 4)
    ax.set_zlim(-2, 2)
    plot_obstacles(ax, config_from_dict({"obstacles": OBSTACLES}).obstacles)
    assert ax.get_xlim() == (-2, 2)  # limits kept
    assert len(ax.collections) >= 4
    plt.close(fig)
