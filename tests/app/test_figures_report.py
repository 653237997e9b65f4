"""The figures read the plans' reports: the run figure's per-point gains are the reports'
traces, the receding figure's ellipsoids and U/U0 its frames' report numbers; both checked
against the information recomputed here with numpy (the look-at or planned rotations, the
hard visibility test)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from nlpplan.app.config import load_config
from nlpplan.app.options import planner_options
from nlpplan.app.runs import plan_scene, point_gains
from nlpplan.app.scene import build_scene
from nlpplan.model.camera import rotation_numeric
from nlpplan.model.information import information_from_views, trace_inv_sym3_array
from nlpplan.planner import Planner
from nlpplan.scenes.scene import interest_point

ROOT = Path(__file__).resolve().parents[2]
SMALL = ["scene.n_points=30", "path.waypoints=2", "solver.compiled=false", "solver.name=lm",
         "output.figures=false"]


def _numpy_information(cfg, scene, path, rotations):
    """Prior plus the hard information of the path's cameras but its start (numpy)."""
    cams = np.asarray(path)[1:]
    Rs = list(np.asarray(rotations, dtype=float)[1:])
    return scene.prior + information_from_views(cfg.camera.intrinsics(), scene.points, Rs,
                                                cams, cfg.camera.sigma)


@pytest.mark.parametrize("sets", [[], ["camera.orientation=yaw", "cost.gamma=1e-4"],
                                  ["cost.subset=12"]])
def test_the_gains_are_the_reports_traces(sets):
    cfg = load_config(ROOT / "configs/pointcloud.yaml", [*SMALL, "receding.enabled=false",
                                                         *sets])
    scene = build_scene(cfg)
    reports: dict = {}
    result = plan_scene(cfg, scene, reports=reports)
    gain, prior_traces = point_gains(reports, scene.prior)
    ref = {}
    for k in ("optimized", "straight"):
        rep = reports[k]
        assert result[k]["cost"] == rep.cost  # result.json holds these reports
        np.testing.assert_allclose(rep.path, result[k]["path"], rtol=0, atol=0)
        ref[k] = trace_inv_sym3_array(_numpy_information(cfg, scene, rep.path, rep.rotations))
        np.testing.assert_allclose(rep.traces, ref[k], rtol=1e-9)
    np.testing.assert_allclose(gain, ref["optimized"] / ref["straight"], rtol=1e-9)
    np.testing.assert_allclose(prior_traces, trace_inv_sym3_array(scene.prior), rtol=1e-12)
    assert gain.shape == (scene.n_points,)


def test_the_report_information_is_its_traces_and_numpys():
    cfg = load_config(ROOT / "configs/pointcloud.yaml", [*SMALL, "receding.enabled=false"])
    scene = build_scene(cfg)
    planner = Planner(planner_options(cfg), scene.n_points)
    interest = interest_point(cfg.path.interest, scene.points)
    data = planner.data(scene.points, scene.prior, scene.history[-1],
                        np.asarray(cfg.path.goal, float), interest)
    problem, _ = planner.problem_and_solver()
    w = problem.straight_waypoints(data.start, data.goal) + np.array([0.0, 1.5, 0.3] * 2)
    rep = planner.report(w, data, information=True)
    assert planner.report(w, data).information is None  # only where asked for
    Rs = [rotation_numeric(c, interest, cfg.camera.up) for c in rep.path]
    np.testing.assert_allclose(rep.information,
                               _numpy_information(cfg, scene, rep.path, Rs), rtol=1e-9)
    np.testing.assert_allclose(trace_inv_sym3_array(rep.information), rep.traces, rtol=1e-9)
    assert rep.uncertainty == pytest.approx(np.mean(rep.traces), rel=1e-12)


@pytest.mark.slow
def test_the_receding_figure_shows_its_frames_report_numbers(tmp_path, monkeypatch):
    pytest.importorskip("matplotlib")
    from nlpplan.app import plotting
    from nlpplan.app.options import receding_result

    cfg = load_config(ROOT / "configs/pointcloud.yaml", [*SMALL, "receding.trials=1"])
    scene = build_scene(cfg)
    frames: list = []
    receding_result(cfg, scene, frames=frames)
    planned = [f for f in frames if len(f["plan"]) > 2]
    assert len(planned) == 2  # two re-plans of 2 and 1 free waypoints; the goal is not one
    u0 = float(np.mean(trace_inv_sym3_array(frames[0]["prior"])))
    for f in planned:  # each frame's numbers, recomputed (look-at cameras)
        Rs = [rotation_numeric(c, f["interest"], cfg.camera.up) for c in f["plan"]]
        info = f["prior"] + information_from_views(
            cfg.camera.intrinsics(), f["points"], Rs[1:], f["plan"][1:], cfg.camera.sigma)
        np.testing.assert_allclose(f["information"], info, rtol=1e-9)
        assert f["uncertainty"] == pytest.approx(np.mean(trace_inv_sym3_array(info)), 1e-9)
    figures = []
    monkeypatch.setattr(plotting.plt, "close", figures.append)
    assert plotting.write_receding_figure(cfg, scene, frames, tmp_path) == ["receding.png"]
    titles = [ax.get_title() for ax in figures[0].axes if ax.get_title()]
    want = [1.0] + [f["uncertainty"] / u0 for f in planned]
    got = [float(t.split("U/U0 ")[1]) for t in titles if "U/U0" in t]
    assert got == [float(f"{u:.2g}") for u in want]
