"""Kiefer's phi_p criterion (``cost.criterion: phi-p``, ``cost.criterion_p``): the closed
form against numpy eigenvalues, its derivatives against central differences, every solver,
the config and the C export against the Python plan."""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from nlpplan.errors import ConfigError
from nlpplan.model import criteria
from nlpplan.model.camera import Intrinsics, rotation_numeric
from nlpplan.model.information import information_from_views
from nlpplan.planner import Planner, PlannerOptions
from nlpplan.problem import ProblemData, ProblemShape, ViewPathProblem
from nlpplan.solvers import SolverOptions

ROOT = Path(__file__).resolve().parents[2]
UP = np.array([0.0, 0.0, 1.0])
INTR = Intrinsics(500.0, 500.0, 318.0, 243.0, 640.0, 480.0)
N, K = 25, 3


def _sym6(A):
    return np.array([A[0, 0], A[0, 1], A[0, 2], A[1, 1], A[1, 2], A[2, 2]])


@pytest.mark.parametrize("p", [1, 2, 3, 7, 64])
def test_closed_form_matches_the_eigenvalues(p):
    rng = np.random.default_rng(p)
    As = [(lambda M: M @ M.T + s * np.eye(3))(rng.normal(size=(3, 3)) * 10 ** rng.uniform(-2, 4))
          for s in (1e-3, 1.0, 50.0)]
    measure = criteria.measure_of(criteria.criterion_name("phi-p", p))
    got = criteria.point_measure(measure, np.array([_sym6(A) for A in As]))
    ev = [np.linalg.eigvalsh(np.linalg.inv(A)) for A in As]
    # scaled by the largest eigenvalue (e ** 64 underflows for small variances)
    want = [e.max() * (np.sum((e / e.max()) ** p) / 3) ** (1 / p) for e in ev]
    np.testing.assert_allclose(got, want, rtol=1e-10)
    if p == 1:  # a third of the trace
        np.testing.assert_allclose(got, [np.sum(e) / 3 for e in ev], rtol=1e-12)
    if p == 64:  # near the largest variance (E-optimality), within 3^(1/64)
        assert np.all(np.array(got) <= [e.max() for e in ev])
        assert np.all(np.array(got) >= [e.max() / 3 ** (1 / 64) * (1 - 1e-12) for e in ev])


def test_criterion_names_and_bad_p():
    assert criteria.criterion_name("phi-p", 4) == "phi-p:4"
    assert criteria.has_residual("phi-p:4") and criteria.has_lower_bound("phi-p:4")
    for bad in (0, 2.5, 65, "x", True):
        with pytest.raises(ConfigError, match="criterion_p"):
            criteria.criterion_name("phi-p", bad)
    with pytest.raises(ConfigError, match="^criterion must be one of"):
        criteria.measure_of("a-opt:2")


def _data(n=N, seed=2, alpha=1e-6):
    rng = np.random.default_rng(seed)
    X = rng.uniform([-1.5, 3.0, -0.8], [1.5, 5.0, 0.8], (n, 3))
    c = X.mean(0)
    hist = [np.array([3.0, 0.0, 0.2]), np.array([2.0, 0.0, 0.0])]
    L0 = information_from_views(INTR, X, [rotation_numeric(h, c, UP) for h in hist], hist, 1.0)
    return ProblemData(X, L0, hist[-1], [-3.0, 0.2, 0.1], c, alpha=alpha, q=3.0)


def test_derivatives_and_residual_are_exact():
    problem = ViewPathProblem(ProblemShape(N, K, INTR, measure="phi-p:3"))
    data = _data()
    p = problem.pack(data)
    w = problem.straight_waypoints(data.start, data.goal) + np.tile([0.1, -0.4, 0.05], K)
    C = float(problem.cost(w, p)[0])
    r = np.asarray(problem.residual(w, p)).ravel()
    assert np.sum(r ** 2) == pytest.approx(C, rel=1e-12)
    _, g = problem.gradient(w, p)
    H = np.asarray(problem.hessian(w, p))
    h = 1e-5
    E = np.eye(w.size) * h
    g_fd = [(float(problem.cost(w + e, p)[0]) - float(problem.cost(w - e, p)[0])) / (2 * h)
            for e in E]
    np.testing.assert_allclose(np.asarray(g).ravel(), g_fd, rtol=1e-6, atol=1e-12)
    H_fd = np.column_stack([(np.asarray(problem.gradient(w + e, p)[1])
                             - np.asarray(problem.gradient(w - e, p)[1])).ravel() / (2 * h)
                            for e in E])
    np.testing.assert_allclose(H, H_fd, rtol=1e-5, atol=1e-9 * np.abs(H).max())
    # the criterion the problem minimizes is the numpy one of the total information
    _, _, _, _, V, values = problem.evaluate_hard(w, p)
    assert float(V) == pytest.approx(np.mean(np.asarray(values)), rel=1e-12)


