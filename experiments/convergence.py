"""Convergence on real and aerial-type maps: iterations per continuation stage, status,
hard C and time of ipopt, lm (exact) and lm (gauss-newton) on every shipped COLMAP config
and on the generated aerial model (experiments/aerial_model.py) in two units: metres, and
units of 40 m (a COLMAP model's scale is arbitrary; a plan must not depend on it).

Run from the repository root:
    python experiments/convergence.py [--aerial DIR] [--only NAME ...] > out.md
    python experiments/convergence.py compare BEFORE.md AFTER.md  # the tables side by side
``--aerial DIR``: where the aerial models and their configs are written (default
/tmp/nlpplan-aerial). Costs are the planner's hard-visibility evaluation of the returned
plan; iterations are summed over the continuation's stages (per stage in brackets).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # this checkout's nlpplan, not an installed one
sys.path.insert(0, str(ROOT / "experiments"))

from aerial_model import write_aerial_model  # noqa: E402

from nlpplan.app.config import load_config  # noqa: E402
from nlpplan.app.options import planner_options  # noqa: E402
from nlpplan.app.scene import build_scene, visibility_model  # noqa: E402
from nlpplan.planner import PlanCallbacks, Planner, prior_uncertainty  # noqa: E402
from nlpplan.scenes.scene import interest_point  # noqa: E402

SHIPPED = ("lund_door", "crane_mast", "crane_mast_relative")
SOLVERS = {
    "ipopt exact": ["solver.name=ipopt", "solver.hessian=exact"],
    "lm exact": ["solver.name=lm", "solver.hessian=exact"],
    "lm gauss-newton": ["solver.name=lm", "solver.hessian=gauss-newton"],
    "trust-region": ["solver.name=trust-region", "solver.hessian=exact"],
}
ALPHAS = {"x 1": 1.0, "/ 10": 0.1, "/ 100": 0.01}
UNITS = {"aerial_m": 1.0, "aerial_u40": 40.0, "aerial_km": 1000.0, "aerial_cm": 0.01}


def planner_and_data(cfg, goal, callbacks: PlanCallbacks | None = None):
    """The run's planner (``cfg``'s visibility model) and data, as ``nlpplan run`` builds
    them: the start camera's real rotation, the map's visibility fit."""
    scene = build_scene(cfg)
    options = planner_options(cfg, visibility_model=visibility_model(cfg, scene))
    planner = Planner(options, scene.n_points, callbacks)
    data = planner.data(scene.points, scene.prior, scene.history[-1],
                        np.asarray(goal, float),
                        interest_point(cfg.path.interest, scene.points),
                        start_rotation=scene.history_rotations[-1],
                        **scene.visibility_data())
    return planner, data


def aerial_config(folder: Path, name: str, unit: float) -> Path:
    """Write the aerial model in ``unit`` [m] and its config (lund_door's, adapted: z up,
    the goal and alpha of ``aerial_cases``); returns the config's path."""
    model = folder / name
    write_aerial_model(model, unit)
    cfg = folder / f"{name}.yaml"
    cfg.write_text(
        f"name: {name}\nseed: 0\ncamera: {{sigma: 1.0, up: [0, 0, 1]}}\n"
        f"scene: {{kind: colmap, path: {model}}}\n"
        "path: {goal: [0.0, 0.0, 0.0], waypoints: 4}\n"
        "cost: {alpha: 1.0, q: 2}\nbound: tight\n"
        "solver: {name: lm, hessian: exact, max_iter: 200}\noutput: {figures: false}\n")
    return cfg


def aerial_cases(cfg_path: Path) -> list[tuple[str, list[str]]]:
    """``(label, overrides)`` of the aerial map: two goals from the model's cameras (h
    their last spacing, t the last strip's direction): ``along`` = start + 3 h t + 2 h
    across (to the side of the field), ``down`` = half way to the median ground point (a
    descent over the field); three weights alpha* x (1, 1/10, 1/100) with alpha*
    D(straight) = U_0 / 10."""
    cfg = load_config(cfg_path)
    scene = build_scene(cfg)
    H = np.asarray(scene.history, float)
    s, h = H[-1], float(np.linalg.norm(H[-1] - H[-2]))
    t = (H[-1] - H[-2]) / h
    across = np.cross([0.0, 0.0, 1.0], t)
    across = -across if across @ (np.median(scene.points, axis=0) - s) < 0 else across
    goals = {"along": s + 3 * h * t - 2 * h * across,
             "down": s + 0.5 * (np.median(scene.points, axis=0) - s)}
    out = []
    for label, goal in goals.items():
        g = "[" + ", ".join(repr(float(v)) for v in goal) + "]"
        planner, data = planner_and_data(load_config(cfg_path, [f"path.goal={g}"]), goal)
        problem, _ = planner.problem_and_solver()
        D = planner.evaluate(problem.straight_waypoints(data.start, goal), data)["path_cost"]
        a_star = prior_uncertainty(data.prior6) / (10 * D)
        out += [(f"{label}, alpha* {name}", [f"path.goal={g}", f"cost.alpha={a_star * f!r}"])
                for name, f in ALPHAS.items()]
    return out


