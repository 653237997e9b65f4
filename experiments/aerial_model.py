"""A generated aerial-type COLMAP text model: nadir and oblique views over a ground point
field (planar with relief), the kind of map where the planner's iterations are the cost.

No public aerial COLMAP reconstruction small enough (and with a licence) was found, so
this writes one in COLMAP's text format (``cameras.txt``, ``images.txt``,
``points3D.txt``), read by ``scene.kind: colmap`` like any real model:

- ground: ``n_points`` points uniform over ``extent`` [m] (x, y), height a sum of two
  smooth hills and a ripple (relief about 12 m), world z up;
- cameras: one 4000 x 3000 px camera (f = 2900 px: 69 deg across, a DJI-class lens), oblique
  images first (45 deg tilt, looking at the field centre from its four sides, at the
  flight altitude), then a lawnmower of nadir strips at ``altitude`` [m] with 75 % along-
  track overlap; the last nadir image is the start (image-name order is the history);
- observations: the pinhole projection of the true point plus Gaussian pixel noise
  (``pixel_noise`` px), only in-image points in front of the camera; the stored point is
  the true one plus Gaussian noise (``point_noise`` m, COLMAP's triangulation error);
  points seen by fewer than two images are dropped (COLMAP-like: a reprojection error
  of about 1 px rms);
- ``unit``: every length is divided by it (COLMAP models have an arbitrary scale; 1.0
  writes metres, 40.0 a model in units of 40 m, about the camera spacing).

Run: python experiments/aerial_model.py OUT_DIR [unit]
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

WIDTH, HEIGHT, FOCAL = 4000, 3000, 2900.0


def ground(n_points: int, extent: tuple[float, float], rng) -> np.ndarray:
    """Ground points (n, 3) [m]: uniform in x, y over ``extent`` about 0, z the relief."""
    x = rng.uniform(-extent[0] / 2, extent[0] / 2, n_points)
    y = rng.uniform(-extent[1] / 2, extent[1] / 2, n_points)
    z = (8.0 * np.exp(-((x - 40) ** 2 + (y + 20) ** 2) / (2 * 60.0 ** 2))
         + 5.0 * np.exp(-((x + 90) ** 2 + (y - 50) ** 2) / (2 * 30.0 ** 2))
         + 1.5 * np.sin(x / 17.0) * np.cos(y / 23.0))
    return np.column_stack([x, y, z])


def look_rotation(forward: np.ndarray, right_hint: np.ndarray) -> np.ndarray:
    """World-to-camera rotation (COLMAP: x right, y down, z forward) of a camera looking
    along ``forward`` with its x axis as close to ``right_hint`` as possible."""
    z = forward / np.linalg.norm(forward)
    x = right_hint - (right_hint @ z) * z
    x /= np.linalg.norm(x)
    return np.vstack([x, np.cross(z, x), z])


def cameras(extent, altitude: float) -> list[tuple[np.ndarray, np.ndarray]]:
    """``(R, centre)`` of every image in name order: 4 oblique, then the nadir strips."""
    out = []
    for side in range(4):
        a = side * np.pi / 2
        d = np.array([np.cos(a), np.sin(a), 0.0])
        centre = -d * altitude + np.array([0.0, 0.0, altitude])  # 45 deg onto the centre
        out.append((look_rotation(-centre + [0, 0, 0], np.cross(d, [0, 0, 1])), centre))
    footprint = altitude * HEIGHT / FOCAL  # along-track ground footprint [m]
    step = 0.25 * footprint
    xs = np.arange(-extent[0] / 2 + footprint / 2, extent[0] / 2 - footprint / 2 + 1e-9, step)
    strips = (-extent[1] / 4, extent[1] / 4)
    for j, y in enumerate(strips):
        xs_j = xs if j % 2 == 0 else xs[::-1]
        direction = np.array([1.0 if j % 2 == 0 else -1.0, 0.0, 0.0])
        R = look_rotation(np.array([0.0, 0.0, -1.0]), np.cross(direction, [0, 0, -1]))
        out += [(R, np.array([x, y, altitude])) for x in xs_j]
    return out


def project(R, centre, X):
    """Pixels (n, 2) and the in-image mask of ``X`` seen by the camera ``(R, centre)``."""
    Y = (X - centre) @ R.T
    with np.errstate(divide="ignore", invalid="ignore"):
        uv = FOCAL * Y[:, :2] / Y[:, 2:3] + [WIDTH / 2, HEIGHT / 2]
    inside = ((Y[:, 2] > 0) & (uv[:, 0] >= 0) & (uv[:, 0] < WIDTH) & (uv[:, 1] >= 0)
              & (uv[:, 1] < HEIGHT))
    return uv, inside


def quaternion(R: np.ndarray) -> np.ndarray:
    """Unit quaternion (w, x, y, z) of the rotation matrix ``R`` (scipy: robust also at
    180 degrees, where a nadir camera's is)."""
    from scipy.spatial.transform import Rotation

    x, y, z, w = Rotation.from_matrix(R).as_quat()
    return np.array([w, x, y, z])


def write_aerial_model(folder, unit: float = 1.0, n_points: int = 4000,
                       extent=(320.0, 200.0), altitude: float = 80.0,
                       pixel_noise: float = 0.5, point_noise: float = 0.02,
                       seed: int = 0) -> dict:
    """Write the model into ``folder`` (created); returns ``{"points", "centres",
    "start", "flight"}`` in the model's units (the last image's centre is the start,
    ``flight`` the unit direction of the last strip)."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    X = ground(n_points, extent, rng)
    cams = cameras(extent, altitude)
    tracks = [[] for _ in range(len(X))]
    obs = []
    for k, (R, c) in enumerate(cams):
        uv, inside = project(R, c, X)
        uv = uv + rng.normal(0.0, pixel_noise, uv.shape)
        idx = np.flatnonzero(inside)
        obs.append((idx, uv[idx]))
        for j, i in enumerate(idx):
            tracks[i].append((k + 1, j))
    keep = np.array([len(t) >= 2 for t in tracks])
    Xs = (X + rng.normal(0.0, point_noise, X.shape)) / unit
    (folder / "cameras.txt").write_text(
        "# Camera list: CAMERA_ID, MODEL, WIDTH, HEIGHT, PARAMS[]\n"
        f"1 PINHOLE {WIDTH} {HEIGHT} {FOCAL!r} {FOCAL!r} {WIDTH / 2!r} {HEIGHT / 2!r}\n")
    lines = []
    for k, ((R, c), (idx, uv)) in enumerate(zip(cams, obs, strict=True)):
        t = -R @ c / unit
        q = quaternion(R)
        lines.append(f"{k + 1} " + " ".join(repr(float(v)) for v in (*q, *t))
                     + f" 1 img_{k + 1:03d}.jpg")
        lines.append(" ".join(f"{u!r} {v!r} {i + 1 if keep[i] else -1}"
                              for (u, v), i in zip(uv.tolist(), idx, strict=True)))
    (folder / "images.txt").write_text("# Image list\n" + "\n".join(lines) + "\n")
    pts = []
    for i in np.flatnonzero(keep):
        track = " ".join(f"{a} {b}" for a, b in tracks[i])
        pts.append(f"{i + 1} " + " ".join(repr(float(v)) for v in Xs[i])
                   + f" 128 128 128 0.5 {track}")
    (folder / "points3D.txt").write_text("# 3D point list\n" + "\n".join(pts) + "\n")
    centres = np.array([c for _, c in cams]) / unit
    return {"points": Xs[keep], "centres": centres, "start": centres[-1],
            "flight": (centres[-1] - centres[-2]) / np.linalg.norm(centres[-1] - centres[-2])}


if __name__ == "__main__":
    out = write_aerial_model(sys.argv[1], float(sys.argv[2]) if len(sys.argv) > 2 else 1.0)
    print(f"{len(out['points'])} points, {len(out['centres'])} images, start {out['start']}")
