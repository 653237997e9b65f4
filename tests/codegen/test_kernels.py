"""Point kernels (``codegen.kernels``): the generated SIMD C against CasADi's generated code
and its virtual machine, one compiled shape for every point count, and plans with them."""

from __future__ import annotations

import ctypes
import dataclasses

import casadi as ca
import numpy as np
import pytest

from nlpplan.codegen import build
from nlpplan.codegen.compiled import CompiledProblem
from nlpplan.codegen.kernels.library import KernelLibrary, kernel_isa
from nlpplan.codegen.kernels.problem import PointKernels
from nlpplan.codegen.kernels.source import PRELUDE, check_supported
from nlpplan.errors import ConfigError
from nlpplan.model.camera import Intrinsics, rotation_numeric
from nlpplan.model.information import information_from_views
from nlpplan.model.obstacles import build_obstacles
from nlpplan.problem import ProblemData, ProblemShape, ViewPathProblem
from nlpplan.solvers import make_solver
from nlpplan.solvers.base import SolverOptions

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
N = 37  # not a multiple of the 8 lanes: the last block is padded
FUNCTIONS = ("cost", "residual", "residual_jac", "gradient", "gn_hessian", "hessian",
             "constraints", "evaluate_hard", "constraint_hessian")


@pytest.fixture(scope="module", autouse=True)
def cache(tmp_path_factory):
    folder = tmp_path_factory.mktemp("nlpplan-cache")
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("NLPPLAN_CACHE", str(folder))
        yield folder


def scene_data(n=N, seed=3, weights=False):
    """Points before two history cameras (some outside their images: every visibility
    logistic in both of its branches), a distorted camera, soft and hard obstacles."""
    rng = np.random.default_rng(seed)
    X = rng.uniform([-2.5, 3.0, -1.2], [2.5, 5.0, 1.2], (n, 3))
    c = X.mean(0)
    hist = [np.array([3.0, 0.0, 0.2]), np.array([2.0, 0.0, 0.0])]
    L0 = information_from_views(INTR, X, [rotation_numeric(h, c, UP) for h in hist], hist, 1.0,
                                visibility="all")
    rho = rng.uniform(0.2, 2.0, n) if weights else None
    if weights:
        rho[[0, 5, n - 1]] = 0.0  # masked points, one in the padded last block
    return ProblemData(X, L0, hist[-1], [-3.0, 0.2, 0.1], c, alpha=1e-3, q=3.0, beta=0.5,
                       sharpness=0.05, point_weights=rho,
                       n_effective=float(n - 3) if weights else None)


def shape(n=N):
    # without the interest clearance (its test: the clearance in the frame)
    return ProblemShape(n, 3, INTR, obstacles=OBSTACLES, interest_margin=0.0)


def learned_shape(n=N):
    return dataclasses.replace(shape(n), visibility_model="learned")


def learned_data(n=N, seed=3, weights=False):
    """``scene_data`` with the learned model's parameters: observing directions towards the
    cameras' side, intercepts and coefficients spread so that the detection probabilities
    matter (``test_learned_kernels_equal_casadis_generated_code`` checks it)."""
    rng = np.random.default_rng(seed + 100)
    d = rng.normal(size=(n, 3)) + [0.0, -2.0, 0.0]
    params = np.column_stack([d / np.linalg.norm(d, axis=1)[:, None],
                              rng.uniform(-1, 2, n), rng.uniform(0.5, 3, n),
                              np.log(rng.uniform(2, 6, n)), rng.uniform(0.1, 1, n)])
    return dataclasses.replace(scene_data(n, seed, weights), visibility_params=params,
                               visibility_globals=(0.4, 1.5))


@pytest.fixture(scope="module")
def learned_kernels():
    if COMPILER is None:
        pytest.skip("no C compiler")
    return PointKernels(learned_shape(), COMPILER)


@pytest.fixture(scope="module")
def kernels():
    if COMPILER is None:
        pytest.skip("no C compiler")
    return PointKernels(shape(), COMPILER)


def values(f, w, p, *more):
    return [np.asarray(v, dtype=float).ravel(order="F")
            for v in f.call([ca.DM(w), ca.DM(p), *[ca.DM(m) for m in more]])]


def assert_close(a, b, rtol):
    for x, y in zip(a, b, strict=True):
        scale = max(float(np.max(np.abs(y), initial=0.0)), 1e-300)
        assert np.max(np.abs(x - y), initial=0.0) <= rtol * scale


def lm_normal(problem) -> ca.Function:
    """LM's normal equations as LM builds them (``solvers.lm``) from ``residual_jac``."""
    w, p = problem.w_sym, problem.p_sym
    r, J = problem.residual_jac(w, p)
    return ca.Function("lm_normal", [w, p], [ca.sumsqr(r), ca.mtimes(J.T, r),
                                             ca.mtimes(J.T, J)])


