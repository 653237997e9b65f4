"""The map obstacle in a run (``obstacles: [{kind: map, ...}]``, ``app.map_obstacles``):
result.json's ``segment_clearance`` against a dense brute-force sampling of every segment
against every scene point, the culled points proven out of reach of the plan, a hard map
obstacle on a shipped real map keeping its margin where the straight path breaks it (IPOPT),
a soft one lowering the violation, and the config's and the callers' errors."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from nlpplan.app.config import ConfigError, config_from_dict, load_config
from nlpplan.app.runs import plan_scene
from nlpplan.app.scene import build_scene

ROOT = Path(__file__).resolve().parents[2]
CLOUD = {"name": "m", "seed": 0,
         "camera": {"fx": 500, "fy": 500, "cx": 320, "cy": 240, "width": 640, "height": 480,
                    "up": [0, 0, 1]},
         "scene": {"kind": "cloud", "n_points": 60, "center": [0, 4, 0],
                   "extent": [16, 2, 2]},
         "path": {"history": [[8, 0, 0], [6, 0, 0]], "goal": [-6, 2.5, 0], "waypoints": 3},
         "cost": {"alpha": 1e-3, "q": 2, "beta": 1.0},
         "solver": {"name": "lm", "compiled": False},
         "obstacles": [{"kind": "map", "margin": 1.0, "weight": 0.01}]}


def dense_clearance(path, X, n=4001):
    """Smallest distance of ``n`` samples per segment of ``path`` to the points ``X`` (every
    point, brute force) and the largest half spacing of the samples (the sampling bound:
    the exact minimum lies within it below the sampled one)."""
    P = np.asarray(path, float)
    t = np.linspace(0.0, 1.0, n)[:, None]
    best, half = math.inf, 0.0
    for a, b in zip(P[:-1], P[1:], strict=True):
        S = a + t * (b - a)
        d = np.sqrt(((S[:, None, :] - X[None, :, :]) ** 2).sum(axis=2))
        best = min(best, float(d.min()))
        half = max(half, float(np.linalg.norm(b - a)) / (n - 1) / 2)
    return best, half


def test_result_clearance_is_the_dense_minimum_and_culling_is_safe():
    cfg = config_from_dict(CLOUD)
    scene = build_scene(cfg)
    X = scene.points
    res = plan_scene(cfg, scene)
    L = res["bound"]["L"]
    s, g = np.asarray(scene.history[-1]), np.asarray(CLOUD["path"]["goal"], float)
    for key in ("optimized", "straight"):
        (entry,) = res[key]["segment_clearance"]
        dense, half = dense_clearance(res[key]["path"], X)
        assert entry["kind"] == "map" and entry["points"] == X.shape[0]
        assert entry["clearance"] <= dense + 1e-12
        assert dense - entry["clearance"] <= half + 1e-12
        assert entry["keeps_margin"] == (dense >= 1.0 - half)
    # the points the problem left out are farther than the margin from the plan (brute
    # force), and the ellipsoid did leave some out
    (entry,) = res["optimized"]["segment_clearance"]
    assert math.isfinite(L) and 0 < entry["planned_points"] < X.shape[0]
    out = (np.linalg.norm(X - s, axis=1) + np.linalg.norm(X - g, axis=1) - L) / 2 > 1.0
    assert out.sum() == X.shape[0] - entry["planned_points"]
    assert dense_clearance(res["optimized"]["path"], X[out])[0] > 1.0
    # the straight path comes within the margin: the obstacle acts
    assert res["straight"]["segment_clearance"][0]["clearance"] < 1.0


def crane(**obstacle):
    """The shipped crane mast map (points seen in >= 5 images: 80 points), with a goal
    behind the mast: the straight path passes 2.47 from the map, the plan without the
    obstacle (lm) 2.84; the start is 5.2 from it, the goal 3.45."""
    sets = ["scene.min_track=5", "path.goal=[-2.0,1.0,7.0]", "solver.compiled=false",
            "output.figures=false"]
    cfg = load_config(ROOT / "configs/crane_mast.yaml", sets)
    if obstacle:
        cfg = cfg.with_overrides({"obstacles": [{"kind": "map", **obstacle}]})
    return cfg


@pytest.mark.slow
def test_hard_map_obstacle_on_a_real_map_keeps_the_margin():
    cfg = crane(margin=3.2, hard=True).with_overrides({"solver.name": "ipopt"})
    scene = build_scene(cfg)
    res = plan_scene(cfg, scene)
    straight, _ = dense_clearance(res["straight"]["path"], scene.points)
    plan, half = dense_clearance(res["optimized"]["path"], scene.points)
    assert straight < 3.2 - half  # the straight path breaks it ...
    assert "obstacles[0]" in res["straight"]["breaks"]
    assert plan >= 3.2 - 1e-6  # ... the plan keeps it on every segment
    assert res["optimized"]["breaks"] == {} and res["optimized"]["status"] != "infeasible"
    assert res["optimized"]["segment_clearance"][0]["keeps_margin"]


@pytest.mark.slow
def test_soft_map_obstacle_lowers_the_violation():
    margin = 3.2

    def violation(cfg):
        scene = build_scene(cfg)
        res = plan_scene(cfg, scene)
        return max(0.0, margin - dense_clearance(res["optimized"]["path"], scene.points)[0])

    free = violation(crane())
    soft = violation(crane(margin=margin, weight=1.0).with_overrides({"cost.beta": 1.0}))
    assert free > 0.1 and soft < free


@pytest.mark.parametrize("entry, key", [
    ({"margin": 0}, "obstacles\\[0\\].margin"),
    ({"margin": -1.0}, "obstacles\\[0\\].margin"),
    ({"hard": "yes"}, "obstacles\\[0\\].hard"),
    ({"weight": -0.5}, "obstacles\\[0\\].weight"),
    ({"radius": 1.0}, "obstacles\\[0\\].radius"),
])
def test_bad_map_entries_name_the_key(entry, key):
    with pytest.raises(ConfigError, match=key):
        config_from_dict({**CLOUD, "obstacles": [{"kind": "map", **entry}]})


def test_zero_weight_is_a_map_only_choice():
    cfg = config_from_dict({**CLOUD, "obstacles": [{"kind": "map", "weight": 0}]})
    assert cfg.obstacles[0]["weight"] == 0.0
    with pytest.raises(ConfigError, match="obstacles\\[0\\].weight"):
        config_from_dict({**CLOUD, "obstacles": [{"kind": "sphere", "center": [0, 0, 0],
                                                  "radius": 1, "weight": 0}]})


def test_callers_without_the_map_say_so(tmp_path):
    from nlpplan.app.export import export_config
    from nlpplan.app.options import session_from_config

    hard = config_from_dict({**CLOUD, "obstacles": [{"kind": "map", "hard": True}]})
    with pytest.raises(ConfigError, match="obstacles\\[0\\].hard.*solver.name 'lm'"):
        plan_scene(hard, build_scene(hard))
    with pytest.raises(ConfigError, match="obstacles\\[0\\]: kind map is not exported"):
        export_config(hard.with_overrides({"solver.name": "sqp"}), tmp_path / "c")
    assert not (tmp_path / "c").exists()
    with pytest.raises(ConfigError, match="kind 'map'.*needs them"):
        session_from_config(hard)


def test_guard_groups_count_the_map_rows():
    """A hard map obstacle has one row per segment: the hard sphere after it gets its own
    rows (its values the numpy sphere clearance), and the guard names each with its amount
    (the map's: margin minus the smooth minimum, within 0.1 margin of the exact distance)."""
    from nlpplan.app.options import planner_options
    from nlpplan.model.map_obstacle import map_segment_clearance
    from nlpplan.model.segments import sphere_segment_clearance
    from nlpplan.planner import Planner
    from nlpplan.planner.guard import broken_constraints
    from nlpplan.problem.base import constraint_groups

    X = np.array([[0.0, 0.3, 0.0], [1.0, -0.2, 0.1], [20.0, 5.0, 5.0]])
    cfg = config_from_dict({**CLOUD, "solver": {"name": "ipopt", "compiled": False},
                            "obstacles": [{"kind": "map", "margin": 0.5, "hard": True},
                                          {"kind": "sphere", "center": [3.0, 0.2, 0.0],
                                           "radius": 0.5, "margin": 0.2, "hard": True}]})
    planner = Planner(planner_options(cfg, X), 2)
    problem, _ = planner.problem_and_solver()
    groups = {k: rows for k, _, rows in constraint_groups(problem.shape)}
    M = problem.shape.n_cameras
    assert groups["obstacles[0]"] == slice(3, 3 + M - 1)
    assert groups["obstacles[1]"] == slice(3 + M - 1, 3 + 2 * (M - 1))
    s, g = np.array([6.0, 0, 0]), np.array([-6.0, 0, 0])
    data = planner.data(X[:2], np.tile([1.0, 0, 0, 1, 0, 1], (2, 1)), s, g, np.zeros(3))
    w = problem.straight_waypoints(s, g)
    x = np.asarray(problem.initial_variables(w, data), float).ravel()
    e = np.asarray(problem.constraints(x, problem.pack(data))[0], float).ravel()
    P = problem.path(x, s, g)
    np.testing.assert_allclose(e[groups["obstacles[1]"]],
                               0.2 - sphere_segment_clearance(P[:-1], P[1:], [3, 0.2, 0], 0.5),
                               atol=1e-9)
    exact = map_segment_clearance(P[:-1], P[1:], X)[0]
    rows = e[groups["obstacles[0]"]]
    assert np.all(rows >= 0.5 - exact - 1e-9) and np.all(rows <= 0.5 - exact + 0.05 + 1e-9)
    broken = broken_constraints(problem, x, data, problem.pack(data), math.inf)
    assert set(broken) == {"obstacles[0]", "obstacles[1]"}
    assert broken["obstacles[0]"][0] == pytest.approx(rows.max())
    assert "hard obstacles[0] (map)" in broken["obstacles[0]"][1]


def test_figures_draw_the_other_obstacles_and_skip_the_map():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from nlpplan.app.plotting import obstacle_extent, plot_footprints, plot_obstacles

    cfg = config_from_dict({**CLOUD, "obstacles": [
        {"kind": "map", "margin": 0.5}, {"kind": "sphere", "center": [1, 2, 3], "radius": 0.5}]})
    (box,) = obstacle_extent(cfg.obstacles)
    np.testing.assert_allclose(box, [[0.5, 1.5, 2.5], [1.5, 2.5, 3.5]])
    fig = plt.figure()
    ax3 = fig.add_subplot(1, 2, 1, projection="3d")
    ax3.set_xlim(-5, 5), ax3.set_ylim(-5, 5), ax3.set_zlim(-5, 5)
    plot_obstacles(ax3, cfg.obstacles)
    ax2 = fig.add_subplot(1, 2, 2)
    plot_footprints(ax2, cfg.obstacles)
    assert len(ax2.patches) == 1  # the sphere's footprint, nothing for the map
    plt.close(fig)


@pytest.mark.slow
@pytest.mark.parametrize("name, hard", [("ipopt", True), ("sqp", True), ("lm", False),
                                        ("paper-lm", False), ("ipopt", False),
                                        ("sqp", False)])
def test_every_solver_takes_the_map(name, hard):
    """Hard (IPOPT, SQP): the plan keeps the margin on every segment (brute force); soft
    (every solver): it comes no nearer the map than the straight path (0.95 of 1.0)."""
    cfg = config_from_dict({**CLOUD, "solver": {"name": name, "compiled": False},
                            "obstacles": [{**CLOUD["obstacles"][0], "hard": hard}]})
    scene = build_scene(cfg)
    res = plan_scene(cfg, scene)
    plan, half = dense_clearance(res["optimized"]["path"], scene.points)
    straight, _ = dense_clearance(res["straight"]["path"], scene.points)
    assert straight < 1.0 - half and res["optimized"]["status"] != "failed"
    if hard:
        assert plan >= 1.0 - 1e-6 and res["optimized"]["breaks"] == {}
    else:
        assert plan > straight
