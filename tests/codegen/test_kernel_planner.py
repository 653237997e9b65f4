"""The planner on the point kernels (``solver.kernels``, ``codegen.backend``): every solver's
plan equals the plan on CasADi's generated code, on a small scene and on a real map; the
choice of backend and its refusals."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from nlpplan.app.config import load_config
from nlpplan.app.options import planner_options
from nlpplan.app.scene import build_scene
from nlpplan.codegen import build
from nlpplan.codegen.backend import ProblemBuilder, kernel_gap
from nlpplan.errors import ConfigError
from nlpplan.planner import Planner
from nlpplan.scenes.scene import interest_point

ROOT = Path(__file__).resolve().parents[2]
COMPILER = build.find_compiler()
requires_cc = pytest.mark.skipif(COMPILER is None,
                                 reason="no C compiler (cc, gcc, clang or $CC) on PATH")
SOLVERS = [("ipopt", "exact"), ("ipopt", "gauss-newton"), ("lm", "exact"),
           ("lm", "gauss-newton"), ("sqp", "gauss-newton"), ("paper-lm", "gauss-newton")]
SCENES = {
    "pointcloud": ("pointcloud.yaml", ["scene.n_points=45", "path.waypoints=3"]),
    # a real map (2,122 points), planned on its 300 most uncertain points, reported on all;
    # with its default visibility model, the learned one (the points' fitted parameters)
    "crane_mast": ("crane_mast.yaml", ["cost.subset=300", "path.waypoints=3",
                                       "output.figures=false"]),
}


@pytest.fixture(scope="module", autouse=True)
def cache(tmp_path_factory):
    folder = tmp_path_factory.mktemp("nlpplan-cache")
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("NLPPLAN_CACHE", str(folder))
        yield folder


@pytest.fixture(scope="module")
def scenes():
    out = {}
    for name, (file, overrides) in SCENES.items():
        cfg = load_config(ROOT / "configs" / file, overrides)
        out[name] = (cfg, build_scene(cfg))
    return out


@pytest.fixture(scope="module")
def builders():
    return {}


def plan(cfg, scene, kernels: bool, builders: dict):
    """The plan of ``cfg`` with ``solver.kernels`` (builders shared per setting, so each
    compiled shape is built once per module)."""
    c = cfg.with_overrides({"solver.kernels": kernels})
    key = (kernels, c.solver.name, c.solver.hessian, c.name)
    opts = planner_options(c)
    builder = builders.setdefault((kernels, c.name), ProblemBuilder(kernels, None))
    planner = Planner(opts, scene.n_points, builder=builder)
    backend = builder.backend(planner.shape(c.path.waypoints), "known")
    assert backend == ("kernels" if kernels else "casadi"), key
    data = planner.data(scene.points, scene.prior, scene.history[-1], c.path.goal,
                        interest_point(c.path.interest, scene.points),
                        start_rotation=scene.history_rotations[-1], **scene.visibility_data())
    return planner, data, planner.plan(data)


@pytest.mark.compiler
@pytest.mark.slow
@requires_cc
@pytest.mark.parametrize("scene_name", list(SCENES))
@pytest.mark.parametrize("name,hessian", SOLVERS)
def test_every_solver_plans_on_kernels_as_on_casadis_code(scenes, builders, scene_name, name,
                                                          hessian):
    """The whole pipeline (bound, solve, continuation, guard, report) on the kernels returns
    the plan on CasADi's generated code to 1e-8, with the same iterations and hard cost."""
    cfg, scene = scenes[scene_name]
    cfg = cfg.with_overrides({"solver.name": name, "solver.hessian": hessian})
    pa, data, a = plan(cfg, scene, False, builders)
    pb, _, b = plan(cfg, scene, True, builders)
    # Gauss-Newton's linear convergence on the learned crane mast (lm and sqp: 60-120
    # iterations of steps shrinking by a constant factor) stops a few rounding-sized steps
    # apart (121 against 116 measured; every evaluation agreeing to 1e-15), and so may stop
    # on the tolerance on one backend and on a stall below acceptable_tol on the other (lm:
    # 125 against 120, the plans 2.4e-8 apart): the plans and costs below still agree; the
    # quickly converging solves take the same iterations and end the same way
    if a.iterations <= 50:
        assert a.status == b.status
        assert a.iterations == b.iterations
    else:
        assert {a.status.value, b.status.value} <= {"success", "acceptable"}, (a.status,
                                                                              b.status)
        assert abs(a.iterations - b.iterations) <= 0.05 * a.iterations
    scale = max(1.0, float(np.max(np.abs(a.w))))
    assert np.max(np.abs(a.w - b.w)) <= 1e-8 * scale
    ra, rb = pa.report(a.w, data), pb.report(b.w, data)
    # the hard cost is not stationary at the smooth plan: plans 1e-8 apart (sqp: 3.7e-8
    # measured) give hard costs about 1e-9 apart; the same steps give rounding
    hard_tol = 1e-10 if a.iterations == b.iterations else 1e-8
    assert abs(ra.cost - rb.cost) <= hard_tol * abs(ra.cost)
    assert abs(a.cost - b.cost) <= 1e-9 * abs(a.cost)


def test_the_backend_follows_the_options_and_refuses_what_the_kernels_lack(scenes):
    cfg, scene = scenes["pointcloud"]
    shape = Planner(planner_options(cfg), scene.n_points).shape(3)
    assert kernel_gap(shape, "known") is None
    assert "known poses" in kernel_gap(shape, "estimated")
    assert ProblemBuilder(False, None).backend(shape, "known") == "casadi"
    assert ProblemBuilder(None, False).backend(shape, "known") == "vm"
    assert ProblemBuilder(None, None).backend(shape, "estimated") == "casadi"
    with pytest.raises(ConfigError, match="do not cover cost.poses 'estimated'"):
        ProblemBuilder(True, None).backend(shape, "estimated")
    with pytest.raises(ConfigError, match="needs compiled C"):
        ProblemBuilder(True, False).backend(shape, "known")
    yaw = Planner(planner_options(cfg.with_overrides({"camera.orientation": "yaw"})),
                  scene.n_points).shape(3)
    assert "look-at" in kernel_gap(yaw, "known")
    real, real_scene = scenes["crane_mast"]  # learned by default (a COLMAP map)
    learned = Planner(planner_options(real), real_scene.n_points).shape(3)
    assert learned.learned and kernel_gap(learned, "known") is None


@pytest.mark.compiler
@requires_cc
def test_an_interrupt_inside_a_kernel_evaluation_stops_the_solve_without_a_traceback(
        scenes, builders, monkeypatch, capfd):
    # IPOPT calls the kernels through a casadi.Callback: an interrupt raised there (the
    # command line's SIGINT / SIGTERM handlers raise in whatever code runs) must reach the
    # caller as the interrupt, not as CasADi's evaluation error with a printed traceback
    from nlpplan.codegen.kernels import problem as kp

    cfg, scene = scenes[next(iter(SCENES))]
    cfg = cfg.with_overrides({"solver.name": "ipopt", "solver.hessian": "exact"})
    original, calls = kp._Core.gradient, []

    def interrupted(self, x, outs):
        calls.append(1)
        if len(calls) == 3:
            raise KeyboardInterrupt
        return original(self, x, outs)

    monkeypatch.setattr(kp._Core, "gradient", interrupted)
    with pytest.raises(KeyboardInterrupt):
        plan(cfg, scene, True, builders)
    assert len(calls) == 3
    assert "Traceback" not in capfd.readouterr().err
