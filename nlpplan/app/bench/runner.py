"""Timing one grid point (``Runner``: every method cold and warm, and the evaluations
alone) and the real-scene rows (``colmap_rows``).
"""

from __future__ import annotations

import gc
import time
from pathlib import Path

import casadi as ca
import numpy as np

from nlpplan.app.bench.grid import _SHORT, SUBSETS, Method, one_more_image, scene_config
from nlpplan.app.bench.timing import (
    fmt_s,
    median,
    rss_peak_mb,
    rss_reset,
    scipy_solve,
    time_per_call,
)
from nlpplan.app.config import config_from_dict
from nlpplan.app.options import planner_options, solver_options
from nlpplan.app.scene import build_scene, visibility_model
from nlpplan.planner import Planner
from nlpplan.scenes.scene import interest_point
from nlpplan.solvers import make_solver

# Relative forward-difference steps: the paper-lm Jacobian's, and scipy's 2-point default
# (sqrt of the float64 machine epsilon).
PAPER_LM_FD_STEP = 1.5e-8
SCIPY_FD_STEP = 1.49e-8
COLMAP_MAX_REPS = 3  # repetitions of the real-scene plans (they are slow)

class Runner:
    """Builds the problems and solvers of one grid point and times every method on them."""

    def __init__(self, n_points: int, n_cameras: int, opts: dict, seed: int, log):
        self.log = log
        self.opts = opts
        cfg = scene_config(n_points, n_cameras, seed, opts["time_limit_s"])
        self.cfg = cfg
        scene = build_scene(cfg)
        self.scene = scene
        K = n_cameras - 2
        goal = np.asarray(cfg.path.goal, dtype=float)
        start = scene.history[-1]
        # The planner of lm-exact compiled: the compiled problem (both libraries) and its base.
        t0 = time.perf_counter()
        planner = Planner(planner_options(
            cfg.with_overrides({"solver.compiled": bool(opts["compiled"]),
                                "solver.kernels": False})), scene.n_points)
        self.planner = planner
        compiled, _ = planner.problem_and_solver(K)
        self.build_total_s = time.perf_counter() - t0
        self.compiled = compiled if getattr(compiled, "compiled", False) else None
        self.base = compiled.base if self.compiled is not None else compiled
        self.base_build_s = float(self.base.build_time_s)
        self.compile_s = self.build_total_s - self.base_build_s
        self.compiled_now = bool(self.compiled is not None and self.compiled.compile_time_s > 0)
        c0 = interest_point(cfg.path.interest, scene.points)
        self.data = planner.data(scene.points, scene.prior, start, goal, c0)
        X1, prior1 = one_more_image(cfg, scene, seed)
        self.data_warm = planner.data(X1, prior1, start, goal, interest_point("centroid", X1))
        self.L = planner.bounds(self.data, K)["L"]
        self.L_warm = planner.bounds(self.data_warm, K)["L"]
        self.change = {
            "mean_point_shift": float(np.mean(np.linalg.norm(X1 - scene.points, axis=1))),
            "relative_prior_change": float(np.abs(prior1 - scene.prior).sum()
                                           / np.abs(scene.prior).sum()),
        }
        self.N, self.M = scene.n_points, n_cameras

    def problem(self, m: Method):
        return self.compiled if m.compiled else self.base

    def solver(self, m: Method):
        cfg = self.cfg.with_overrides({"solver.name": m.solver, "solver.hessian": m.hessian})
        return make_solver(m.solver, self.problem(m), solver_options(cfg))

    def run(self, ms: list[Method]) -> list[dict]:
        """Rows of every method in ``ms`` (solvers, paper-lm, scipy)."""
        state = {}
        for m in ms:
            if m.kind == "solver" and m.compiled and self.compiled is None:
                self.log(f"  {m.name}: skipped (no compiled problem: no C compiler?)")
                continue
            t0 = time.perf_counter()
            solver = self.solver(m) if m.kind != "scipy" else None
            solver_s = time.perf_counter() - t0
            build = self.base_build_s + solver_s + (self.compile_s if m.compiled else 0.0)
            if m.kind == "scipy":
                build = self.build_total_s  # it evaluates the compiled residual
            state[m] = {"solver": solver, "build_s": build, "cold": [], "warm": [],
                        "spent": 0.0, "rss": 0.0}
        for rep in range(self.opts["reps"]):
            for m, st in state.items():
                if rep > 0 and st["spent"] > self.opts["rep_budget_s"]:
                    continue
                self._one_rep(m, st)
        rows = []
        for m, st in state.items():
            rows.append(self._row(m, st))
            self.log(f"  {m.name:20s} cold {fmt_s(rows[-1]['cold_s'])} warm "
                     f"{fmt_s(rows[-1]['warm_s'])} it {rows[-1]['iterations']} "
                     f"C {rows[-1]['cost']:.10e} ({rows[-1]['reps']} reps)")
        return rows

    def _one_rep(self, m: Method, st: dict) -> None:
        t_all = time.perf_counter()
        runs = []
        for which in ("cold", "warm"):
            data = self.data if which == "cold" else self.data_warm
            L = self.L if which == "cold" else self.L_warm
            cold = runs[0]["result"] if which == "warm" else None
            rss_reset()
            gc.collect()
            cpu0, t0 = time.process_time(), time.perf_counter()
            if m.kind == "scipy":
                w0 = cold["w"] if cold else None
                if w0 is None:
                    w0 = self.base.straight_waypoints(data.start, data.goal)
                out = scipy_solve(self.compiled or self.base, data, w0,
                                  self.opts["scipy_cap_s"])
                seconds = time.perf_counter() - t0
                result = {"w": out["w"], "cost": out["cost"], "iterations": out["iterations"],
                          "status": out["status"], "capped": out["capped"]}
            else:
                r = (st["solver"].solve(data, None, L) if cold is None else
                     st["solver"].solve(data, cold["sol"].w, L, warm=cold["sol"]))
                seconds = time.perf_counter() - t0
                result = {"w": r.w, "cost": r.cost, "iterations": r.iterations,
                          "status": r.status.value, "sol": r,
                          "capped": r.status.value == "time_limit"}
            cpu = time.process_time() - cpu0
            st["rss"] = max(st["rss"], rss_peak_mb())
            st[which].append({"s": seconds, "cpu": cpu, **{k: v for k, v in result.items()
                                                             if k != "sol"}})
            runs.append({"result": result})
        st["spent"] += time.perf_counter() - t_all

    def _row(self, m: Method, st: dict) -> dict:
        cold, warm = st["cold"], st["warm"]
        first_c, first_w = cold[0], warm[0]
        return {
            "method": m.name, "N": self.N, "M": self.M,
            "cold_s": median([c["s"] for c in cold]), "warm_s": median([w["s"] for w in warm]),
            "iterations": first_c["iterations"], "cost": first_c["cost"],
            "build_s": st["build_s"], "peak_rss_mb": st["rss"],
            "group": "solver", "kind": m.kind, "compiled": m.compiled,
            "warm_iterations": first_w["iterations"], "warm_cost": first_w["cost"],
            "status": first_c["status"], "warm_status": first_w["status"],
            "capped": bool(any(c["capped"] for c in cold + warm)), "reps": len(cold),
            "cold_cpu_s": median([c["cpu"] for c in cold]),
            "warm_cpu_s": median([w["cpu"] for w in warm]),
            "cold_min_s": min(c["s"] for c in cold), "warm_min_s": min(w["s"] for w in warm),
        }

    def eval_rows(self) -> list[dict]:
        """cost and cost+Jacobian evaluation alone, per implementation, at the straight
        path (median time per evaluation; ``iterations`` is the number of calls timed)."""
        from nlpplan.problem import BufferedFunction as _Buffered
        from nlpplan.solvers.paper_lm import PaperLMSolver

        data = self.data
        w0 = self.base.straight_waypoints(data.start, data.goal)
        p = self.base.pack(data)
        rows = []

        def add(name, fn, cost_of, build_s):
            rss_reset()
            value = cost_of(fn())
            seconds, calls = time_per_call(fn)
            rows.append({"method": name, "N": self.N, "M": self.M, "cold_s": seconds,
                         "warm_s": None, "iterations": calls, "cost": float(value),
                         "build_s": build_s, "peak_rss_mb": rss_peak_mb(), "group": "eval"})

        for tag, pr in (("compiled", self.compiled), ("vm", self.base)):
            if pr is None:
                continue
            build = self.base_build_s + (self.compile_s if tag == "compiled" else 0.0)
            for what, f, cost_of in (
                    ("cost", pr.cost, lambda out: out[0][0]),
                    ("cost+jac", pr.residual_jac, lambda out: out[0] @ out[0])):
                buf = _Buffered(f)
                buf.p[:] = p
                add(f"eval-{what}/{tag}", lambda buf=buf: buf(w0), cost_of, build)
        t0 = time.perf_counter()
        plm = PaperLMSolver(self.base, solver_options(self.cfg.with_overrides(
            {"solver.name": "paper-lm", "solver.hessian": None})))
        ctx = plm._setup(data)
        build = self.base_build_s + time.perf_counter() - t0
        add("eval-cost/paper-lm", lambda: plm._residual(w0, ctx), lambda r: r @ r, build)
        add("eval-cost+jac/paper-lm", lambda: plm._residual_jac(w0, ctx, PAPER_LM_FD_STEP),
            lambda out: out[0] @ out[0], build)
        if self.compiled is not None:  # what least_squares does: n + 1 residuals per Jacobian
            res, pd = self.compiled.residual, ca.DM(p)

            def fd():
                r0 = np.asarray(res(ca.DM(w0), pd)).ravel()
                h = SCIPY_FD_STEP * np.maximum(1.0, np.abs(w0))
                J = np.empty((r0.size, w0.size))
                for k in range(w0.size):
                    x = w0.copy()
                    x[k] += h[k]
                    J[:, k] = (np.asarray(res(ca.DM(x), pd)).ravel() - r0) / h[k]
                return r0, J

            add("eval-cost+jac/scipy-fd", fd, lambda out: out[0] @ out[0], self.build_total_s)
        return rows


