"""The ``kernels`` table of ``nlpplan bench``: the point kernels against CasADi's generated
code per function (see benchmarks/kernels.py for what is measured and how)."""

from __future__ import annotations

import ctypes
import statistics
import subprocess
import tempfile
import time
from pathlib import Path

import casadi as ca
import numpy as np

# Functions timed: name in the Problem protocol, label, kernel driver (for the flop count).
FUNCTIONS = (("cost", "cost", "cost"), ("gradient", "cost + gradient", "grad"),
             ("residual_jac", "cost + Jacobian", "jac"), ("gn_hessian", "Gauss-Newton", "gn"),
             ("hessian", "exact Hessian", "hess"))
BATCH_S = 0.02  # seconds of calls per batch (each side, each repetition)

PEAK_C = r"""
typedef double v8 __attribute__((vector_size(64)));
double nlpk_peak(long iters, double b, double c)
{
    v8 a0 = {1, 2, 3, 4, 5, 6, 7, 8}, a1 = a0 + 1, a2 = a0 + 2, a3 = a0 + 3, a4 = a0 + 4,
       a5 = a0 + 5, a6 = a0 + 6, a7 = a0 + 7, a8 = a0 + 8, a9 = a0 + 9, a10 = a0 + 10,
       a11 = a0 + 11;
    for (long it = 0; it < iters; ++it) {
        a0 = a0 * b + c; a1 = a1 * b + c; a2 = a2 * b + c; a3 = a3 * b + c;
        a4 = a4 * b + c; a5 = a5 * b + c; a6 = a6 * b + c; a7 = a7 * b + c;
        a8 = a8 * b + c; a9 = a9 * b + c; a10 = a10 * b + c; a11 = a11 * b + c;
    }
    v8 s = a0 + a1 + a2 + a3 + a4 + a5 + a6 + a7 + a8 + a9 + a10 + a11;
    double t = 0.0;
    for (int l = 0; l < 8; ++l) t += s[l];
    return t;
}
"""


def peak_gflops(compiler: str, flags) -> float:
    """Double-precision GFLOP/s of one core on 12 independent chains of 8-lane FMAs (GNU C
    vector extensions, gcc and clang), compiled with ``flags`` and with
    ``-mprefer-vector-width=512`` added (the better; a compiler refusing it is skipped):
    best of 5 runs, CPU time of this thread."""
    best = 0.0
    with tempfile.TemporaryDirectory() as tmp:
        src = Path(tmp) / "peak.c"
        src.write_text(PEAK_C)
        for k, extra in enumerate(([], ["-mprefer-vector-width=512"])):
            lib = Path(tmp) / f"peak{k}.so"
            out = subprocess.run([compiler, *flags, *extra, "-ffp-contract=fast", "-o",
                                  str(lib), str(src)], capture_output=True)
            if out.returncode:
                continue
            fn = ctypes.CDLL(str(lib)).nlpk_peak
            fn.argtypes = [ctypes.c_long, ctypes.c_double, ctypes.c_double]
            fn.restype = ctypes.c_double
            iters = 2_000_000
            for _ in range(5):
                t0 = time.thread_time()
                fn(iters, 0.999999, 1e-6)
                best = max(best, 2 * 12 * 8 * iters / max(time.thread_time() - t0, 1e-9) / 1e9)
    return best


def casadi_ops_per_point(problem, shape) -> dict[str, int]:
    """Arithmetic SX instructions per point of the Functions CasADi's code runs per point."""
    from nlpplan.problem.terms.known_poses import (
        _point_curvature,
        _point_functions,
        _view_curvature,
    )

    def ops(f):
        skip = (ca.OP_INPUT, ca.OP_OUTPUT, ca.OP_CONST)
        return sum(f.instruction_id(k) not in skip for k in range(f.n_instructions()))

    trace, grad = _point_functions(shape)
    K, nx = shape.n_free, shape.n_variables
    chain = 2 * 36 * K  # dt^T J over the pose Jacobian's nonzeros
    return {"cost": ops(trace) + 1, "grad": ops(grad) + 1,
            "jac": ops(grad) + chain + 4, "gn": ops(grad) + chain + 4 + 2 * nx * nx,
            "hess": ops(_point_curvature(shape)) + K * ops(_view_curvature(shape))
            + 2 * 6 * nx * nx + 9 * K}


