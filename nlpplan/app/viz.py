"""Rerun recordings of a session or a run (``--rerun FILE.rrd``; extra ``nlpplan[viz]``).

One timeline ``step``, one value per image (replay) or per plan (run). Entities:
``world/map`` (the map points, coloured by uncertainty ``sqrt(trace(L_i^-1))`` from blue,
the least uncertain, to red, the most), ``world/ellipsoids`` (5-sigma ellipsoids of the
``n_ellipsoids`` most uncertain points: half axes ``5 sqrt(eig(L_i^-1))``),
``world/history/<k>`` (the images taken) and ``world/plan/<j>`` (the planned cameras):
each camera a ``Transform3D`` (camera-to-world: translation = centre, ``mat3x3 = R^T``) with
a ``Pinhole`` of the camera's intrinsics and image size (RDF camera axes), and
``world/plan/path`` the planned path as a line strip.
"""

from __future__ import annotations

import numpy as np

from nlpplan.errors import require_extra
from nlpplan.model.camera import Intrinsics
from nlpplan.model.information import matrix_from_sym3

TIMELINE = "step"
ELLIPSOID_SIGMAS = 5.0


class Recorder:
    """A rerun recording saved to ``path`` (an ``.rrd`` file)."""

    def __init__(self, path, intrinsics: Intrinsics, name: str = "nlpplan",
                 n_ellipsoids: int = 50):
        self.rr = require_extra("rerun", "viz", "--rerun (a rerun recording)")
        self.stream = self.rr.RecordingStream(f"nlpplan-{name}")
        self.stream.save(str(path))
        self.intrinsics = intrinsics
        self.n_ellipsoids = int(n_ellipsoids)
        self._n_plan = 0

    def step(self, k: int, points, prior6, history_R, history_c, plan_path=None,
             plan_R=None) -> None:
        """Log step ``k``: the map with its uncertainty, the images taken, the plan."""
        rr, s = self.rr, self.stream
        s.set_time(TIMELINE, sequence=int(k))
        points = np.asarray(points, float).reshape(-1, 3)
        if points.shape[0]:
            cov = np.linalg.inv(matrix_from_sym3(np.asarray(prior6, float)))
            sd = np.sqrt(np.trace(cov, axis1=1, axis2=2))
            s.log("world/map", rr.Points3D(points, colors=_colormap(sd), radii=-2.0))
            self._ellipsoids(points, cov, sd)
        for j, (R, c) in enumerate(zip(history_R, history_c, strict=True)):
            self._camera(f"world/history/{j}", R, c)
        n_plan = 0 if plan_path is None else len(plan_path)
        for j in range(n_plan):
            self._camera(f"world/plan/{j}", plan_R[j], plan_path[j])
        for j in range(n_plan, self._n_plan):  # fewer planned cameras than last step
            s.log(f"world/plan/{j}", rr.Clear.flat())
        if n_plan:
            s.log("world/plan/path", rr.LineStrips3D([np.asarray(plan_path, float)]))
        self._n_plan = n_plan

    def _camera(self, entity: str, R, c) -> None:
        rr, intr = self.rr, self.intrinsics
        R = np.asarray(R, float)
        self.stream.log(entity, rr.Transform3D(translation=np.asarray(c, float), mat3x3=R.T))
        self.stream.log(entity, rr.Pinhole(
            image_from_camera=[[intr.fx, 0, intr.cx], [0, intr.fy, intr.cy], [0, 0, 1]],
            resolution=[intr.width, intr.height], camera_xyz=rr.ViewCoordinates.RDF))

    def _ellipsoids(self, points, cov, sd) -> None:
        idx = np.argsort(-sd, kind="stable")[: self.n_ellipsoids]
        ev, V = np.linalg.eigh(cov[idx])
        V = V * np.where(np.linalg.det(V) < 0, -1.0, 1.0)[:, None, None]  # proper rotations
        half = ELLIPSOID_SIGMAS * np.sqrt(np.maximum(ev, 0.0))
        quats = [_quaternion(v) for v in V]
        self.stream.log("world/ellipsoids", self.rr.Ellipsoids3D(
            centers=points[idx], half_sizes=half, quaternions=quats))

    def close(self) -> None:
        self.stream.flush()
        self.stream.disconnect()


def _colormap(values: np.ndarray) -> np.ndarray:
    """Blue (smallest) to red (largest) on a log scale, (N, 3) uint8."""
    v = np.log(np.maximum(values, 1e-300))
    t = (v - v.min()) / max(float(np.ptp(v)), 1e-12)
    return np.stack([255 * t, 64 * np.ones_like(t), 255 * (1 - t)], axis=1).astype(np.uint8)


def _quaternion(R: np.ndarray) -> list[float]:
    """(x, y, z, w) of a rotation matrix (the rotation taking the ellipsoid's axes to the
    world's)."""
    w = np.sqrt(max(0.0, 1 + R[0, 0] + R[1, 1] + R[2, 2])) / 2
    x = np.sqrt(max(0.0, 1 + R[0, 0] - R[1, 1] - R[2, 2])) / 2
    y = np.sqrt(max(0.0, 1 - R[0, 0] + R[1, 1] - R[2, 2])) / 2
    z = np.sqrt(max(0.0, 1 - R[0, 0] - R[1, 1] + R[2, 2])) / 2
    x = np.copysign(x, R[2, 1] - R[1, 2])
    y = np.copysign(y, R[0, 2] - R[2, 0])
    z = np.copysign(z, R[1, 0] - R[0, 1])
    return [float(x), float(y), float(z), float(w)]


def record_run(cfg, scene, result: dict, frames: list, path) -> None:
    """The recording of ``nlpplan run``: with the receding horizon one step per plan of
    trial 0's optimized run (its estimate, prior, plan and the cameras whose images were
    taken: ``frames`` of ``RecedingHorizon.fly``), else one step with the scene and the
    optimized plan."""
    from nlpplan.model.camera import look_at_rotations
    from nlpplan.scenes.base import interest_point

    up = cfg.camera.up
    rec = Recorder(path, cfg.camera.intrinsics(), cfg.name)
    try:
        if not frames:
            interest = interest_point(cfg.path.interest, scene.points)
            frames = [{"points": scene.points, "prior": scene.prior, "interest": interest,
                       "plan": np.asarray(result["optimized"]["path"], float),
                       "cameras": np.asarray(scene.history, float)}]
        for k, fr in enumerate(frames):
            cams = np.asarray(fr["cameras"], float).reshape(-1, 3)
            plan = np.asarray(fr["plan"], float)
            n_hist = len(scene.history)
            Rh = list(scene.history_rotations[:n_hist])
            Rh += list(look_at_rotations(cams[n_hist:], fr["interest"], up, check=False))
            rec.step(k, fr["points"], fr["prior"], Rh[:len(cams)], cams, plan,
                     look_at_rotations(plan, fr["interest"], up, check=False))
    finally:
        rec.close()
