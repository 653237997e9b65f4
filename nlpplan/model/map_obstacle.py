"""The reconstructed structure as an obstacle (``obstacles: [{kind: map, margin, hard,
weight}]``): keep the whole path at least ``margin`` from every map point.

The map is a union of points (radius-0 spheres). Only the points that can come within the
margin of a path matter, and every path the planner considers lies in the Theorem-1
ellipsoid ``{x : |x - s| + |x - g| <= L}`` (its waypoints are constrained to it and it is
convex, so the segments are too). Moving ``x`` by ``delta`` changes ``|x - s| + |x - g|``
by at most ``2 delta``, so a point with ``(|X - s| + |X - g| - L) / 2 > margin`` is farther
than the margin from every such path: ``cull_to_ellipsoid`` drops exactly those (a proven
bound, never a point that could matter).

- exact clearance (numpy, reports): ``map_segment_clearance``, the minimum over points of
  the exact point-to-segment distance (the closed form of ``segments.
  sphere_segment_clearance`` with radius 0);
- hard constraint (CasADi): per segment, a smooth minimum ``-tau log sum_i exp(-d_i /
  tau)`` of the exact point-segment distances ``d_i``; it lies in ``[min d - tau log n,
  min d]``, so requiring it ``>= margin`` is sufficient for the exact clearance and
  conservative by at most ``tau log n = MAP_SOFTMIN_SLACK * margin``;
- soft potential residual: ``psi = sqrt(weight) sum_i max(0, margin - |x - X_i|)^2 /
  margin^2`` (zero outside the margin, C1; with one point within the margin it is the
  sphere potential of radius 0).
"""

from __future__ import annotations

import hashlib
import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from nlpplan.errors import ConfigError
from nlpplan.model.camera import GUARD_EPS, guarded_norm
from nlpplan.model.obstacles import MAP_KIND, Obstacle, build_obstacles

# Largest amount [fraction of the margin] by which the hard constraint's smooth minimum
# may undercut the exact clearance (``tau = MAP_SOFTMIN_SLACK * margin / log n``).
MAP_SOFTMIN_SLACK = 0.1
# Point-segment pairs per chunk of the exact numpy clearance.
CHUNK = 2_000_000


def cull_to_ellipsoid(points, start, goal, bound: float, margin: float) -> np.ndarray:
    """Mask (N,) of the points that may come within ``margin`` of a path inside the
    ellipsoid ``|x - start| + |x - goal| <= bound`` (module docstring); all points for an
    infinite bound."""
    X = np.asarray(points, dtype=float).reshape(-1, 3)
    if not math.isfinite(bound):
        return np.ones(X.shape[0], dtype=bool)
    sums = (np.linalg.norm(X - np.asarray(start, float), axis=1)
            + np.linalg.norm(X - np.asarray(goal, float), axis=1))
    return (sums - bound) / 2 <= margin


def point_segment_distances(a, b, points) -> np.ndarray:
    """(S, N) exact distances of the points (N, 3) from the segments ``[a, b]`` (S, 3)."""
    A = np.asarray(a, float).reshape(-1, 3)
    B = np.asarray(b, float).reshape(-1, 3)
    X = np.asarray(points, float).reshape(-1, 3)
    d = B - A
    dd = np.einsum("ij,ij->i", d, d)
    rel = X[None, :, :] - A[:, None, :]
    num = np.einsum("snk,sk->sn", rel, d)
    t = np.clip(np.divide(num, dd[:, None], out=np.zeros_like(num), where=dd[:, None] > 0),
                0.0, 1.0)
    return np.linalg.norm(rel - t[:, :, None] * d[:, None, :], axis=2)