def _dense(nz: np.ndarray, sp) -> np.ndarray:
    """Column-major dense values of the nonzeros ``nz`` of sparsity ``sp``."""
    out = np.zeros(sp.numel())
    out[np.array(sp.find(), dtype=int)] = nz
    return out


def _interleaved(calls, reps: int):
    """Per-call CPU times [s] of each callable (this thread's: a shared machine's waits for
    a core are not counted) and wall times, ``reps`` batches each, interleaved."""
    for f in calls:
        f()
    per = []
    for f in calls:
        t0 = time.perf_counter()
        f()
        per.append(max(1, int(BATCH_S / max(time.perf_counter() - t0, 1e-7))))
    cpu, wall = [[] for _ in calls], [[] for _ in calls]
    for _ in range(reps):
        for k, f in enumerate(calls):
            c0, t0 = time.thread_time(), time.perf_counter()
            for _ in range(per[k]):
                f()
            cpu[k].append((time.thread_time() - c0) / per[k])
            wall[k].append((time.perf_counter() - t0) / per[k])
    return cpu, wall


def kernel_rows(N: int = 1000, M: int = 12, reps: int = 15, seed: int = 0, log=print):
    """Rows (one per function) and machine info of the kernels-vs-CasADi comparison."""
    from nlpplan.app.bench.grid import scene_config
    from nlpplan.app.options import planner_options
    from nlpplan.app.scene import build_scene
    from nlpplan.codegen import build
    from nlpplan.codegen.kernels.library import BASE_FLAGS, ISA_FLAGS
    from nlpplan.codegen.kernels.problem import PointKernels
    from nlpplan.codegen.kernels.source import kernel_source
    from nlpplan.planner import Planner
    from nlpplan.problem import BufferedFunction
    from nlpplan.scenes.scene import interest_point

    cfg = scene_config(N, M, seed, 60.0)
    scene = build_scene(cfg)
    planner = Planner(planner_options(cfg.with_overrides({"solver.compiled": True,
                                                         "solver.kernels": False})),
                      scene.n_points)
    comp, _ = planner.problem_and_solver(M - 2)  # CasADi's generated code
    data = planner.data(scene.points, scene.prior, scene.history[-1],
                        np.asarray(cfg.path.goal, float),
                        interest_point(cfg.path.interest, scene.points))
    compiler = build.find_compiler()
    t0 = time.perf_counter()
    kernels = PointKernels(comp.shape, compiler)
    log(f"kernels ready in {time.perf_counter() - t0:.1f} s (isa {kernels.library.isa}, "
        f"compile {kernels.compile_time_s:.1f} s)")
    kp = kernels.problem(N)
    src = kernel_source(comp.shape)
    cas_ops = casadi_ops_per_point(comp, comp.shape)
    p = comp.pack(data)
    w = comp.straight_waypoints(data.start, data.goal)
    w = w + 0.05 * np.random.default_rng(seed).normal(size=w.size)
    F = comp.shape.n_future
    rows = []
    for name, label, driver in FUNCTIONS:
        f = comp.function(name)
        ref = BufferedFunction(f)  # as nlpplan bench's eval rows (sparse outputs too)
        ker = kp.buffered(name)
        ref.p[:] = p
        ker.p[:] = p
        a = [_dense(o, f.sparsity_out(i)) for i, o in enumerate(ref(w))]
        b = ker(w)
        err = max(float(np.max(np.abs(x - y)) / max(np.max(np.abs(x)), 1e-300))
                  for x, y in zip(a, b, strict=True))
        (t_ref, t_ker), (w_ref, w_ker) = _interleaved(
            [lambda ref=ref: ref(w), lambda ker=ker: ker(w)], reps)
        flops = src.flops_per_point(driver)
        row = {"function": label, "N": N, "M": M,
               "casadi_min_s": min(t_ref), "casadi_median_s": statistics.median(t_ref),
               "kernel_min_s": min(t_ker), "kernel_median_s": statistics.median(t_ker),
               "flops_per_pair": flops / F, "casadi_ops_per_pair": cas_ops[driver] / F,
               "divisions_per_pair": src.divisions_per_point(driver) / F,
               "max_rel_diff": err, "casadi_wall_min_s": min(w_ref),
               "kernel_wall_min_s": min(w_ker)}
        row["speedup_min"] = row["casadi_min_s"] / row["kernel_min_s"]
        row["speedup_median"] = row["casadi_median_s"] / row["kernel_median_s"]
        row["kernel_gflops"] = flops * N / row["kernel_min_s"] / 1e9
        row["casadi_gflops"] = cas_ops[driver] * N / row["casadi_min_s"] / 1e9
        rows.append(row)
        log(f"  {label:16s} casadi {row['casadi_min_s'] * 1e3:8.3f} ms  kernel "
            f"{row['kernel_min_s'] * 1e3:8.3f} ms  x{row['speedup_min']:.1f} "
            f"(median x{row['speedup_median']:.1f})  {row['kernel_gflops']:.1f} GFLOP/s  "
            f"diff {err:.1e}")
    flags = list(BASE_FLAGS[:-2]) + list(ISA_FLAGS[kernels.library.isa]) + ["-fPIC", "-shared"]
    info = {"isa": kernels.library.isa, "peak_gflops": peak_gflops(compiler, flags),
            "compile_s": kernels.compile_time_s, "compiler": build.compiler_identity(compiler)}
    return rows, info


