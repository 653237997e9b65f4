"""Backend options are checked before a solve (through ``make_solver``, the planner and the
CLI): one ``SolverError`` line naming the option, never a CasADi traceback."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

from nlpplan.errors import SolverError
from nlpplan.model.camera import Intrinsics
from nlpplan.problem import ProblemShape, ViewPathProblem
from nlpplan.solvers import SolverOptions, make_solver

ROOT = Path(__file__).resolve().parents[2]
INTR = Intrinsics(520.0, 480.0, 310.0, 250.0, 640.0, 480.0)


@pytest.fixture(scope="module")
def problem():
    return ViewPathProblem(ProblemShape(6, 1, INTR, edge_inset=0.0))


@pytest.mark.parametrize(("name", "options", "match"), [
    ("ipopt", {"foo": 1}, r"SolverOptions\.options\.foo: unknown CasADi ipopt option"),
    ("ipopt", {"ipopt": {"max_iter": 3}}, r"SolverOptions\.options\.ipopt: write IPOPT options as "
                                           r"dotted keys"),
    ("ipopt", {"ipopt.max_iter": 3.5}, r"SolverOptions\.options\.ipopt\.max_iter: expected an "
                                       r"integer"),
    ("ipopt", {"ipopt.max_iter": 2**31}, r"SolverOptions\.options\.ipopt\.max_iter"),
    ("ipopt", {"ipopt.mu_strategy": "bogus"}, r"SolverOptions\.options\.ipopt\.mu_strategy: "
                                              r"expected one of"),
    ("ipopt", {"print_time": 3}, r"SolverOptions\.options\.print_time: expected a boolean"),
    ("sqp", {"foo": 1}, r"SolverOptions\.options\.foo: unknown CasADi sqpmethod option"),
    ("sqp", {"ipopt.max_iter": 3}, r"SolverOptions\.options\.ipopt\.max_iter: an IPOPT option"),
    ("sqp", {"max_iter": "a"}, r"SolverOptions\.options\.max_iter: expected an integer"),
    ("sqp", {"qpsol_options.foo": 1}, r"SolverOptions\.options\.qpsol_options\.foo: unknown qrqp"),
])
def test_bad_backend_options_fail_building_the_solver(problem, name, options, match):
    config = SolverOptions(name=name, hessian="gauss-newton", options=options)
    with pytest.raises(SolverError, match=match) as err:
        make_solver(name, problem, config)
    assert "\n" not in str(err.value)


def _data():
    from nlpplan.model.camera import rotation_numeric
    from nlpplan.model.information import information_from_views
    from nlpplan.problem import ProblemData

    X = np.random.default_rng(1).uniform([-1, 3, -0.5], [1, 4, 0.5], (6, 3))
    c, up = X.mean(0), np.array([0.0, 0.0, 1.0])
    hist = [np.array([3.0, 0.0, 0.2]), np.array([2.0, 0.0, 0.0])]
    L0 = information_from_views(INTR, X, [rotation_numeric(h, c, up) for h in hist], hist, 1.0)
    return ProblemData(X, L0, hist[-1], [-3.0, 0.2, 0.1], c, alpha=1e-6, q=2.0)


@pytest.mark.parametrize(("name", "options"), [("ipopt", {"ipopt.max_iter": 1.0}),
                                               ("sqp", {"max_iter": 1})])
def test_valid_backend_options_reach_the_backend(problem, name, options):
    # 1.0 is normalized to the integer IPOPT needs; the limit of 1 iteration takes effect
    config = SolverOptions(name=name, hessian="gauss-newton", options=options)
    sol = make_solver(name, problem, config).solve(_data())
    assert sol.status.value == "max_iter" and sol.iterations == 1


@pytest.mark.parametrize("value", [0, 2**31, -1, 2.5, True])
def test_max_iter_outside_a_c_int_is_refused(value):
    with pytest.raises(SolverError, match=r"SolverOptions\.max_iter: expected an integer with 1 <= "
                                          r"max_iter <= 2147483647"):
        SolverOptions(max_iter=value)
    assert SolverOptions(max_iter=2**31 - 1).max_iter == 2**31 - 1


@pytest.mark.parametrize("name", ["ipopt", "sqp"])
def test_a_backend_error_left_after_the_checks_is_one_line(problem, name, monkeypatch):
    # e.g. a value CasADi refuses that the option tables allow: CasADi's own text
    text = ("Error in Function::Function for 'x' [IpoptInterface] at .../casadi/core/"
            "function.cpp:250:\n.../casadi/core/generic_type.cpp:120: Assertion \"is_int()\" "
            "failed:\ntype mismatch")

    def refuses(*args, **kw):
        raise RuntimeError(text)

    monkeypatch.setattr(ca, "nlpsol", refuses)
    with pytest.raises(SolverError) as err:
        make_solver(name, problem, SolverOptions(name=name, hessian="gauss-newton"))
    assert "\n" not in str(err.value) and "type mismatch" in str(err.value)


@pytest.mark.parametrize(("sets", "match"), [
    (["solver.options={foo: 1}"], "solver.options.foo: unknown CasADi ipopt option"),
    (["solver.options={ipopt: {max_iter: 3}}"], "solver.options.ipopt: write IPOPT options"),
    (["solver.name=sqp", "solver.hessian=gauss-newton", "solver.options={foo: 1}"],
     "solver.options.foo: unknown CasADi sqpmethod option"),
    (["solver.max_iter=2147483648"], "solver.max_iter: expected an integer with 1 <= "),
])
def test_cli_reports_a_bad_backend_option_in_one_line(tmp_path, sets, match):
    cmd = [sys.executable, "-m", "nlpplan", "run", str(ROOT / "configs/pointcloud.yaml"),
           "--out", str(tmp_path / "run"), "--set", "receding.enabled=false",
           "--set", "scene.n_points=20", "--set", "solver.compiled=false"]
    for s in sets:
        cmd += ["--set", s]
    run = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT, timeout=300)
    assert run.returncode == 2
    lines = run.stderr.strip().splitlines()
    assert len(lines) == 1 and match in lines[0], run.stderr
    assert not (tmp_path / "run" / "result.json").exists()
