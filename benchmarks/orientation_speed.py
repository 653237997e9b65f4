"""The cost of camera orientation in solve time at N = 1000 points, K = 10 free waypoints
(issue 13): look-at, yaw, yaw-pitch and free side by side in one run.

Scene: ``configs/pointcloud.yaml`` with ``scene.n_points=1000``, ``path.waypoints=10``, the
oriented modes planning the goal's orientation too (``path.goal_orientation: free``), the
configured visibility (with continuation). Solvers: IPOPT with the exact and the
Gauss-Newton Hessian and LM with the exact Hessian, compiled (``solver.compiled: true``, the
users' default where a compiler is found) and in CasADi's virtual machine (VM).

Printed (markdown): per solver and mode the build time, the solve time (compiled: median of
``REPEATS`` solves, the modes interleaved, after a warm-up; VM: one solve after one call of
every Function), iterations (all continuation stages), time per iteration, hard-evaluated
U/U0 and C, their ratios against look-at, and the anytime comparison: the iterations after
which the first stage's smooth cost is at or below the look-at plan's first-stage smooth
cost (same data and sharpness; one solver's histories) and that many iterations' share of
the solve time. Then the time of one call of each problem Function (median of
``CALLS``, modes interleaved).

Last, the curvature at the start: the exact Hessian's eigenvalues and the mean diagonal of
the exact and the Gauss-Newton Hessian in the positions and the angles (``--curvature``:
that table alone).

Run from the repository root:
``PYTHONPATH=. python benchmarks/orientation_speed.py [--no-vm] [--exact-only] [--curvature]
[--solves-only] [--repeats R] [--schedules] [--solvers ipopt,lm,trust-region]``
(every oriented mode twice: from the straight start, ``(straight)``, the solve before the
staged starts, and ``(staged)``, from the simpler mode's plan, the stages' iterations and
times included; ``--schedules``: the staged rows with the restarted and the carried
schedule instead, and look-at on CasADi's code beside the point kernels; the solve
times' median and min); recorded in
benchmarks/orientation_speed.md.
"""

from __future__ import annotations

import dataclasses
import sys
import time
from pathlib import Path

import numpy as np

from nlpplan.app.config import load_config
from nlpplan.app.options import planner_options
from nlpplan.app.scene import build_scene
from nlpplan.planner import Planner
from nlpplan.scenes.scene import interest_point

ROOT = Path(__file__).resolve().parents[1]
MODES = ("look-at", "yaw", "yaw-pitch", "free")
SOLVERS = (("ipopt", "exact"), ("ipopt", "gauss-newton"), ("lm", "exact"),
           ("trust-region", "exact"))
REPEATS = 3  # --repeats R: another count
CALLS = 9
FUNCTIONS = ("cost", "gradient", "residual_jac", "gn_hessian", "hessian")


def staged_options(opts, staged: bool, carry: bool = False):
    """``opts`` with the staged start (``planner.staged``) on or off and its schedule
    (``orientation.carry_sharpness``)."""
    return dataclasses.replace(opts, orientation=dataclasses.replace(
        opts.orientation, staged=staged, carry_sharpness=carry))


def setup(mode: str, solver: str, hessian: str, compiled: bool, staged: bool = True,
          carry: bool = False, kernels: bool | None = None) -> dict:
    goal = "look-at" if mode == "look-at" else "free"
    sets = ["scene.n_points=1000", "path.waypoints=10", "receding.enabled=false",
            "output.figures=false", f"solver.name={solver}", f"solver.hessian={hessian}",
            f"solver.compiled={str(compiled).lower()}", f"camera.orientation={mode}",
            f"path.goal_orientation={goal}"]
    if kernels is False:
        sets.append("solver.kernels=false")
    cfg = load_config(ROOT / "configs" / "pointcloud.yaml", sets)
    scene = build_scene(cfg)
    planner = Planner(staged_options(planner_options(cfg), staged, carry), scene.n_points)
    data = planner.data(scene.points, scene.prior, scene.history[-1], cfg.path.goal,
                        interest_point(cfg.path.interest, scene.points))
    t0 = time.perf_counter()
    problem, _ = planner.problem_and_solver()
    return {"planner": planner, "data": data, "problem": problem,
            "build": time.perf_counter() - t0, "times": []}


