"""Map update time per image of the lund_door replay, side by side in one run: the full
adjustment after every image in CasADi's virtual machine (the default: ``full_every`` 1,
``compiled`` false), the same with compiled projections (``MapOptions.compiled``), and the
incremental update (only the points the image observed; the whole map every ``K`` images)
compiled.

Both maps are fed the replay's images (``app.replay.image_keypoints``, the model's poses, in
name order) alternately, image by image; per image the wall time of ``PointMap.add`` (the
map update ``nlpplan replay`` reports as ``map_s``; the plan is not run). At the end and at
every full update of the incremental map the two maps are compared: the same point ids,
the largest point difference relative to the point's distance to the first camera, the
largest prior difference relative to the prior's norm.

Run from the repository root:
``PYTHONPATH=. python benchmarks/incremental_map.py [K] [images]``; recorded in
benchmarks/incremental_map.md.
"""

from __future__ import annotations

import dataclasses
import statistics
import sys
import time

import numpy as np

from nlpplan.app.config import load_config
from nlpplan.app.options import session_from_config
from nlpplan.app.replay import image_keypoints
from nlpplan.loop.session_map import PointMap
from nlpplan.scenes.colmap_reader import read_model


def compare(a: PointMap, b: PointMap) -> dict:
    """Differences of map ``b`` from map ``a`` (same ids required for the numbers)."""
    same = a.ids.size == b.ids.size and bool(np.all(a.ids == b.ids))
    if not same:
        return {"same_ids": False, "n_a": int(a.ids.size), "n_b": int(b.ids.size),
                "only_a": len(set(a.ids.tolist()) - set(b.ids.tolist())),
                "only_b": len(set(b.ids.tolist()) - set(a.ids.tolist()))}
    dist = np.linalg.norm(a.points - np.asarray(a.centres[0]), axis=1)
    dX = np.linalg.norm(a.points - b.points, axis=1) / dist
    dL = np.linalg.norm(a.prior - b.prior, axis=1) / np.linalg.norm(a.prior, axis=1)
    return {"same_ids": True, "n": int(a.ids.size), "max_point_rel": float(dX.max()),
            "max_prior_rel": float(dL.max())}


def main(argv) -> None:
    every = int(argv[1]) if len(argv) > 1 else 10
    cfg = load_config("configs/lund_door.yaml")
    rec = read_model(cfg.scene.path)
    n_img = int(argv[2]) if len(argv) > 2 else len(rec.image_names)
    maps = {}
    for tag, k, compiled in (("full", 1, False), ("full-compiled", 1, True),
                             ("incremental", every, True)):
        m = session_from_config(cfg).map
        opts = dataclasses.replace(m.options, full_every=k, compiled=compiled)
        maps[tag] = PointMap(m.intrinsics, m.sigma, opts)
    times = {tag: [] for tag in maps}
    checks = []
    for k, name in enumerate(rec.image_names[:n_img]):
        obs = image_keypoints(rec, k)
        for tag, m in maps.items():
            t0 = time.perf_counter()
            info = m.add(name, rec.rotations[k], rec.centres[k], obs)
            times[tag].append(time.perf_counter() - t0)
        print(f"image {k:3d}: {maps['full'].n_points:6d} points, full "
              f"{times['full'][-1]:.3f} s, compiled {times['full-compiled'][-1]:.3f} s, "
              f"incremental {times['incremental'][-1]:.3f} s ({info['adjusted']} adjusted)",
              flush=True)
        if (k + 1) % every == 0 or k == n_img - 1 or k == every // 2:
            checks.append((k, {"compiled vs VM": compare(maps["full"], maps["full-compiled"]),
                               "incremental vs full (compiled)": compare(
                                   maps["full-compiled"], maps["incremental"])}))
            print("   ", checks[-1][1], flush=True)
    print()
    print("| map update | min [s] | median [s] | max [s] | total [s] |\n|---|---|---|---|---|")
    for tag, t in times.items():
        label = {"full": "full, virtual machine (before)", "full-compiled": "full, compiled",
                 "incremental": f"incremental, compiled (full every {every})"}[tag]
        print(f"| {label} | {min(t):.3f} | {statistics.median(t):.3f} | {max(t):.3f} | "
              f"{sum(t):.1f} |")
    for tag in ("full-compiled", "incremental"):
        ratio = statistics.median(times["full"]) / statistics.median(times[tag])
        print(f"\nmedian ratio full VM / {tag}: {ratio:.1f}x")
    print("\nequivalence (after image k):")
    for k, c in checks:
        print(f"- {k}: {c}")


if __name__ == "__main__":
    main(sys.argv)
