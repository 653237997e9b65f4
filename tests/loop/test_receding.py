"""The receding-horizon loop: estimates improve, optimized beats straight, bookkeeping is
what it says (same noise, warm starts, reused problems), reports recompute from outputs."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from nlpplan.app.cli import main
from nlpplan.app.config import load_config
from nlpplan.app.options import planner_options, receding_options, receding_result
from nlpplan.app.scene import build_scene
from nlpplan.loop.receding import RecedingHorizon
from nlpplan.loop.report import mean_interval, t_quantile
from nlpplan.planner import Planner, prior_uncertainty

ROOT = Path(__file__).resolve().parents[2]
# the virtual machine: the loop is checked here, the compiled code in test_codegen (the
# compiles of these small shapes cost more than all their solves)
SMALL = ["scene.n_points=30", "path.waypoints=2", "output.figures=false",
         "solver.compiled=false"]


def small_config(*overrides, config="configs/pointcloud.yaml"):
    return load_config(ROOT / config, [*SMALL, *overrides])


def recon(X, truth):
    return float(np.mean(np.linalg.norm(np.asarray(X) - np.asarray(truth), axis=1)))


@pytest.fixture(scope="module")
def pointcloud():
    cfg = small_config("receding.trials=3")
    scene = build_scene(cfg)
    planner = Planner(planner_options(cfg), scene.n_points)
    return cfg, scene, planner, receding_result(cfg, scene, planner)


def test_receding_run_improves_the_initial_estimate(pointcloud):
    cfg, scene, _, rec = pointcloud
    for mode in ("optimized", "straight"):
        run = rec[mode]
        assert len(run["steps"]) == cfg.path.waypoints + 1  # every waypoint, then the goal
        np.testing.assert_allclose(run["path"][-1], cfg.path.goal)
        assert np.asarray(run["final_estimate"]).shape == scene.points_true.shape
        assert run["reconstruction_error"] == pytest.approx(
            recon(run["final_estimate"], scene.points_true), rel=1e-12)
        assert run["initial_reconstruction_error"] == pytest.approx(
            recon(scene.points, scene.points_true), rel=1e-12)
        assert run["reconstruction_error"] < 0.2 * run["initial_reconstruction_error"]
        assert run["u_initial"] == pytest.approx(prior_uncertainty(scene.prior), rel=1e-12)
        assert run["relative_error"] == pytest.approx(run["u_final"] / run["u_initial"])
        # each image adds information: the uncertainty of the images so far only falls
        us = [s["uncertainty"] for s in run["steps"]]
        assert all(b <= a * (1 + 1e-9) for a, b in zip(us, us[1:], strict=False))
        assert run["steps"][-1]["uncertainty"] == pytest.approx(run["u_final"])
        for trial in range(3):
            assert (run["trials"]["reconstruction_error"][trial]
                    < run["trials"]["initial_reconstruction_error"][trial])


def test_optimized_beats_straight_on_the_shipped_scene(pointcloud):
    stats = pytest.importorskip("scipy.stats")
    _, _, _, rec = pointcloud
    o, s = rec["optimized"], rec["straight"]
    for key in ("relative_error", "reconstruction_error"):
        assert all(a < b for a, b in zip(o["trials"][key], s["trials"][key], strict=True)), key
        assert o["mean"][key] < s["mean"][key]
        # mean and Student-t 95% interval recomputed from the per-trial values listed
        values = np.asarray(o["trials"][key])
        mean = float(np.mean(values))
        half = (stats.t.ppf(0.975, values.size - 1) * np.std(values, ddof=1)
                / math.sqrt(values.size))
        assert o["mean"][key] == pytest.approx(mean, rel=1e-12)
        np.testing.assert_allclose(o["ci95"][key], [mean - half, mean + half], rtol=1e-9)
    assert [st["status"] for st in o["steps"][:-1]] == ["success"] * 2
    assert o["steps"][-1]["status"] == "goal"
    # the straight run flies the equally spaced straight line
    P = np.asarray(s["path"])
    t = np.linspace(0, 1, len(P))[:, None]
    np.testing.assert_allclose(P, P[0] + t * (P[-1] - P[0]), atol=1e-12)


def test_trials_draw_new_noise_and_trial_zero_is_the_scene(pointcloud):
    cfg, scene, planner, rec = pointcloud
    errs = rec["optimized"]["trials"]["initial_reconstruction_error"]
    assert len(set(errs)) == 3  # trials 1 and 2 triangulate from fresh history images
    loop = RecedingHorizon(receding_options(cfg), planner, scene)
    start = loop.trial_start(0)
    np.testing.assert_array_equal(start.points, scene.points)
    again = loop.fly(start, 0, "optimized").to_dict()
    assert again["final_estimate"].tolist() == np.asarray(
        rec["optimized"]["final_estimate"]).tolist()


def test_straight_and_optimized_see_the_same_noise():
    # with a prohibitive path weight the optimized plan is the straight line, so with the
    # same noise per step both runs must end with the same estimate
    cfg = small_config("cost.alpha=1e3", "receding.trials=1")
    rec = receding_result(cfg, build_scene(cfg))
    o, s = rec["optimized"], rec["straight"]
    np.testing.assert_allclose(o["path"], s["path"], atol=1e-4)
    np.testing.assert_allclose(o["final_estimate"], s["final_estimate"], atol=1e-5)
    assert o["reconstruction_error"] == pytest.approx(s["reconstruction_error"], rel=1e-3)


def test_replans_are_warm_started_and_reuse_the_problems(monkeypatch):
    cfg = small_config("path.waypoints=3", "receding.trials=1")
    scene = build_scene(cfg)
    planner = Planner(planner_options(cfg), scene.n_points)
    calls, plan = [], planner.plan

    def spy(data, w0=None, warm=None, n_free=None, bound=None):
        sol = plan(data, w0, warm, n_free, bound)
        calls.append((n_free, np.array(w0), sol.w.copy()))
        return sol

    monkeypatch.setattr(planner, "plan", spy)
    loop = RecedingHorizon(receding_options(cfg), planner, scene)
    start = loop.trial_start(0)
    loop.fly(start, 0, "optimized")
    assert [c[0] for c in calls] == [3, 2, 1]  # one fewer waypoint each time
    for (_, _, w_prev), (_, w0, _) in zip(calls, calls[1:], strict=False):
        np.testing.assert_array_equal(w0, w_prev[3:])  # the previous plan's remaining waypoints
    built = {k: id(v[0]) for k, v in planner._cache.items()}
    assert set(built) == {1, 2, 3}
    loop.fly(start, 0, "optimized")
    assert {k: id(v[0]) for k, v in planner._cache.items()} == built  # nothing rebuilt


def test_update_interest_moves_the_look_at_point():
    frames_fixed, frames_moving = [], []
    for flag, frames in (("false", frames_fixed), ("true", frames_moving)):
        cfg = small_config(f"receding.update_interest={flag}", "receding.trials=1")
        receding_result(cfg, build_scene(cfg), frames=frames)
    assert len(frames_fixed) == 3
    fixed = [f["interest"] for f in frames_fixed]
    assert all(np.array_equal(fixed[0], c) for c in fixed)
    for f in frames_moving:
        np.testing.assert_allclose(f["interest"], f["points"].mean(axis=0), rtol=1e-12)
    assert not np.array_equal(frames_moving[0]["interest"], frames_moving[-1]["interest"])


def test_student_t_quantiles_and_interval():
    # tabulated t_{0.975, df}
    for df, t in ((1, 12.7062), (2, 4.3027), (3, 3.1824), (10, 2.2281), (49, 2.0096)):
        assert t_quantile(0.975, df) == pytest.approx(t, abs=1e-4)
    stats = pytest.importorskip("scipy.stats")
    for df in (1, 4, 7, 20, 99):
        assert t_quantile(0.975, df) == pytest.approx(stats.t.ppf(0.975, df), rel=1e-9)
    mean, (lo, hi) = mean_interval([1.0, 2.0, 3.0])
    assert mean == 2.0 and hi - mean == pytest.approx(4.3027 / math.sqrt(3), abs=1e-4)
    assert mean_interval([5.0]) == (5.0, None)


def _truth_file_scene(tmp_path, rng, prior=True):
    """A scene file not in the repo: truth, a noisy estimate and (optionally) a prior."""
    truth = rng.uniform([-1.5, 5, -0.8], [1.5, 7, 0.8], (25, 3))
    est = truth + rng.normal(0, 0.05, truth.shape)
    arrays = {"points": est, "points_true": truth}
    if prior:
        arrays["prior"] = np.tile(np.diag([400.0, 25.0, 400.0]), (25, 1, 1))
    np.savez(tmp_path / "s.npz", **arrays)
    cfg = tmp_path / "c.yaml"
    cfg.write_text("""