def compare(kp, ref, data, rng, rtol=1e-12):
    """Every Function of the kernel problem (as a CasADi Function and through its buffered
    evaluator) against ``ref``'s at perturbed straight paths, and its one-pass LM normal
    equations against LM's."""
    p = ref.pack(data)
    normal = lm_normal(ref)
    for _ in range(2):
        w = ref.straight_waypoints(data.start, data.goal) + rng.normal(0, 0.4, 9)
        buf = kp.buffered("lm_normal")
        buf.p[:] = p
        assert_close([o.copy() for o in buf(w)], values(normal, w, p), rtol)
        for name in FUNCTIONS:
            more = [rng.uniform(0, 1, ref.n_constraints)] if name == "constraint_hessian" else []
            want = values(ref.function(name), w, p, *more)
            assert_close(values(kp.function(name), w, p, *more), want, rtol)
            buf = kp.buffered(name)
            if buf is not None:
                buf.p[:] = p
                assert_close([o.copy() for o in buf(w)], want, rtol)


@pytest.mark.compiler
@pytest.mark.slow
@requires_cc
@pytest.mark.parametrize("weights", [False, True])
def test_kernels_equal_casadis_generated_code(kernels, weights):
    """Cost, gradient, residual and its Jacobian, Gauss-Newton and exact Hessians, hard
    evaluation: the kernels equal CasADi's generated C to 1e-12 relative."""
    compiled = CompiledProblem(ViewPathProblem(shape()), COMPILER, exact_hessian=True)
    compare(kernels.problem(N), compiled, scene_data(weights=weights),
            np.random.default_rng(1))


@pytest.mark.compiler
@pytest.mark.slow
@requires_cc
@pytest.mark.parametrize("weights", [False, True])
def test_learned_kernels_equal_casadis_generated_code(learned_kernels, weights):
    """With the learned visibility model (the points' parameters read in place from ``p``,
    the globals shared) every kernel function equals CasADi's generated C to 1e-12
    relative; the detection probabilities matter (the uncertainty is not the field-of-view
    one's)."""
    sh = learned_shape()
    compiled = CompiledProblem(ViewPathProblem(sh), COMPILER, exact_hessian=True)
    data = learned_data(weights=weights)
    compare(learned_kernels.problem(N), compiled, data, np.random.default_rng(1))
    fov = ViewPathProblem(shape())
    w = fov.straight_waypoints(data.start, data.goal)
    u_fov = float(fov.cost(w, fov.pack(data))[1])
    u_learned = float(compiled.cost(w, compiled.pack(data))[1])
    assert u_learned > 1.2 * u_fov  # less information: a larger mean trace


@pytest.mark.compiler
@pytest.mark.slow
@requires_cc
def test_learned_kernels_serve_every_point_count(learned_kernels):
    """One learned library for 1, 9 and 1000 points, each equal to the virtual machine's
    problem of its size (the padded last block and the in-place ``vis`` slice)."""
    for n in (1, 9, 1000):
        compare(learned_kernels.problem(n), ViewPathProblem(learned_shape(n)),
                learned_data(n, seed=n, weights=n > 1), np.random.default_rng(n))


@pytest.mark.compiler
@pytest.mark.slow
@requires_cc
def test_the_interest_clearance_is_evaluated_in_the_frame():
    """With the interest clearance (a margin that every waypoint of the straight path and
    of its perturbations breaks) every Function equals the virtual machine's problem."""
    sh = dataclasses.replace(shape(), interest_margin=0.9)
    ref = ViewPathProblem(sh)
    data = scene_data(weights=True)
    w = ref.straight_waypoints(data.start, data.goal)
    without = ViewPathProblem(shape())
    gap = float(ref.cost(w, ref.pack(data))[0]) - float(without.cost(w, ref.pack(data))[0])
    assert gap > 1e-3  # the barrier is active there
    compare(PointKernels(sh, COMPILER).problem(N), ref, data, np.random.default_rng(4))


@pytest.mark.compiler
@pytest.mark.slow
@requires_cc
def test_one_compiled_shape_serves_every_point_count(kernels):
    """A growing map: problems of 1, 9 and 60 points from the same kernels compile nothing
    and equal the virtual machine's problem of their size."""
    before = len([r for r in build.BUILD_LOG if r.compiled])
    again = PointKernels(shape(5), COMPILER)  # other point count, same library (cache hit)
    assert again.library.record.path == kernels.library.record.path
    for n in (1, 9, 60):
        compare(kernels.problem(n), ViewPathProblem(shape(n)), scene_data(n, seed=n),
                np.random.default_rng(n))
    assert len([r for r in build.BUILD_LOG if r.compiled]) == before


