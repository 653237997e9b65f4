"""A small synthetic COLMAP model written as text (and, through pycolmap, as binary), with
exact pixels from a numpy pinhole projection: the reference the replay tests check against.

The points lie on a wall about 10 units in front of a row of cameras (world -y up, the
cameras looking along +z, as COLMAP's camera frame), each image taken by one of the given
pinhole cameras.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

CAMERAS = {1: (640, 480, 500.0, 500.0, 320.0, 240.0),
           2: (800, 600, 820.0, 800.0, 410.0, 290.0)}


def wall_points(n: int = 40, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return np.column_stack([rng.uniform(-3, 5, n), rng.uniform(-2, 2, n),
                            rng.uniform(9.0, 11.0, n)])


def project(cam, R, centre, X) -> tuple[np.ndarray, np.ndarray]:
    """Pixels (N, 2) and an in-image mask of points ``X`` (a pinhole camera ``cam``)."""
    w, h, fx, fy, cx, cy = cam
    Y = (X - centre) @ R.T
    uv = np.column_stack([fx * Y[:, 0] / Y[:, 2] + cx, fy * Y[:, 1] / Y[:, 2] + cy])
    inside = (Y[:, 2] > 0) & (uv[:, 0] >= 0) & (uv[:, 0] < w) & (uv[:, 1] >= 0) & (uv[:, 1] < h)
    return uv, inside


def write_model(folder: Path, names, camera_ids, point_ids=None, X=None,
                cameras=CAMERAS, spacing: float = 0.5, miss: float = 0.0,
                seed: int = 0) -> dict:
    """Write ``cameras.txt``, ``images.txt``, ``points3D.txt``: image ``k`` named
    ``names[k]`` with camera ``camera_ids[k]`` at x = ``spacing * k`` (identity rotation),
    image ids 1.. in the given order, the points ``X`` with ``point_ids``; each in-image
    point is observed, or with ``miss > 0`` missed at that rate (random, ``seed``: the
    negative evidence of the learned visibility model). Returns the truth: ``X``,
    ``point_ids``, ``centres``, ``R``."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    X = wall_points() if X is None else X
    point_ids = list(range(1, len(X) + 1)) if point_ids is None else [int(p) for p in point_ids]
    R = np.eye(3)
    centres = [np.array([spacing * k, 0.0, 0.0]) for k in range(len(names))]
    cam_lines = [f"{cid} PINHOLE {w} {h} {fx!r} {fy!r} {cx!r} {cy!r}"
                 for cid, (w, h, fx, fy, cx, cy) in cameras.items()]
    (folder / "cameras.txt").write_text("# cameras\n" + "\n".join(cam_lines) + "\n")
    img_lines, tracks = [], {pid: [] for pid in point_ids}
    rng = np.random.default_rng(seed)
    for k, (name, cid) in enumerate(zip(names, camera_ids, strict=True)):
        uv, inside = project(cameras[cid], R, centres[k], X)
        if miss > 0:
            inside = inside & (rng.uniform(size=inside.size) >= miss)
        kps = []
        for i in np.flatnonzero(inside):
            tracks[point_ids[i]].append((k + 1, len(kps)))
            kps.append(f"{float(uv[i, 0])!r} {float(uv[i, 1])!r} {point_ids[i]}")
        t = -R @ centres[k]
        tx, ty, tz = (repr(float(v)) for v in t)
        img_lines.append(f"{k + 1} 1 0 0 0 {tx} {ty} {tz} {cid} {name}")
        img_lines.append(" ".join(kps))
    (folder / "images.txt").write_text("# images\n" + "\n".join(img_lines) + "\n")
    pt_lines = []
    for pid, x in zip(point_ids, X, strict=True):
        if tracks[pid]:
            track = " ".join(f"{i} {j}" for i, j in tracks[pid])
            xyz = " ".join(repr(float(v)) for v in x)
            pt_lines.append(f"{pid} {xyz} 128 128 128 0.1 {track}")
    (folder / "points3D.txt").write_text("# points\n" + "\n".join(pt_lines) + "\n")
    return {"X": X, "point_ids": point_ids, "centres": np.array(centres), "R": R}


def to_binary(text_folder: Path, binary_folder: Path) -> Path:
    """The same model as ``cameras.bin, images.bin, points3D.bin`` (pycolmap)."""
    import pycolmap

    rec = pycolmap.Reconstruction()
    rec.read_text(str(text_folder))
    binary_folder.mkdir(parents=True, exist_ok=True)
    rec.write_binary(str(binary_folder))
    return binary_folder


def replay_config(folder: Path, model: Path, *lines: str) -> Path:
    """A replay config of ``model`` (small, fast: 1 waypoint, a few iterations, no figures,
    the virtual machine); each of ``lines`` (``"key: value"``) replaces the section of its
    key or adds one."""
    sections = {
        "name": "synth", "seed": "0", "camera": "{sigma: 1.0, up: [0, -1, 0]}",
        "scene": f"{{kind: colmap, path: {model}}}",
        "path": "{goal: [6.0, 0.0, 0.0], waypoints: 1}", "cost": "{alpha: 1.0e-5, q: 2}",
        "solver": "{name: lm, max_iter: 5, compiled: false}",
        "receding": "{horizon: fixed}", "output": "{figures: false}"}
    for line in lines:
        key, value = line.split(":", 1)
        sections[key.strip()] = value.strip()
    path = Path(folder) / "synth.yaml"
    path.write_text("".join(f"{k}: {v}\n" for k, v in sections.items()))
    return path
