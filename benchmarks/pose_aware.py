"""Pose-aware vs known-pose solve time at N = 1000 points, K = 10 free waypoints (issue 14).

The scene of the bench harness's size: a cloud of N points beside a straight 20-unit path,
two history cameras. Both problems are solved by IPOPT with the Gauss-Newton Hessian and by
LM, in CasADi's virtual machine (``solver.compiled: false``), from the straight path inside
the tight bound; build time, solve time, iterations and the per-evaluation times of the
Functions are printed (median of 3 calls). Run from the repository root:
``python benchmarks/pose_aware.py [N] [K]``; recorded in benchmarks/pose_aware.md.
"""

import sys
import time

import numpy as np

from nlpplan.model.camera import Intrinsics
from nlpplan.model.information import look_at_information
from nlpplan.planner import Planner, PlannerOptions
from nlpplan.solvers import SolverOptions


def main(N: int, K: int) -> None:
    intr = Intrinsics(500.0, 500.0, 320.0, 240.0, 640.0, 480.0)
    rng = np.random.default_rng(0)
    X = rng.uniform([-9.0, 6.0, -1.0], [-1.0, 10.0, 1.0], (N, 3))
    c = X.mean(0)
    L0 = look_at_information(intr, X, np.array([[7.0, 0, 0], [5.0, 0, 0]]), c, (0, 0, 1), 1.0,
                             "hard") + 1e-2 * np.array([1, 0, 0, 1, 0, 1.0])
    start, goal = np.array([5.0, 0, 0]), np.array([-15.0, 0, 0])
    for solver, hessian in (("ipopt", "gauss-newton"), ("lm", None)):
        for poses in ("known", "estimated"):
            opts = PlannerOptions(intrinsics=intr, alpha=5e-8, q=3.0, waypoints=K,
                                  poses=poses,
                                  solver=SolverOptions(name=solver, hessian=hessian,
                                                       compiled=False, max_iter=200,
                                                       tol=1e-8))
            planner = Planner(opts, N)
            t0 = time.perf_counter()
            problem, _ = planner.problem_and_solver()
            build = time.perf_counter() - t0
            data = planner.data(X, L0, start, goal, c)
            sol = planner.plan(data)
            w, p = sol.w, problem.pack(data)
            evals = {}
            for name in ("cost", "gradient", "residual_jac"):
                f = problem.function(name)
                ts = []
                for _ in range(3):
                    t = time.perf_counter()
                    f(w, p)
                    ts.append(time.perf_counter() - t)
                evals[name] = float(np.median(ts))
            rep = planner.evaluate(w, data)
            print(f"| {solver} | {poses} | {build:.1f} | {sol.solve_time_s:.2f} | "
                  f"{sol.iterations} | {sol.status.value} | {evals['cost']:.3f} | "
                  f"{evals['gradient']:.3f} | {evals['residual_jac']:.3f} | "
                  f"{rep['uncertainty']:.4g} |", flush=True)


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 1000,
         int(sys.argv[2]) if len(sys.argv) > 2 else 10)
