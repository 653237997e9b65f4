"""The benchmark behind ``nlpplan bench``: every solver side by side, in one process.

What is timed (rows of ``bench.json``, see ``ROW_KEYS``):

- every nlpplan solver (``SOLVER_METHODS``: IPOPT exact / Gauss-Newton / L-BFGS, LM
  Gauss-Newton and exact, SQP Gauss-Newton), each on the compiled problem and on CasADi's
  virtual machine;
- ``paper-lm``: the paper's finite-difference LM with the section 6.1 bookkeeping;
- ``scipy-lsq``: ``scipy.optimize.least_squares`` with its defaults (trust-region
  reflective, its own 2-point finite differences) on the problem's residual (compiled),
  unconstrained; capped in time (``capped``);
- ``eval-cost/...`` and ``eval-cost+jac/...``: one evaluation alone, per implementation
  (compiled, virtual machine, the paper's numpy, scipy-style forward differences).

Scenes (``scene_config``): the paper's Figure 2 pass-by, seeded, with N points in the cloud
and M cameras on the path, and a history of ``HISTORY`` images taken along the approach (a
video-rate history, as in a SLAM system, instead of the paper's two images). ``cold_s`` is
the wall time of ``Solver.solve`` from the straight path; ``warm_s`` the wall time of the
re-solve after *one more noisy image taken at the current camera* (``one_more_image``: the
structure re-estimated by bundle adjustment over all images, the prior rebuilt at the new
estimate, the interest point moved to its centroid), started from the cold solution with its
warm data (multipliers, damping, last Hessian): the receding-horizon case between two
frames. Both exclude building the scene and computing the ellipsoid bound (one cost
evaluation). Timings are medians over repetitions, interleaved between the methods so that
other load on the machine affects them alike; a method whose runs at one grid point exceed
``rep_budget_s`` is not repeated further (``reps`` says how often it ran).
``peak_rss_mb`` is the process's peak resident memory during that method's runs (reset
through ``/proc/self/clear_refs`` before each run where Linux allows it, else the process's
peak so far), so it includes everything the process holds (CasADi, the other methods'
problems of that grid point).

``summary`` checks the acceptance targets of issue 6 (``acceptance``) and ``colmap`` plans
on a real reconstruction (lund_door) at full size and with ``cost.subset``.
"""

from __future__ import annotations

import contextlib
import gc
import importlib.util
import json
import math
import os
import platform
import resource
import statistics
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import casadi as ca
import numpy as np

from nlpplan.app.config import config_from_dict
from nlpplan.app.options import planner_options
from nlpplan.estimation import bundle_adjust, simulate_image
from nlpplan.planner import Planner
from nlpplan.scenes.scene import build_scene, history_prior, interest_point
from nlpplan.solvers import make_solver

ROW_KEYS = ("method", "N", "M", "cold_s", "warm_s", "iterations", "cost", "build_s",
            "peak_rss_mb")
HISTORY = 10  # images already taken, along the approach from x = 7 to x = 5 [m]
QUICK = {"n_sweep": (250, 1000, 4000), "m_sweep": (6, 12, 24), "n_at": 1000, "m_at": 12,
         "reps": 3, "rep_budget_s": 3.0, "time_limit_s": 30.0, "scipy_cap_s": 10.0,
         "compiled": True}
FULL = {**QUICK, "n_sweep": (250, 1000, 4000, 16000), "reps": 7, "rep_budget_s": 20.0,
        "time_limit_s": 300.0, "scipy_cap_s": 60.0}
SUBSETS = (250, 1000, 2000, 4000)  # cost.subset sizes tried on the real scene


@dataclass(frozen=True)
class Method:
    """One timed method: ``kind`` "solver" (an nlpplan solver), "paper-lm" or "scipy"."""

    name: str
    kind: str
    solver: str = ""
    hessian: str | None = None
    compiled: bool | None = None


SOLVER_METHODS = (("ipopt", "exact"), ("ipopt", "gauss-newton"), ("ipopt", "lbfgs"),
                  ("lm", "gauss-newton"), ("lm", "exact"), ("sqp", "gauss-newton"))
_SHORT = {"exact": "exact", "gauss-newton": "gn", "lbfgs": "lbfgs"}


