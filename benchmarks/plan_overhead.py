"""The planner's overhead around the solve, before and after, side by side in one run.

One whole plan (``Planner.plan``: bound, solve, the sharpness continuation, guard) of the
shipped 11,384-point map (``configs/lund_door.yaml``: lm, exact Hessian, K = 4, the point
kernels) with the field-of-view and the learned visibility model, by two checkouts of the
library: ``before`` (a directory holding another version, e.g. ``git archive`` of a commit)
and this one. Each measurement is a fresh process (the checkout's ``nlpplan`` first on its
path) that loads the scene, builds the planner, plans once untimed and then times
``reps_inner`` plans; the processes alternate before / after, model by model, ``reps``
times. Printed: wall time per plan (min and median over all of a method's timed plans),
iterations, hard C, and the after / before ratio per round.

Run from the repository root: ``PYTHONPATH=. python benchmarks/plan_overhead.py BEFORE_DIR
[reps] [reps_inner]``; recorded in benchmarks/kernel_planner.md.
"""

from __future__ import annotations

import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

CHILD = """
import json, sys, time
from nlpplan.app.config import load_config
from nlpplan.app.options import planner_options
from nlpplan.app.scene import build_scene
from nlpplan.planner import Planner
from nlpplan.scenes.scene import interest_point
model, reps = sys.argv[1], int(sys.argv[2])
cfg = load_config("configs/lund_door.yaml", ["output.figures=false",
                                             "visibility.model=" + model])
scene = build_scene(cfg)
pl = Planner(planner_options(cfg), scene.n_points)
pl.problem_and_solver()
data = pl.data(scene.points, scene.prior, scene.history[-1], cfg.path.goal,
               interest_point(cfg.path.interest, scene.points),
               start_rotation=scene.history_rotations[-1], **scene.visibility_data())
sol = pl.plan(data)
times = []
for _ in range(reps):
    t0 = time.perf_counter()
    sol = pl.plan(data)
    times.append(time.perf_counter() - t0)
print(json.dumps({"times": times, "iterations": sol.iterations,
                  "hard": pl.report(sol.w, data).cost, "w": sol.w.tolist()}))
"""


def run(root: Path, model: str, reps_inner: int) -> dict:
    env = {**os.environ, "PYTHONPATH": str(root)}
    out = subprocess.run([sys.executable, "-c", CHILD, model, str(reps_inner)], cwd=root,
                         env=env, capture_output=True, text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def main(before: Path, reps: int, reps_inner: int) -> None:
    after = Path(__file__).resolve().parents[1]
    res = {(v, m): [] for v in ("before", "after") for m in ("fov", "learned")}
    t0 = time.time()
    for _ in range(reps):
        for model in ("fov", "learned"):
            for version, root in (("before", before), ("after", after)):
                res[version, model].append(run(root, model, reps_inner))
    print(f"{reps} rounds x {reps_inner} plans in {time.time() - t0:.0f} s")
    for model in ("fov", "learned"):
        for version in ("before", "after"):
            rs = res[version, model]
            ts = [t for r in rs for t in r["times"]]
            print(f"lund_door {model} {version}: min {min(ts):.3f} s, median "
                  f"{statistics.median(ts):.3f} s; {rs[-1]['iterations']} iterations, hard C "
                  f"{rs[-1]['hard']:.12e}")
        ratio = [min(a["times"]) / min(b["times"]) for a, b in
                 zip(res["after", model], res["before", model], strict=True)]
        dw = max(abs(a - b) for a, b in zip(res["after", model][-1]["w"],
                                            res["before", model][-1]["w"], strict=True))
        print(f"  after / before per round (min of each): min {min(ratio):.2f}, median "
              f"{statistics.median(ratio):.2f}; max |dw| {dw:.2e}")


if __name__ == "__main__":
    main(Path(sys.argv[1]).resolve(), int(sys.argv[2]) if len(sys.argv) > 2 else 3,
         int(sys.argv[3]) if len(sys.argv) > 3 else 3)
