"""``nlpplan replay CONFIG``: a recorded COLMAP sequence fed to an online ``Session``.

The model's images, in name order, go through ``Session.add_image`` with their real poses
and their real keypoints (the 2D points of ``images.txt`` that belong to a track, with the
track's point id; nothing of ``points3D.txt`` but those ids). After each image, once the map
has a point, the session plans to the goal. The output folder (``output.atomic_dir``) holds
``result.json`` (``replay.steps``, one per image, and ``replay.final``: the session's map
against the model's points) and ``replay_map.npz`` (``point_ids`` as in the model,
``points``, ``prior`` (N x 3 x 3)).
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

import numpy as np

from nlpplan.app.options import session_from_config
from nlpplan.app.output import atomic_dir, json_safe
from nlpplan.errors import ConfigError
from nlpplan.loop.sessions import image_keypoints, model_frames
from nlpplan.model.information import matrix_from_sym3
from nlpplan.scenes.colmap_reader import Reconstruction, read_model

__all__ = ["image_keypoints", "map_comparison", "model_frames", "replay", "replay_session"]


def replay_session(cfg, rec: Reconstruction | None, recorder=None, log=None, frames=None):
    """Feed ``rec``'s images (or ``frames``: ``(name, R, centre, keypoints)`` tuples, e.g.
    ``ros2_bag.read_observation_bag``) to the config's session; returns
    ``(session, steps)``."""
    session = session_from_config(cfg)
    steps = []
    for k, (name, R, centre, keypoints) in enumerate(
            model_frames(rec) if frames is None else frames):
        t0 = time.perf_counter()
        info = session.add_image(name, R, centre, keypoints)
        step = {"image": name, "n_points": session.n_points, "entered": info["entered"],
                "dropped": info["dropped"], "ba_rms_px": info["rms_px"],
                "map_s": time.perf_counter() - t0}
        plan = None
        if session.n_points:
            plan = session.plan()
            step.update(bucket=plan.bucket, n_free=plan.n_free, compiled=plan.compiled,
                        compile_s=plan.compile_s, solve_time_s=plan.solve_time_s,
                        status=plan.status, iterations=plan.iterations,
                        improved=plan.improved, path=plan.path, cost=plan.cost,
                        uncertainty=plan.uncertainty)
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
    """The session's map against the model's points (the same point ids and observations)."""
    m = session.map
    order = np.argsort(rec.point_ids)
    pos = order[np.searchsorted(rec.point_ids[order], m.ids)]
    X_colmap = rec.points[pos]
    err = np.linalg.norm(m.points - X_colmap, axis=1)
    obs, masks = m._dense(m.ids.tolist())
    dist = np.concatenate([np.linalg.norm(X_colmap[mk] - np.asarray(c), axis=1)
                           for c, mk in zip(m.centres, masks, strict=True)])
    rms_s = m.reprojection_rms(m.points, m.ids)
    rms_c = m.reprojection_rms(X_colmap, m.ids)
    return {"n_points": int(m.ids.size), "n_model_points": rec.n_points,
            "n_dropped": len(m.dropped), "n_observations": int(sum(k.sum() for k in masks)),
            "median_point_error": float(np.median(err)),
            "median_camera_distance": float(np.median(dist)),
            "median_point_error_relative": float(np.median(err) / np.median(dist)),
            "reprojection_rms_session": rms_s, "reprojection_rms_colmap": rms_c,
            "rms_ratio": rms_s / rms_c if rms_c > 0 else None,
            "n_builds": len(session.builds),
            "buckets": sorted({b for b, _, _ in session.builds})}


def replay(cfg, out_dir: str | os.PathLike, rerun_path=None, log=None,
           force: bool = False, bag=None) -> dict:
    """Replay ``cfg``'s COLMAP model (or the ROS 2 bag ``bag``: ``app.ros2_bag``) through a
    session and write the folder ``out_dir`` (new, empty or an nlpplan output; any folder
    with ``force``: ``output.atomic_dir``)."""
    if bag is not None:
        from nlpplan.app.ros2_bag import replay_bag

        if rerun_path is not None:
            raise ConfigError("--rerun records a COLMAP model's replay; not with --bag")
        return replay_bag(cfg, bag, out_dir, replay_session, log=log, force=force)
    if cfg.scene.kind != "colmap":
        raise ConfigError(f"replay: scene.kind must be 'colmap' (a recorded sequence with "
                          f"poses and keypoints), got {cfg.scene.kind!r}; or replay a ROS 2 "
                          "bag (--bag)")
    rec = read_model(cfg.scene.path)
    recorder = None
    if rerun_path is not None:
        from nlpplan.app.viz import Recorder

        recorder = Recorder(rerun_path, session_intrinsics(cfg), cfg.name)
    with atomic_dir(Path(out_dir), force=force, kind="replay") as tmp:
        t0 = time.perf_counter()
        session, steps = replay_session(cfg, rec, recorder, log)
        final = map_comparison(session, rec)
        result = {"name": cfg.name, "replay": {
            "steps": steps, "final": final, "total_s": time.perf_counter() - t0,
            "builds": [{"bucket": b, "n_free": k, "compile_s": s}
                       for b, k, s in session.builds]}, "config": cfg.to_dict()}
        np.savez(tmp / "replay_map.npz", point_ids=session.map.ids, points=session.map.points,
                 prior=matrix_from_sym3(session.map.prior))
        with open(tmp / "result.json", "w") as f:
            json.dump(json_safe(result), f, indent=2, allow_nan=False)
    if recorder is not None:
        recorder.close()
    return result


def session_intrinsics(cfg):
    """The planning camera of ``cfg`` (the model's when ``scene.intrinsics: model``)."""
    return cfg.camera.intrinsics()