def first_stage(sol) -> list[float]:
    """The first continuation stage's cost history (the one at the configured sharpness)."""
    stages = sol.extra.get("continuation") or [{"iterations": sol.iterations}]
    n = stages[0]["iterations"]
    return list(sol.history[: n + 1])


def row_setups(solver: str, hessian: str, compiled: bool) -> dict:
    """The rows: every mode from the straight start and staged (``--schedules``: instead
    look-at on CasADi's code beside the kernels, and every oriented mode staged with the
    restarted and the carried schedule, ``orientation.carry_sharpness`` off and on)."""
    if "--schedules" not in sys.argv:
        return {f"{m} ({'staged' if st else 'straight'})": setup(m, solver, hessian, compiled,
                                                                 st)
                for m in MODES for st in ((False, True) if m != "look-at" else (True,))}
    rows = {"look-at (staged)": setup("look-at", solver, hessian, compiled),
            "look-at (CasADi code)": setup("look-at", solver, hessian, compiled,
                                           kernels=False)}
    for m in MODES[1:]:
        for carry in (False, True):
            rows[f"{m} ({'carried' if carry else 'restart'})"] = setup(
                m, solver, hessian, compiled, carry=carry)
    return rows


def solve_rows(solver: str, hessian: str, compiled: bool) -> list[dict]:
    """Every row of ``row_setups``, solved."""
    rows = row_setups(solver, hessian, compiled)
    for r in rows.values():  # warm-up (first calls allocate); the VM's solve is slow
        if compiled:
            r["sol"] = r["planner"].plan(r["data"])
        else:
            w0 = r["problem"].initial_variables(
                r["problem"].straight_waypoints(r["data"].start, r["data"].goal), r["data"])
            for name in FUNCTIONS:
                getattr(r["problem"], name)(w0, r["problem"].pack(r["data"]))
    repeats = int(sys.argv[sys.argv.index("--repeats") + 1]) if "--repeats" in sys.argv else REPEATS
    for _ in range(repeats if compiled else 1):
        for r in rows.values():  # interleaved: the load drifts alike for every mode
            r["sol"] = r["planner"].plan(r["data"])
            r["times"].append(r["sol"].solve_time_s)
    out = []
    ref_smooth = first_stage(rows["look-at (staged)"]["sol"])[-1]
    for m, r in rows.items():
        sol = r["sol"]
        rep = r["planner"].evaluate(sol.w, r["data"])
        hist = first_stage(sol)
        reach = next((k for k, c in enumerate(hist) if c <= ref_smooth * (1 + 1e-9)), None)
        out.append({"mode": m, "n_var": r["problem"].n_variables, "build": r["build"],
                    "time": float(np.median(r["times"])), "iters": sol.iterations,
                    "min": float(np.min(r["times"])),
                    "U": rep["relative_uncertainty"], "C": rep["cost"], "reach": reach,
                    "stages": [st["iterations"] for st in sol.extra.get("stages")
                               or sol.extra.get("continuation", [])],
                    "status": sol.status.value})
    return out


