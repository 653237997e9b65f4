"""A derivative-free search on the marginal hard C against the gradient-based plans.

On one scene's first plan (``experiments/pose_aware/run.py``'s configs: SQP with the
Gauss-Newton Hessian, pose priors 0.02 rad / 0.2 units), the marginal hard C (the
pose-aware report, hard visibility) of

- the known-pose plan and the pose-aware plan as the experiment made them before
  multistart and staging (both from the straight path),
- the improved plans (``solver.multistart: run.MULTISTART``; the pose-aware plan staged
  from the known-pose plan),
- Nelder-Mead (scipy, adaptive) on the marginal hard C over the free waypoints (3K
  variables, inside the planner's ellipsoid bound: outside it the objective is +inf),
  started from the improved known-pose plan and from the improved pose-aware plan;
- differential evolution (scipy, a global search; seed 0, the improved pose-aware plan
  one member of the first population) over the ellipsoid's bounding box, every candidate
  projected onto the ellipsoid, then Nelder-Mead from its best.

Run from the repository root: ``python experiments/pose_aware/derivative_free.py
[scene] [max evaluations]`` (default doorway, 4000); prints a Markdown table.
"""

from __future__ import annotations

import dataclasses
import sys
import time

import numpy as np
from scipy.optimize import differential_evolution, minimize

sys.path.insert(0, "experiments/pose_aware")

import run  # noqa: E402

from nlpplan.app.options import planner_options  # noqa: E402
from nlpplan.app.scene import build_scene  # noqa: E402
from nlpplan.model.constraints import Ellipsoid  # noqa: E402
from nlpplan.planner import Planner  # noqa: E402
from nlpplan.scenes.base import interest_point  # noqa: E402


def planners(name: str, improved: bool):
    """Known-pose and pose-aware planners of the experiment (``improved``: multistart and
    staging, else neither) and the first plan's data of each."""
    out = {}
    for poses in ("known", "estimated"):
        cfg = run.config(name, poses, 1)
        po = planner_options(cfg)
        if not improved:
            po = dataclasses.replace(
                po, solver=dataclasses.replace(po.solver, multistart=0),
                poses=dataclasses.replace(po.poses, staged=False))
        scene = build_scene(cfg)
        pl = Planner(po, scene.n_points)
        start = scene.history[-1]
        data = pl.data(scene.points, scene.prior, start, cfg.path.goal,
                       interest_point(cfg.path.interest, scene.points))
        out[poses] = (pl, data)
    return out


SCALE = 0.05  # initial simplex size, relative to |goal - start|


def search(f, w0, max_evals: int, scale: float):
    """Nelder-Mead from ``w0``, its initial simplex ``SCALE * scale`` along each axis."""
    t0 = time.perf_counter()
    simplex = np.vstack([w0, w0 + SCALE * scale * np.eye(len(w0))])
    r = minimize(f, w0, method="Nelder-Mead",
                 options={"maxfev": max_evals, "xatol": 1e-4, "fatol": 1e-12,
                          "adaptive": True, "initial_simplex": simplex})
    return r.x, float(r.fun), int(r.nfev), time.perf_counter() - t0


def global_search(f, ell, w0, max_evals: int):
    """Differential evolution on ``f`` of the waypoints projected onto ``ell``."""
    t0 = time.perf_counter()
    n = len(w0)
    half = np.full(3, ell.a)  # the bounding box of the ellipsoid (finite L)
    lo, hi = np.tile(ell.centre - half, n // 3), np.tile(ell.centre + half, n // 3)
    popsize = 8
    r = differential_evolution(lambda w: f(ell.project_flat(w)), list(zip(lo, hi, strict=True)),
                               maxiter=max(1, max_evals // (popsize * n) - 1),
                               popsize=popsize, seed=0, polish=False, x0=w0, tol=0.0)
    return ell.project_flat(r.x), float(r.fun), int(r.nfev), time.perf_counter() - t0


def main(name: str = "doorway", max_evals: int = 4000) -> None:
    rows = []
    for improved in (False, True):
        pls = planners(name, improved)
        pl_m, data_m = pls["estimated"]
        for poses in ("known", "estimated"):
            pl, data = pls[poses]
            t0 = time.perf_counter()
            sol = pl.plan(data)
            rows.append((f"{poses} plan ({'improved' if improved else 'before'})",
                         pl_m.hard_cost(sol.w, data_m), time.perf_counter() - t0, None,
                         sol.w))
    pl_m, data_m = pls["estimated"]
    L = pl_m.bounds(data_m)["L"]
    ell = Ellipsoid(data_m.start, data_m.goal, L) if np.isfinite(L) else None
    scale = float(np.linalg.norm(data_m.goal - data_m.start))

    def f(w):
        if ell is not None and np.any(ell.sums(np.reshape(w, (-1, 3))) > L):
            return np.inf
        return pl_m.hard_cost(w, data_m)

    for label, w0 in (("known plan (improved)", rows[2][4]),
                      ("estimated plan (improved)", rows[3][4])):
        w, c, nfev, t = search(f, np.asarray(w0, float)[: 3 * pl_m.options.waypoints],
                               max_evals, scale)
        rows.append((f"Nelder-Mead from the {label}", c, t, nfev, w))
    if ell is not None:
        w0 = np.asarray(rows[3][4], float)[: 3 * pl_m.options.waypoints]
        w, c, nfev, t = global_search(f, ell, w0, max_evals)
        rows.append(("differential evolution", c, t, nfev, w))
        w, c, nfev, t = search(f, w, max_evals // 4, scale)
        rows.append(("Nelder-Mead from differential evolution's best", c, t, nfev, w))
    base = rows[2][1]
    print(f"{name}, first plan, K = {pl_m.options.waypoints}, bound L = {L:.6g}\n")
    print("| plan | marginal hard C | vs improved known-pose plan | time [s] | evaluations |")
    print("|---|---|---|---|---|")
    for label, c, t, nfev, _ in rows:
        print(f"| {label} | {c:.6g} | {100 * (c / base - 1):+.2f} % | {t:.1f} | "
              f"{'-' if nfev is None else nfev} |")


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else "doorway",
         int(sys.argv[2]) if len(sys.argv) > 2 else 4000)