def methods(compiled: bool = True) -> list[Method]:
    """Every method of a grid point, compiled solvers first (``compiled``: include them)."""
    out = []
    for comp in ((True, False) if compiled else (False,)):
        tag = "compiled" if comp else "vm"
        out += [Method(f"{s}-{_SHORT[h]}/{tag}", "solver", s, h, comp) for s, h in SOLVER_METHODS]
    out.append(Method("paper-lm", "paper-lm", "paper-lm", "gauss-newton", False))
    if importlib.util.find_spec("scipy") is not None:  # the extra nlpplan[bench]
        out.append(Method("scipy-lsq", "scipy"))
    return out


# ------------------------------------------------------------------------------ scenes
def scene_config(n_points: int, n_cameras: int, seed: int = 0, time_limit: float | None = None):
    """Config of the benchmark scene: the paper's Figure 2 pass-by (a 4 x 2 x 2 m cloud 8 m
    beside a 20 m path, 640 x 480 px, f = 500 px, 1 px noise, alpha = 0.5e-7, q = 3) with
    ``n_points`` points and ``n_cameras`` cameras on the path, ``HISTORY`` history images."""
    hist = [[7.0 - 2.0 * k / (HISTORY - 1), 0.0, 0.0] for k in range(HISTORY)]
    return config_from_dict({
        "name": f"bench-n{n_points}-m{n_cameras}", "seed": seed,
        "camera": {"fx": 500, "fy": 500, "cx": 320, "cy": 240, "width": 640, "height": 480,
                   "distortion": [0, 0], "sigma": 1.0, "up": [0, 0, 1]},
        "scene": {"kind": "cloud", "n_points": int(n_points), "center": [-5, 8, 0],
                  "extent": [4, 2, 2]},
        "path": {"history": hist, "goal": [-15, 0, 0], "waypoints": int(n_cameras) - 2,
                 "interest": "centroid"},
        "cost": {"alpha": 0.5e-7, "q": 3},
        "visibility": {"sharpness": 0.1},
        "bound": "tight",
        "solver": {"name": "lm", "hessian": "exact", "max_iter": 200, "tol": 1e-8,
                   "time_limit": time_limit},
    })


def one_more_image(cfg, scene, seed: int = 0):
    """Structure estimate and prior after one more noisy image from the current camera.

    The image (true points, hard visibility, ``camera.sigma`` of pixel noise, seeded by
    ``[seed, 1]``) is taken from the last history camera; every point is re-estimated by
    bundle adjustment over all images, poses known, from the current estimate, and the prior
    is rebuilt at the new estimate from all images.

    Returns
    -------
    points : (N, 3); prior : (N, 6) SYM3.
    """
    intr = cfg.camera.intrinsics()
    rng = np.random.default_rng([int(seed), 1])
    R, c = scene.history_rotations[-1], scene.history[-1]
    obs, mask = simulate_image(intr, R, c, scene.points_true, cfg.camera.sigma, rng)
    rotations = [*scene.history_rotations, R]
    centres = [*scene.history, c]
    observations = [o for o, _ in scene.observations] + [obs]
    masks = [m for _, m in scene.observations] + [mask]
    X, _ = bundle_adjust(intr, rotations, centres, observations, masks, scene.points)
    prior = history_prior(intr, X, rotations, centres, cfg.camera.sigma,
                          cfg.scene.regularization)
    return X, prior


# ------------------------------------------------------------------------ measurement
def _rss_reset() -> bool:
    """Reset the kernel's peak-RSS mark of this process (Linux >= 4.0); False if not."""
    try:
        with open("/proc/self/clear_refs", "w") as f:
            f.write("5")
        return True
    except OSError:
        return False


def _rss_peak_mb() -> float:
    """Peak resident memory [MB]: ``VmHWM`` since the last reset, else ``ru_maxrss``."""
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return peak / (1024.0 * 1024.0) if sys.platform == "darwin" else peak / 1024.0


def _median(values):
    values = [v for v in values if v is not None]
    return float(statistics.median(values)) if values else None


