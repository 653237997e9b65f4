"""The learned visibility model from the config up: ``visibility.model`` and its defaults,
the COLMAP scene's fit carried into the planner's data, and the reported numbers of a plan
against a numpy reference of the expected information (and the subset report's own
computation)."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
from colmap_synth import wall_points, write_model  # noqa: E402

from nlpplan.app.config import ConfigError, config_from_dict  # noqa: E402
from nlpplan.app.runs import plan_scene  # noqa: E402
from nlpplan.app.scene import build_scene  # noqa: E402
from nlpplan.model.camera import rotation_numeric  # noqa: E402
from nlpplan.model.information import matrix_from_sym3  # noqa: E402
from nlpplan.model.visibility_model import point_probabilities  # noqa: E402
from nlpplan.scenes.colmap import read_model  # noqa: E402
from nlpplan.scenes.colmap_filters import colmap_filters  # noqa: E402
from nlpplan.scenes.visibility_evidence import fit_reconstruction  # noqa: E402


@pytest.fixture(scope="module")
def model(tmp_path_factory):
    folder = tmp_path_factory.mktemp("learned") / "m"
    write_model(folder, [f"im{k:02d}.png" for k in range(8)], [1] * 8, X=wall_points(30),
                miss=0.35, spacing=0.6)
    return folder


def config(model, visibility=None, **cost):
    return config_from_dict({
        "name": "learned", "camera": {"sigma": 1.0, "up": [0, -1, 0]},
        "scene": {"kind": "colmap", "path": str(model)},
        "path": {"goal": [6.0, 0.0, 0.0], "waypoints": 2},
        "cost": {"alpha": 1e-5, "q": 2, **cost},
        "solver": {"name": "lm", "max_iter": 30, "compiled": False},
        "visibility": visibility or {}, "output": {"figures": False}})


def test_defaults_and_refusals(model):
    assert config(model).visibility_model == "learned"  # a map with observations
    assert config(model, {"model": "fov"}).visibility_model == "fov"
    assert config(model, poses="estimated").visibility_model == "learned"
    cloud = config_from_dict({"scene": {"kind": "cloud", "n_points": 10}})
    assert cloud.visibility_model == "fov"
    with pytest.raises(ConfigError, match="scene.kind 'cloud' has none"):
        config_from_dict({"scene": {"kind": "cloud"}, "visibility": {"model": "learned"}})
    with pytest.raises(ConfigError, match="expected one of 'fov', 'learned'"):
        config(model, {"model": "seen"})


def test_scene_fit_is_the_fit_of_the_filtered_model(model):
    scene = build_scene(config(model))
    rec, _ = colmap_filters(read_model(model), 4.0, True, 1.5)
    fit = fit_reconstruction(rec)
    np.testing.assert_array_equal(scene.points, rec.points)
    np.testing.assert_array_equal(scene.visibility.params, fit.params)
    assert build_scene(config(model, {"model": "fov"})).visibility is None


def _reference_traces(scene, path, interest, up):
    """trace(L^-1) per point, L = prior + sum_j p_ij [in image] J^T J / sigma^2 (sigma 1):
    the pinhole Jacobian written out with numpy, the probabilities of the fit."""
    fit = scene.visibility
    L = np.array([matrix_from_sym3(a) for a in scene.prior])
    for c in np.asarray(path)[1:]:
        R = rotation_numeric(c, interest, up)
        p = point_probabilities(scene.points, c, R, fit.params, fit.far_coef, fit.axis_coef)
        for i, X in enumerate(scene.points):
            Y = R @ (X - c)
            u, v = 500 * Y[0] / Y[2] + 320, 500 * Y[1] / Y[2] + 240
            if Y[2] <= 0 or not (0 <= u <= 640 and 0 <= v <= 480):
                continue
            dY = np.array([[500 / Y[2], 0, -500 * Y[0] / Y[2] ** 2],
                           [0, 500 / Y[2], -500 * Y[1] / Y[2] ** 2]])
            J = dY @ R
            L[i] += p[i] * J.T @ J
    return np.array([np.trace(np.linalg.inv(a)) for a in L])


def test_reported_numbers_are_the_expected_information(model):
    cfg = config(model)
    scene = build_scene(cfg)
    result = plan_scene(cfg, scene)
    assert result["visibility"]["model"] == "learned"
    fit = result["visibility"]["fit"]
    assert fit["n_pairs"] == scene.visibility.n_pairs and fit["n_points"] == scene.n_points
    interest = scene.points.mean(axis=0)
    for key in ("optimized", "straight"):
        ref = _reference_traces(scene, result[key]["path"], interest, np.array([0, -1, 0.0]))
        assert result[key]["uncertainty"] == pytest.approx(ref.mean(), rel=1e-9)
        assert result[key]["cost"] == pytest.approx(
            ref.mean() + 1e-5 * result[key]["path_cost"], rel=1e-9)
    # the plan improves on the straight path under the model it was planned with
    assert result["optimized"]["cost"] <= result["straight"]["cost"]
    # fov counts more information: smaller uncertainty on the same straight path
    fov = plan_scene(config(model, {"model": "fov"}), build_scene(config(model, {"model":
                                                                                 "fov"})))
    assert fov["straight"]["uncertainty"] < result["straight"]["uncertainty"]
    assert "fit" not in fov["visibility"]


def test_subset_report_uses_the_learned_model(model):
    """With cost.subset the report over all points is computed point-vectorized in numpy
    (``report._all_points``); it must equal the full problem's hard evaluation."""
    cfg = config(model)
    scene = build_scene(cfg)
    full = plan_scene(cfg, scene)
    sub_cfg = config(model, subset=10)
    from nlpplan.app.options import planner_options
    from nlpplan.planner import Planner

    planner = Planner(planner_options(sub_cfg), scene.n_points)
    data = planner.data(scene.points, scene.prior, scene.history[-1], np.array([6.0, 0, 0]),
                        scene.points.mean(axis=0), start_rotation=scene.history_rotations[-1],
                        **scene.visibility_data())
    rep = planner.evaluate(np.asarray(full["optimized"]["path"])[1:-1].ravel(), data)
    assert rep["uncertainty"] == pytest.approx(full["optimized"]["uncertainty"], rel=1e-10)
    assert rep["cost"] == pytest.approx(full["optimized"]["cost"], rel=1e-10)
    # and the subset problem sees the subset's own visibility parameters
    sub = planner.planning_data(data)
    idx = planner.subset_indices(data.prior6)
    np.testing.assert_array_equal(sub.visibility_params, scene.visibility.params[idx])


