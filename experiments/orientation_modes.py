"""Orientation modes and pose models from three starts: straight, staged, multistart.

For each scene, each camera.orientation (look-at, yaw, yaw-pitch, free) and each pose
model (known; estimated for ``EST_MODES``), the hard C of the plan made

- from the straight path with look-at cameras (``staged`` off: the solve before the staged
  starts),
- staged (``planner.staged``: from the simpler mode's plan, the known-pose plan for
  estimated poses; the default),
- staged with ``solver.multistart: MULTISTART`` (sampled paths with random headings, runs
  ranked by the hard, pose-aware C).

Known-pose rows give the hard C; estimated-pose rows the marginal hard C (the pose-aware
report), next to the marginal C of the known-pose plan of the same mode and start. Whole
solve time [s] (all stages; shared machine: compare within a row).

Scenes: two-cluster scenes like ``configs/two_sides.yaml`` (80 points in two clusters
7-9 m either side of the path, isotropic prior, IPOPT exact, q = 3, camera pitch 0, limits
+-0.6 rad), generated here for ``SEEDS``; the real maps ``configs/lund_door.yaml`` and
``configs/crane_mast.yaml`` planned on their ``SUBSET`` most uncertain points (reports
over all points), the configs' solvers, the field-of-view visibility model
(``MAP_VISIBILITY``).

Run from the repository root:
``PYTHONPATH=. python experiments/orientation_modes.py [--seeds 1,2,3 | --seeds none]
[--no-maps | --maps lund_door,crane_mast] [--map-visibility fov | learned]
[--no-estimated | --only-estimated]`` (tables in
Markdown on stdout, recorded in experiments/orientation_modes.md).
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
from nlpplan.model.camera import Intrinsics
from nlpplan.planner import Planner, PlannerOptions
from nlpplan.scenes.scene import interest_point
from nlpplan.solvers import SolverOptions

ROOT = Path(__file__).resolve().parents[1]
MODES = ("look-at", "yaw", "yaw-pitch", "free")
EST_MODES = ("look-at", "yaw")
STARTS = ("straight", "staged", "multistart")
MULTISTART = 4
SEEDS = (1, 2, 3)
SUBSET = 300
# The maps' visibility model: fov, the model of the recorded map rows (the configs now
# default to the learned model on COLMAP maps; --map-visibility learned plans with it).
MAP_VISIBILITY = "fov"
INTR = Intrinsics(500.0, 500.0, 320.0, 240.0, 640.0, 480.0)


def two_clusters(seed: int, n: int = 80):
    """80 points in two clusters 7-9 m either side of the x axis (x in [-9, -1]), their
    mean height the path's; prior 1 / (0.2 m)^2."""
    rng = np.random.default_rng(seed)
    h = n // 2
    X = np.vstack([rng.uniform([-9.0, 7.0, -1.5], [-1.0, 9.0, 1.5], (h, 3)),
                   rng.uniform([-9.0, -9.0, -1.5], [-1.0, -7.0, 1.5], (n - h, 3))])
    X[:, 2] -= X[:, 2].mean()
    return X, np.repeat((np.eye(3) / 0.2**2)[None], n, axis=0)


def vary(opts: PlannerOptions, mode: str, poses: str, start: str) -> PlannerOptions:
    """``opts`` in ``mode`` (goal free but for look-at) with ``poses`` and the ``start``."""
    staged = start != "straight"
    orient = dataclasses.replace(opts.orientation, mode=mode, staged=staged,
                                 goal="look-at" if mode == "look-at" else "free")
    solver = dataclasses.replace(opts.solver,
                                 multistart=MULTISTART if start == "multistart" else 0)
    return dataclasses.replace(opts, orientation=orient, solver=solver,
                               poses=dataclasses.replace(opts.poses, mode=poses,
                                                         staged=staged))


