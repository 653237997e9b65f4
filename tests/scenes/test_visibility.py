"""Smooth visibility: the scale-free edge, the conservative inset, and the sharpness
continuation's smooth-vs-hard gap, on the shipped scenes and real maps (hard costs from the
independent numpy reference)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import reference as ref
from nlpplan.app.config import ConfigError, load_config
from nlpplan.app.options import planner_options
from nlpplan.app.scene import build_scene
from nlpplan.model.camera import Intrinsics, look_at_rotations
from nlpplan.model.information import (
    matrix_from_sym3,
    sharpness_from_edge,
    view_information_function,
)
from nlpplan.planner import Planner, prior_uncertainty
from nlpplan.scenes.scene import interest_point

ROOT = Path(__file__).resolve().parents[2]
SMALL = Intrinsics(500.0, 500.0, 320.0, 240.0, 640.0, 480.0)
LARGE = Intrinsics(3168.75, 3168.75, 2028.0, 1521.0, 4056.0, 3042.0)  # SMALL x 6.3375
# The bound the issue sets on |C_smooth - C_hard| / C_hard at a returned plan.
GAP_BOUND = 5e-3


@pytest.mark.parametrize("intr", [SMALL, LARGE])
def test_edge_is_a_fraction_of_the_diagonal(intr):
    # Half a ramp (edge * diagonal / 2 px) inside the left border, at the image centre
    # height, the weight is logistic(2) = 0.881 (the other factors are ~1): the same on both
    # cameras for the same edge.
    edge = 0.05
    s = sharpness_from_edge(intr, edge)
    half = edge * np.hypot(intr.width, intr.height) / 2
    uv = np.array([[half, intr.height / 2], [-half, intr.height / 2]])
    w = ref.weights(uv, np.ones(2), np.ones(2), intr.fx, intr.width, intr.height, s)
    np.testing.assert_allclose(w, [1 / (1 + np.exp(-2)), 1 / (1 + np.exp(2))], rtol=1e-6)


@pytest.mark.parametrize("inset", [0.0, 1.0])
def test_information_with_inset_against_numpy(inset):
    rng = np.random.default_rng(11)
    p, c = np.array([0.0, -4.0, 0.3]), np.zeros(3)
    R = look_at_rotations(p[None], c, (0.0, 0.0, 1.0))[0]
    X = rng.uniform([-3.5, -1, -2.5], [3.5, 1, 2.5], (60, 3))  # many near the border
    f = view_information_function(SMALL, "soft", inset)
    L = np.asarray(f(X.T, R, p, 1.3, 0.05)).T
    L_ref = ref.information(SMALL.matrix(), 0.0, 0.0, SMALL.width, SMALL.height, R, p, X,
                            1.3, 0.05, inset)
    np.testing.assert_allclose(matrix_from_sym3(L), L_ref, rtol=1e-6, atol=1e-12)


def test_sharpness_and_edge_in_configs():
    old = load_config(ROOT / "configs" / "pointcloud.yaml")  # visibility: {sharpness: 0.1}
    assert planner_options(old).sharpness_px == 0.1
    opts = planner_options(load_config(ROOT / "configs" / "doorway.yaml",
                                       ["visibility.edge=0.02"]))
    assert opts.sharpness_px == pytest.approx(4 / (0.02 * 800.0))
    with pytest.raises(ConfigError, match="not both"):
        load_config(ROOT / "configs" / "pointcloud.yaml", ["visibility.edge=0.05"])


def _case(name, overrides=(), goal=None, alpha_factor=None):
    cfg = load_config(ROOT / "configs" / f"{name}.yaml", list(overrides))
    scene = build_scene(cfg)
    planner = Planner(planner_options(cfg), scene.n_points)
    goal = np.asarray(cfg.path.goal if goal is None else goal, float)
    data = planner.data(scene.points, scene.prior, scene.history[-1], goal,
                        interest_point(cfg.path.interest, scene.points))
    if alpha_factor is not None:  # alpha D(straight) = alpha_factor U_0 / 10
        n = cfg.path.waypoints + 1
        D = n ** (data.q - 1) * n * (np.linalg.norm(goal - data.start) / n) ** data.q
        data.alpha = alpha_factor * prior_uncertainty(data.prior6) / (10 * D)
    return cfg, planner, data


def _check_plan(cfg, planner, data):
    """The plan's gap and its hard cost against the straight path's, both from the
    reference; returns (gap, C_plan, C_straight)."""
    sol = planner.plan(data)
    problem, _ = planner.problem_and_solver()
    prior = matrix_from_sym3(data.prior6)
    kw = dict(intr=planner.options.intrinsics, points=data.points, prior=prior,
              interest=data.interest, up=np.asarray(planner.options.up), sigma=data.sigma,
              alpha=data.alpha, q=data.q, d=data.offset)
    c_plan = ref.hard_cost(path=problem.path(sol.w, data.start, data.goal), **kw)
    straight = problem.straight_waypoints(data.start, data.goal)
    c_straight = ref.hard_cost(path=problem.path(straight, data.start, data.goal), **kw)
    return abs(sol.cost - c_plan) / c_plan, c_plan, c_straight


@pytest.mark.parametrize("name", ["pointcloud", "doorway"])
def test_default_plan_is_within_the_gap_bound(name):
    cfg, planner, data = _case(name)
    gap, c_plan, c_straight = _check_plan(cfg, planner, data)
    assert gap <= GAP_BOUND
    assert c_plan <= c_straight


def test_continuation_closes_the_doorway_gap():
    # At the fixed centred edge 0.05 the doorway plan's smooth cost is 0.5 % off its hard cost
    # (experiments/visibility.md); continuation brings it within gap_tol with a plan no worse.
    fixed = _check_plan(*_case("doorway", ["visibility.inset=0", "visibility.continuation=false"]))
    cont = _check_plan(*_case("doorway", ["visibility.inset=0", "visibility.gap_tol=0.002"]))
    assert fixed[0] > 0.002
    assert cont[0] <= 0.002
    assert cont[1] <= fixed[1]


# A representative subset of experiments/real_maps.md: lund_door three camera spacings ahead
# at alpha* / 10 (alpha* D(straight) = U_0 / 10; the case with the largest gap of the
# centred edge, 3.5e-3 with IPOPT), crane_mast's config, and crane_mast half way toward the
# structure at alpha*.
REAL_CASES = [
    ("lund_door", "ahead", 0.1),
    ("crane_mast", None, None),
    ("crane_mast", "toward", 1.0),
]


def _goal(name, kind):
    cfg = load_config(ROOT / "configs" / f"{name}.yaml")
    H = np.asarray(build_scene(cfg).history, float)
    if kind == "ahead":
        h = np.mean(np.linalg.norm(np.diff(H, axis=0), axis=1))
        return H[-1] + 3 * h * (H[-1] - H[-2]) / np.linalg.norm(H[-1] - H[-2])
    return H[-1] + 0.5 * (np.median(build_scene(cfg).points, axis=0) - H[-1])


@pytest.mark.slow
@pytest.mark.parametrize("name,goal,alpha_factor", REAL_CASES)
def test_real_map_plans_within_gap_and_not_worse_than_straight(name, goal, alpha_factor):
    # the field-of-view test's continuation (its numpy reference: ref.hard_cost); the
    # learned model's plans on these maps: tests/app/test_learned_planning.py
    goal = None if goal is None else _goal(name, goal)
    cfg, planner, data = _case(name, ["visibility.model=fov"], goal=goal,
                               alpha_factor=alpha_factor)
    gap, c_plan, c_straight = _check_plan(cfg, planner, data)
    assert gap <= GAP_BOUND
    assert c_plan <= c_straight