name: filescene
seed: 3
scene: {kind: file, points: s.npz}
path: {history: [[3, 0, 0], [2, 0, 0]], goal: [-3, 0, 0], waypoints: 2}
cost: {alpha: 1.0e-6, q: 3}
receding: {enabled: true, trials: 2}
solver: {compiled: false}
output: {figures: false}
""")
    return cfg


def test_file_scene_reports_the_error_of_its_final_estimate(tmp_path):
    cfg = _truth_file_scene(tmp_path, np.random.default_rng(7))
    out = tmp_path / "out"
    assert main(["run", str(cfg), "--out", str(out)]) == 0
    result = json.loads((out / "result.json").read_text())
    truth = np.load(out / "scene.npz")["points_true"]
    given = np.load(tmp_path / "s.npz")
    for mode in ("optimized", "straight"):
        run = result["receding"][mode]
        X = np.array(run["final_estimate"])
        assert X.shape == truth.shape
        assert run["reconstruction_error"] == pytest.approx(recon(X, truth), rel=1e-12)
        assert run["initial_reconstruction_error"] == pytest.approx(
            recon(given["points"], given["points_true"]), rel=1e-12)
        assert run["reconstruction_error"] < run["initial_reconstruction_error"]
        assert len(run["trials"]["reconstruction_error"]) == 2
        # the given prior is the first plan's prior, used as given
        assert run["u_initial"] == pytest.approx(np.mean([1 / 400 + 1 / 25 + 1 / 400]))


def test_receding_without_truth_is_a_clean_error(tmp_path, capsys):
    X = np.random.default_rng(0).uniform([-1, 5, -1], [1, 7, 1], (10, 3))
    np.save(tmp_path / "p.npy", X)
    cfg = tmp_path / "c.yaml"
    cfg.write_text("""
