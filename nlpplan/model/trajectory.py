"""Time along a planned path: rest-to-rest, time-optimal straight segments.

A camera path is flown waypoint by waypoint: the vehicle accelerates along the straight
segment to the next camera, cruises, brakes and stops there, and the image is taken at rest
(no motion blur, the trigger of a mission fires at each waypoint). Under a speed limit
``v`` and an acceleration limit ``a`` the fastest such motion over a segment of length
``L`` is the trapezoidal (or, when short, triangular) velocity profile:

- ``L >= v^2 / a``: accelerate for ``v / a``, cruise, brake for ``v / a``:
  ``t = L / v + v / a``;
- ``L < v^2 / a``: accelerate to ``sqrt(a L)`` and brake at once: ``t = 2 sqrt(L / a)``.

The heading turns meanwhile at most at ``yaw_rate`` (about the up axis), so a segment
takes ``max(t, |dpsi| / yaw_rate)``, ``dpsi`` the heading change wrapped to [-pi, pi].
Times add up from 0 at the start. Lengths are scene units times ``scale`` [m per unit].
"""

from __future__ import annotations

import numpy as np

from nlpplan.errors import ConfigError
from nlpplan.model.camera import up_basis

__all__ = ["headings", "segment_times", "waypoint_times"]


def _limit(value, what: str, unit: str) -> float:
    v = float(value)
    if not (np.isfinite(v) and v > 0):
        raise ConfigError(f"trajectory.{what} must be a finite number > 0 [{unit}], got "
                          f"{value!r}")
    return v


def segment_times(lengths, speed: float, acceleration: float) -> np.ndarray:
    """Rest-to-rest time-optimal durations [s] of straight segments of ``lengths`` [m]
    (any shape, >= 0) under ``speed`` [m/s] and ``acceleration`` [m/s^2]."""
    v = _limit(speed, "speed", "m/s")
    a = _limit(acceleration, "acceleration", "m/s^2")
    L = np.asarray(lengths, dtype=float)
    return np.where(L >= v * v / a, L / v + v / a, 2.0 * np.sqrt(np.maximum(L, 0.0) / a))


def headings(rotations, up) -> np.ndarray:
    """Heading [rad] of each world-to-camera rotation (M, 3, 3): the angle of its optical
    axis about ``up`` from the first axis of ``camera.up_basis`` (the convention of
    ``camera.heading_rotation``)."""
    e1, e2, _ = up_basis(up)
    z = np.asarray(rotations, dtype=float).reshape(-1, 3, 3)[:, 2]
    return np.arctan2(z @ e2, z @ e1)


def waypoint_times(path, speed: float, acceleration: float, yaw_rate: float | None = None,
                   rotations=None, up=(0.0, 0.0, 1.0), scale: float = 1.0) -> np.ndarray:
    """Time [s] at each camera of ``path`` (M, 3) [scene units], 0 at the start: each
    segment flown rest to rest (``segment_times`` of its length times ``scale`` [m per
    unit]), no faster than the heading change of ``rotations`` (M, 3, 3, world-to-camera)
    at ``yaw_rate`` [rad/s] allows (ignored when either is None)."""
    P = np.asarray(path, dtype=float).reshape(-1, 3)
    if not np.all(np.isfinite(P)):
        raise ConfigError("path: expected finite camera positions")
    s = _limit(scale, "scale (output.frame.scale)", "m per scene unit")
    dt = segment_times(s * np.linalg.norm(np.diff(P, axis=0), axis=1), speed, acceleration)
    if yaw_rate is not None and rotations is not None:
        psi = headings(rotations, up)
        turn = np.abs(np.angle(np.exp(1j * np.diff(psi))))  # wrapped to [0, pi]
        dt = np.maximum(dt, turn / _limit(yaw_rate, "yaw_rate", "rad/s"))
    return np.concatenate([[0.0], np.cumsum(dt)])

