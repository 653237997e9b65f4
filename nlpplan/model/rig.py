"""Multi-camera rigs: several cameras fixed on one body, one image each per waypoint.

The body frame is the planning camera's (x right, y down, z forward): a waypoint's pose
``(R_body, p)`` (world-to-body rotation, body origin [scene units]) is what the planner
decides. Camera ``k`` of the rig has its intrinsics, its pixel noise ``sigma`` [px], its
rotation ``rotation`` (3 x 3 body-to-camera: its rows are the camera's axes in body
coordinates) and its centre ``position`` in body coordinates [scene units]; its
world-to-camera rotation is ``rotation @ R_body`` and its centre ``p + R_body^T position``
(``camera_pose``, symbolic or numeric). ``rotation = I, position = 0`` is the body itself.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from nlpplan.errors import ConfigError
from nlpplan.model.camera import Intrinsics, check_rotation

IDENTITY = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0)  # row-major
ZERO = (0.0, 0.0, 0.0)
# Tolerance of a rig camera's rotation check (orthonormal, det +1).
RIG_ROTATION_ATOL = 1e-6


@dataclass(frozen=True)
class RigCamera:
    """One camera of a rig (hashable: part of the problem's shape).

    Parameters
    ----------
    intrinsics : its camera model.
    sigma : its pixel noise [px], > 0.
    rotation : body-to-camera rotation, 9 floats row-major (rows: the camera's axes in body
        coordinates).
    position : its centre in body coordinates [scene units], 3 floats.
    """

    intrinsics: Intrinsics
    sigma: float = 1.0
    rotation: tuple = IDENTITY
    position: tuple = ZERO

    def __post_init__(self):
        if not isinstance(self.intrinsics, Intrinsics):
            raise ConfigError(f"a rig camera's intrinsics must be Intrinsics, got "
                              f"{type(self.intrinsics).__name__}")
        s = float(self.sigma)
        if not (np.isfinite(s) and s > 0):
            raise ConfigError(f"rig camera sigma must be a positive number [px], got "
                              f"{self.sigma!r}")
        R = check_rotation(np.asarray(self.rotation, dtype=float).reshape(3, 3)
                           if np.size(self.rotation) == 9 else self.rotation,
                           "rig camera rotation (body-to-camera)", ConfigError,
                           RIG_ROTATION_ATOL)
        pos = np.asarray(self.position, dtype=float).reshape(-1)
        if pos.shape != (3,) or not np.all(np.isfinite(pos)):
            raise ConfigError(f"rig camera position must be 3 finite numbers (body coordinates,"
                              f" scene units), got {self.position!r}")
        object.__setattr__(self, "sigma", s)
        object.__setattr__(self, "rotation", tuple(float(v) for v in R.reshape(-1)))
        object.__setattr__(self, "position", tuple(float(v) for v in pos))

    @property
    def is_body(self) -> bool:
        """Whether the camera is the body itself (identity rotation, zero offset)."""
        return self.rotation == IDENTITY and self.position == ZERO

    @property
    def rotation_matrix(self) -> np.ndarray:
        """The body-to-camera rotation (3 x 3)."""
        return np.array(self.rotation, dtype=float).reshape(3, 3)


def check_rig(rig) -> tuple:
    """``rig`` as a tuple of ``RigCamera`` (``()`` for none); ``ConfigError`` otherwise."""
    if rig is None:
        return ()
    rig = tuple(rig)
    for k, cam in enumerate(rig):
        if not isinstance(cam, RigCamera):
            raise ConfigError(f"rig camera {k} must be a RigCamera, got {type(cam).__name__}")
    return rig


def camera_pose(cam: RigCamera, R_body, p):
    """World-to-camera rotation and centre of ``cam`` on the body at ``(R_body, p)``:
    ``rotation @ R_body`` and ``p + R_body^T position``. CasADi (SX/MX) or numpy alike; the
    body's own terms are returned unchanged where the camera has none (so that a body
    camera's expressions are the body's, bit for bit)."""
    numeric = isinstance(R_body, np.ndarray)
    if cam.rotation == IDENTITY:
        R = R_body
    elif numeric:
        R = cam.rotation_matrix @ R_body
    else:
        R = ca.mtimes(ca.DM(cam.rotation_matrix), R_body)
    if cam.position == ZERO:
        c = p
    elif numeric:
        c = np.asarray(p, dtype=float) + R_body.T @ np.array(cam.position)
    else:
        c = p + ca.mtimes(R_body.T, ca.DM(cam.position))
    return R, c


def rig_poses(rig, rotations, centres) -> list[list[tuple[np.ndarray, np.ndarray]]]:
    """Every camera's ``(R, centre)`` (world-to-camera, [scene units]) for the body poses
    ``rotations`` (M x 3 x 3 world-to-body) and ``centres`` (M x 3): one list per pose, one
    entry per rig camera (numpy)."""
    out = []
    for R, p in zip(rotations, centres, strict=True):
        R = np.asarray(R, dtype=float).reshape(3, 3)
        out.append([camera_pose(cam, R, np.asarray(p, dtype=float)) for cam in rig])
    return out


def rig_information(rig, X, rotations, centres, sigma: float, visibility: str = "hard",
                    sharpness: float = 0.0) -> np.ndarray:
    """Summed information (N x 6 SYM3 [1 / scene unit^2]) of the points ``X`` (N x 3) from
    every camera of ``rig`` at every body pose (``rotations`` world-to-body, ``centres``),
    camera ``k`` with the noise ``sigma * rig[k].sigma / rig[0].sigma`` [px]
    (``information.information_from_views`` per camera)."""
    from nlpplan.model.information import information_from_views

    poses = rig_poses(rig, rotations, centres)
    total = np.zeros((np.asarray(X).reshape(-1, 3).shape[0], 6))
    for k, cam in enumerate(rig):
        total += information_from_views(cam.intrinsics, X, [v[k][0] for v in poses],
                                        [v[k][1] for v in poses],
                                        sigma * (cam.sigma / rig[0].sigma), visibility,
                                        sharpness)
    return total


def rig_expected_information(rig, X, rotations, centres, sigma: float, params,
                             far_coef: float, axis_coef: float) -> np.ndarray:
    """``rig_information`` (hard) with every view weighted by the point's learned detection
    probability from that camera (``visibility_model.expected_information`` per camera)."""
    from nlpplan.model.visibility_model import expected_information

    poses = rig_poses(rig, rotations, centres)
    total = np.zeros((np.asarray(X).reshape(-1, 3).shape[0], 6))
    for k, cam in enumerate(rig):
        total += expected_information(cam.intrinsics, X, [v[k][0] for v in poses],
                                      [v[k][1] for v in poses],
                                      sigma * (cam.sigma / rig[0].sigma), params, far_coef,
                                      axis_coef)
    return total


def describe_rig(rig) -> list[str]:
    """One text line per camera of ``rig``: ``k fx fy cx cy width height model
    [distortion] sigma rotation (9, row-major) position (3)`` (numbers with ``repr``)."""
    lines = []
    for k, cam in enumerate(rig):
        i = cam.intrinsics
        nums = [i.fx, i.fy, i.cx, i.cy, i.width, i.height]
        lines.append(" ".join([str(k), *map(repr, map(float, nums)), i.model,
                               *map(repr, map(float, i.distortion)), repr(cam.sigma),
                               *map(repr, cam.rotation), *map(repr, cam.position)]))
    return lines


def body_pose(cam: RigCamera, R, centre) -> tuple[np.ndarray, np.ndarray]:
    """The body pose ``(R_body, p)`` of an image of ``cam`` taken at ``(R, centre)``
    (world-to-camera, [scene units]): the inverse of ``camera_pose``,
    ``R_body = rotation^T R`` and ``p = centre - R_body^T position`` (numpy)."""
    R = np.asarray(R, dtype=float).reshape(3, 3)
    R_body = cam.rotation_matrix.T @ R
    return R_body, np.asarray(centre, dtype=float) - R_body.T @ np.array(cam.position)