def markdown_table(rows, info) -> str:
    """The rows as a markdown table, with the peak."""
    head = ("| function | CasADi CPU min / median [ms] | kernel CPU min / median [ms] | "
            "speed-up min "
            "(median) | wall min CasADi / kernel [ms] | flops / pair kernel (CasADi ops) | "
            "divisions / pair | GFLOP/s | % of peak | max rel. diff |\n"
            "|---|---|---|---|---|---|---|---|---|---|")
    lines = [head]
    for r in rows:
        lines.append(
            f"| {r['function']} | {r['casadi_min_s'] * 1e3:.3f} / "
            f"{r['casadi_median_s'] * 1e3:.3f} | {r['kernel_min_s'] * 1e3:.3f} / "
            f"{r['kernel_median_s'] * 1e3:.3f} | {r['speedup_min']:.1f} "
            f"({r['speedup_median']:.1f}) | {r['casadi_wall_min_s'] * 1e3:.3f} / "
            f"{r['kernel_wall_min_s'] * 1e3:.3f} | {r['flops_per_pair']:.0f} "
            f"({r['casadi_ops_per_pair']:.0f}) | {r['divisions_per_pair']:.1f} | "
            f"{r['kernel_gflops']:.1f} | {100 * r['kernel_gflops'] / info['peak_gflops']:.0f} | "
            f"{r['max_rel_diff']:.1e} |")
    lines.append(f"\nPeak (FMA loop, one core, {info['isa']}): {info['peak_gflops']:.1f} "
                 f"GFLOP/s. Kernel compile: {info['compile_s']:.1f} s ({info['compiler']}).")
    return "\n".join(lines)


def bench_kernels(opts: dict, seed: int, log) -> dict | None:
    """The ``kernels`` section of ``nlpplan bench`` at ``(n_at, m_at)``: ``{"rows", ...}``
    of ``kernel_rows``, or None where the grid runs no compiled code (``compiled`` false,
    ``kernels`` false) or no kernel compiles (no compiler, a failed build: logged)."""
    from nlpplan.codegen import build
    from nlpplan.errors import CacheError, CompileError

    if not (opts.get("compiled") and opts.get("kernels", True)):
        return None
    if build.find_compiler() is None:
        log("kernels: skipped (no C compiler)")
        return None
    log(f"kernels at N = {opts['n_at']}, M = {opts['m_at']}")
    try:
        rows, info = kernel_rows(opts["n_at"], opts["m_at"], reps=max(5, 3 * opts["reps"]),
                                 seed=seed, log=log)
    except (CompileError, CacheError) as err:
        log(f"kernels: skipped ({err})")
        return None
    return {"rows": rows, **info}


def kernels_markdown(kernels: dict | None) -> str:
    """The kernels table of bench.md ("" without one)."""
    if not kernels:
        return ""
    N, M = kernels["rows"][0]["N"], kernels["rows"][0]["M"]
    return (f"\n## kernels (N = {N}, M = {M}): point kernels vs CasADi's generated code\n\n"
            + markdown_table(kernels["rows"], kernels) + "\n")