def map_segment_clearance(a, b, points) -> tuple[np.ndarray, np.ndarray]:
    """Exact clearance (S,) of each segment ``[a, b]`` from the map points (N, 3) and the
    index (S,) of the nearest point [scene units]; ``inf`` and -1 without points."""
    A = np.asarray(a, float).reshape(-1, 3)
    X = np.asarray(points, float).reshape(-1, 3)
    best = np.full(A.shape[0], np.inf)
    arg = np.full(A.shape[0], -1)
    step = max(1, CHUNK // max(A.shape[0], 1))
    B = np.broadcast_to(np.asarray(b, float).reshape(-1, 3), A.shape)
    for k in range(0, X.shape[0], step):
        D = point_segment_distances(A, B, X[k:k + step])
        i = np.argmin(D, axis=1)
        v = D[np.arange(D.shape[0]), i]
        better = v < best
        best[better], arg[better] = v[better], i[better] + k
    return best, arg


def segment_distance_expr(a, b, X):
    """CasADi exact distance of the point ``X`` (3) from the segment ``[a, b]`` (guarded as
    ``segments.sphere_segment_clearance_expr``, of which it is the radius-0 case)."""
    d = b - a
    c = ca.DM(np.asarray(X, float).reshape(3))
    t = ca.fmin(ca.fmax(ca.dot(c - a, d) / (ca.sumsqr(d) + GUARD_EPS**2), 0), 1)
    return guarded_norm(a + t * d - c)


def segment_distances_expr(a, b, X):
    """CasADi exact distances (n,) of the points ``X`` (n, 3) from the segment ``[a, b]``:
    ``segment_distance_expr`` of every point, in matrix operations (a third fewer nodes
    than one point at a time, and built in one call)."""
    C = ca.DM(np.asarray(X, float).reshape(-1, 3).T)  # 3 x n
    n = C.shape[1]
    d = b - a
    rel = C - ca.repmat(a, 1, n)
    t = ca.fmin(ca.fmax(ca.mtimes(d.T, rel) / (ca.sumsqr(d) + GUARD_EPS**2), 0), 1)
    v = rel - ca.mtimes(d, t)
    return ca.sqrt(ca.sum1(v * v) + GUARD_EPS**2).T


@dataclass(frozen=True, kw_only=True, eq=False)
class MapObstacle(Obstacle):
    """The map points (culled, ``cull_to_ellipsoid``) as an obstacle; hashable by content.

    Attributes
    ----------
    points : (n, 3) array [scene units], n >= 1.
    margin, weight, hard : as every obstacle's (``weight`` may be 0).
    """

    points: np.ndarray = field(repr=False)

    kind = "map"
    zero_weight = True

    def __post_init__(self):
        super().__post_init__()
        X = np.array(self.points, dtype=float).reshape(-1, 3)
        if X.shape[0] == 0 or not np.all(np.isfinite(X)):
            raise ConfigError("obstacle map: expected >= 1 finite point, got "
                              f"{X.shape[0]} points")
        X.setflags(write=False)
        object.__setattr__(self, "points", X)
        object.__setattr__(self, "_key", hashlib.sha1(X.tobytes()).hexdigest())

    def __hash__(self):
        return hash((self.kind, self.margin, self.weight, self.hard, self._key))

    def __eq__(self, other):
        return (isinstance(other, MapObstacle) and self._key == other._key
                and (self.margin, self.weight, self.hard)
                == (other.margin, other.weight, other.hard))

    @property
    def tau(self) -> float:
        """Temperature [scene units] of the hard constraint's smooth minimum."""
        return MAP_SOFTMIN_SLACK * self.margin / math.log(max(self.points.shape[0], 2))

    def signed_distance(self, x):
        """Smooth minimum of the distances of ``x`` to the points (within ``tau log n``
        below the exact one)."""
        return self._softmin(segment_distances_expr(x, x, self.points))

    def _softmin(self, d):
        lo = ca.mmin(d)  # shifted: exp never underflows to log(0)
        return lo - self.tau * ca.log(ca.sum1(ca.exp(-(d - lo) / self.tau)))

    def segment_softmin(self, a, b):
        """Smooth minimum of the exact distances of the points from the segment ``[a, b]``
        (the hard constraint is ``margin - segment_softmin <= 0``)."""
        return self._softmin(segment_distances_expr(a, b, self.points))

    def distance(self, X) -> np.ndarray:
        X = np.asarray(X, dtype=float).reshape(-1, 3)
        return map_segment_clearance(X, X, self.points)[0]

    def psi(self, x):
        """``sqrt(weight) sum_i max(0, margin - |x - X_i|)^2 / margin^2``."""
        rel = ca.DM(self.points.T) - ca.repmat(x, 1, self.points.shape[0])
        h = ca.fmax(self.margin - ca.sqrt(ca.sum1(rel * rel) + GUARD_EPS**2), 0)
        return math.sqrt(self.weight) * ca.sumsqr(h) / self.margin**2

    def potential(self, X) -> np.ndarray:
        """``psi^2`` (n,) at points ``X`` (n, 3), numpy."""
        X = np.asarray(X, dtype=float).reshape(-1, 3)
        D = np.linalg.norm(X[:, None, :] - self.points[None, :, :], axis=2)
        s = np.sum(np.maximum(self.margin - D, 0.0) ** 2, axis=1)
        return self.weight * (s / self.margin**2) ** 2

    def bounding_points(self) -> np.ndarray:
        return np.array([self.points.min(axis=0), self.points.max(axis=0)])


def map_obstacle(entry, points, start=None, goal=None, bound: float = math.inf):
    """The ``MapObstacle`` of a config entry ``{kind: map, margin, weight, hard}`` and the
    scene's points, culled to the ellipsoid of ``start``, ``goal``, ``bound``; ``None``
    when no point can come within the margin (nothing to avoid)."""
    e = {k: v for k, v in dict(entry).items() if k != "kind"}
    margin = float(e.get("margin", 0.1))
    X = np.asarray(points, dtype=float).reshape(-1, 3)
    if start is not None and goal is not None:
        X = X[cull_to_ellipsoid(X, start, goal, bound, margin)]
    if X.shape[0] == 0:
        return None
    return MapObstacle(points=X, **e)


def build_with_map(entries: Iterable[Mapping], points, ellipsoid=None) -> tuple:
    """``obstacles.build_obstacles`` with ``kind: map`` entries made ``MapObstacle`` of the
    scene's ``points`` (N, 3), culled to ``ellipsoid`` ``(start, goal, bound)`` when given;
    an entry with no point near the ellipsoid is left out (nothing to avoid)."""
    start, goal, bound = ellipsoid if ellipsoid is not None else (None, None, math.inf)
    out = []
    for entry in entries:
        if isinstance(entry, Mapping) and entry.get("kind") == MAP_KIND:
            ob = map_obstacle(entry, points, start, goal, bound)
            out += [] if ob is None else [ob]
        else:
            out += list(build_obstacles([entry]))
    return tuple(out)
