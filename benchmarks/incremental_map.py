"""Map update time per image of the lund_door replay, side by side in one run, for several
map update paths: the adjustment on flat observations (``MapOptions.sparse``, the default)
or on dense arrays (``bundle_adjust``), after every image or incremental (only the points
the image observed; the whole map every ``K`` images), CasADi's virtual machine or compiled
projections (``MapOptions.compiled``); with ``--before REV`` also the package at the git
revision ``REV`` (imported from a copy as ``nlpplan_before``), as shipped (full, virtual
machine) and at its fastest (incremental, compiled).

Every map is fed the replay's images (``app.replay.image_keypoints``, the model's poses, in
name order) alternately, image by image; per image the wall and the process (CPU) time of
``PointMap.add`` (the map update ``nlpplan replay`` reports as ``map_s``; the plan is not
run). After images ``K // 2``, every ``K``-th and the last, pairs of maps are compared: the
same point ids, the largest point difference relative to the point's distance to the first
camera, the largest prior difference relative to the prior's norm.

Run from the repository root:
``PYTHONPATH=. python benchmarks/incremental_map.py [K] [images] [--before REV]``; recorded
in benchmarks/incremental_map.md.
"""

from __future__ import annotations

import dataclasses
import importlib
import os
import re
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from nlpplan.app.config import load_config
from nlpplan.app.options import session_from_config
from nlpplan.app.replay import image_keypoints
from nlpplan.loop.session_map import PointMap
from nlpplan.scenes.colmap_reader import read_model

ROOT = Path(__file__).resolve().parents[1]


def compare(a, b) -> dict:
    """Differences of map ``b`` from map ``a`` (same ids required for the numbers)."""
    same = a.ids.size == b.ids.size and bool(np.all(a.ids == b.ids))
    if not same:
        return {"same_ids": False, "n_a": int(a.ids.size), "n_b": int(b.ids.size),
                "only_a": len(set(a.ids.tolist()) - set(b.ids.tolist())),
                "only_b": len(set(b.ids.tolist()) - set(a.ids.tolist()))}
    if not a.ids.size:
        return {"same_ids": True, "n": 0, "max_point_rel": 0.0, "max_prior_rel": 0.0}
    dist = np.linalg.norm(a.points - np.asarray(a.centres[0]), axis=1)
    dX = np.linalg.norm(a.points - b.points, axis=1) / dist
    dL = np.linalg.norm(a.prior - b.prior, axis=1) / np.linalg.norm(a.prior, axis=1)
    return {"same_ids": True, "n": int(a.ids.size), "max_point_rel": float(dX.max()),
            "max_prior_rel": float(dL.max()), "same_in_view": _in_view(a) == _in_view(b)}


def _in_view(m) -> set:
    """The (image, point id) pairs the map's evidence recorded in view (``MapEvidence``)."""
    ev = m.evidence
    if not ev.view_img:
        return set()
    return set(zip(np.concatenate(ev.view_img).tolist(), np.concatenate(ev.view_pid).tolist(),
                   strict=True))


def before_package(rev: str, folder: Path):
    """``nlpplan`` at git revision ``rev``, copied into ``folder`` and imported as
    ``nlpplan_before`` (every ``nlpplan`` name in its sources renamed)."""
    tar = subprocess.run(["git", "-C", str(ROOT), "archive", rev, "nlpplan"], check=True,
                         capture_output=True).stdout
    subprocess.run(["tar", "-x", "-C", str(folder)], input=tar, check=True)
    (folder / "nlpplan").rename(folder / "nlpplan_before")
    for path in (folder / "nlpplan_before").rglob("*.py"):
        path.write_text(re.sub(r"\bnlpplan\b(?=[. \n])", "nlpplan_before", path.read_text()))
    sys.path.insert(0, str(folder))
    return importlib.import_module("nlpplan_before.loop.session_map")


def paths(every: int, before) -> dict:
    """tag -> (PointMap class, MapOptions changes)."""
    out = {}
    if before is not None:
        out["before: full, VM"] = (before.PointMap, before.MapOptions,
                                   dict(full_every=1, compiled=False))
        out[f"before: incremental {every}, compiled"] = (
            before.PointMap, before.MapOptions, dict(full_every=every, compiled=True))
    from nlpplan.loop.session_map import MapOptions

    for label, kw in (("full, VM, flat", dict(full_every=1, compiled=False)),
                      ("full, compiled, flat", dict(full_every=1, compiled=True)),
                      (f"incremental {every}, compiled, dense",
                       dict(full_every=every, compiled=True, sparse=False)),
                      (f"incremental {every}, VM, flat", dict(full_every=every, compiled=False)),
                      (f"incremental {every}, compiled, flat",
                       dict(full_every=every, compiled=True))):
        out[label] = (PointMap, MapOptions, kw)
    return out


