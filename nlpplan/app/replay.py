"""``nlpplan replay CONFIG``: a recorded COLMAP sequence fed to an online ``Session``.

The model (text, or binary through pycolmap) is read, and its images, in natural name order
(``frame_2`` before ``frame_10``: ``colmap_reader.natural_key``), go through
``Session.add_image`` with their real poses and their real keypoints (the 2D points of
``images.txt`` that belong to a track, with the track's point id, a Python int; nothing of
``points3D.txt`` but those ids). Each image is added with its own camera from the model
(``scene.intrinsics: model``); with ``scene.intrinsics: config`` every image is projected
with the config's camera, and a warning says so when that differs from a model camera.
After each image, once the map has a point, the session plans to the goal, by default with
the learned visibility model refit from the session's map (``visibility.model``; a step's
``visibility`` says which model its plan used and ``visibility_note`` why ``fov`` while the
fit lacks evidence; ``visibility_s`` the evidence and refit time [s]). The output folder
(``output.atomic_dir``) holds ``result.json`` (``replay.steps``, one per image, and
``replay.final``: the session's map against the model's points) and ``replay_map.npz``
(``point_ids`` as in the model, ``points``, ``prior`` (N x 3 x 3)). A replay whose map ends
empty writes its folder (``final.n_points`` 0, the errors null) and raises ``ResultError``
(exit status 3): it has no map to report.
"""

from __future__ import annotations

import json
import os
import time
import warnings
from pathlib import Path

import numpy as np

from nlpplan.app.config.keys import yaml_keys
from nlpplan.app.options import session_from_config
from nlpplan.app.output import atomic_dir, atomic_output_file, check_recording, json_safe
from nlpplan.errors import ConfigError, ResultError
from nlpplan.loop.session_map import reprojection_rms
from nlpplan.loop.sessions import add_images, image_keypoints, model_frames
from nlpplan.model.information import matrix_from_sym3
from nlpplan.scenes.colmap_pycolmap import read_any_model
from nlpplan.scenes.colmap_reader import Reconstruction

__all__ = ["image_keypoints", "map_comparison", "model_frames", "replay", "replay_session"]


def image_cameras(cfg, rec: Reconstruction) -> list:
    """The camera of each image (natural name order): the model's own with
    ``scene.intrinsics: model``, the config's with ``config``; then a ``RuntimeWarning``
    names each model camera that differs from the config's."""
    planning = cfg.camera.intrinsics()
    if cfg.scene.intrinsics == "model":
        return [rec.image_camera(k).intrinsics() for k in range(rec.n_images)]
    used = np.asarray(rec.image_camera_ids)
    for cid in sorted(set(used.tolist())):
        cam = rec.cameras[cid].intrinsics()
        if not _same_camera(cam, planning):
            warnings.warn(
                f"scene.intrinsics: config: the config's camera ({_describe(planning)}) "
                f"differs from the model's camera {cid} ({_describe(cam)}) that took "
                f"{int(np.sum(used == cid))} of {rec.n_images} images; the replay projects "
                "every image with the config's camera (scene.intrinsics: model uses each "
                "image's own)", RuntimeWarning, stacklevel=2)
    return [planning] * rec.n_images


def _same_camera(a, b, rtol: float = 1e-9) -> bool:
    va = [a.fx, a.fy, a.cx, a.cy, a.width, a.height, *a.distortion]
    vb = [b.fx, b.fy, b.cx, b.cy, b.width, b.height, *b.distortion]
    return a.model == b.model and len(va) == len(vb) and bool(np.allclose(va, vb, rtol=rtol,
                                                                          atol=0.0))


def _describe(c) -> str:
    dist = ", ".join(f"{v:g}" for v in c.distortion)
    return (f"{c.model}, fx {c.fx:g}, fy {c.fy:g}, cx {c.cx:g}, cy {c.cy:g}, "
            f"{c.width:g} x {c.height:g} px" + (f", distortion {dist}" if any(c.distortion)
                                               else ""))


def replay_session(cfg, rec: Reconstruction | None, recorder=None, log=None, frames=None):
    """Feed ``rec``'s images, each with its camera (``image_cameras``), or ``frames``
    (``(name, R, centre, keypoints)`` tuples, e.g. ``ros2_bag.read_observation_bag``, taken
    with the planning camera) to the config's session; returns ``(session, steps)``."""
    session = session_from_config(cfg)
    session.warm_up()  # every problem a plan can need: no step blocks on a compile
    steps = []
    if frames is None:
        cameras = image_cameras(cfg, rec)
        if cfg.rig:  # each image's camera in the rig (rig: model, its frames)
            from nlpplan.app.config.rig import replay_rig_cameras

            cameras = replay_rig_cameras(cfg, rec.image_names)
        frames = model_frames(rec, cameras=cameras)
    for k, frame in enumerate(frames):
        name = frame[0]
        t0 = time.perf_counter()
        info = add_images(session, [frame])[0]
        step = {"image": name, "n_points": session.n_points, "entered": info["entered"],
                "dropped": info["dropped"],
                "ba_rms_px": info["rms_px"] if session.n_points else None,  # none: no map
                "map_s": time.perf_counter() - t0}
        plan = None
        if session.n_points:
            plan = session.plan()
            step.update(bucket=plan.bucket, n_free=plan.n_free, compiled=plan.compiled,
                        compile_s=plan.compile_s, solve_time_s=plan.solve_time_s,
                        status=plan.status, iterations=plan.iterations,
                        improved=plan.improved, path=plan.path, cost=plan.cost,
                        uncertainty=plan.uncertainty, visibility=plan.visibility,
                        visibility_note=plan.visibility_note,
                        visibility_s=(None if session.visibility is None
                                      else session.visibility.seconds))
            if plan.rig_views is not None:  # every camera's pose on the body's path
                step["rig_views"] = plan.to_dict()["rig_views"]
        else:
            step.update(bucket=None, n_free=None, compiled=False, compile_s=0.0,
                        solve_time_s=0.0, status="map empty", path=None, cost=None)
        steps.append(step)
        if recorder is not None:
            recorder.step(k, session.map.points, session.map.prior, session.map.rotations,
                          session.map.centres, None if plan is None else plan.path,
                          None if plan is None else plan.rotations)
        if log is not None:
            log(step)
    return session, steps


