"""The staged plans of each orientation mode with IPOPT, LM and the trust-region solver
(all with the exact Hessian) on the two-cluster scenes of ``orientation_modes.py``: hard C,
iterations (the whole staged solve, and per stage), whole solve time (after a warm-up
plan that builds the problems; shared machine: compare the iterations).

Run from the repository root:
``PYTHONPATH=. python experiments/orientation_solvers.py [--seeds 1,2,3,4]
[--solvers ipopt,lm,trust-region]``; recorded in experiments/orientation_modes.md.
"""

from __future__ import annotations

import dataclasses
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import orientation_modes as om  # noqa: E402

from nlpplan.planner import Planner  # noqa: E402

SOLVERS = ("ipopt", "lm", "trust-region")


def row(opts, args, n, mode: str, solver: str) -> str:
    o = om.vary(opts, mode, "known", "staged")
    o = dataclasses.replace(o, solver=dataclasses.replace(o.solver, name=solver,
                                                          hessian="exact"))
    pl = Planner(o, n)
    data = pl.data(*args)
    pl.plan(data)  # builds the problems of every stage
    t0 = time.perf_counter()
    sol = pl.plan(data)
    seconds = time.perf_counter() - t0
    stages = "+".join(str(st["iterations"]) for st in sol.extra.get("stages", [])) or "-"
    return (f"{pl.evaluate(sol.w, data)['cost']:.5g} | {sol.iterations} ({stages}) | "
            f"{seconds:.2f}")


def main() -> None:
    argv = sys.argv[1:]
    seeds = (1, 2, 3, 4)
    if "--seeds" in argv:
        seeds = tuple(int(s) for s in argv[argv.index("--seeds") + 1].split(","))
    solvers = SOLVERS
    if "--solvers" in argv:
        solvers = tuple(argv[argv.index("--solvers") + 1].split(","))
    print("| seed | orientation | " + " | ".join(
        f"{s}: C | {s}: iterations (stages) | {s}: time [s]" for s in solvers) + " |")
    print("|---|---|" + "---|" * (3 * len(solvers)))
    for seed in seeds:
        _, opts, args, n = om.cluster_scene(seed)
        for mode in om.MODES:
            cells = [row(opts, args, n, mode, s) for s in solvers]
            print(f"| {seed} | {mode} | " + " | ".join(cells) + " |")
            sys.stdout.flush()


if __name__ == "__main__":
    main()
