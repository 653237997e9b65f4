"""The Hessian of the pose coupling V: CasADi's exact (forward-mode Jacobian of the exact
gradient) against the difference Hessian the estimated-pose problem uses
(``problem.terms.estimated_poses._coupling_hessian``), in the virtual machine.

Per orientation mode: the time of one call of the coupling gradient, of the difference
Hessian and of the exact one (min and median of 3 interleaved calls), their ratios, and
the difference Hessian's largest error relative to the exact one's largest entry.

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

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from test_pose_aware import INTR, make_data, waypoints  # noqa: E402

from nlpplan.problem import ProblemShape  # noqa: E402
from nlpplan.problem.marginal import MarginalViewPathProblem  # noqa: E402
from nlpplan.problem.poses import future_poses  # noqa: E402
from nlpplan.problem.terms.estimated_poses import (  # noqa: E402
    MarginalParamLayout,
    _call,
    _coupling_args,
    _coupling_gradient,
    _coupling_hessian,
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


def main() -> None:
    args = sys.argv[1:]
    n, k = (int(args[0]), int(args[1])) if len(args) >= 2 else (150, 10)
    modes = args[2].split(",") if len(args) >= 3 else ("look-at", "free")
    print("| N | K | orientation | variables | gradient [s] | difference Hessian [s] | "
          "exact Hessian [s] | exact / difference | difference / gradient | error |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for mode in modes:
        shape = ProblemShape(n, k, INTR, orientation=mode, edge_inset=0.0)
        grad, exact, diff = functions(shape, n)
        data = make_data(n, seed=8)
        problem = MarginalViewPathProblem(shape)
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
              f"{t['difference'][0] / t['gradient'][0]:.1f} | {err:.1e} |")
        sys.stdout.flush()


if __name__ == "__main__":
    main()
