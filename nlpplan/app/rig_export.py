"""A rig's plan as files: a COLMAP model with one camera per rig camera and one image per
camera and waypoint, and the TUM trajectory of the body.

``write_rig_colmap_plan`` writes the model through pycolmap's rig support where pycolmap
is installed (``rigs.txt``: one rig, its reference sensor the rig's first camera, the
others at their fixed ``sensor_from_rig``; ``frames.txt``: one frame per waypoint with the
images of all cameras), else ``cameras.txt``, ``images.txt`` and ``points3D.txt`` alone
(the same cameras and images, COLMAP's text format). Image ``k n + i + 1`` is camera
``i + 1`` at waypoint ``k``, named ``plan_<k>_cam<i>.png``. Conventions as
``plan_export`` (world-to-camera rotations, centres in world coordinates).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from nlpplan.app.plan_export import (
    PLAN_FOLDER,
    TUM_FILE,
    colmap_camera_model,
    rotation_quaternion,
    write_tum,
)
from nlpplan.model.rig import rig_poses


def _name(k: int, i: int) -> str:
    return f"plan_{k:03d}_cam{i}.png"


def _num(x) -> str:
    return repr(float(x))


def _write_text(out: Path, rig, poses, points: np.ndarray) -> None:
    """The model without pycolmap: cameras, images and points as COLMAP text."""
    lines = ["# Camera list with one line of data per camera:",
             "#   CAMERA_ID, MODEL, WIDTH, HEIGHT, PARAMS[]",
             f"# Number of cameras: {len(rig)} (the cameras of the nlpplan rig)"]
    for i, cam in enumerate(rig):
        model, params, w, h = colmap_camera_model(cam.intrinsics)
        lines.append(f"{i + 1} {model} {int(w)} {int(h)} " + " ".join(map(_num, params)))
    (out / "cameras.txt").write_text("\n".join(lines) + "\n")
    lines = ["# Image list with two lines of data per image:",
             "#   IMAGE_ID, QW, QX, QY, QZ, TX, TY, TZ, CAMERA_ID, NAME",
             "#   POINTS2D[] as (X, Y, POINT3D_ID)",
             f"# Number of images: {len(poses) * len(rig)}, mean observations per image: 0"]
    for k, views in enumerate(poses):
        for i, (R, c) in enumerate(views):
            q = rotation_quaternion(R[None])[0]
            t = -R @ c
            lines += [f"{k * len(rig) + i + 1} " + " ".join(map(_num, [*q, *t]))
                      + f" {i + 1} {_name(k, i)}", ""]
    (out / "images.txt").write_text("\n".join(lines) + "\n")
    lines = ["# 3D point list with one line of data per point:",
             "#   POINT3D_ID, X, Y, Z, R, G, B, ERROR, TRACK[] as (IMAGE_ID, POINT2D_IDX)",
             f"# Number of points: {points.shape[0]}, mean track length: 0"]
    lines += [f"{j + 1} " + " ".join(map(_num, x)) + " 128 128 128 0"
              for j, x in enumerate(points)]
    (out / "points3D.txt").write_text("\n".join(lines) + "\n")


def _rigid(pycolmap, R, t):
    return pycolmap.Rigid3d(pycolmap.Rotation3d(np.asarray(R, float)), np.asarray(t, float))


def _write_pycolmap(pycolmap, out: Path, rig, poses, points: np.ndarray) -> None:
    """The model with COLMAP's rig and frame structures (pycolmap writes it)."""
    rec = pycolmap.Reconstruction()
    for i, cam in enumerate(rig):
        model, params, w, h = colmap_camera_model(cam.intrinsics)
        rec.add_camera(pycolmap.Camera(model=model, width=int(w), height=int(h),
                                       params=list(params), camera_id=i + 1))
    # COLMAP's rig frame is its reference sensor's: the first camera's
    R0 = rig[0].rotation_matrix
    p0 = np.array(rig[0].position)
    crig = pycolmap.Rig(rig_id=1)
    crig.add_ref_sensor(rec.cameras[1].sensor_id)
    for i, cam in enumerate(rig[1:], start=2):
        Ri = cam.rotation_matrix @ R0.T  # camera i from camera 0
        ti = -cam.rotation_matrix @ (np.array(cam.position) - p0)
        crig.add_sensor(rec.cameras[i].sensor_id, _rigid(pycolmap, Ri, ti))
    rec.add_rig(crig)
    images = []
    for k, views in enumerate(poses):
        frame = pycolmap.Frame(frame_id=k + 1, rig_id=1)
        R, c = views[0]
        frame.rig_from_world = _rigid(pycolmap, R, -R @ c)
        for i in range(len(rig)):
            im = pycolmap.Image(name=_name(k, i), camera_id=i + 1,
                                image_id=k * len(rig) + i + 1)
            im.frame_id = k + 1
            frame.add_data_id(im.data_id)
            images.append(im)
        rec.add_frame(frame)
    for im in images:
        rec.add_image(im)
    for x in points:
        rec.add_point3D(np.asarray(x, float), pycolmap.Track(), np.array([128, 128, 128],
                                                                         dtype=np.uint8))
    rec.write_text(str(out))


def write_rig_colmap_plan(out_dir: str | os.PathLike, rig, rotations, centres,
                          points=None) -> Path:
    """Write the rig's plan (body ``rotations`` M x 3 x 3 world-to-body, ``centres`` M x 3)
    as a COLMAP text model in ``out_dir`` (created) with the map ``points`` (N x 3 or None);
    returns the folder."""
    poses = rig_poses(rig, rotations, centres)
    X = np.zeros((0, 3)) if points is None else np.asarray(points, float).reshape(-1, 3)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    try:
        import pycolmap
    except ImportError:
        _write_text(out, rig, poses, X)
    else:
        _write_pycolmap(pycolmap, out, rig, poses, X)
    return out


def export_rig_plan(run_dir: str | os.PathLike, rig, path, rotations,
                    points=None) -> dict[str, str]:
    """``colmap_plan/`` (``write_rig_colmap_plan``) and ``trajectory_tum.txt`` (the body's
    poses, ``plan_export.write_tum``) of a rig's plan; returns the names written."""
    run_dir = Path(run_dir)
    c = np.asarray(path, float).reshape(-1, 3)
    R = np.asarray(rotations, float).reshape(-1, 3, 3)
    write_rig_colmap_plan(run_dir / PLAN_FOLDER, rig, R, c, points)
    write_tum(run_dir / TUM_FILE, R, c)
    return {"colmap_plan": PLAN_FOLDER, "trajectory_tum": TUM_FILE}


RIG_COLORS = ("tab:red", "tab:blue", "tab:green", "tab:purple", "tab:orange", "tab:brown")


def plot_rig_frustums(ax, cfg, rig_views, depth: float, plot_frustums, **kw) -> None:
    """Each rig camera's viewing pyramids along the plan (``rig_views`` of result.json),
    one colour per camera, drawn by ``plot_frustums`` (``plotting.plot_frustums``, with
    ``kw``)."""
    from nlpplan.app.config.rig import rig_cameras

    for i, cam in enumerate(rig_cameras(cfg)):
        R = np.array([v[i]["rotation"] for v in rig_views], float)
        c = np.array([v[i]["centre"] for v in rig_views], float)
        plot_frustums(ax, c, R, cam.intrinsics, depth, color=RIG_COLORS[i % len(RIG_COLORS)],
                      **kw)