def cluster_scene(seed: int):
    X, prior = two_clusters(seed)
    opts = PlannerOptions(INTR, alpha=1e-7, q=3.0, sharpness=0.1, pitch=0.0,
                          pitch_limits=(-0.6, 0.6),
                          solver=SolverOptions(name="ipopt", max_iter=200, tol=1e-8,
                                               hessian="exact"))
    args = (X, prior, np.array([7.0, 0.0, 0.0]), np.array([-15.0, 0.0, 0.0]), X.mean(axis=0))
    return f"two clusters, seed {seed}", opts, (args, {}), len(X)


def map_scene(name: str, visibility: str = MAP_VISIBILITY):
    """A real map's config planned on its ``SUBSET`` most uncertain points with the
    ``visibility`` model (the learned one with the map's fit)."""
    cfg = load_config(ROOT / "configs" / f"{name}.yaml",
                      ["receding.enabled=false", "output.figures=false",
                       f"cost.subset={SUBSET}", f"visibility.model={visibility}"])
    scene = build_scene(cfg)
    args = (scene.points, scene.prior, scene.history[-1], cfg.path.goal,
            interest_point(cfg.path.interest, scene.points))
    return (f"{name} (subset {SUBSET}, {visibility} visibility)", planner_options(cfg),
            (args, scene.visibility_data()), scene.n_points)


def run(opts, args, n, mode, poses, start):
    pl = Planner(vary(opts, mode, poses, start), n)
    data = pl.data(*args[0], **args[1])
    t0 = time.perf_counter()
    sol = pl.plan(data)
    return pl, data, sol, time.perf_counter() - t0


def table(name, opts, args, n, estimated: bool, known: bool = True) -> None:
    print(f"### {name}\n")
    print("| orientation | poses | " + " | ".join(f"C {s}" for s in STARTS)
          + " | " + " | ".join(f"time {s} [s]" for s in STARTS) + " | known-pose plan's C |")
    print("|---|---|" + "---|" * (2 * len(STARTS) + 1))
    for poses in ("known",) * known + ("estimated",) * estimated:
        for mode in MODES if poses == "known" else EST_MODES:
            cs, ts, known_c = [], [], []
            for start in STARTS:
                pl, data, sol, t = run(opts, args, n, mode, poses, start)
                cs.append(pl.evaluate(sol.w, data)["cost"])
                ts.append(t)
                if poses == "estimated":  # the known-pose plan under the marginal C
                    _, _, ksol, _ = run(opts, args, n, mode, "known", start)
                    known_c.append(pl.evaluate(ksol.w, data)["cost"])
            kc = " / ".join(f"{c:.5g}" for c in known_c) if known_c else "-"
            print(f"| {mode} | {poses} | " + " | ".join(f"{c:.5g}" for c in cs) + " | "
                  + " | ".join(f"{t:.1f}" for t in ts) + f" | {kc} |")
            sys.stdout.flush()
    print()


def main() -> None:
    argv = sys.argv[1:]
    seeds = SEEDS
    if "--seeds" in argv:
        arg = argv[argv.index("--seeds") + 1]
        seeds = () if arg == "none" else tuple(int(s) for s in arg.split(","))
    est = "--no-estimated" not in argv
    known = "--only-estimated" not in argv
    maps = ("lund_door", "crane_mast")
    if "--maps" in argv:
        maps = tuple(argv[argv.index("--maps") + 1].split(","))
    vis = MAP_VISIBILITY
    if "--map-visibility" in argv:
        vis = argv[argv.index("--map-visibility") + 1]
    print("# Orientation modes and pose models: straight, staged and multistart starts\n")
    print(f"Recorded by `PYTHONPATH=. python experiments/orientation_modes.py {' '.join(argv)}`"
          f" ({time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}). Hard C (estimated "
          "poses: the marginal hard C; last column: the known-pose plans' marginal C, "
          "straight / staged / multistart). Times are whole solves on a shared machine.\n")
    for seed in seeds:
        table(*cluster_scene(seed), est, known)
    if "--no-maps" not in argv:
        for name in maps:
            table(*map_scene(name, vis), est, known)


if __name__ == "__main__":
    main()
