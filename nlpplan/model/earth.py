"""A map placed on the earth: a local east-north-up tangent plane at a home point (WGS84).

The map's frame is given by the map point of home ``origin``, the map's ``up`` and
``north`` directions and ``scale`` [m per map unit]; ``enu(X)`` is then
``scale [e; n; u] (X - origin)`` with ``n`` the north made orthogonal to ``up`` and
``e = n x u`` (right-handed east, north, up). Geodetic coordinates of an ENU point: its ECEF
position ``ecef(home) + [e n u]_local (enu)`` converted back by Bowring's iteration on the
WGS84 ellipsoid (to below 1e-12 rad in a few steps at any altitude a vehicle flies).
"""

from __future__ import annotations

import numpy as np

from nlpplan.errors import ConfigError

__all__ = ["WGS84_A", "WGS84_F", "enu_basis", "enu_to_geodetic", "geodetic_to_ecef",
           "map_to_enu"]

WGS84_A = 6378137.0  # semi-major axis [m]
WGS84_F = 1.0 / 298.257223563  # flattening
_E2 = WGS84_F * (2.0 - WGS84_F)  # first eccentricity squared
PARALLEL_SIN = 1e-3  # north closer than this to up (sin of the angle) is refused


def enu_basis(up, north) -> np.ndarray:
    """Rows ``e, n, u`` (3, 3) of the map's east, north, up directions [map axes]."""
    u = np.asarray(up, dtype=float).reshape(3)
    n = np.asarray(north, dtype=float).reshape(3)
    if not (np.all(np.isfinite(u)) and np.all(np.isfinite(n))) or not (
            np.linalg.norm(u) > 0 and np.linalg.norm(n) > 0):
        raise ConfigError("output.frame: up and north must be finite nonzero 3-vectors")
    u = u / np.linalg.norm(u)
    n = n - (n @ u) * u
    if np.linalg.norm(n) < PARALLEL_SIN * np.linalg.norm(north):
        raise ConfigError("output.frame: north must not be parallel to up (it is made "
                          "horizontal: orthogonal to up)")
    n = n / np.linalg.norm(n)
    return np.vstack([np.cross(n, u), n, u])


def map_to_enu(X, origin, up, north, scale: float) -> np.ndarray:
    """East, north, up [m] (..., 3) of map points ``X`` (..., 3) [map units]."""
    B = enu_basis(up, north)
    return float(scale) * (np.asarray(X, float) - np.asarray(origin, float)) @ B.T


def geodetic_to_ecef(lat_deg, lon_deg, alt_m) -> np.ndarray:
    """ECEF (..., 3) [m] of WGS84 latitude, longitude [deg] and ellipsoidal height [m]."""
    lat, lon = np.radians(lat_deg), np.radians(lon_deg)
    N = WGS84_A / np.sqrt(1.0 - _E2 * np.sin(lat) ** 2)
    h = np.asarray(alt_m, float)
    return np.stack([(N + h) * np.cos(lat) * np.cos(lon), (N + h) * np.cos(lat) * np.sin(lon),
                     (N * (1.0 - _E2) + h) * np.sin(lat)], axis=-1)


def _ecef_to_geodetic(P: np.ndarray) -> np.ndarray:
    x, y, z = P[..., 0], P[..., 1], P[..., 2]
    lon = np.arctan2(y, x)
    p = np.hypot(x, y)
    lat = np.arctan2(z, p * (1.0 - _E2))
    for _ in range(6):  # fixed point in latitude: converges quadratically near the surface
        N = WGS84_A / np.sqrt(1.0 - _E2 * np.sin(lat) ** 2)
        h = p / np.cos(lat) - N
        lat = np.arctan2(z, p * (1.0 - _E2 * N / (N + h)))
    N = WGS84_A / np.sqrt(1.0 - _E2 * np.sin(lat) ** 2)
    h = p / np.cos(lat) - N
    return np.stack([np.degrees(lat), np.degrees(lon), h], axis=-1)


def enu_to_geodetic(enu, home) -> np.ndarray:
    """``[lat_deg, lon_deg, alt_m]`` (..., 3) of local east-north-up points ``enu`` (..., 3)
    [m] of the tangent plane at ``home = [lat_deg, lon_deg, alt_m]`` (alt: ellipsoidal)."""
    lat0, lon0, h0 = (float(v) for v in home)
    la, lo = np.radians(lat0), np.radians(lon0)
    # columns: east, north, up at home in ECEF
    R = np.array([[-np.sin(lo), -np.sin(la) * np.cos(lo), np.cos(la) * np.cos(lo)],
                  [np.cos(lo), -np.sin(la) * np.sin(lo), np.cos(la) * np.sin(lo)],
                  [0.0, np.cos(la), np.sin(la)]])
    P = geodetic_to_ecef(lat0, lon0, h0) + np.asarray(enu, float) @ R.T
    return _ecef_to_geodetic(P)
