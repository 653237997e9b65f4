"""The Hessian of the pose coupling V: CasADi's exact (forward-mode Jacobian of the exact
gradient) against the difference Hessian the estimated-pose problem uses
(``problem.terms.estimated_poses._coupling_hessian``), in the virtual machine.

Per orientation mode: the time of one call of the coupling gradient, of the difference
Hessian and of the exact one (min and median of 3 interleaved calls), their ratios, and
the difference Hessian's largest error relative to the exact one's largest entry; all with
CasADi's products (``coupling="casadi"``: the numpy callbacks have no derivatives, so
CasADi's exact Hessian needs CasADi's graph). Then the numpy coupling's gradient and
difference Hessian, and ``bars-fixed exact``: the forward-mode Jacobian of the numpy
path's per-point adjoint map (``marginal_blas.adjoint_map``) in the variables with its bars
(``Abar``, ``Rbar``, ``Qd``) held fixed, a part of any exact Hessian of V that keeps the
per-point SX (a lower bound of its cost: the bars' own variation, through the dense
products, comes on top).

Run from the repository root:
``PYTHONPATH=. python benchmarks/pose_hessian.py [N K modes]`` (default ``150 10
look-at,free``; recorded in benchmarks/pose_aware.md).
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import casadi as ca
import numpy as np

sys.path[:0] = [str(Path(__file__).resolve().parents[1] / d) for d in ("tests", "tests/problem")]
from test_pose_aware import INTR, make_data, waypoints  # noqa: E402

from nlpplan.model import marginal_blas as blas  # noqa: E402
from nlpplan.problem import ProblemShape  # noqa: E402
from nlpplan.problem.marginal import MarginalViewPathProblem  # noqa: E402
from nlpplan.problem.poses import future_poses  # noqa: E402
from nlpplan.problem.terms.estimated_poses import (  # noqa: E402
    Leaves,
    MarginalParamLayout,
    _call,
    _coupling_args,
    _coupling_gradient,
    _coupling_hessian,
    _numpy_functions,
)


def functions(shape: ProblemShape, n: int):
    """``(gradient, exact Hessian, difference Hessian)`` of V in ``x`` for ``n`` points."""
    lay = MarginalParamLayout(n)
    w, p = ca.MX.sym("w", shape.n_variables), ca.MX.sym("p", lay.size)
    s = lay.slices
    Pf, Rf, Jpose = future_poses(shape)(w, p[s["start"]], p[s["goal"]], p[s["interest"]],
                                        p[s["goal_rotation"]])
    _, dz = _call(_coupling_gradient(shape), _coupling_args(shape, p), Pf, Rf)
    g = ca.mtimes(Jpose.T, dz)
    return (ca.Function("grad", [w, p], [g]),
            ca.Function("exact_hessian", [w, p], [ca.jacobian(g, w)]),
            _coupling_hessian(shape))


def numpy_functions(shape: ProblemShape, n: int):
    """``(gradient, difference Hessian, bars-fixed exact)`` of V with the numpy coupling."""
    lay = MarginalParamLayout(n)
    w, p = ca.MX.sym("w", shape.n_variables), ca.MX.sym("p", lay.size)
    s = lay.slices
    Pf, Rf, Jpose = future_poses(shape)(w, p[s["start"]], p[s["goal"]], p[s["interest"]],
                                        p[s["goal_rotation"]])
    grad_fn = _numpy_functions(shape, Leaves())["gradient"]
    cargs = _coupling_args(shape, p)
    _, dz = _call(grad_fn, cargs, Pf, Rf)
    g = ca.Function("grad_numpy", [w, p], [ca.mtimes(Jpose.T, dz)])
    # the adjoint map with its bars as parameters: d/dw of (dz/dw)^T dV/dz, bars fixed
    F, N = shape.n_future, n
    Abar, Rbar = ca.MX.sym("Abar", 6, N), ca.MX.sym("Rbar", 6 * F, 3 * N)
    Qd = ca.MX.sym("Qd", 6, 6 * F)
    X, L0, sigma, sharp = cargs[:4]
    adj = blas.adjoint_map(shape.intrinsics, N, F, float(shape.edge_inset))
    dzb = adj(X, Pf, Rf, sigma, sharp, ca.DM.ones(1, N), Abar, Rbar, Qd)
    fixed = ca.Function("bars_fixed_exact", [w, p, Abar, Rbar, Qd],
                        [ca.jacobian(ca.mtimes(Jpose.T, dzb), w)])
    return g, _coupling_hessian(shape, grad_fn), fixed


def numpy_rows(shape: ProblemShape, n: int, x, p) -> str:
    """Min (median) of 3 interleaved calls of the numpy coupling's Functions."""
    g, diff, fixed = numpy_functions(shape, n)
    rng = np.random.default_rng(0)
    F = shape.n_future
    bars = (rng.normal(size=(6, n)), rng.normal(size=(6 * F, 3 * n)),
            rng.normal(size=(6, 6 * F)))
    times = {"gradient": [], "difference": [], "fixed": []}
    for _ in range(3):
        for name, call in (("gradient", lambda: g(x, p)), ("difference", lambda: diff(x, p)),
                           ("fixed", lambda: fixed(x, p, *bars))):
            t0 = time.perf_counter()
            call()
            times[name].append(time.perf_counter() - t0)
    t = {key: (min(v), float(np.median(v))) for key, v in times.items()}
    cells = " | ".join(f"{t[key][0]:.3f} ({t[key][1]:.3f})"
                       for key in ("gradient", "difference", "fixed"))
    return (f"{cells} | {t['difference'][0] / t['gradient'][0]:.1f} | "
            f"{t['fixed'][0] / t['difference'][0]:.2f}")


def main() -> None:
    args = sys.argv[1:]
    n, k = (int(args[0]), int(args[1])) if len(args) >= 2 else (150, 10)
    modes = args[2].split(",") if len(args) >= 3 else ("look-at", "free")
    print("| N | K | orientation | variables | gradient [s] | difference Hessian [s] | "
          "exact Hessian [s] | exact / difference | difference / gradient | error | "
          "numpy: gradient [s] | difference Hessian [s] | bars-fixed exact [s] | "
          "difference / gradient | bars-fixed exact / difference |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    for mode in modes:
        shape = ProblemShape(n, k, INTR, orientation=mode, edge_inset=0.0)
        grad, exact, diff = functions(shape, n)
        data = make_data(n, seed=8)
        problem = MarginalViewPathProblem(shape, coupling="casadi")
        p = problem.pack(data)
        x = problem.initial_variables(waypoints(problem, data, seed=1), data)
        times = {"gradient": [], "difference": [], "exact": []}
        for _ in range(3):
            for name, f in (("gradient", grad), ("difference", diff), ("exact", exact)):
                t0 = time.perf_counter()
                f(x, p)
                times[name].append(time.perf_counter() - t0)
        He, Hd = np.asarray(exact(x, p)), np.asarray(diff(x, p))
        err = np.abs(Hd - 0.5 * (He + He.T)).max() / np.abs(He).max()
        t = {key: (min(v), float(np.median(v))) for key, v in times.items()}
        cells = " | ".join(f"{t[key][0]:.3f} ({t[key][1]:.3f})"
                           for key in ("gradient", "difference", "exact"))
        print(f"| {n} | {k} | {mode} | {shape.n_variables} | {cells} | "
              f"{t['exact'][0] / t['difference'][0]:.2f} | "
              f"{t['difference'][0] / t['gradient'][0]:.1f} | {err:.1e} | "
              f"{numpy_rows(shape, n, x, p)} |")
        sys.stdout.flush()


if __name__ == "__main__":
    main()
