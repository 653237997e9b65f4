"""Where a staged oriented plan spends its work, at N = 1000 points, K = 10 free waypoints:
every model of the chain (look-at -> yaw -> yaw-pitch -> free) and every sharpness
continuation stage inside it, with its sharpness, iterations, seconds and smooth-vs-hard
gap, for the schedule before (``orientation.carry_sharpness: false``: every stage's solve
starts at the configured sharpness) and after (true: at the simpler plan's kept
sharpness), side by side in one run.

Scene and solvers as ``benchmarks/orientation_speed.py`` (``configs/pointcloud.yaml``,
compiled, exact Hessian). Run from the repository root:
``PYTHONPATH=. python benchmarks/orientation_stages.py [--solvers ipopt,lm,trust-region]
[--modes yaw,free]``; recorded in benchmarks/orientation_speed.md.
"""

from __future__ import annotations

import dataclasses
import sys

from benchmarks.orientation_speed import setup


def carry(planner_options, on: bool):
    """``planner_options`` with ``orientation.carry_sharpness`` set to ``on``."""
    return dataclasses.replace(planner_options, orientation=dataclasses.replace(
        planner_options.orientation, carry_sharpness=on))


def arg(name: str, default: str) -> list[str]:
    return (sys.argv[sys.argv.index(name) + 1] if name in sys.argv else default).split(",")


def main() -> None:
    from nlpplan.planner import Planner

    print("| solver | plan | schedule | stage | continuation | sharpness [1/px] | iterations "
          "| time [s] | gap | hard C | kept |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for solver in arg("--solvers", "ipopt,lm,trust-region"):
        for mode in arg("--modes", "yaw,free"):
            for on in (False, True):
                r = setup(mode, solver, "exact", True)
                pl = Planner(carry(r["planner"].options, on), r["planner"].n_points)
                pl.plan(r["data"])  # warm-up
                sol = pl.plan(r["data"])
                sched = "carried" if on else "restart"
                for st in sol.extra["stages"]:
                    for k, c in enumerate(st["continuation"]):
                        print(f"| {solver} | {mode} | {sched} | {st['orientation']} | {k} | "
                              f"{c['sharpness']:.3g} | {c['iterations']} | "
                              f"{c['solve_time_s']:.3f} | {c['gap']:.2e} | {c['hard']:.7g} | "
                              f"{'yes' if k == st['kept'] else ''} |")
                print(f"| {solver} | {mode} | {sched} | **total** | | | {sol.iterations} | "
                      f"{sol.solve_time_s:.3f} | | {sol.extra['hard_cost']:.7g} | |")
                sys.stdout.flush()


if __name__ == "__main__":
    main()
