"""Compiled problems (``solver.compiled``), the compile cache, and the embedded C export."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import warnings
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

from nlpplan import codegen
from nlpplan.app.cli import main
from nlpplan.app.config import load_config
from nlpplan.app.options import planner_options
from nlpplan.app.scene import build_scene
from nlpplan.codegen import build
from nlpplan.codegen.compiled import CORE_FUNCTIONS, CompiledProblem, compile_problem
from nlpplan.model.camera import Intrinsics, rotation_numeric
from nlpplan.model.information import information_from_views
from nlpplan.model.obstacles import build_obstacles
from nlpplan.planner import Planner
from nlpplan.problem import ProblemData, ProblemShape, ViewPathProblem
from nlpplan.scenes.scene import interest_point

ROOT = Path(__file__).resolve().parents[2]
UP = np.array([0.0, 0.0, 1.0])
INTR = Intrinsics(520.0, 480.0, 310.0, 250.0, 640.0, 480.0, k1=-0.05, k2=0.01)
OBSTACLES = build_obstacles([
    {"kind": "sphere", "center": [1.0, 0.2, 0.0], "radius": 0.5, "margin": 0.4},
    {"kind": "box", "lower": [-2.0, 1.5, -1.0], "upper": [-1.0, 2.0, 1.0], "margin": 0.3,
     "hard": True},
])
COMPILER = build.find_compiler()
requires_cc = pytest.mark.skipif(COMPILER is None,
                                 reason="no C compiler (cc, gcc, clang or $CC) on PATH")
SMALL = ["scene.n_points=40", "path.waypoints=3"]


@pytest.fixture(scope="module", autouse=True)
def cache(tmp_path_factory):
    """A fresh compile cache for this module (never the user's)."""
    folder = tmp_path_factory.mktemp("nlpplan-cache")
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("NLPPLAN_CACHE", str(folder))
        yield folder


def scene_data(n=40, seed=3, alpha=1e-7):
    rng = np.random.default_rng(seed)
    X = rng.uniform([-1.5, 3.0, -0.8], [1.5, 5.0, 0.8], (n, 3))
    c = X.mean(0)
    hist = [np.array([3.0, 0.0, 0.2]), np.array([2.0, 0.0, 0.0])]
    L0 = information_from_views(INTR, X, [rotation_numeric(h, c, UP) for h in hist], hist, 1.0)
    return ProblemData(X, L0, hist[-1], [-3.0, 0.2, 0.1], c, alpha=alpha, q=3.0, beta=0.5)


@pytest.fixture(scope="module")
def problem():
    return ViewPathProblem(ProblemShape(40, 3, INTR, obstacles=OBSTACLES, edge_inset=0.0))


def random_inputs(problem, rng):
    """Waypoints scattered around the straight path and perturbed parameters."""
    data = scene_data()
    w = problem.straight_waypoints(data.start, data.goal) + rng.normal(0, 0.4, 9)
    p = problem.pack(data)
    p[:120] += rng.normal(0, 0.05, 120)  # the points
    return ca.DM(w), ca.DM(p)


def outputs(f, *args):
    return [np.asarray(v) for v in f.call(list(args))]


def assert_close(a, b, rtol):
    for x, y in zip(a, b, strict=True):
        scale = max(float(np.max(np.abs(y))), 1e-300) if y.size else 1.0
        assert np.max(np.abs(x - y), initial=0.0) <= rtol * scale


# ------------------------------------------------------------------ structured Hessians
def test_structured_hessians_equal_casadi_ad(problem):
    """The problem's structured exact Hessian equals AD through the map, and its
    constraint Hessian the Hessian of lam . e, on random inputs."""
    rng = np.random.default_rng(0)
    lam = ca.MX.sym("lam", problem.n_constraints)
    w, p = problem.w_sym, problem.p_sym
    ad = ca.Function("ad", [w, p, lam], [ca.hessian(problem.C_expr, w)[0],
                                         ca.hessian(ca.dot(lam, problem.e_expr), w)[0]])
    for _ in range(3):
        wv, pv = random_inputs(problem, rng)
        lv = ca.DM(rng.uniform(0, 1, problem.n_constraints))
        Hf_ad, Hc_ad = outputs(ad, wv, pv, lv)
        assert_close(outputs(problem.hessian, wv, pv), [Hf_ad], 1e-12)
        assert_close(outputs(problem.constraint_hessian, wv, pv, lv), [Hc_ad], 1e-12)


# ------------------------------------------------------------------ compiled functions
@pytest.mark.compiler
@requires_cc
def test_compiled_functions_agree_with_the_virtual_machine(problem):
    cp = compile_problem(problem, True)
    assert isinstance(cp, CompiledProblem)
    rng = np.random.default_rng(1)
    for _ in range(3):
        wv, pv = random_inputs(problem, rng)
        for name in CORE_FUNCTIONS:
            assert_close(outputs(getattr(cp, name), wv, pv),
                         outputs(getattr(problem, name), wv, pv), 1e-12)
        assert_close(outputs(cp.hessian, wv, pv), outputs(problem.hessian, wv, pv), 1e-12)
    # Everything else is the symbolic problem's.
    assert cp.shape == problem.shape and cp.layout is problem.layout
    assert cp.C_expr is problem.C_expr and cp.n_constraints == problem.n_constraints


def _cfg(*extra):
    return load_config(ROOT / "configs/pointcloud.yaml", [*SMALL, *extra])


def _plan(cfg):
    scene = build_scene(cfg)
    planner = Planner(planner_options(cfg), scene.n_points)
    data = planner.data(scene.points, scene.prior, scene.history[-1], cfg.path.goal,
                        interest_point(cfg.path.interest, scene.points))
    return planner, planner.plan(data)


@pytest.mark.compiler
@requires_cc
@pytest.mark.parametrize("solver,hessian,tol", [("sqp", "gauss-newton", 1e-12),
                                                ("lm", "gauss-newton", 1e-12),
                                                ("ipopt", "exact", 1e-8),
                                                ("ipopt", "gauss-newton", 1e-12)])
def test_compiled_plan_equals_the_virtual_machine_plan(solver, hessian, tol):
    """Same solver, same start: the compiled plan is the VM plan (bitwise where the
    functions are the same; the exact Hessian is assembled differently, to rounding).
    CasADi's generated code (the point kernels against it: test_kernel_planner)."""
    runs = {}
    for compiled in (False, True):
        cfg = _cfg(f"solver.name={solver}", f"solver.hessian={hessian}",
                   f"solver.compiled={str(compiled).lower()}", "solver.kernels=false")
        planner, sol = _plan(cfg)
        problem, _ = planner.problem_and_solver()
        assert isinstance(problem, CompiledProblem) == compiled
        assert sol.status.converged
        runs[compiled] = sol
    np.testing.assert_allclose(runs[True].path, runs[False].path, rtol=0, atol=tol * 10)
    assert runs[True].cost == pytest.approx(runs[False].cost, rel=tol)


@pytest.mark.compiler
@requires_cc
def test_second_build_of_a_shape_compiles_nothing(monkeypatch):
    shape = ProblemShape(12, 2, INTR, edge_inset=0.0)
    first = compile_problem(ViewPathProblem(shape), None)  # None: compile where possible
    assert isinstance(first, CompiledProblem)
    first.hessian  # noqa: B018 (compiles the exact Hessian's library too)

    def no_compiler(*args, **kw):
        raise AssertionError("the compiler ran on a cache hit")

    monkeypatch.setattr(build, "compile_shared", no_compiler)
    n = len(build.BUILD_LOG)
    again = compile_problem(ViewPathProblem(shape), True, exact_hessian=True)
    hits = build.BUILD_LOG[n:]
    assert [r.group for r in hits] == ["core", "exact"]
    assert not any(r.compiled for r in hits) and again.compile_time_s == 0.0
    assert {r.key for r in hits} == {r.key for r in first.records}
    entry = build.cache_root() / hits[0].key
    assert sorted(p.name for p in entry.iterdir()) == ["core.so", "info.json"]


def test_prune_removes_only_long_unused_entries(tmp_path, monkeypatch):
    monkeypatch.setenv("NLPPLAN_CACHE", str(tmp_path))
    (tmp_path / build.CACHE_MARKER).write_text("")
    names = ("a" * 20, "b" * 20, f".{'c' * 20}.tmp-1")
    old, new, tmp = (tmp_path / n for n in names)
    for folder in (old, new, tmp):
        folder.mkdir()
        (folder / "info.json").write_text(json.dumps({"key": folder.name}))
    month = 31 * 86400
    os.utime(old / "info.json", (0, os.path.getmtime(old) - month))
    os.utime(tmp, (0, os.path.getmtime(tmp) - 2 * 86400))
    assert sorted(p.name for p in build.prune_cache()) == [names[2], names[0]]
    assert sorted(p.name for p in tmp_path.iterdir()) == [build.CACHE_MARKER, names[1]]


def test_cache_key_depends_on_what_generated_the_code():
    key = build.library_key
    base = key("shape", "core", ["cost"], "/usr/bin/cc")
    assert base == key("shape", "core", ["cost"], "/usr/bin/cc")
    assert len({base, key("other", "core", ["cost"], "/usr/bin/cc"),
                key("shape", "exact", ["cost"], "/usr/bin/cc"),
                key("shape", "core", ["cost", "residual"], "/usr/bin/cc")}) == 4
    shape = ProblemShape(12, 2, INTR, edge_inset=0.0)
    assert shape.key() != ProblemShape(12, 3, INTR, edge_inset=0.0).key()
    assert shape.key() != ProblemShape(12, 2, INTR, obstacles=OBSTACLES, edge_inset=0.0).key()


@pytest.mark.compiler
@requires_cc
def test_a_concurrent_build_of_the_same_library_is_reused(monkeypatch):
    """Two processes compiling one shape: the loser of the atomic rename takes the
    winner's library and leaves no temporary folder behind."""
    x = ca.SX.sym("x", 2)
    f = ca.Function("race_f", [x], [ca.sumsqr(x)])
    real = build.compile_shared
    root = build.cache_root()

    def rival_finishes_first(compiler, source, target):
        seconds = real(compiler, source, target)
        rival = root / target.parent.name.split(".tmp-")[0].lstrip(".")
        shutil.copytree(target.parent, rival)  # the other process's complete entry
        return seconds

    monkeypatch.setattr(build, "compile_shared", rival_finishes_first)
    rec = build.build_library("race", ["race_f"], lambda: [f], "race-shape", COMPILER)
    assert rec.path.is_file() and rec.path.parent == root / rec.key
    assert not [p for p in root.iterdir() if ".tmp-" in p.name]
    assert float(build.load(rec, "race_f")(ca.DM([3, 4]))) == 25.0


def test_without_a_compiler_the_virtual_machine_runs_with_one_warning(monkeypatch, problem):
    from nlpplan.codegen import compiled as module

    monkeypatch.setattr(build, "find_compiler", lambda: None)
    monkeypatch.setattr(module, "_warned", set())
    with pytest.warns(RuntimeWarning, match="no C compiler"):
        assert compile_problem(problem, True) is problem
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert compile_problem(problem, None) is problem  # warned once per process
        assert compile_problem(problem, False) is problem


def test_a_failing_compiler_falls_back_to_the_virtual_machine(monkeypatch):
    from nlpplan.codegen import compiled as module

    def fails(compiler, source, target):
        raise build.CompileError("C compiler failed (test)")

    monkeypatch.setattr(build, "find_compiler", lambda: "/usr/bin/cc")
    monkeypatch.setattr(build, "compiler_identity", lambda compiler: "test cc")
    monkeypatch.setattr(build, "compile_shared", fails)
    monkeypatch.setattr(module, "_warned", set())
    problem = ViewPathProblem(ProblemShape(7, 1, INTR, edge_inset=0.0))
    with pytest.warns(RuntimeWarning, match="compilation failed"):
        assert compile_problem(problem, None) is problem
    assert not [p for p in build.cache_root().iterdir() if ".tmp-" in p.name]


def test_compiler_is_found_without_a_shell(monkeypatch):
    monkeypatch.setenv("CC", "gcc -O3; rm -rf /")  # never a command line
    found = build.find_compiler()
    assert found is None or (os.path.isabs(found) and " " not in found)
    assert "-O3" not in build.FLAGS and list(build.FLAGS)[:2] == ["-O2", "-ffp-contract=off"]


# ------------------------------------------------------------------ embedded export
@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    if COMPILER is None or shutil.which("make") is None:
        pytest.skip("needs a C compiler and make")
    cfg = _cfg("solver.name=sqp", "solver.hessian=gauss-newton")
    out = tmp_path_factory.mktemp("export") / "planner"
    assert main(["codegen", str(ROOT / "configs/pointcloud.yaml"), "--out", str(out),
                 *[a for s in [*SMALL, "solver.name=sqp", "solver.hessian=gauss-newton"]
                   for a in ("--set", s)]]) == 0
    make = subprocess.run(["make", f"CC={COMPILER}", "PROGRAM=plan_demo"], cwd=out,
                          capture_output=True, text=True)
    assert make.returncode == 0, make.stderr
    return cfg, out


@pytest.mark.compiler
def test_export_builds_and_prints_the_python_sqp_plan(exported):
    cfg, out = exported
    run = subprocess.run(["./plan_demo"], cwd=out, capture_output=True, text=True)
    assert run.returncode == 0, run.stderr
    assert run.stderr.startswith("converged")
    P = np.array([[float(v) for v in line.split()] for line in run.stdout.splitlines()])
    _, sol = _plan(cfg.with_overrides({"solver.compiled": False}))
    assert P.shape == sol.path.shape == (cfg.path.waypoints + 2, 3)
    np.testing.assert_allclose(P, sol.path, rtol=0, atol=1e-8)


@pytest.mark.compiler
def test_export_links_no_casadi_or_python_and_runs_on_a_small_stack(exported):
    _, out = exported
    files = {p.name for p in out.iterdir()}
    assert {"nlpplan_generated.c", "nlpplan_generated.h", "nlpplan_planner.h",
            "nlpplan_planner.c", "example.c", "Makefile", "nlpplan_scene.txt",
            "export.json"} <= files
    if shutil.which("ldd"):
        libs = subprocess.run(["ldd", str(out / "plan_demo")], capture_output=True,
                              text=True).stdout.lower()
        assert "casadi" not in libs and "python" not in libs and "ipopt" not in libs
    # Work arrays on the heap: a 256 kB stack is plenty.
    small = subprocess.run(["sh", "-c", "ulimit -s 256 && ./plan_demo"], cwd=out,
                           capture_output=True, text=True)
    assert small.returncode == 0, small.stderr


@pytest.mark.compiler
def test_export_rejects_bad_input_files(exported, tmp_path):
    _, out = exported
    text = (out / "nlpplan_scene.txt").read_text().splitlines()
    bad = tmp_path / "bad.txt"
    n_line = next(i for i, line in enumerate(text) if line.startswith("nlpplan-scene ")) + 1
    bad.write_text("\n".join(text[:n_line] + ["41 3"] + text[n_line + 1:]))
    run = subprocess.run([str(out / "plan_demo"), str(bad)], capture_output=True, text=True)
    assert run.returncode == 1 and "exported for N = 40, K = 3" in run.stderr
    prior0 = n_line + 1 + 40  # the first prior line: make it indefinite
    bad.write_text("\n".join(text[:prior0] + ["-1 0 0 1 0 1"] + text[prior0 + 1:]))
    run = subprocess.run([str(out / "plan_demo"), str(bad)], capture_output=True, text=True)
    assert run.returncode == 1 and "bad input" in run.stderr


def test_codegen_command_reports_bad_input_in_one_line(capsys, tmp_path):
    assert main(["codegen", str(tmp_path / "missing.yaml"), "--out", str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "not found" in err
    assert not (tmp_path / "x").exists()


def test_codegen_package_exports():
    assert codegen.compile_problem is compile_problem
    assert codegen.cache_root() == Path(os.environ["NLPPLAN_CACHE"])


# ------------------------------------------------------------------ criteria and weights
@pytest.mark.compiler
@requires_cc
@pytest.mark.parametrize("measure", ["trace", "logdet"])
def test_compiled_functions_agree_for_each_measure_and_point_weights(measure):
    """The compiled Functions of a non-default measure, at point weights with zeros and a
    normalizer other than N, equal the virtual machine's."""
    problem = ViewPathProblem(ProblemShape(40, 3, INTR, measure=measure, edge_inset=0.0))
    cp = compile_problem(problem, True, exact_hessian=True)
    rng = np.random.default_rng(4)
    lay = problem.layout.slices
    names = CORE_FUNCTIONS if measure == "trace" else ("cost", "gradient", "constraints",
                                                       "evaluate_hard")
    for _ in range(2):
        wv, pv = random_inputs(problem, rng)
        pn = np.asarray(pv).ravel()
        pn[lay["rho"]] = rng.uniform(0, 2, 40) * (rng.uniform(size=40) > 0.3)
        pn[lay["n_eff"]] = 17.5
        pv = ca.DM(pn)
        for name in names:
            assert_close(outputs(getattr(cp, name), wv, pv),
                         outputs(getattr(problem, name), wv, pv), 1e-12)
        assert_close(outputs(cp.hessian, wv, pv), outputs(problem.hessian, wv, pv), 1e-12)


@pytest.fixture(scope="module")
def exported_relative(tmp_path_factory):
    if COMPILER is None or shutil.which("make") is None:
        pytest.skip("needs a C compiler and make")
    sets = [*SMALL, "solver.name=sqp", "solver.hessian=gauss-newton",
            "cost.criterion=relative-a", "cost.alpha=1e-6"]
    out = tmp_path_factory.mktemp("export-relative") / "planner"
    assert main(["codegen", str(ROOT / "configs/pointcloud.yaml"), "--out", str(out),
                 *[a for s in sets for a in ("--set", s)]]) == 0
    make = subprocess.run(["make", f"CC={COMPILER}", "PROGRAM=plan_demo"], cwd=out,
                          capture_output=True, text=True)
    assert make.returncode == 0, make.stderr
    return _cfg(*sets[len(SMALL):]), out


def _scene_with_weights(out: Path, tmp_path: Path, weights, n_eff: float) -> Path:
    """The export's scene file with other point weights and normalizer."""
    text = (out / "nlpplan_scene.txt").read_text().splitlines()
    head = next(i for i, line in enumerate(text) if line.startswith("nlpplan-scene ")) + 1
    n = int(text[head].split()[0])
    first = head + 1 + 2 * n  # after the points and the priors
    n_eff_line = first + n + 4  # after the weights, start, goal, interest and scalars
    lines = text[:first] + [repr(float(v)) for v in weights] + text[first + n:n_eff_line] \
        + [repr(float(n_eff))] + text[n_eff_line + 1:]
    path = tmp_path / "weighted.txt"
    path.write_text("\n".join(lines) + "\n")
    return path


@pytest.mark.compiler
@pytest.mark.slow
@pytest.mark.parametrize("weighted", [False, True])
def test_export_plans_relative_a_as_python(exported_relative, tmp_path, weighted):
    """The exported relative-a planner (criterion weights computed in C from the prior,
    times the caller's point weights) prints the Python SQP plan."""
    import dataclasses

    cfg, out = exported_relative
    scene = build_scene(cfg.with_overrides({"solver.compiled": False}))
    planner = Planner(planner_options(cfg.with_overrides({"solver.compiled": False})),
                      scene.n_points)
    data = planner.data(scene.points, scene.prior, scene.history[-1], cfg.path.goal,
                        interest_point(cfg.path.interest, scene.points))
    args = ["./plan_demo"]
    if weighted:
        rng = np.random.default_rng(8)
        mask = rng.uniform(0.5, 2.0, scene.n_points) * (rng.uniform(size=scene.n_points) > 0.25)
        data = dataclasses.replace(data, point_weights=mask, n_effective=31.0)
        args.append(str(_scene_with_weights(out, tmp_path, mask, 31.0)))
    run = subprocess.run(args, cwd=out, capture_output=True, text=True)
    assert run.returncode == 0, run.stderr
    P = np.array([[float(v) for v in line.split()] for line in run.stdout.splitlines()])
    sol = planner.plan(data)
    assert sol.status.converged
    w_line = planner.problem_and_solver()[0].straight_waypoints(data.start, data.goal)
    assert np.max(np.abs(sol.w - w_line)) > 0.3  # a plan, not the line
    np.testing.assert_allclose(P, sol.path, rtol=0, atol=1e-8)


def test_export_refuses_d_opt(tmp_path):
    from nlpplan.codegen.export import export_planner
    from nlpplan.errors import SolverError
    from nlpplan.solvers import SolverOptions

    problem = ViewPathProblem(ProblemShape(40, 3, INTR, measure="logdet", edge_inset=0.0))
    with pytest.raises(SolverError, match="d-opt.*no"):
        export_planner(problem, scene_data(), SolverOptions(name="sqp"), tmp_path / "x",
                       name="t", bound_kind="none", criterion="d-opt")


@pytest.mark.parametrize("criterion", ["a-opt", "relative-a"])
def test_export_bounds_equal_the_planner_bounds(criterion):
    """``nlpplan_bounds`` (generated to C) computes both ellipsoid bounds as
    ``Planner.bounds``, with the criterion's weights from ``nlpplan_weights``."""
    from nlpplan.codegen.export import bounds_function, weights_function

    cfg = _cfg(f"cost.criterion={criterion}", "solver.compiled=false")
    scene = build_scene(cfg)
    planner = Planner(planner_options(cfg), scene.n_points)
    data = planner.data(scene.points, scene.prior, scene.history[-1], cfg.path.goal,
                        interest_point(cfg.path.interest, scene.points))
    problem = ViewPathProblem(planner.shape(cfg.path.waypoints))
    p = problem.pack(data)
    rho = weights_function(scene.n_points, criterion)(data.prior6.reshape(-1),
                                                      np.ones(scene.n_points))
    p[problem.layout.slices["rho"]] = np.asarray(rho).ravel()
    paper, tight, _ = (float(v) for v in bounds_function(problem)(p))
    expect = planner.bounds(data)
    assert paper == pytest.approx(expect["paper"], rel=1e-12)
    assert tight == pytest.approx(expect["tight"], rel=1e-12)