def main(argv) -> None:
    args = [a for a in argv[1:] if not a.startswith("--")]
    rev = argv[argv.index("--before") + 1] if "--before" in argv else None
    if rev is not None:
        args.remove(rev)
    every = int(args[0]) if args else 10
    cfg = load_config(ROOT / "configs/lund_door.yaml")
    rec = read_model(cfg.scene.path)
    n_img = int(args[1]) if len(args) > 1 else len(rec.image_names)
    tmp = tempfile.TemporaryDirectory()
    before = before_package(rev, Path(tmp.name)) if rev else None
    base = session_from_config(cfg).map
    maps = {}
    for tag, (cls, opts_cls, kw) in paths(every, before).items():
        names = {f.name for f in dataclasses.fields(opts_cls)}  # the older may have fewer
        opts = opts_cls(**{**{f.name: getattr(base.options, f.name)
                              for f in dataclasses.fields(base.options) if f.name in names},
                           **kw})
        intr_cls = sys.modules[cls.__module__].Intrinsics  # the package's own class
        intr = intr_cls(**{f.name: getattr(base.intrinsics, f.name)
                           for f in dataclasses.fields(base.intrinsics)})
        maps[tag] = cls(intr, base.sigma, opts)
    wall = {tag: [] for tag in maps}
    cpu = {tag: [] for tag in maps}
    load = [os.getloadavg()[0]]
    checks = []
    for k, name in enumerate(rec.image_names[:n_img]):
        obs = image_keypoints(rec, k)
        for tag, m in maps.items():
            t0, c0 = time.perf_counter(), time.process_time()
            m.add(name, rec.rotations[k], rec.centres[k], obs)
            wall[tag].append(time.perf_counter() - t0)
            cpu[tag].append(time.process_time() - c0)
        load.append(os.getloadavg()[0])
        m = maps[f"incremental {every}, compiled, flat"]
        print(f"image {k:3d}: {m.n_points:6d} points, "
              + ", ".join(f"{tag} {wall[tag][-1]:.3f}" for tag in maps), flush=True)
        if (k + 1) % every == 0 or k == n_img - 1 or k == every // 2:
            checks.append((k, _checks(maps, every, before is not None)))
            print("   ", checks[-1][1], flush=True)
    _report(wall, cpu, load, checks)


def _checks(maps, every: int, before: bool) -> dict:
    inc = f"incremental {every}, compiled, flat"
    pairs = {"flat vs dense (incremental, compiled)":
             (f"incremental {every}, compiled, dense", inc),
             "compiled vs VM (full, flat)": ("full, VM, flat", "full, compiled, flat"),
             "incremental vs full (compiled, flat)": ("full, compiled, flat", inc)}
    if before:
        pairs["after vs before (incremental, compiled)"] = (
            f"before: incremental {every}, compiled", inc)
        pairs["after (full, VM, flat) vs before (full, VM)"] = ("before: full, VM",
                                                                "full, VM, flat")
    return {label: compare(maps[a], maps[b]) for label, (a, b) in pairs.items()}


def _report(wall, cpu, load, checks) -> None:
    print(f"\nload average (1 min) during the run: {min(load):.1f} - {max(load):.1f}\n")
    print("| map update | min [s] | median [s] | max [s] | total [s] | median CPU [s] |\n"
          "|---|---|---|---|---|---|")
    for tag, t in wall.items():
        print(f"| {tag} | {min(t):.3f} | {statistics.median(t):.3f} | {max(t):.3f} | "
              f"{sum(t):.1f} | {statistics.median(cpu[tag]):.3f} |")
    refs = [tag for tag in wall if tag.startswith("before")] or [next(iter(wall))]
    for ref in refs:  # per image, the reference's time over each path's
        print(f"\nper-image ratio {ref} / path, min / median:")
        for tag in wall:
            r = np.array(wall[ref][1:]) / np.array(wall[tag][1:])  # image 0: an empty map
            print(f"- {tag}: {r.min():.1f}x / {np.median(r):.1f}x")
    print("\nequivalence (after image k):")
    for k, c in checks:
        print(f"- {k}: {c}")


if __name__ == "__main__":
    main(sys.argv)