scene: {kind: file, points: p.npy}
path: {history: [[3, 0, 0], [2, 0, 0]], goal: [-3, 0, 0], waypoints: 1}
receding: {enabled: true}
solver: {compiled: false}
output: {figures: false}
""")
    assert main(["run", str(cfg), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert "points_true" in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "o").exists()


def test_doorway_config_writes_the_figure_1_panels(tmp_path):
    out = tmp_path / "door"
    args = ["run", str(ROOT / "configs/doorway.yaml"), "--out", str(out),
            "--set", "path.waypoints=2", "--set", "receding.trials=1"]
    assert main(args) == 0
    result = json.loads((out / "result.json").read_text())
    assert "receding.png" in result["figures"]
    assert (out / "receding.png").stat().st_size > 10_000
    rec = result["receding"]
    assert rec["optimized"]["relative_error"] < rec["straight"]["relative_error"]


class _CameraWithoutTruth:
    """An image source like a real camera: the simulator's images, but no truth."""

    truth = None
    seeds = ""

    def __init__(self, simulator):
        self.simulator = simulator

    def capture(self, R, centre, trial, step):
        return self.simulator.capture(R, centre, trial, step)

    def capture_history(self, rotations, centres, trial):
        return self.simulator.capture_history(rotations, centres, trial)

    def pose_measurement(self, R, centre, trial, step):
        return None


def test_an_image_source_without_truth_reports_no_reconstruction_error():
    from nlpplan.loop.sources import ImageSource, simulated_source

    cfg = small_config("receding.trials=1")
    scene = build_scene(cfg)
    planner = Planner(planner_options(cfg), scene.n_points)
    opts = receding_options(cfg)
    sim = simulated_source(scene.points_true, planner.options.intrinsics, cfg.camera.sigma,
                           cfg.seed)
    camera = _CameraWithoutTruth(sim)
    assert isinstance(camera, ImageSource)
    with_truth = RecedingHorizon(opts, planner, scene, sim).run().to_dict()
    without = RecedingHorizon(opts, planner, scene, camera).run().to_dict()
    for mode in ("optimized", "straight"):
        run, ref = without[mode], with_truth[mode]
        assert "reconstruction_error" not in run and "reconstruction_error" not in run["steps"][0]
        assert set(run["trials"]) == {"relative_error"}
        assert run["relative_error"] == ref["relative_error"]
        np.testing.assert_array_equal(run["final_estimate"], ref["final_estimate"])
