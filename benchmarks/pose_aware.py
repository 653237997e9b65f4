"""Pose-aware vs known-pose solve time at N = 1000 points, K = 10 free waypoints.

The scene of the bench harness's size: a cloud of N points beside a straight 20-unit path,
two history cameras. Both problems are solved by IPOPT (Gauss-Newton and exact Hessian) and
by LM (Gauss-Newton and exact Hessian), from the straight path inside the tight bound;
build time (with the C compilation when ``--compiled``), solve time, iterations, seconds
per iteration and the per-evaluation times of the Functions (median of 3 calls at the
solution) are printed as markdown rows. ``--compiled``: ``solver.compiled: true`` (compiled
C, in a fresh cache folder so that the compilation is timed), else CasADi's virtual
machine. ``--max-iter-exact``: iteration limit of the exact-Hessian rows (their per-
iteration time is the comparable figure when the limit is hit). Run from the repository
root: ``python benchmarks/pose_aware.py [--compiled] [--n 1000] [--k 10]``; recorded in
benchmarks/pose_aware.md.

Rows per solver: ``known`` (compiled: the point kernels, the default backend there),
``known (casadi)`` (compiled only: CasADi's generated code, ``solver.kernels: false``),
``estimated`` (the numpy coupling, ``model.marginal_blas``; compiled: its per-point leaves
compiled) and ``estimated (casadi)`` (CasADi's products, ``coupling="casadi"``: the code
before the numpy coupling, for the side-by-side ratio). ``--variants`` picks some.
"""

import argparse
import os
import tempfile
import time

import numpy as np

from nlpplan.codegen.backend import ProblemBuilder
from nlpplan.model.camera import Intrinsics
from nlpplan.model.information import look_at_information
from nlpplan.planner import Planner, PlannerOptions
from nlpplan.solvers import SolverOptions

ROWS = (("ipopt", "gauss-newton"), ("ipopt", "exact"), ("lm", "gauss-newton"), ("lm", "exact"))
VARIANTS = ("known", "known (casadi)", "estimated", "estimated (casadi)")


def _builder(variant: str, compiled: bool):
    if variant == "estimated (casadi)":
        return ProblemBuilder(None, compiled, coupling="casadi")
    return ProblemBuilder(False if variant == "known (casadi)" else None, compiled)


def _scene(N):
    intr = Intrinsics(500.0, 500.0, 320.0, 240.0, 640.0, 480.0)
    rng = np.random.default_rng(0)
    X = rng.uniform([-9.0, 6.0, -1.0], [-1.0, 10.0, 1.0], (N, 3))
    c = X.mean(0)
    L0 = look_at_information(intr, X, np.array([[7.0, 0, 0], [5.0, 0, 0]]), c, (0, 0, 1), 1.0,
                             "hard") + 1e-2 * np.array([1, 0, 0, 1, 0, 1.0])
    return intr, X, L0, np.array([5.0, 0, 0]), np.array([-15.0, 0, 0]), c


def _median_call(f, w, p):
    ts = []
    for _ in range(3):
        t = time.perf_counter()
        f(w, p)
        ts.append(time.perf_counter() - t)
    return float(np.median(ts))


def run(N: int, K: int, compiled: bool, max_iter_exact: int, rows=ROWS,
        variants=VARIANTS) -> None:
    intr, X, L0, start, goal, c = _scene(N)
    for solver, hessian in rows:
        for variant in variants:
            if variant == "known (casadi)" and not compiled:
                continue  # the same as "known" in the virtual machine
            max_iter = max_iter_exact if hessian == "exact" else 200
            opts = PlannerOptions(intrinsics=intr, alpha=5e-8, q=3.0, waypoints=K,
                                  poses=variant.split()[0],
                                  solver=SolverOptions(name=solver, hessian=hessian,
                                                       compiled=compiled, max_iter=max_iter,
                                                       tol=1e-8))
            planner = Planner(opts, N, builder=_builder(variant, compiled))
            t0 = time.perf_counter()
            problem, _ = planner.problem_and_solver()
            build = time.perf_counter() - t0
            data = planner.data(X, L0, start, goal, c)
            sol = planner.plan(data)
            w, p = sol.w, problem.pack(data)
            ev = {n: _median_call(problem.function(n), w, p)
                  for n in ("cost", "gradient", "residual_jac")}
            if hessian == "exact":
                ev["cost_hessian"] = _median_call(problem.hessian, w, p)
            rep = planner.evaluate(w, data)
            per = sol.solve_time_s / max(sol.iterations, 1)
            print(f"| {solver} ({hessian}) | {variant} | {build:.1f} | {sol.solve_time_s:.2f} | "
                  f"{sol.iterations} | {per:.4f} | {sol.status.value} | {ev['cost']:.4f} | "
                  f"{ev['gradient']:.4f} | {ev['residual_jac']:.4f} | "
                  f"{ev.get('cost_hessian', float('nan')):.3f} | {rep['uncertainty']:.7g} |",
                  flush=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=1000, help="number of points")
    ap.add_argument("--k", type=int, default=10, help="number of free waypoints")
    ap.add_argument("--compiled", action="store_true", help="solver.compiled: true")
    ap.add_argument("--max-iter-exact", type=int, default=200,
                    help="iteration limit of the exact-Hessian rows")
    ap.add_argument("--rows", default="all",
                    help="comma-separated solver:hessian rows, e.g. lm:exact (default all)")
    ap.add_argument("--variants", default="all",
                    help=f"comma-separated rows of {VARIANTS} (default all)")
    a = ap.parse_args()
    variants = VARIANTS if a.variants == "all" else tuple(a.variants.split(","))
    rows = ROWS if a.rows == "all" else tuple(tuple(r.split(":")) for r in a.rows.split(","))
    if a.compiled and "NLPPLAN_CACHE" not in os.environ:
        os.environ["NLPPLAN_CACHE"] = tempfile.mkdtemp(prefix="nlpplan-bench-")
    print(f"N = {a.n}, K = {a.k}, {'compiled C' if a.compiled else 'virtual machine'}")
    print("| solver | poses | build [s] | solve [s] | iterations | per iter [s] | status | "
          "cost [s] | gradient [s] | residual_jac [s] | cost_hessian [s] | U at the plan |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    print(f"load average {os.getloadavg()[0]:.1f} at the start")
    run(a.n, a.k, a.compiled, a.max_iter_exact, rows, variants)
    print(f"load average {os.getloadavg()[0]:.1f} at the end")


if __name__ == "__main__":
    main()
