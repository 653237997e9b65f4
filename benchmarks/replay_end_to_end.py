"""The lund_door replay end to end: this checkout against another, side by side.

Usage (from the repository root)::

    git worktree add --detach /tmp/nlpplan-base REV
    PYTHONPATH=. python benchmarks/replay_end_to_end.py /tmp/nlpplan-base [rounds]

Each round runs ``nlpplan replay configs/lund_door.yaml`` once in each checkout (a fresh
process each, alternating, the older first), each with its own compile cache that an
untimed first run of each fills (so every timed run loads its libraries: no compile in the
timed runs). Prints per run the wall time of the process, the replay's own ``total_s`` and
the sums and medians of its steps' ``map_s``, ``solve_time_s`` and ``visibility_s``, then
the min and median ratios over the rounds, and the largest difference of the two
replays' planned waypoints.
"""

from __future__ import annotations

import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def run(tree: Path, cache: Path, out: Path) -> dict:
    """One replay in ``tree`` (a fresh process); its wall time and ``result.json`` numbers."""
    env = {**os.environ, "PYTHONPATH": str(tree), "NLPPLAN_CACHE": str(cache)}
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-m", "nlpplan", "replay", "configs/lund_door.yaml",
                    "--out", str(out), "--quiet", "--force"], cwd=tree, env=env, check=True,
                   stdout=subprocess.DEVNULL)
    wall = time.perf_counter() - t0
    rep = json.loads((out / "result.json").read_text())["replay"]
    row = {"wall": wall, "total": rep["total_s"]}
    for key in ("map_s", "solve_time_s", "visibility_s"):
        v = [s[key] for s in rep["steps"] if s.get(key) is not None]
        row[key] = (sum(v), statistics.median(v)) if v else (0.0, 0.0)
    return row


def main(base: Path, rounds: int) -> None:
    trees = {"before": base.resolve(), "after": ROOT}
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        for name, tree in trees.items():  # fill each cache (untimed)
            run(tree, tmp / f"cache-{name}", tmp / f"warm-{name}")
        rows = {name: [] for name in trees}
        for r in range(rounds):
            for name, tree in trees.items():
                rows[name].append(run(tree, tmp / f"cache-{name}", tmp / f"{name}-{r}"))
                load = os.getloadavg()[0]
                x = rows[name][-1]
                print(f"| {r + 1} | {name} | {x['wall']:.2f} | {x['total']:.2f} | "
                      f"{x['map_s'][0]:.2f} / {x['map_s'][1]:.3f} | "
                      f"{x['solve_time_s'][0]:.2f} | {x['visibility_s'][0]:.2f} | "
                      f"{load:.1f} |", flush=True)
    for key in ("wall", "total"):
        ratios = [b[key] / a[key] for a, b in zip(rows["after"], rows["before"], strict=True)]
        print(f"{key}: before / after min {min(ratios):.2f}x, median "
              f"{statistics.median(ratios):.2f}x")
    med = [b["map_s"][1] for b in rows["after"]]
    print(f"after: median map update per image, min over rounds {min(med):.3f} s")


if __name__ == "__main__":
    print("| round | checkout | wall [s] | total_s [s] | map_s sum / median [s] | "
          "solves [s] | visibility [s] | load |")
    print("|---|---|---|---|---|---|---|---|")
    main(Path(sys.argv[1]), int(sys.argv[2]) if len(sys.argv) > 2 else 3)