@pytest.mark.compiler
@requires_cc
def test_tanh_is_accurate_to_two_ulps(tmp_path):
    """The kernels' branch-free tanh against libm's (numpy) over 600 decades and both
    branches of its formula."""
    code = PRELUDE + """
void tanh_block(int n, const double* x, double* y)
{
    for (int b = 0; b < n; b += NLPK_W) {
        NLPK_SIMD
        for (int l = 0; l < NLPK_W; ++l) y[b + l] = nlpk_tanh(x[b + l]);
    }
}
"""
    rec = build.build_c_library("tanh_test", lambda: code, "tanh test", COMPILER,
                                ["-O2", "-fopenmp-simd", "-fno-math-errno", "-fPIC",
                                 "-shared"])
    fn = ctypes.CDLL(str(rec.path)).tanh_block
    rng = np.random.default_rng(0)
    x = np.concatenate([rng.uniform(-1, 1, 40000) * 10.0 ** rng.uniform(-300, 2, 40000),
                        np.linspace(-25, 25, 40000),
                        [0.625, -0.625, np.nextafter(0.625, 0), 20.0, -20.0, 1e-320, -0.0,
                         0.0]])
    x = x[: x.size // 8 * 8]
    y = np.empty_like(x)
    fn(ctypes.c_int(x.size), ctypes.c_void_p(x.ctypes.data), ctypes.c_void_p(y.ctypes.data))
    ref = np.tanh(x)
    assert np.all(np.abs(y - ref) <= 4.5e-16 * np.abs(ref))


@pytest.mark.compiler
@requires_cc
def test_log_is_accurate_to_two_ulps():
    """The kernels' branch-free log against libm's (numpy) from subnormals to the largest
    double, near 1 (where it is small) and at its special values."""
    code = PRELUDE + """
void log_block(int n, const double* x, double* y)
{
    for (int b = 0; b < n; b += NLPK_W) {
        NLPK_SIMD
        for (int l = 0; l < NLPK_W; ++l) y[b + l] = nlpk_log(x[b + l]);
    }
}
"""
    rec = build.build_c_library("log_test", lambda: code, "log test", COMPILER,
                                ["-O2", "-fopenmp-simd", "-fno-math-errno", "-fPIC",
                                 "-shared"])
    fn = ctypes.CDLL(str(rec.path)).log_block
    rng = np.random.default_rng(0)
    x = np.concatenate([10.0 ** rng.uniform(-323, 308, 40000),
                        1.0 + rng.uniform(-0.3, 0.3, 20000) * 10.0 ** rng.uniform(-16, 0, 20000),
                        np.linspace(0.5, 2.0, 20001)[:-1],
                        [np.sqrt(0.5), np.nextafter(np.sqrt(0.5), 0), np.sqrt(2.0), 1.0,
                         5e-324, 2.2250738585072014e-308, np.finfo(float).max, 2.0]])
    x = x[: x.size // 8 * 8]
    y = np.empty_like(x)
    fn(ctypes.c_int(x.size), ctypes.c_void_p(x.ctypes.data), ctypes.c_void_p(y.ctypes.data))
    ref = np.log(x)
    assert np.all(np.abs(y - ref) <= 4.5e-16 * np.abs(ref))
    special = np.array([0.0, -0.0, -1.0, -np.inf, np.inf, np.nan, 1.0, 1.0])
    out = np.empty_like(special)
    fn(ctypes.c_int(8), ctypes.c_void_p(special.ctypes.data), ctypes.c_void_p(out.ctypes.data))
    np.testing.assert_array_equal(out[:2], [-np.inf, -np.inf])
    assert np.all(np.isnan(out[[2, 3, 5]])) and out[4] == np.inf and out[6] == 0.0


@pytest.mark.compiler
@pytest.mark.slow
@requires_cc
def test_the_portable_build_equals_the_native_one(kernels, monkeypatch):
    """No instruction set is required: the baseline build compiles and gives the same
    values (to rounding: contraction to FMA differs)."""
    monkeypatch.setenv("NLPPLAN_KERNEL_ISA", "portable")
    portable = PointKernels(shape(), COMPILER)
    assert portable.library.isa == "portable"
    data = scene_data()
    p = ViewPathProblem(shape()).pack(data)
    w = portable.problem(N).straight_waypoints(data.start, data.goal)
    for name in ("gradient", "gn_hessian", "hessian"):
        assert_close(values(portable.problem(N).function(name), w, p),
                     values(kernels.problem(N).function(name), w, p), 1e-12)


def _solver_cfg(name, hessian):
    return SolverOptions(name=name, hessian=hessian, tol=1e-10, max_iter=200)


@pytest.mark.compiler
@pytest.mark.slow
@requires_cc
@pytest.mark.parametrize("name,hessian", [("lm", "exact"), ("lm", "gauss-newton"),
                                          ("ipopt", "exact"), ("ipopt", "gauss-newton")])
def test_plans_with_kernels_equal_the_compiled_problems(kernels, name, hessian):
    """LM and IPOPT on the kernel problem return the compiled problem's plan to 1e-8
    (same iterations: the evaluations agree to rounding)."""
    sh = dataclasses.replace(shape(), obstacles=OBSTACLES[:1] if name == "lm" else OBSTACLES)
    ker = PointKernels(sh, COMPILER).problem(N) if name == "lm" else kernels.problem(N)
    compiled = CompiledProblem(ViewPathProblem(sh), COMPILER, exact_hessian=True)
    data = scene_data(weights=True)
    bound = 12.0
    a = make_solver(name, compiled, _solver_cfg(name, hessian)).solve(data, bound=bound)
    b = make_solver(name, ker, _solver_cfg(name, hessian)).solve(data, bound=bound)
    assert a.status == b.status
    # LM's Gauss-Newton takes the kernels' one-pass normal equations (``lm_normal``: other
    # rounding than J^T J of the Jacobian); a solve that ends ``acceptable`` (it stalls
    # short of tol in a flat valley) then takes another number of rounding-sized steps
    # (here 32 against 29): its plan and cost still agree
    if a.status.value != "acceptable":
        assert a.iterations == b.iterations
    assert np.max(np.abs(a.w - b.w)) <= 1e-8 * max(1.0, np.max(np.abs(a.w)))
    assert abs(a.cost - b.cost) <= 1e-10 * abs(a.cost)


@pytest.mark.compiler
@pytest.mark.slow
@requires_cc
@pytest.mark.parametrize("name,hessian", [("lm", "exact"), ("lm", "gauss-newton"),
                                          ("ipopt", "exact"), ("ipopt", "gauss-newton")])
def test_learned_plans_with_kernels_equal_the_compiled_problems(learned_kernels, name,
                                                                hessian):
    """The learned model: LM and IPOPT on the kernels return the compiled problem's plan to
    1e-8 (LM with the soft obstacle only)."""
    sh = learned_shape()
    ker = learned_kernels.problem(N)
    if name == "lm":
        sh = dataclasses.replace(sh, obstacles=OBSTACLES[:1])
        ker = PointKernels(sh, COMPILER).problem(N)
    compiled = CompiledProblem(ViewPathProblem(sh), COMPILER, exact_hessian=True)
    data = learned_data(weights=True)
    a = make_solver(name, compiled, _solver_cfg(name, hessian)).solve(data, bound=12.0)
    b = make_solver(name, ker, _solver_cfg(name, hessian)).solve(data, bound=12.0)
    assert a.status == b.status
    if a.status.value != "acceptable":  # (as the field-of-view test above)
        assert a.iterations == b.iterations
    assert np.max(np.abs(a.w - b.w)) <= 1e-8 * max(1.0, np.max(np.abs(a.w)))
    assert abs(a.cost - b.cost) <= 1e-10 * abs(a.cost)


def test_unsupported_shapes_and_settings_are_refused(monkeypatch):
    with pytest.raises(ConfigError, match="look-at without the turning"):
        check_supported(dataclasses.replace(shape(), orientation="yaw"))
    with pytest.raises(ConfigError, match="look-at without the turning"):
        KernelLibrary(dataclasses.replace(shape(), turning=True), "cc")
    monkeypatch.setenv("NLPPLAN_KERNEL_ISA", "avx9000")
    with pytest.raises(ConfigError, match="NLPPLAN_KERNEL_ISA must be one of"):
        kernel_isa("cc")


@pytest.mark.compiler
@pytest.mark.slow
@requires_cc
def test_the_bench_kernels_table_compares_equal_values():
    """``nlpplan bench``'s kernels section on a tiny scene: every function timed, both
    sides agreeing to 1e-12, the table written (no timing is asserted)."""
    from nlpplan.app.bench.kernels import kernel_rows, kernels_markdown

    rows, info = kernel_rows(20, 4, reps=1, log=lambda msg: None)
    assert [r["function"] for r in rows] == ["cost", "cost + gradient", "cost + Jacobian",
                                             "Gauss-Newton", "exact Hessian"]
    assert all(r["max_rel_diff"] <= 1e-12 and r["kernel_min_s"] > 0 for r in rows)
    assert info["peak_gflops"] > 0
    assert "| exact Hessian |" in kernels_markdown({"rows": rows, **info})