def colmap_rows(folder: str | Path, opts: dict, log) -> tuple[list[dict], dict]:
    """Plans on a COLMAP reconstruction at full size and with ``cost.subset``.

    The config is that of ``configs/lund_door.yaml`` (goal 9 units towards the door, K = 4,
    alpha = 1e-5, q = 2, tight bound, -y up, the model's camera). Each row's ``cost`` is the
    minimized (smooth) cost on the points planned on; ``u_all`` and ``c_all`` the
    hard-visibility U and C = U + alpha D of the plan over all points, ``*_vs_full`` their
    ratios to the full-size lm-exact plan's. Every row names its ``visibility`` model (the
    config's default: ``learned`` where the scene fitted one, else ``fov``) and its
    ``backend`` (``codegen.backend``: ``kernels``, ``casadi`` or ``vm``); ``opts["compiled"]``
    false plans in CasADi's virtual machine (the ``/vm`` rows).
    """
    raw = {
        "name": "lund_door", "seed": 0, "camera": {"sigma": 1.0, "up": [0, -1, 0]},
        "scene": {"kind": "colmap", "path": str(Path(folder).resolve())},
        "path": {"goal": [1.0, 0.0, 8.0], "waypoints": 4},
        "cost": {"alpha": 1.0e-5, "q": 2}, "bound": "tight",
        "solver": {"name": "lm", "hessian": "exact", "max_iter": 200,
                   "compiled": bool(opts.get("compiled", True))},
    }
    base_cfg = config_from_dict(raw)
    t0 = time.perf_counter()
    scene = build_scene(base_cfg)
    scene_s = time.perf_counter() - t0
    model = visibility_model(base_cfg, scene)
    info = {"folder": str(folder), "points": scene.n_points, "scene_s": scene_s,
            "notes": list(scene.notes), "visibility": model}
    tag = "compiled" if base_cfg.solver.compiled else "vm"
    runs = [(f"{s}-{_SHORT[h]}/{tag}", s, h, None) for s, h in
            (("lm", "exact"), ("lm", "gauss-newton"), ("sqp", "gauss-newton"),
             ("ipopt", "gauss-newton"), ("ipopt", "exact"))]
    runs += [(f"lm-exact/{tag} subset={k}", "lm", "exact", k) for k in SUBSETS
             if k < scene.n_points]
    rows = []
    full = None
    for name, solver, hessian, subset in runs:
        cfg = base_cfg.with_overrides({"solver.name": solver, "solver.hessian": hessian,
                                       "cost.subset": subset})
        gc.collect()
        rss_reset()
        t0 = time.perf_counter()
        planner = Planner(planner_options(cfg, model), scene.n_points)
        problem, _ = planner.problem_and_solver()
        build_s = time.perf_counter() - t0
        backend = planner.builder.prepare(problem.shape, planner.options.poses.mode)
        info.setdefault("backend", backend)
        start, goal = scene.history[-1], np.asarray(cfg.path.goal, dtype=float)
        data = planner.data(scene.points, scene.prior, start, goal,
                            interest_point(cfg.path.interest, scene.points),
                            **scene.visibility_data())
        L = planner.bounds(data)["L"]
        times, cpus, sol = [], [], None
        for _ in range(max(1, min(opts["reps"], COLMAP_MAX_REPS))):
            cpu0, t0 = time.process_time(), time.perf_counter()
            sol = planner.plan(data, bound=L)  # the subset is chosen inside, per solve
            times.append(time.perf_counter() - t0)
            cpus.append(time.process_time() - cpu0)
        report = planner.evaluate(sol.w, data)
        if subset is None and name.startswith("lm-exact"):
            full = report
        rows.append({
            "method": name, "N": planner.n_planned, "M": problem.shape.n_cameras,
            "cold_s": median(times), "warm_s": None, "iterations": sol.iterations,
            "cost": sol.cost, "build_s": build_s, "peak_rss_mb": rss_peak_mb(),
            "group": "colmap", "points_total": scene.n_points, "status": sol.status.value,
            "visibility": model, "backend": backend,
            "u_all": report["uncertainty"], "path_cost": report["path_cost"],
            "c_all": report["cost"], "cold_cpu_s": median(cpus),
            "u_all_vs_full": None if full is None else report["uncertainty"] / full["uncertainty"],
            "c_all_vs_full": None if full is None else report["cost"] / full["cost"],
        })
        r = rows[-1]
        log(f"  {name:30s} {fmt_s(r['cold_s'])} it {r['iterations']} U_all {r['u_all']:.6e}"
            f" C_all {r['c_all']:.6e} RSS {r['peak_rss_mb']:.0f} MB")
        del planner, problem
    return rows, info