def test_planner_data_needs_the_fit(model):
    from nlpplan.app.options import planner_options
    from nlpplan.planner import Planner

    cfg = config(model)
    scene = build_scene(cfg)
    planner = Planner(planner_options(cfg), scene.n_points)
    with pytest.raises(ConfigError, match="fitted visibility parameters"):
        planner.data(scene.points, scene.prior, scene.history[-1], np.array([6.0, 0, 0]),
                     scene.points.mean(axis=0))


def test_a_map_without_misses_plans_with_fov_by_default(tmp_path):
    """Every in-view point observed: nothing to fit (p = 1 is the field-of-view model); the
    default falls back with a note, an explicit ``learned`` is an error."""
    from nlpplan.app.scene import visibility_model
    from nlpplan.errors import SceneError

    write_model(tmp_path / "m", [f"im{k:02d}.png" for k in range(6)], [1] * 6,
                X=wall_points(20), spacing=0.6)
    cfg = config(tmp_path / "m")
    scene = build_scene(cfg)
    assert scene.visibility is None and visibility_model(cfg, scene) == "fov"
    assert any("could not be fitted" in n for n in scene.notes)
    assert plan_scene(cfg, scene)["visibility"] == {"model": "fov"}
    with pytest.raises(SceneError, match="visibility.model: learned: visibility fit"):
        build_scene(config(tmp_path / "m", {"model": "learned"}))


def test_detection_figure_colours_are_the_plans_detection_probabilities(model, tmp_path):
    """``plan_detection``: per point the largest p times the in-image test over the planned
    cameras, against the model's formula written out (tests/reference.py) and a numpy
    pinhole; ``detection.png`` is written with the learned model only."""
    import reference as ref
    from nlpplan.app.plotting import plan_detection, write_run_figures
    from nlpplan.app.runs import point_gains

    cfg = config(model)
    scene = build_scene(cfg)
    reports: dict = {}
    result = plan_scene(cfg, scene, reports=reports)
    fit = scene.visibility
    best = np.zeros(scene.n_points)
    for R, c in zip(result["optimized"]["rotations"][1:], result["optimized"]["path"][1:],
                    strict=True):
        R, c = np.asarray(R), np.asarray(c)
        Y = (scene.points - c) @ R.T
        u, v = 500 * Y[:, 0] / Y[:, 2] + 320, 500 * Y[:, 1] / Y[:, 2] + 240
        inside = (Y[:, 2] > 0) & (u >= 0) & (u <= 640) & (v >= 0) & (v <= 480)
        p = ref.detection_probability(scene.points, c, R, fit.params, fit.far_coef,
                                      fit.axis_coef)
        best = np.maximum(best, inside * p)
    np.testing.assert_allclose(plan_detection(cfg, scene, result), best, rtol=1e-12,
                               atol=1e-15)
    assert best.max() > 0.5 and best.min() < best.max()
    files = write_run_figures(cfg, scene, result, tmp_path, point_gains(reports, scene.prior)[0])
    assert "detection.png" in files and (tmp_path / "detection.png").stat().st_size > 0
    fov_cfg = config(model, {"model": "fov"})
    fov_scene = build_scene(fov_cfg)
    fov_reports: dict = {}
    fov_result = plan_scene(fov_cfg, fov_scene, reports=fov_reports)
    (tmp_path / "fov").mkdir()
    fov_files = write_run_figures(fov_cfg, fov_scene, fov_result, tmp_path / "fov",
                                  point_gains(fov_reports, fov_scene.prior)[0])
    assert "detection.png" not in fov_files