def _time_per_call(f, min_time: float = 0.2, max_calls: int = 2000) -> tuple[float, int]:
    """Median time of one call of ``f`` [s] over batches filling ``min_time``; calls made."""
    f()
    t0 = time.perf_counter()
    f()
    one = max(time.perf_counter() - t0, 1e-7)
    per_batch = max(1, min(max_calls // 5, int(min_time / 5 / one)))
    times = []
    for _ in range(5):
        t0 = time.perf_counter()
        for _ in range(per_batch):
            f()
        times.append((time.perf_counter() - t0) / per_batch)
    return float(statistics.median(times)), 5 * per_batch + 2


class _Capped(Exception):
    """Raised inside scipy's residual callback at the time cap."""


def scipy_solve(problem, data, w0, time_cap: float) -> dict:
    """``scipy.optimize.least_squares`` with its defaults on the problem's residual.

    Unconstrained: scipy has no ellipsoid constraint (by Theorem 1 the bound is inactive at
    any path cheaper than the straight one). At ``time_cap`` [s] the best point evaluated
    so far is returned with ``capped`` True.
    """
    from scipy.optimize import least_squares

    pd = ca.DM(problem.pack(data))
    res = problem.residual
    best = {"cost": math.inf, "x": np.array(w0, dtype=float)}
    deadline = time.perf_counter() + time_cap

    def fun(x):
        if time.perf_counter() > deadline:
            raise _Capped
        r = np.asarray(res(ca.DM(x), pd)).ravel()
        c = float(r @ r)
        if c < best["cost"]:
            best.update(cost=c, x=np.array(x, dtype=float))
        return r

    t0 = time.perf_counter()
    try:
        sol = least_squares(fun, np.asarray(w0, dtype=float))
        status = "success" if sol.success else f"failed (scipy status {sol.status})"
        x, its, capped = sol.x, int(sol.njev), False
    except _Capped:
        x, its, status, capped = best["x"], None, "time cap", True
    seconds = time.perf_counter() - t0
    cost = float(problem.cost(ca.DM(x), pd)[0])
    return {"w": x, "cost": cost, "iterations": its, "status": status, "capped": capped,
            "seconds": seconds}


# ------------------------------------------------------------------------- one grid point
class _Runner:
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
            cfg.with_overrides({"solver.compiled": bool(opts["compiled"])})), scene.n_points)
        self.planner = planner
        compiled, _ = planner.problem_and_solver(K)
        self.build_total_s = time.perf_counter() - t0
        self.compiled = compiled if getattr(compiled, "compiled", False) else None
        self.base = compiled.base if self.compiled is not None else compiled
        self.base_build_s = float(getattr(self.base, "build_time_s", 0.0))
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
        return make_solver(m.solver, self.problem(m), cfg.solver)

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
            self.log(f"  {m.name:20s} cold {_fmt_s(rows[-1]['cold_s'])} warm "
                     f"{_fmt_s(rows[-1]['warm_s'])} it {rows[-1]['iterations']} "
                     f"C {rows[-1]['cost']:.10e} ({rows[-1]['reps']} reps)")
        return rows

    def _one_rep(self, m: Method, st: dict) -> None:
        t_all = time.perf_counter()
        runs = []
        for which in ("cold", "warm"):
            data = self.data if which == "cold" else self.data_warm
            L = self.L if which == "cold" else self.L_warm
            cold = runs[0]["result"] if which == "warm" else None
            _rss_reset()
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
            st["rss"] = max(st["rss"], _rss_peak_mb())
            st[which].append({"s": seconds, "cpu": cpu, **{k: v for k, v in result.items()
                                                             if k != "sol"}})
            runs.append({"result": result})
        st["spent"] += time.perf_counter() - t_all

    def _row(self, m: Method, st: dict) -> dict:
        cold, warm = st["cold"], st["warm"]
        first_c, first_w = cold[0], warm[0]
        return {
            "method": m.name, "N": self.N, "M": self.M,
            "cold_s": _median([c["s"] for c in cold]), "warm_s": _median([w["s"] for w in warm]),
            "iterations": first_c["iterations"], "cost": first_c["cost"],
            "build_s": st["build_s"], "peak_rss_mb": st["rss"],
            "group": "solver", "kind": m.kind, "compiled": m.compiled,
            "warm_iterations": first_w["iterations"], "warm_cost": first_w["cost"],
            "status": first_c["status"], "warm_status": first_w["status"],
            "capped": bool(any(c["capped"] for c in cold + warm)), "reps": len(cold),
            "cold_cpu_s": _median([c["cpu"] for c in cold]),
            "warm_cpu_s": _median([w["cpu"] for w in warm]),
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
            _rss_reset()
            value = cost_of(fn())
            seconds, calls = _time_per_call(fn)
            rows.append({"method": name, "N": self.N, "M": self.M, "cold_s": seconds,
                         "warm_s": None, "iterations": calls, "cost": float(value),
                         "build_s": build_s, "peak_rss_mb": _rss_peak_mb(), "group": "eval"})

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
        plm = PaperLMSolver(self.base, self.cfg.with_overrides(
            {"solver.name": "paper-lm", "solver.hessian": None}).solver)
        ctx = plm._setup(data)
        build = self.base_build_s + time.perf_counter() - t0
        add("eval-cost/paper-lm", lambda: plm._residual(w0, ctx), lambda r: r @ r, build)
        add("eval-cost+jac/paper-lm", lambda: plm._residual_jac(w0, ctx, 1.5e-8),
            lambda out: out[0] @ out[0], build)
        if self.compiled is not None:  # what least_squares does: n + 1 residuals per Jacobian
            res, pd = self.compiled.residual, ca.DM(p)

            def fd():
                r0 = np.asarray(res(ca.DM(w0), pd)).ravel()
                h = 1.49e-8 * np.maximum(1.0, np.abs(w0))
                J = np.empty((r0.size, w0.size))
                for k in range(w0.size):
                    x = w0.copy()
                    x[k] += h[k]
                    J[:, k] = (np.asarray(res(ca.DM(x), pd)).ravel() - r0) / h[k]
                return r0, J

            add("eval-cost+jac/scipy-fd", fd, lambda out: out[0] @ out[0], self.build_total_s)
        return rows


def _fmt_s(x) -> str:
    """Seconds as ``12.3 ms`` below a second, ``1.23 s`` above; ``-`` for None."""
    if x is None:
        return "-"
    return f"{x * 1e3:.3g} ms" if x < 1 else f"{x:.3g} s"


# ----------------------------------------------------------------------------- machine
def machine_info() -> dict:
    """What the numbers were measured on."""
    info = {"python": platform.python_version(), "platform": platform.platform(),
            "machine": platform.machine(), "cores": os.cpu_count(),
            "casadi": ca.__version__, "numpy": np.__version__}
    with contextlib.suppress(AttributeError):
        info["cores_usable"] = len(os.sched_getaffinity(0))
    try:
        with open("/proc/cpuinfo") as f:
            names = [ln.split(":", 1)[1].strip() for ln in f if ln.startswith("model name")]
        if names:
            info["cpu"] = names[0]
    except OSError:
        pass
    try:
        with open("/proc/meminfo") as f:
            info["memory_gb"] = round(int(f.readline().split()[1]) / 1024**2, 1)
    except (OSError, ValueError, IndexError):
        pass
    with contextlib.suppress(ImportError):
        import scipy

        info["scipy"] = scipy.__version__
    from nlpplan.codegen import find_compiler
    from nlpplan.codegen.build import compiler_identity

    cc = find_compiler()
    info["compiler"] = compiler_identity(cc) if cc else None
    with contextlib.suppress(OSError):
        info["load_average_start"] = list(os.getloadavg())
    return info


# --------------------------------------------------------------------------- analysis
def _find(rows, method, N=None, M=None):
    for r in rows:
        if r["method"] == method and (N is None or r["N"] == N) and (M is None or r["M"] == M):
            return r
    return None


def exponent(rows, method: str, key: str = "N", fixed: dict | None = None) -> float | None:
    """Least-squares slope of log(cold_s) over log(key) of ``method``'s rows (at ``fixed``)."""
    pts = [(r[key], r["cold_s"]) for r in rows
           if r["method"] == method and r.get("cold_s") and r.get("group") == "solver"
           and all(r[k] == v for k, v in (fixed or {}).items())]
    if len({p[0] for p in pts}) < 2:
        return None
    x, y = np.log([p[0] for p in pts]), np.log([p[1] for p in pts])
    return float(np.polyfit(x, y, 1)[0])


def acceptance(rows, n_at: int, m_at: int) -> dict:
    """The checks of issue 6 at N = ``n_at``, M = ``m_at`` (``None`` where not measurable).

    - ``speedup_vs_paper``: paper-lm's cold time over the best nlpplan solver's (the
      fastest converged one cold), target >= 20, at a cost no worse (relative 1e-9);
    - ``warm_speedup``: the best solver's cold over its warm time, target >= 3;
    - ``n_exponent``: slope of log(cold time) over log(N) of the best solver at M =
      ``m_at``, target <= 1.2 (every method's in ``exponents``).
    """
    at = [r for r in rows if r.get("group") == "solver" and r["M"] == m_at]
    Ns = sorted({r["N"] for r in at})
    if not Ns:
        return {}
    N = min(Ns, key=lambda n: abs(n - n_at))
    here = [r for r in at if r["N"] == N and r.get("kind") == "solver" and r.get("cold_s")
            and r["status"] in ("success", "acceptable")]
    paper = _find(rows, "paper-lm", N, m_at)
    out = {"N": N, "M": m_at}
    if not here:
        return out
    best = min(here, key=lambda r: r["cold_s"])
    out["best"] = best["method"]
    out["best_cold_s"], out["best_warm_s"] = best["cold_s"], best["warm_s"]
    if paper and paper.get("cold_s"):
        rel = (best["cost"] - paper["cost"]) / abs(paper["cost"])
        out.update(paper_cold_s=paper["cold_s"], speedup_vs_paper=paper["cold_s"] / best["cold_s"],
                   cost_vs_paper_rel=rel, cost_no_worse=bool(rel <= 1e-9))
        out["speedup_ok"] = bool(out["speedup_vs_paper"] >= 20 and out["cost_no_worse"])
    if best.get("warm_s"):
        out["warm_speedup"] = best["cold_s"] / best["warm_s"]
        out["warm_ok"] = bool(out["warm_speedup"] >= 3)
    out["n_exponent"] = exponent(rows, best["method"], "N", {"M": m_at})
    if out["n_exponent"] is not None:
        out["n_exponent_ok"] = bool(out["n_exponent"] <= 1.2)
    out["exponents"] = {name: {"N": exponent(rows, name, "N", {"M": m_at}),
                               "M": exponent(rows, name, "M", {"N": N})}
                        for name in dict.fromkeys(r["method"] for r in at)}
    # The reference points of the issue (N = 1000, M = 12).
    refs = {}
    ev = _find(rows, "eval-cost+jac/compiled", N, m_at)
    if ev:
        refs["cost+jac compiled vs 0.8 ms"] = ev["cold_s"] / 0.8e-3
    for name, key, ref in (("ipopt-gn/compiled", "cold_s", 80e-3),
                           ("sqp-gn/compiled", "warm_s", 14e-3),
                           (best["method"], "cold_s", 80e-3),
                           (best["method"], "warm_s", 14e-3)):
        r = _find(rows, name, N, m_at)
        if r and r.get(key):
            refs[f"{name} {key.split('_')[0]} vs {ref * 1e3:.0f} ms"] = r[key] / ref
    out["reference_ratios"] = refs  # < 1: faster than the reference point
    return out


# ---------------------------------------------------------------------------- colmap
def colmap_rows(folder: str | Path, opts: dict, log) -> tuple[list[dict], dict]:
    """Plans on a COLMAP reconstruction at full size and with ``cost.subset``.

    The config is that of ``configs/lund_door.yaml`` (goal 9 units towards the door, K = 4,
    alpha = 1e-5, q = 2, tight bound, -y up, the model's camera). Each row's ``cost`` is the
    minimized (smooth) cost on the points planned on; ``u_all`` and ``c_all`` the
    hard-visibility U and C = U + alpha D of the plan over all points, ``*_vs_full`` their
    ratios to the full-size lm-exact plan's.
    """
    raw = {
        "name": "lund_door", "seed": 0, "camera": {"sigma": 1.0, "up": [0, -1, 0]},
        "scene": {"kind": "colmap", "path": str(Path(folder).resolve())},
        "path": {"goal": [1.0, 0.0, 8.0], "waypoints": 4},
        "cost": {"alpha": 1.0e-5, "q": 2}, "bound": "tight",
        "solver": {"name": "lm", "hessian": "exact", "max_iter": 200, "compiled": True},
    }
    base_cfg = config_from_dict(raw)
    t0 = time.perf_counter()
    scene = build_scene(base_cfg)
    scene_s = time.perf_counter() - t0
    info = {"folder": str(folder), "points": scene.n_points, "scene_s": scene_s,
            "notes": list(scene.notes)}
    runs = [(f"{s}-{_SHORT[h]}/compiled", s, h, None) for s, h in
            (("lm", "exact"), ("lm", "gauss-newton"), ("sqp", "gauss-newton"),
             ("ipopt", "gauss-newton"), ("ipopt", "exact"))]
    runs += [(f"lm-exact/compiled subset={k}", "lm", "exact", k) for k in SUBSETS
             if k < scene.n_points]
    rows = []
    full = None
    for name, solver, hessian, subset in runs:
        cfg = base_cfg.with_overrides({"solver.name": solver, "solver.hessian": hessian,
                                       "cost.subset": subset})
        gc.collect()
        _rss_reset()
        t0 = time.perf_counter()
        planner = Planner(planner_options(cfg), scene.n_points)
        problem, _ = planner.problem_and_solver()
        build_s = time.perf_counter() - t0
        start, goal = scene.history[-1], np.asarray(cfg.path.goal, dtype=float)
        data = planner.data(scene.points, scene.prior, start, goal,
                            interest_point(cfg.path.interest, scene.points))
        L = planner.bounds(data)["L"]
        times, cpus, sol = [], [], None
        for _ in range(max(1, min(opts["reps"], 3))):
            cpu0, t0 = time.process_time(), time.perf_counter()
            sol = planner.plan(data, bound=L)  # the subset is chosen inside, per solve
            times.append(time.perf_counter() - t0)
            cpus.append(time.process_time() - cpu0)
        report = planner.evaluate(sol.w, data)
        if subset is None and name.startswith("lm-exact"):
            full = report
        rows.append({
            "method": name, "N": planner.n_planned, "M": problem.shape.n_cameras,
            "cold_s": _median(times), "warm_s": None, "iterations": sol.iterations,
            "cost": sol.cost, "build_s": build_s, "peak_rss_mb": _rss_peak_mb(),
            "group": "colmap", "points_total": scene.n_points, "status": sol.status.value,
            "u_all": report["uncertainty"], "path_cost": report["path_cost"],
            "c_all": report["cost"], "cold_cpu_s": _median(cpus),
            "u_all_vs_full": None if full is None else report["uncertainty"] / full["uncertainty"],
            "c_all_vs_full": None if full is None else report["cost"] / full["cost"],
        })
        r = rows[-1]
        log(f"  {name:30s} {_fmt_s(r['cold_s'])} it {r['iterations']} U_all {r['u_all']:.6e}"
            f" C_all {r['c_all']:.6e} RSS {r['peak_rss_mb']:.0f} MB")
        del planner, problem
    return rows, info


# ---------------------------------------------------------------------------- outputs
def _num(x, fmt="{:.3g}") -> str:
    if x is None:
        return "-"
    if isinstance(x, float) and not math.isfinite(x):
        return str(x)
    return fmt.format(x)


def markdown(result: dict) -> str:
    """``bench.md``: the tables, the acceptance checks, the setup and the machine."""
    rows = result["rows"]
    lines = [f"# nlpplan bench ({'quick' if result['setup']['quick'] else 'full'})", ""]
    acc = result["summary"].get("acceptance", {})
    if acc.get("best"):
        lines += [f"Acceptance at N = {acc['N']}, M = {acc['M']} (best nlpplan solver cold: "
                  f"**{acc['best']}**):", ""]
        if "speedup_vs_paper" in acc:
            lines.append(f"- cold vs paper-lm: {_num(acc['best_cold_s'] * 1e3, '{:.1f}')} ms "
                         f"vs {_num(acc['paper_cold_s'] * 1e3, '{:.0f}')} ms = "
                         f"**{acc['speedup_vs_paper']:.1f}x** (target >= 20x), cost "
                         f"{acc['cost_vs_paper_rel']:+.1e} relative to paper-lm's: "
                         f"{'PASS' if acc['speedup_ok'] else 'FAIL'}")
        if "warm_speedup" in acc:
            lines.append(f"- warm re-solve: {_num(acc['best_warm_s'] * 1e3, '{:.1f}')} ms, "
                         f"**{acc['warm_speedup']:.1f}x** faster than cold (target >= 3x): "
                         f"{'PASS' if acc['warm_ok'] else 'FAIL'}")
        if acc.get("n_exponent") is not None:
            lines.append(f"- time over N: exponent **{acc['n_exponent']:.2f}** (target <= 1.2):"
                         f" {'PASS' if acc['n_exponent_ok'] else 'FAIL'}")
        refs = acc.get("reference_ratios", {})
        if refs:
            lines.append("- against the issue's reference points (ratio < 1: faster): "
                         + "; ".join(f"{k}: {v:.2f}" for k, v in refs.items()))
        lines.append("")
    head = "| " + " | ".join(ROW_KEYS) + " |"
    sep = "|" + "|".join(["---"] + ["--:"] * (len(ROW_KEYS) - 1)) + "|"

    def table(sel, title):
        if not sel:
            return []
        out = [f"## {title}", "", head, sep]
        for r in sel:
            flag = " (capped)" if r.get("capped") else ""
            st = "" if r.get("status") in (None, "success", "acceptable") else f" [{r['status']}]"
            out.append("| " + " | ".join([
                f"{r['method']}{flag}{st}", str(r["N"]), str(r["M"]),
                _fmt_s(r["cold_s"]), _fmt_s(r["warm_s"]),
                _num(r["iterations"], "{}"), _num(r["cost"], "{:.9e}"),
                _num(r["build_s"], "{:.2f} s"), _num(r["peak_rss_mb"], "{:.0f}")]) + " |")
        return out + [""]

    solver_rows = [r for r in rows if r.get("group") == "solver"]
    eval_rows = [r for r in rows if r.get("group") == "eval"]
    col_rows = [r for r in rows if r.get("group") == "colmap"]
    lines += table(solver_rows, "Solvers (cold: from the straight path; warm: after one more "
                                "image)")
    lines += table(eval_rows, "One evaluation (cold_s: median time per call; iterations: "
                              "calls timed; cost: C at the straight path)")
    col = result.get("colmap")
    if col_rows:
        lines += table(col_rows, f"Real scene: {Path(col['folder']).name}, "
                                 f"{col['points']} points (cost: minimized on the N planned)")
        lines += ["Over all points (hard visibility) of each plan, and relative to the "
                  "full-size lm-exact plan:", "",
                  "| method | planned N | U all | C = U + alpha D all | U vs full | C vs full |",
                  "|---|--:|--:|--:|--:|--:|"]
        lines += [f"| {r['method']} | {r['N']} | {r['u_all']:.6e} | {r['c_all']:.6e} | "
                  f"{_num(r['u_all_vs_full'], '{:.4f}')} | {_num(r['c_all_vs_full'], '{:.4f}')} |"
                  for r in col_rows]
        lines.append("")
    ex = acc.get("exponents", {})
    if ex:
        lines += ["## Exponents of cold time (log-log slope)", "", "| method | over N | over M |",
                  "|---|--:|--:|"]
        lines += [f"| {k} | {_num(v['N'], '{:.2f}')} | {_num(v['M'], '{:.2f}')} |"
                  for k, v in ex.items()]
        lines.append("")
    setup, mach = result["setup"], result["machine"]
    lines += ["## Setup", ""] + [f"- {k}: {v}" for k, v in setup.items() if k != "warm_change"]
    lines += ["- warm change (mean point shift [m], relative change of the prior "
              "information): " + "; ".join(f"{k}: {v['mean_point_shift']:.3f}, "
                                           f"{v['relative_prior_change']:.3f}"
                                           for k, v in setup.get("warm_change", {}).items()), ""]
    lines += ["## Machine", ""] + [f"- {k}: {v}" for k, v in mach.items()] + [""]
    return "\n".join(lines)


def plot(result: dict, path: Path) -> bool:
    """Scaling plot (cold time over N at M = m_at, over M at N = n_at); False without
    matplotlib."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return False
    rows = [r for r in result["rows"] if r.get("group") == "solver" and r.get("cold_s")]
    acc = result["summary"].get("acceptance", {})
    n_at, m_at = acc.get("N"), result["setup"]["m_at"]
    fig, axes = plt.subplots(1, 2, figsize=(12, 5))
    names = list(dict.fromkeys(r["method"] for r in rows))
    bases = list(dict.fromkeys(n.split("/")[0] for n in names))
    colors = {b: f"C{i % 10}" for i, b in enumerate(bases)}  # compiled and VM alike
    for ax, key, fixed, label in ((axes[0], "N", ("M", m_at), "points N"),
                                  (axes[1], "M", ("N", n_at), "cameras M")):
        for name in names:
            pts = sorted((r[key], r["cold_s"]) for r in rows
                         if r["method"] == name and r[fixed[0]] == fixed[1])
            if len(pts) < 2:
                continue
            style = "-" if "/compiled" in name else ("--" if "/vm" in name else ":")
            lw = 2.5 if name == acc.get("best") else 1.2
            ax.loglog(*zip(*pts, strict=True), style, color=colors[name.split("/")[0]],
                      marker="o", ms=3, lw=lw, label=name)
        if key == "N":
            x = np.array(sorted({r["N"] for r in rows if r["M"] == m_at}), dtype=float)
            if x.size and acc.get("best_cold_s"):
                ax.loglog(x, acc["best_cold_s"] * x / acc["N"], color="0.6", lw=0.8,
                          label="linear through best")
        ticks = sorted({r[key] for r in rows if r[fixed[0]] == fixed[1]})
        if ticks:
            ax.set_xticks(ticks, [str(t) for t in ticks])
            ax.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
        ax.set_xlabel(label)
        ax.set_ylabel("cold solve [s]")
        ax.set_title(f"cold solve time, {fixed[0]} = {fixed[1]}")
        ax.grid(True, which="both", alpha=0.3)
    if axes[1].get_legend_handles_labels()[0]:
        axes[1].legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.02, 1.0))
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return True


# ------------------------------------------------------------------------------- entry
def default_colmap() -> Path | None:
    """``data/lund_door`` below the working directory, if it is there."""
    p = Path("data") / "lund_door"
    return p if (p / "points3D.txt").is_file() else None


def run_bench(quick: bool = True, out_dir: str | os.PathLike = "benchmarks",
              colmap: str | os.PathLike | None = None, seed: int = 0, grid: dict | None = None,
              method_filter=None, log=None) -> dict:
    """Run the benchmark and write ``bench.json``, ``bench.md`` and ``scaling.png``.

    Parameters
    ----------
    quick : the acceptance grid (``QUICK``); else ``FULL`` (adds N = 16000, more reps).
    out_dir : folder for the three files (created).
    colmap : COLMAP model folder for the real-scene section; None skips it.
    seed : scene seed.
    grid : overrides of the grid options (``QUICK`` keys; tests use a tiny grid).
    method_filter : optional predicate on ``Method`` (tests).
    log : progress callback (default: stderr).

    Returns
    -------
    ``{"rows", "machine", "setup", "summary", "colmap"}`` as written to ``bench.json``.
    """
    log = log or (lambda msg: print(msg, file=sys.stderr, flush=True))
    with contextlib.suppress(ImportError):  # not on the clock of the first scipy solve
        import scipy.optimize  # noqa: F401
    opts = {**(QUICK if quick else FULL), **(grid or {})}
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    machine = machine_info()
    t_start = time.perf_counter()
    points = [(n, opts["m_at"]) for n in opts["n_sweep"]]
    points += [(opts["n_at"], m) for m in opts["m_sweep"] if (opts["n_at"], m) not in points]
    rows, changes, compiled_now = [], {}, False
    for n, m in points:
        log(f"N = {n}, M = {m}")
        runner = _Runner(n, m, opts, seed, log)
        ms = [x for x in methods(runner.compiled is not None)
              if method_filter is None or method_filter(x)]
        rows += runner.run(ms)
        rows += runner.eval_rows()
        changes[f"N={runner.N},M={runner.M}"] = runner.change
        compiled_now |= runner.compiled_now
        del runner
        gc.collect()
    col_info = None
    if colmap is not None:
        log(f"real scene {colmap}")
        col_rows, col_info = colmap_rows(colmap, opts, log)
        rows += col_rows
    setup = {
        "quick": quick, **{k: (list(v) if isinstance(v, tuple) else v) for k, v in opts.items()},
        "scene": f"Figure 2 pass-by (cloud), seed {seed}, {HISTORY} history images from x = 7 "
                 "to 5 m, goal x = -15 m, alpha 0.5e-7, q 3, tight bound, tol 1e-8",
        "warm": "re-solve after one more noisy image from the current camera (bundle "
                "adjustment over all images, prior rebuilt, interest at the new centroid), "
                "from the cold solution with its warm data",
        "warm_change": changes,
        "timing": "wall time of Solver.solve (median over reps, interleaved); excludes the "
                  "scene and the bound; build_s: symbolic problem + compile or cache load + "
                  "solver construction",
        "compiled_this_run": compiled_now,
        "total_s": None,
    }
    with contextlib.suppress(OSError):
        machine["load_average_end"] = list(os.getloadavg())
    setup["total_s"] = time.perf_counter() - t_start
    result = {"rows": rows, "machine": machine, "setup": setup,
              "summary": {"acceptance": acceptance(rows, opts["n_at"], opts["m_at"])},
              "colmap": col_info}
    (out / "bench.json").write_text(json.dumps(_json(result), indent=1, allow_nan=False))
    (out / "bench.md").write_text(markdown(result))
    plot(result, out / "scaling.png")
    return result


def _json(obj):
    if isinstance(obj, dict):
        return {str(k): _json(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_json(v) for v in obj]
    if isinstance(obj, (np.floating, float)):
        return float(obj) if math.isfinite(obj) else None
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, np.bool_):
        return bool(obj)
    return obj