def print_solves(solver: str, hessian: str, compiled: bool) -> None:
    rows = solve_rows(solver, hessian, compiled)
    la = rows[0]
    per0 = la["time"] / max(la["iters"], 1)
    kind = "compiled" if compiled else "VM"
    print(f"### {solver} ({hessian}), {kind}\n")
    print("| orientation | variables | build [s] | solve [s] | / look-at | min [s] | / look-at "
          "| iterations (stages) | s / iteration | / look-at | U/U0 | C | C / C(look-at) "
          "| reaches look-at's cost after | time to it [s] | / look-at | status |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        per = r["time"] / max(r["iters"], 1)
        stages = "+".join(str(s) for s in r["stages"]) or str(r["iters"])
        if r["reach"] is None:
            reach, t_reach, ratio = "never", "-", "-"
        else:
            t = per * r["reach"]
            reach, t_reach = f"{r['reach']} it.", f"{t:.3f}"
            ratio = f"{t / (per0 * max(la['reach'], 1)):.2f}"
        print(f"| {r['mode']} | {r['n_var']} | {r['build']:.1f} | {r['time']:.3f} | "
              f"{r['time'] / la['time']:.2f} | {r['min']:.3f} | {r['min'] / la['min']:.2f} | "
              f"{r['iters']} ({stages}) | {per:.4f} | "
              f"{per / per0:.2f} | {r['U']:.5f} | {r['C']:.6g} | {r['C'] / la['C']:.4f} | "
              f"{reach} | {t_reach} | {ratio} | {r['status']} |")
    print()
    sys.stdout.flush()


def print_functions(compiled: bool) -> None:
    probs = {}
    for m in MODES:
        r = setup(m, "ipopt", "exact", compiled)
        pr, data = r["problem"], r["data"]
        w0 = pr.initial_variables(pr.straight_waypoints(data.start, data.goal), data)
        probs[m] = (pr, w0, pr.pack(data))
    times = {m: {f: [] for f in FUNCTIONS} for m in MODES}
    for k in range(CALLS + 1):
        for m, (pr, w, p) in probs.items():
            for f in FUNCTIONS:
                t0 = time.perf_counter()
                getattr(pr, f)(w, p)
                if k:  # the first call allocates
                    times[m][f].append(time.perf_counter() - t0)
    kind = "compiled" if compiled else "VM"
    print(f"### One call of each Function [ms], {kind} (x look-at)\n")
    print("| Function | " + " | ".join(MODES) + " |")
    print("|---|" + "---|" * len(MODES))
    for f in FUNCTIONS:
        t0 = np.median(times["look-at"][f])
        cells = [f"{1e3 * np.median(times[m][f]):.1f} ({np.median(times[m][f]) / t0:.2f})"
                 for m in MODES]
        print(f"| {f} | " + " | ".join(cells) + " |")
    print()
    sys.stdout.flush()


def print_curvature() -> None:
    """The curvature at the start (the look-at cameras on the straight path): eigenvalues of
    the exact Hessian of C (the orientation block alone too) and the mean diagonal entries of
    the exact and the Gauss-Newton Hessian in the positions and in the angles."""
    print("## Curvature at the look-at start\n")
    print("| orientation | min eig(H) | max eig(H) | max eig(H_theta) | mean diag H: positions "
          "| angles | mean diag H_GN: positions | angles |")
    print("|---|---|---|---|---|---|---|---|")
    for m in MODES:
        r = setup(m, "ipopt", "exact", True)
        pr, data = r["problem"], r["data"]
        n = 3 * pr.shape.n_free
        w0 = pr.initial_variables(pr.straight_waypoints(data.start, data.goal), data)
        p = pr.pack(data)
        H, G = (np.asarray(f(w0, p)) for f in (pr.hessian, pr.gn_hessian))
        ev = np.linalg.eigvalsh(H)
        th = f"{np.linalg.eigvalsh(H[n:, n:]).max():.2e}" if H.shape[0] > n else "-"
        ang = [f"{np.diag(M)[n:].mean():.2e}" if H.shape[0] > n else "-" for M in (H, G)]
        print(f"| {m} | {ev[0]:.2e} | {ev[-1]:.2e} | {th} | {np.diag(H)[:n].mean():.2e} | "
              f"{ang[0]} | {np.diag(G)[:n].mean():.2e} | {ang[1]} |")
    print()


def main() -> None:
    vm = "--no-vm" not in sys.argv
    if "--curvature" in sys.argv:  # the curvature table alone
        print_curvature()
        return
    print("# Cost of camera orientation in solve time (N = 1000, K = 10)\n")
    print("Recorded by `PYTHONPATH=. python benchmarks/orientation_speed.py` "
          f"({time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}).\n")
    print("## Solves\n")
    for compiled in ((True, False) if vm else (True,)):
        names = sys.argv[sys.argv.index("--solvers") + 1].split(",") \
            if "--solvers" in sys.argv else None
        for solver, hessian in SOLVERS:
            if names is not None and solver not in names:
                continue
            if hessian == "gauss-newton" and (not compiled or "--exact-only" in sys.argv):
                continue  # the slowest solves; the exact ones tell the same
            print_solves(solver, hessian, compiled)
    if "--solves-only" in sys.argv:
        return
    print("## Functions\n")
    for compiled in ((True, False) if vm else (True,)):
        print_functions(compiled)
    print_curvature()


if __name__ == "__main__":
    main()
