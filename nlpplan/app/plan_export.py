"""A planned path as files other tools open: a COLMAP text model and a TUM trajectory
(``run_exports`` writes every export of a run: these, the mission and the ROS 2 bag).

- ``write_colmap_plan(out_dir, camera, rotations, centres, points)``: ``cameras.txt`` (the
  planning camera), ``images.txt`` (one image per planned camera, no 2D points) and
  ``points3D.txt`` (the map's points, empty tracks). Opens in COLMAP (File > Import model)
  next to the map it was planned on, and reads with pycolmap.
- ``write_tum(path, rotations, centres)``: ``timestamp tx ty tz qx qy qz qw`` per camera,
  camera-to-world, the format of the TUM RGB-D benchmark (and evo, ORB-SLAM, ...).

Conventions: ``rotations`` (M, 3, 3) are world-to-camera, ``Y = R (X - c)``, ``centres``
(M, 3) the camera centres in world coordinates, both from start to goal as the plan's
``path``. Quaternions are unit, Hamilton, with ``w >= 0`` (a half turn, ``w = 0``, has its
first nonzero of ``x, y, z`` positive), from ``rotation_quaternion`` (Shepperd's method);
``nlpplan.scenes.colmap.quaternion_rotation`` is its inverse. Numbers are written with
``repr`` (the shortest text that reads back to the same double).

The COLMAP and TUM writers are numpy only (no matplotlib, no pycolmap).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from nlpplan.errors import ConfigError
from nlpplan.scenes.colmap import ColmapCamera

PLAN_FOLDER = "colmap_plan"
TUM_FILE = "trajectory_tum.txt"
STRAIGHT_TUM_FILE = "straight_tum.txt"


def rotation_quaternion(R) -> np.ndarray:
    """Unit quaternions (..., 4) ``(w, x, y, z)`` of rotation matrices (..., 3, 3).

    Shepperd's method: the component with the largest magnitude (from the trace or a
    diagonal entry) is computed by a square root and the others divided by it, so the
    result is accurate for every rotation, half turns included. Sign: ``w >= 0``; when
    ``w == 0`` the first nonzero of ``x, y, z`` is positive. ``quaternion_rotation`` of
    ``nlpplan.scenes.colmap`` maps it back.
    """
    R = np.asarray(R, dtype=float)
    m = R.reshape(-1, 3, 3)
    tr = np.trace(m, axis1=1, axis2=2)
    diag = np.stack([m[:, 0, 0], m[:, 1, 1], m[:, 2, 2]], axis=1)
    case = np.argmax(np.column_stack([tr, diag]), axis=1)  # 0: w largest, 1..3: x, y, z
    q = np.empty((m.shape[0], 4))
    # differences and sums of the off-diagonal pairs
    d = np.stack([m[:, 2, 1] - m[:, 1, 2], m[:, 0, 2] - m[:, 2, 0], m[:, 1, 0] - m[:, 0, 1]], 1)
    s = np.stack([m[:, 1, 0] + m[:, 0, 1], m[:, 0, 2] + m[:, 2, 0], m[:, 2, 1] + m[:, 1, 2]], 1)
    for k in range(4):
        sel = case == k
        if not sel.any():
            continue
        if k == 0:
            r = np.sqrt(np.maximum(1.0 + tr[sel], 0.0))  # 2|w|
            q[sel, 0] = 0.5 * r
            q[sel, 1:] = 0.5 * d[sel] / r[:, None]
            continue
        i = k - 1
        j, l = (i + 1) % 3, (i + 2) % 3
        r = np.sqrt(np.maximum(1.0 + 2.0 * diag[sel, i] - tr[sel], 0.0))  # 2|q_i|
        q[sel, 1 + i] = 0.5 * r
        q[sel, 0] = 0.5 * d[sel, i] / r
        # s holds (xy, xz, yz) pair sums: q_i q_j = s_ij / 4
        pair = {(0, 1): 0, (1, 0): 0, (0, 2): 1, (2, 0): 1, (1, 2): 2, (2, 1): 2}
        q[sel, 1 + j] = 0.5 * s[sel, pair[(i, j)]] / r
        q[sel, 1 + l] = 0.5 * s[sel, pair[(i, l)]] / r
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    return _canonical_sign(q).reshape(R.shape[:-2] + (4,))


def _canonical_sign(q: np.ndarray) -> np.ndarray:
    """Flip (n, 4) quaternions to ``w >= 0``; for ``w == 0`` the first nonzero of ``x, y, z``
    positive."""
    lead = np.where(q[:, 0] != 0, q[:, 0],
                    np.where(q[:, 1] != 0, q[:, 1], np.where(q[:, 2] != 0, q[:, 2], q[:, 3])))
    q = np.where((lead < 0)[:, None], -q, q)
    return q + 0.0  # no negative zeros in the output


def _poses(rotations, centres) -> tuple[np.ndarray, np.ndarray]:
    R = np.asarray(rotations, dtype=float)
    c = np.asarray(centres, dtype=float)
    if R.ndim != 3 or R.shape[1:] != (3, 3):
        raise ConfigError(f"rotations: expected an (M, 3, 3) array, got shape {R.shape}")
    if c.shape != (R.shape[0], 3):
        raise ConfigError(f"centres: expected an ({R.shape[0]}, 3) array (one per rotation), "
                          f"got shape {c.shape}")
    if not (np.all(np.isfinite(R)) and np.all(np.isfinite(c))):
        raise ConfigError("rotations and centres must be finite")
    err = np.abs(np.einsum("nji,njk->nik", R, R) - np.eye(3)).max(initial=0.0)
    if err > 1e-6 or np.any(np.linalg.det(R) <= 0):
        raise ConfigError(f"rotations: expected rotation matrices (R^T R = I to 1e-6, det +1), "
                          f"worst |R^T R - I| {err:.3g}")
    return R, c


def _num(x) -> str:
    return repr(float(x))


def _nums(values) -> str:
    return " ".join(_num(v) for v in values)


def colmap_camera_model(camera) -> tuple[str, tuple[float, ...], float, float]:
    """``(model, params, width, height)`` of the planning camera for ``cameras.txt``.

    ``camera`` is either a ``ColmapCamera`` (written as it is: its model and parameters;
    what ``scene.intrinsics: model`` plans with) or anything with the attributes of
    ``nlpplan.model.camera.Intrinsics`` (``fx fy cx cy width height k1 k2``, e.g.
    ``cfg.camera.intrinsics()``), converted to the simplest COLMAP model that is exact:
    ``SIMPLE_PINHOLE`` / ``PINHOLE`` without distortion, ``SIMPLE_RADIAL`` (``k2 = 0``) /
    ``RADIAL`` when ``fx == fy``, else ``OPENCV`` with ``p1 = p2 = 0`` (COLMAP's radial terms
    are nlpplan's ``m (1 + k1 r^2 + k2 r^4)`` on normalized coordinates); the ``opencv`` and
    ``opencv_fisheye`` models are COLMAP's ``OPENCV`` and ``OPENCV_FISHEYE``.
    """
    if isinstance(camera, ColmapCamera):
        model, params = camera.model, tuple(float(p) for p in camera.params)
    else:
        fx, fy, cx, cy = (float(getattr(camera, a)) for a in ("fx", "fy", "cx", "cy"))
        k1, k2 = float(getattr(camera, "k1", 0.0)), float(getattr(camera, "k2", 0.0))
        kind = getattr(camera, "model", "radial")
        if kind == "opencv_fisheye":
            model, params = "OPENCV_FISHEYE", (fx, fy, cx, cy, k1, k2, float(camera.k3),
                                               float(camera.k4))
        elif kind == "opencv":
            model, params = "OPENCV", (fx, fy, cx, cy, k1, k2, float(camera.p1),
                                       float(camera.p2))
        elif fx == fy:
            model, params = (("SIMPLE_PINHOLE", (fx, cx, cy)) if k1 == k2 == 0 else
                             ("SIMPLE_RADIAL", (fx, cx, cy, k1)) if k2 == 0 else
                             ("RADIAL", (fx, cx, cy, k1, k2)))
        else:
            model, params = (("PINHOLE", (fx, fy, cx, cy)) if k1 == k2 == 0 else
                             ("OPENCV", (fx, fy, cx, cy, k1, k2, 0.0, 0.0)))
    width, height = float(camera.width), float(camera.height)
    for name, v in (("width", width), ("height", height)):
        if not (v > 0 and v.is_integer()):
            raise ConfigError(f"camera.{name}: a COLMAP camera needs a positive integer image "
                              f"size [px], got {v:g}")
    return model, params, width, height


def write_colmap_plan(out_dir: str | os.PathLike, camera, rotations, centres, points=None,
                      point_ids=None, names=None) -> Path:
    """Write the plan as a COLMAP text model folder and return it.

    Parameters
    ----------
    out_dir : folder to write (created; the three files are replaced).
    camera : ``ColmapCamera`` or ``Intrinsics``-like; see ``colmap_camera_model``. Written as
        camera ``camera.camera_id`` (a ``ColmapCamera``) or 1.
    rotations : (M, 3, 3) world-to-camera rotations, start to goal.
    centres : (M, 3) camera centres [scene units], start to goal.
    points : (N, 3) map points [scene units] or None (empty ``points3D.txt``).
    point_ids : (N,) distinct ints >= 0 (e.g. the COLMAP map's ``point_ids``) or None for
        1 .. N.
    names : M image names or None for ``plan_000.png, plan_001.png, ...``.

    ``images.txt`` holds image ``k + 1`` with ``QW QX QY QZ`` of ``R_k`` (``w >= 0``) and
    ``T = -R_k c_k`` (COLMAP maps world to camera by ``R X + T``) and an empty 2D-point
    line; ``points3D.txt`` holds ``ID X Y Z 128 128 128 0`` with an empty track.
    """
    R, c = _poses(rotations, centres)
    model, params, width, height = colmap_camera_model(camera)
    cid = camera.camera_id if isinstance(camera, ColmapCamera) else 1
    names = [f"plan_{k:03d}.png" for k in range(R.shape[0])] if names is None else list(names)
    if len(names) != R.shape[0] or len(set(names)) != len(names):
        raise ConfigError(f"names: expected {R.shape[0]} distinct image names, got {names!r}")
    if any(not n or any(ch.isspace() for ch in n.strip()) or n != n.strip() for n in names):
        raise ConfigError(f"names: image names must be non-empty without blanks, got {names!r}")
    X = np.zeros((0, 3)) if points is None else np.asarray(points, dtype=float).reshape(-1, 3)
    if not np.all(np.isfinite(X)):
        raise ConfigError("points: expected finite coordinates")
    ids = (np.arange(1, X.shape[0] + 1) if point_ids is None
           else np.asarray(point_ids).reshape(-1))
    if ids.shape[0] != X.shape[0] or np.unique(ids).size != ids.size or np.any(ids < 0) \
            or not np.all(ids == np.round(ids)):
        raise ConfigError(f"point_ids: expected {X.shape[0]} distinct integers >= 0")
    q = rotation_quaternion(R)
    t = -np.einsum("nij,nj->ni", R, c)

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    (out / "cameras.txt").write_text(
        "# Camera list with one line of data per camera:\n"
        "#   CAMERA_ID, MODEL, WIDTH, HEIGHT, PARAMS[]\n"
        "# Number of cameras: 1 (the planning camera of nlpplan)\n"
        f"{cid} {model} {int(width)} {int(height)} {_nums(params)}\n")
    lines = ["# Image list with two lines of data per image:",
             "#   IMAGE_ID, QW, QX, QY, QZ, TX, TY, TZ, CAMERA_ID, NAME",
             "#   POINTS2D[] as (X, Y, POINT3D_ID)",
             f"# Number of images: {R.shape[0]} (planned cameras, start to goal), "
             "mean observations per image: 0"]
    for k in range(R.shape[0]):
        lines += [f"{k + 1} {_nums(q[k])} {_nums(t[k])} {cid} {names[k]}", ""]
    (out / "images.txt").write_text("\n".join(lines) + "\n")
    lines = ["# 3D point list with one line of data per point:",
             "#   POINT3D_ID, X, Y, Z, R, G, B, ERROR, TRACK[] as (IMAGE_ID, POINT2D_IDX)",
             f"# Number of points: {X.shape[0]}, mean track length: 0"]
    lines += [f"{int(i)} {_nums(x)} 128 128 128 0" for i, x in zip(ids, X, strict=True)]
    (out / "points3D.txt").write_text("\n".join(lines) + "\n")
    return out


def write_tum(path: str | os.PathLike, rotations, centres, timestamps=None) -> Path:
    """Write the plan as a TUM trajectory file and return its path.

    One line per camera, start to goal: ``timestamp tx ty tz qx qy qz qw``, the
    camera-to-world pose (``t`` the camera centre, ``q`` the rotation ``R^T``, unit,
    ``qw >= 0``), after a ``#`` header line. ``timestamps`` (M,) [s] default to 0, 1, 2, ...
    Numbers are written with ``repr`` (full double precision).
    """
    R, c = _poses(rotations, centres)
    ts = (np.arange(R.shape[0], dtype=float) if timestamps is None
          else np.asarray(timestamps, dtype=float).reshape(-1))
    if ts.shape != (R.shape[0],) or not np.all(np.isfinite(ts)):
        raise ConfigError(f"timestamps: expected {R.shape[0]} finite numbers")
    q = rotation_quaternion(np.swapaxes(R, 1, 2))  # (w, x, y, z) of camera-to-world
    lines = ["# timestamp tx ty tz qx qy qz qw (camera-to-world; nlpplan plan, start to goal)"]
    lines += [f"{_num(ts[k])} {_nums(c[k])} {_nums(q[k, [1, 2, 3, 0]])}"
              for k in range(R.shape[0])]
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text("\n".join(lines) + "\n")
    return out


def export_plan(run_dir: str | os.PathLike, camera, path, interest, up, points=None,
                point_ids=None, rotations=None) -> dict[str, str]:
    """Write ``colmap_plan/`` and ``trajectory_tum.txt`` of a planned ``path`` (M, 3) into
    ``run_dir`` with the planner's look-at rotations (``interest`` the point looked at,
    ``up`` the world up) or, given, the planned ``rotations`` (M x 3 x 3, world-to-camera,
    camera.orientation other than look-at); returns the relative file names written."""
    from nlpplan.model.camera import rotation_numeric

    c = np.asarray(path, dtype=float).reshape(-1, 3)
    if rotations is not None:
        R = np.asarray(rotations, dtype=float).reshape(-1, 3, 3)
    else:
        R = np.array([rotation_numeric(p, interest, up) for p in c])
    run_dir = Path(run_dir)
    write_colmap_plan(run_dir / PLAN_FOLDER, camera, R, c, points, point_ids)
    write_tum(run_dir / TUM_FILE, R, c)
    return {"colmap_plan": PLAN_FOLDER, "trajectory_tum": TUM_FILE}