SOLVES = [("ipopt", "exact"), ("ipopt", "gauss-newton"), ("lm", "exact"),
          ("lm", "gauss-newton"), ("sqp", "gauss-newton"), ("paper-lm", "gauss-newton")]


def _plan(name, hessian, criterion, data):
    opts = PlannerOptions(intrinsics=INTR, waypoints=K, criterion=criterion, alpha=1e-6,
                          continuation=False, sharpness=0.1,
                          solver=SolverOptions(name=name, hessian=hessian, max_iter=300,
                                               tol=1e-10, compiled=False))
    planner = Planner(opts, N)
    d = planner.data(data.points, data.prior6, data.start, data.goal, data.interest)
    return planner, d, planner.plan(d)


@pytest.mark.slow
def test_every_solver_minimizes_phi_p():
    """Every solver ends at the same phi-p plan, which is better under phi-p than the
    same solver's a-opt plan (the solvers minimize the problem's measure)."""
    data = _data()
    found = {}
    for name, hessian in SOLVES:
        planner, d, sol = _plan(name, hessian, "phi-p:3", data)
        _, _, sol_a = _plan(name, hessian, "a-opt", data)
        rep, rep_a = planner.report(sol.w, d), planner.report(sol_a.w, d)
        assert rep.criterion == "phi-p:3" and sol.improved, name
        assert rep.cost < rep_a.cost * (1 - 1e-2), name
        found[(name, hessian)] = rep.cost
    best = min(found.values())
    for key, c in found.items():
        assert c == pytest.approx(best, rel=1e-8), key


def test_config_phi_p():
    from nlpplan.app.config import config_from_dict
    from nlpplan.app.options import planner_options

    cfg = config_from_dict({"cost": {"criterion": "phi-p", "criterion_p": 4}})
    assert planner_options(cfg).cost.criterion == "phi-p:4"
    with pytest.raises(ConfigError, match="criterion_p"):
        config_from_dict({"cost": {"criterion": "phi-p", "criterion_p": 0}})


@pytest.mark.compiler
@pytest.mark.slow
def test_the_c_export_plans_phi_p_as_python(tmp_path, monkeypatch):
    from nlpplan.app.cli import main
    from nlpplan.app.config import load_config
    from nlpplan.app.options import planner_options
    from nlpplan.app.scene import build_scene
    from nlpplan.codegen import build
    from nlpplan.scenes.scene import interest_point

    compiler = build.find_compiler()
    if compiler is None or shutil.which("make") is None:
        pytest.skip("needs a C compiler and make")
    monkeypatch.setenv("NLPPLAN_CACHE", str(tmp_path / "cache"))
    sets = ["scene.n_points=40", "path.waypoints=3", "solver.name=sqp",
            "solver.hessian=gauss-newton", "cost.criterion=phi-p", "cost.criterion_p=3",
            "cost.alpha=2e-7"]
    out = tmp_path / "planner"
    assert main(["codegen", str(ROOT / "configs/pointcloud.yaml"), "--out", str(out),
                 *[a for s in sets for a in ("--set", s)]]) == 0
    make = subprocess.run(["make", f"CC={compiler}", "PROGRAM=plan_demo"], cwd=out,
                          capture_output=True, text=True)
    assert make.returncode == 0, make.stderr
    run = subprocess.run(["./plan_demo"], cwd=out, capture_output=True, text=True)
    assert run.returncode == 0, run.stderr
    P = np.array([[float(v) for v in line.split()] for line in run.stdout.splitlines()])
    cfg = load_config(ROOT / "configs/pointcloud.yaml", [*sets, "solver.compiled=false"])
    scene = build_scene(cfg)
    planner = Planner(planner_options(cfg), scene.n_points)
    data = planner.data(scene.points, scene.prior, scene.history[-1], cfg.path.goal,
                        interest_point(cfg.path.interest, scene.points))
    sol = planner.plan(data)
    w_line = planner.problem_and_solver()[0].straight_waypoints(data.start, data.goal)
    assert np.max(np.abs(sol.w - w_line)) > 0.1  # a plan, not the line
    np.testing.assert_allclose(P, sol.path, rtol=0, atol=1e-8)