def map_comparison(session, rec: Reconstruction) -> dict:
    """The session's map against the model's points (the same point ids and observations);
    for an empty map the counts, ``status`` "map empty" and the errors None."""
    m = session.map
    if not m.ids.size:
        return {"status": "map empty", "n_points": 0, "n_model_points": rec.n_points,
                "n_dropped": len(m.dropped), "n_observations": 0,
                "median_point_error": None, "median_camera_distance": None,
                "median_point_error_relative": None, "reprojection_rms_session": None,
                "reprojection_rms_colmap": None, "rms_ratio": None,
                "n_builds": len(session.builds), "buckets": []}
    order = np.argsort(rec.point_ids)
    pos = order[np.searchsorted(rec.point_ids[order], m.ids)]
    X_colmap = rec.points[pos]
    err = np.linalg.norm(m.points - X_colmap, axis=1)
    obs, masks = m._dense(m.ids.tolist())
    dist = np.concatenate([np.linalg.norm(X_colmap[mk] - np.asarray(c), axis=1)
                           for c, mk in zip(m.centres, masks, strict=True)])
    rms_s = reprojection_rms(m, m.points, m.ids)
    rms_c = reprojection_rms(m, X_colmap, m.ids)
    return {"status": "ok", "n_points": int(m.ids.size), "n_model_points": rec.n_points,
            "n_dropped": len(m.dropped), "n_observations": int(sum(k.sum() for k in masks)),
            "median_point_error": float(np.median(err)),
            "median_camera_distance": float(np.median(dist)),
            "median_point_error_relative": float(np.median(err) / np.median(dist)),
            "reprojection_rms_session": rms_s, "reprojection_rms_colmap": rms_c,
            "rms_ratio": rms_s / rms_c if rms_c > 0 else None,
            "n_builds": len(session.builds),
            "buckets": sorted({b for b, _, _ in session.builds})}


@yaml_keys()
def replay(cfg, out_dir: str | os.PathLike, rerun_path=None, log=None,
           force: bool = False, bag=None) -> dict:
    """Replay ``cfg``'s COLMAP model (text or binary; or the ROS 2 bag ``bag``:
    ``app.ros2_bag``) through a session and write the folder ``out_dir`` (new, empty or an
    nlpplan output; any folder with ``force``: ``output.atomic_dir``) and, with
    ``rerun_path``, the recording (by the same rules: ``output.atomic_output_file``).
    ``ResultError`` after writing when the map ends empty."""
    if bag is not None:
        from nlpplan.app.ros2_bag import replay_bag

        if rerun_path is not None:
            raise ConfigError("--rerun records a COLMAP model's replay; not with --bag")
        return replay_bag(cfg, bag, out_dir, replay_session, log=log, force=force)
    if cfg.scene.kind != "colmap":
        raise ConfigError(f"replay: scene.kind must be 'colmap' (a recorded sequence with "
                          f"poses and keypoints), got {cfg.scene.kind!r}; or replay a ROS 2 "
                          "bag (--bag)")
    rec = read_any_model(cfg.scene.path)
    with atomic_output_file(rerun_path, force, inside=out_dir) as rrd, \
            atomic_dir(Path(out_dir), force=force, kind="replay") as tmp:
        recorder = None
        if rrd is not None:
            from nlpplan.app.viz import Recorder

            recorder = Recorder(rrd, session_intrinsics(cfg), cfg.name)
        try:
            t0 = time.perf_counter()
            session, steps = replay_session(cfg, rec, recorder, log)
            final = map_comparison(session, rec)
        finally:
            if recorder is not None:
                recorder.close()
        if rrd is not None:
            check_recording(rrd)
        result = {"name": cfg.name, "replay": {
            "steps": steps, "final": final, "total_s": time.perf_counter() - t0,
            "warm_up": session.planners.warmed,
            "builds_after_warm_up": len(session.builds) - session.planners.warmed["n_builds"],
            "builds": [{"bucket": b, "n_free": k, "compile_s": s}
                       for b, k, s in session.builds]}, "config": cfg.to_dict()}
        np.savez(tmp / "replay_map.npz", point_ids=session.map.ids, points=session.map.points,
                 prior=matrix_from_sym3(session.map.prior))
        with open(tmp / "result.json", "w") as f:
            json.dump(json_safe(result), f, indent=2, allow_nan=False)
    if not final["n_points"]:
        o = cfg.session
        raise ResultError(
            f"{cfg.name}: the map is empty after {rec.n_images} image(s) ({final['n_dropped']} "
            f"point(s) dropped): a point enters once {o.min_views} images see it with "
            f"{o.min_parallax_deg:g} deg of parallax (session.min_views, "
            "session.min_parallax_deg); result.json records the steps")
    return result


def session_intrinsics(cfg):
    """The planning camera of ``cfg`` (the model's when ``scene.intrinsics: model``)."""
    return cfg.camera.intrinsics()
