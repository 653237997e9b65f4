"""A session's re-plan of the same K reuses the previous solve's result (``Planner.plan``'s
``warm``: LM's damping and last Hessian) and plans what a cold solve from the same start
plans; a plan of another K does not take it."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from nlpplan.app.config import load_config
from nlpplan.app.options import planner_options, session_from_config
from nlpplan.app.scene import build_scene
from nlpplan.loop.session import _keypoints
from nlpplan.loop.sources import SimulatedImages
from nlpplan.planner import Planner

ROOT = Path(__file__).resolve().parents[2]


def _config(*overrides):
    return load_config(ROOT / "configs/pointcloud.yaml",
                       ["scene.n_points=30", "path.waypoints=2", "output.figures=false",
                        "solver.compiled=false", "solver.name=lm", "solver.hessian=exact",
                        "solver.tol=1e-10", "visibility.model=fov", *overrides])


def _session(cfg, monkeypatch):
    """The session of ``cfg`` after its history images, its source and the list every
    ``Planner.plan`` call appends ``(planner, data, w0, warm, keywords, result)`` to."""
    scene = build_scene(cfg)
    po = planner_options(cfg)
    source = SimulatedImages(scene.points_true, po.intrinsics, po.sigma, 0)
    s = session_from_config(cfg)
    calls = []
    plan = Planner.plan

    def spy(self, data, w0=None, warm=None, **kw):
        sol = plan(self, data, w0, warm=warm, **kw)
        calls.append((self, data, np.array(w0), warm, kw, sol))
        return sol

    monkeypatch.setattr(Planner, "plan", spy)
    images = source.capture_history(scene.history_rotations, scene.history, 1)
    for k, (R, p, (obs, mask)) in enumerate(zip(scene.history_rotations, scene.history,
                                                images, strict=True)):
        s.add_image(("history", k), R, p, _keypoints(obs, mask), known=True)
    return scene, source, s, calls, plan


def test_a_replan_of_the_same_k_is_warm_and_plans_the_cold_solves_path(monkeypatch):
    # the fixed horizon: K from the distance to the goal, the same from the same centre
    cfg = _config("receding.horizon=fixed", "receding.spacing=2.0")
    scene, source, s, calls, plan = _session(cfg, monkeypatch)
    first = s.plan()
    # one more image from the same centre: the same K, a changed map
    obs, mask = source.capture(scene.history_rotations[-1], scene.history[-1], 1, 1)
    s.add_image(("again", 0), scene.history_rotations[-1], scene.history[-1],
                _keypoints(obs, mask), known=True)
    second = s.plan()
    assert first.n_free == second.n_free == 2
    assert calls[0][3] is None and calls[1][3] is calls[0][5]
    assert calls[1][5].extra["warm"] is True
    # the cold solve from the same start on the same data plans the same path
    planner, data, w0, _, kw, warm_sol = calls[1]
    cold = plan(planner, data, w0, **kw)
    assert cold.extra["warm"] is False
    np.testing.assert_allclose(warm_sol.w, cold.w, atol=1e-6)
    np.testing.assert_allclose(second.path[1:-1].ravel(), cold.w, atol=1e-6)


def test_a_plan_of_another_k_is_cold(monkeypatch):
    scene, source, s, calls, _ = _session(_config(), monkeypatch)  # the shrinking horizon
    first = s.plan()
    R, nxt = first.rotations[1], first.path[1]
    obs, mask = source.capture(R, nxt, 1, 1)
    s.add_image(("step", 1), R, nxt, _keypoints(obs, mask), known=True)
    second = s.plan()
    assert (first.n_free, second.n_free) == (2, 1)
    assert calls[0][3] is None and calls[1][3] is None