def run(cfg_path: Path, overrides: list[str], log: list | None = None) -> dict:
    """One plan of the config with ``overrides``: hard C, straight hard C, iterations
    (total and per stage), status, solve and wall time."""
    cfg = load_config(cfg_path, overrides)
    iteration = None if log is None else log.append
    planner, data = planner_and_data(cfg, cfg.path.goal, PlanCallbacks(iteration=iteration))
    t0 = time.perf_counter()
    sol = planner.plan(data)
    wall = time.perf_counter() - t0
    problem, _ = planner.problem_and_solver()
    hard = planner.evaluate(sol.w, data)["cost"]
    straight = planner.evaluate(problem.straight_waypoints(data.start, data.goal), data)["cost"]
    stages = [int(s["iterations"]) for s in sol.extra.get("continuation", [])]
    return {"hard": hard, "straight": straight, "iterations": sol.iterations,
            "stages": stages, "status": sol.status.value, "time": sol.solve_time_s,
            "wall": wall, "w": np.asarray(sol.w, float)}


def read_table(path: Path) -> dict:
    """``{(map, case, solver): row}`` of a table this script printed."""
    rows = {}
    for line in Path(path).read_text().splitlines()[2:]:
        f = [c.strip() for c in line.strip("|").split("|")]
        rows[tuple(f[:3])] = {"hard": float(f[3]), "gain": float(f[5]),
                              "iterations": int(f[6].split()[0]), "stages": f[6].split()[1],
                              "status": f[7]}
    return rows


def unit_spread(rows: dict, solver: str) -> tuple[int, float]:
    """Over the aerial cases: the largest range of the iterations across the model's units
    and the largest relative range of the hard C in metres (C times the unit squared)."""
    worst_it, worst_c = 0, 0.0
    cases = {case for (m, case, sv) in rows if m in UNITS and sv == solver}
    for case in cases:
        its = [rows[(m, case, solver)]["iterations"] for m in UNITS]
        cs = [rows[(m, case, solver)]["hard"] * u ** 2 for m, u in UNITS.items()]
        worst_it = max(worst_it, max(its) - min(its))
        worst_c = max(worst_c, (max(cs) - min(cs)) / min(cs))
    return worst_it, worst_c


def compare(before: Path, after: Path) -> None:
    """Print the two tables side by side and a summary per solver."""
    b, a = read_table(before), read_table(after)
    print("| map | case | solver | iterations before -> after (stages after) | status "
          "before -> after | plan/straight - 1 before -> after |")
    print("|---|---|---|---|---|---|")
    for key, ra in a.items():
        rb = b[key]
        print(f"| {' | '.join(key)} | {rb['iterations']} -> {ra['iterations']} "
              f"{ra['stages']} | {rb['status']} -> {ra['status']} | {rb['gain']:+.3e} -> "
              f"{ra['gain']:+.3e} |")
    print("\n| solver | aerial iterations median / max, before -> after | aerial statuses "
          "after | iteration range over the 4 units, before -> after | hard C range over "
          "the units, before -> after |")
    print("|---|---|---|---|---|")
    def its(rows, solver):
        v = [r["iterations"] for (m, _, sv), r in rows.items() if m in UNITS and sv == solver]
        return f"{np.median(v):g} / {max(v)}"

    for solver in SOLVERS:
        st = [r["status"] for (m, _, sv), r in a.items() if m in UNITS and sv == solver]
        counts = ", ".join(f"{k} {st.count(k)}" for k in sorted(set(st)))
        (ib, cb), (ia, ca) = unit_spread(b, solver), unit_spread(a, solver)
        print(f"| {solver} | {its(b, solver)} -> {its(a, solver)} | {counts} | {ib} -> {ia} | "
              f"{cb:.1e} -> {ca:.1e} |")


def main(argv=None) -> None:
    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] == ["compare"]:
        compare(Path(argv[1]), Path(argv[2]))
        return
    ap = argparse.ArgumentParser()
    ap.add_argument("--aerial", default="/tmp/nlpplan-aerial")
    ap.add_argument("--only", nargs="*")
    ap.add_argument("--solvers", nargs="*")
    args = ap.parse_args(argv)
    folder = Path(args.aerial)
    folder.mkdir(parents=True, exist_ok=True)
    cases = [(n, ROOT / "configs" / f"{n}.yaml", "config", []) for n in SHIPPED]
    for n, u in UNITS.items():
        if not args.only or n in args.only:
            path = aerial_config(folder, n, u)
            cases += [(n, path, label, ov) for label, ov in aerial_cases(path)]
    print("| map | case | solver | hard C plan | hard C straight | plan/straight - 1 | "
          "iterations (stages) | status | solve time [s] |")
    print("|---|---|---|---|---|---|---|---|---|")
    for name, path, label, ov in cases:
        if args.only and name not in args.only:
            continue
        for solver, overrides in SOLVERS.items():
            if args.solvers and solver not in args.solvers:
                continue
            r = run(path, [*ov, *overrides])
            stages = "+".join(str(s) for s in r["stages"])
            print(f"| {name} | {label} | {solver} | {r['hard']:.6g} | {r['straight']:.6g} | "
                  f"{r['hard'] / r['straight'] - 1:+.3e} | {r['iterations']} ({stages}) | "
                  f"{r['status']} | {r['time']:.2f} |")
            sys.stdout.flush()


if __name__ == "__main__":
    main()
