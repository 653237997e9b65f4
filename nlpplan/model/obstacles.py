"""Obstacles: spheres, axis-aligned boxes and half-spaces with a safety margin.

Each obstacle is a frozen dataclass (hashable: it is part of the problem's shape key) with

- ``signed_distance(x)``: CasADi expression of a 3-vector [scene units], negative inside;
- ``psi(x) = sqrt(weight) * max(0, margin - sd(x))^2 / margin^2``: the residual of the
  potential ``phi = psi^2`` (``cost.obstacle_residual``). Exactly zero outside the margin,
  ``weight`` on the obstacle's surface, growing as the fourth power of the depth inside;
  ``psi`` is C1 (its derivative ``2 sqrt(weight) max(0, h) h' / margin^2`` is continuous),
  ``phi`` is C3 where ``sd`` is smooth;
- ``violation(x) = margin - sd(x)``: ``<= 0`` if and only if ``x`` is at least ``margin``
  outside the obstacle (the hard constraint with ``hard: true``);
- ``distance(X)``: the exact signed distance of points (n, 3) in numpy, independent of the
  CasADi expressions, for clearance reports and tests.

Drawing them is the application's part (``nlpplan.app.plotting.draw_obstacle``); the
config's ``obstacles`` entries are validated by ``nlpplan.app.config`` and turned into
objects here (``build_obstacles``, which takes plain mappings).

Signed distances: a sphere's ``|x - c| - r`` (guarded norm) and a half-space's
``n . (x - point)`` are smooth. A box's exact signed distance has creases inside the box
(where two faces are equally near), so inside it uses a smooth minimum of the six face
distances, ``(sum d_k^-8)^(-1/8)``, which equals the nearest face distance near every face
and is smooth everywhere inside; outside it is the exact distance, which is C1 off the box.
The smooth inside value is never more negative than the exact one, and outside the
distance is exact to 1e-9 (the guard of the norm, on the safe side), so ``violation <= 0``
holds exactly when the true distance is at least ``margin``.

Sampling. The potential and the constraints are evaluated at the path's cameras and at
``segment_samples`` interior points of every segment (``cost.sample_points``). Two samples
``s`` apart that both keep the margin ``m`` from a sphere of radius ``r`` bound the segment
between them to a clearance of at least ``sqrt((r + m)^2 - s^2 / 4) - r``: no cut through
while ``s <= 2 sqrt(m (2 r + m))`` (for a box edge, ``r -> 0``: ``s <= 2 m``; a half-space's
free side is convex: never). That is what the soft potential's samples guarantee; hard
obstacles are exact over whole segments (``constraints.obstacle_constraints``), and
``segments.path_segment_clearance`` reports the exact clearance of a path.
"""

from __future__ import annotations

import math
import numbers
from abc import ABC, abstractmethod
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, fields

import casadi as ca
import numpy as np

from nlpplan.errors import ConfigError
from nlpplan.model.camera import GUARD_EPS, guarded_norm

# The obstacle kinds, in the order messages list them (the config validates against these).
OBSTACLE_KINDS = ("sphere", "box", "halfspace")
# The kinds a config may give: the geometric ones and the map (``model/map_obstacle.py``),
# which needs the scene's points (``map_obstacle.build_with_map``).
MAP_KIND = "map"
CONFIG_OBSTACLE_KINDS = (*OBSTACLE_KINDS, MAP_KIND)

# Exponent of the smooth minimum of a box's face distances inside it: larger follows the
# exact distance more closely (a cube's centre reads 6^(-1/8) = 0.80 of its depth) but
# curves more sharply where two faces are equally near.
BOX_SMOOTH_P = 8.0
# Floor of the normalized face distances inside a box: keeps d^-p and its derivatives to
# third order finite (d^-27 = 1e162); it changes the distance only within 1e-6 box
# half-widths inside the surface, where every point violates the margin anyway.
_BOX_FLOOR = 1e-6


@dataclass(frozen=True, kw_only=True)
class Obstacle(ABC):
    """Common part of every obstacle.

    Attributes
    ----------
    margin : safety distance [scene units], > 0; the potential is zero beyond it.
    weight : factor of the potential (the potential is ``weight`` on the surface), > 0
        (>= 0 for the map).
    hard : a constraint that every segment of the path keeps the margin
        (``constraints.obstacle_constraints``) instead of a potential.
    """

    margin: float = 0.1
    weight: float = 1.0
    hard: bool = False

    kind = ""
    # The map may weigh 0 (hard: the weight is unused; soft: only reported); the geometric
    # kinds need > 0.
    zero_weight = False

    def __post_init__(self):
        object.__setattr__(self, "margin", _positive(self.margin, "margin"))
        object.__setattr__(self, "weight", _positive(self.weight, "weight", self.zero_weight))
        if not isinstance(self.hard, (bool, np.bool_)):
            raise ConfigError(f"obstacle hard must be true or false, got {self.hard!r}")
        object.__setattr__(self, "hard", bool(self.hard))

    @abstractmethod
    def signed_distance(self, x):
        """Signed distance of the 3-vector ``x`` [scene units] (CasADi), < 0 inside."""

    @abstractmethod
    def distance(self, X) -> np.ndarray:
        """Exact signed distance (n,) of points ``X`` (n, 3) [scene units], numpy."""

    def psi(self, x):
        """Potential residual ``sqrt(weight) max(0, margin - sd)^2 / margin^2``."""
        h = ca.fmax(self.margin - self.signed_distance(x), 0)
        return math.sqrt(self.weight) * h * h / self.margin**2

    def violation(self, x):
        """``margin - sd(x)``: <= 0 iff ``x`` keeps the margin."""
        return self.margin - self.signed_distance(x)

    def potential(self, X) -> np.ndarray:
        """``phi = psi^2`` (n,) at points ``X`` (n, 3), numpy, from the exact distance (equal
        to the CasADi potential wherever the point is outside the obstacle)."""
        h = np.maximum(self.margin - self.distance(X), 0.0)
        return self.weight * (h / self.margin) ** 4

    @abstractmethod
    def bounding_points(self) -> np.ndarray:
        """Points (n, 3) that a figure's limits should include."""


def _positive(value, what: str, zero: bool = False) -> float:
    """``value`` as a float, which must be a finite number > 0 (>= 0 with ``zero``; not a
    bool)."""
    if (not isinstance(value, numbers.Real) or isinstance(value, bool)
            or not ((value >= 0 if zero else value > 0) and math.isfinite(value))):
        raise ConfigError(f"obstacle {what} must be a number {'>=' if zero else '>'} 0, got "
                          f"{value!r}")
    return float(value)


def _vec3(value, what: str) -> tuple[float, float, float]:
    v = tuple(float(a) for a in np.asarray(value, dtype=float).reshape(3))
    if not all(math.isfinite(a) for a in v):
        raise ConfigError(f"obstacle {what} must be 3 finite numbers, got {v}")
    return v


@dataclass(frozen=True, kw_only=True)
class Sphere(Obstacle):
    """Ball of ``radius`` [scene units] around ``center``."""

    center: tuple[float, float, float]
    radius: float

    kind = "sphere"

    def __post_init__(self):
        super().__post_init__()
        object.__setattr__(self, "center", _vec3(self.center, "center"))
        object.__setattr__(self, "radius", _positive(self.radius, "radius"))

    def signed_distance(self, x):
        return guarded_norm(x - ca.DM(self.center)) - self.radius

    def distance(self, X) -> np.ndarray:
        X = np.asarray(X, dtype=float).reshape(-1, 3)
        return np.linalg.norm(X - np.array(self.center), axis=1) - self.radius

    def bounding_points(self) -> np.ndarray:
        c = np.array(self.center)
        return np.array([c - self.radius, c + self.radius])



@dataclass(frozen=True, kw_only=True)
class Box(Obstacle):
    """Axis-aligned box between the corners ``lower`` and ``upper`` [scene units]."""

    lower: tuple[float, float, float]
    upper: tuple[float, float, float]

    kind = "box"

    def __post_init__(self):
        super().__post_init__()
        object.__setattr__(self, "lower", _vec3(self.lower, "lower"))
        object.__setattr__(self, "upper", _vec3(self.upper, "upper"))
        if not all(lo < hi for lo, hi in zip(self.lower, self.upper, strict=True)):
            raise ConfigError(f"box upper {self.upper} must exceed lower {self.lower} on every "
                              "axis")

    def signed_distance(self, x):
        lo, hi = ca.DM(self.lower), ca.DM(self.upper)
        scale = 0.5 * max(h - lo_ for lo_, h in zip(self.lower, self.upper, strict=True))
        # outside: exact distance to the box (the guard only matters on its surface)
        q = ca.fmax(lo - x, x - hi)
        outside = ca.sqrt(ca.sumsqr(ca.fmax(q, 0)) + GUARD_EPS**2) - GUARD_EPS
        # inside: smooth minimum of the six face distances, -> 0 on the surface. Outside
        # the distances are replaced by 1 before the powers and the term is switched off:
        # if_else evaluates both branches, and huge powers there would turn the zero
        # derivative of the switched-off branch into 0 * inf = NaN.
        is_inside = ca.mmax(q) < 0
        d = ca.if_else(is_inside, ca.fmax(ca.vertcat(x - lo, hi - x) / scale, _BOX_FLOOR), 1.0)
        inside = scale * ca.sum1(d ** (-BOX_SMOOTH_P)) ** (-1.0 / BOX_SMOOTH_P)
        return outside - is_inside * inside

    def distance(self, X) -> np.ndarray:
        X = np.asarray(X, dtype=float).reshape(-1, 3)
        q = np.maximum(np.array(self.lower) - X, X - np.array(self.upper))
        return np.linalg.norm(np.maximum(q, 0), axis=1) + np.minimum(q.max(axis=1), 0)

    def bounding_points(self) -> np.ndarray:
        return np.array([self.lower, self.upper])



@dataclass(frozen=True, kw_only=True)
class HalfSpace(Obstacle):
    """The half-space behind the plane through ``point`` with unit ``normal``; ``normal``
    points into the free side (a floor at z = 0: ``point [0, 0, 0], normal [0, 0, 1]``)."""

    point: tuple[float, float, float]
    normal: tuple[float, float, float]

    kind = "halfspace"

    def __post_init__(self):
        super().__post_init__()
        object.__setattr__(self, "point", _vec3(self.point, "point"))
        n = np.array(_vec3(self.normal, "normal"))
        if not np.linalg.norm(n) > 0:
            raise ConfigError("halfspace normal must not be zero")
        object.__setattr__(self, "normal", tuple(float(a) for a in n / np.linalg.norm(n)))

    def signed_distance(self, x):
        return ca.dot(ca.DM(self.normal), x - ca.DM(self.point))

    def distance(self, X) -> np.ndarray:
        X = np.asarray(X, dtype=float).reshape(-1, 3)
        return (X - np.array(self.point)) @ np.array(self.normal)

    def bounding_points(self) -> np.ndarray:
        return np.array([self.point])



_CLASSES = {"sphere": Sphere, "box": Box, "halfspace": HalfSpace}
assert tuple(_CLASSES) == OBSTACLE_KINDS


def build_obstacles(entries: Iterable[Mapping]) -> tuple[Obstacle, ...]:
    """Obstacle objects of plain mappings ``{kind, <the kind's fields>, margin?, weight?,
    hard?}`` (the config's ``obstacles`` entries, or YAML-like dicts).

    ``kind: map`` entries need the scene's points: ``map_obstacle.build_with_map`` builds
    them; here they are a ``ConfigError``.

    Raises ``ConfigError`` naming ``obstacles[i]`` for an entry that is not a valid obstacle
    (the config's own validation, with its more detailed messages, runs before this).
    """
    out = []
    for i, entry in enumerate(entries):
        if isinstance(entry, Mapping) and entry.get("kind") == MAP_KIND:
            raise ConfigError(
                f"obstacles[{i}]: kind 'map' keeps the path away from the scene's points and "
                "needs them: nlpplan run and sweeps build it from the scene "
                "(model.map_obstacle.build_with_map, from the points and the ellipsoid); "
                "this caller has no scene points")
        out.append(_build_one(f"obstacles[{i}]", entry))
    return tuple(out)


def _build_one(name: str, entry) -> Obstacle:
    if not isinstance(entry, Mapping):
        raise ConfigError(f"{name}: expected a mapping, got {entry!r}")
    e = dict(entry)
    kinds = ", ".join(f"'{k}'" for k in OBSTACLE_KINDS)
    if "kind" not in e:
        raise ConfigError(f"{name}.kind: required, one of {kinds}")
    kind = e.pop("kind")
    if kind not in _CLASSES:
        raise ConfigError(f"{name}.kind: expected one of {kinds}, got {kind!r}")
    cls = _CLASSES[kind]
    valid = {f.name for f in fields(cls)}
    for key in e:
        if key not in valid:
            raise ConfigError(f"unknown key '{name}.{key}'; valid keys in '{name}': "
                              + ", ".join(sorted(valid | {"kind"})))
    for f in fields(cls):
        if f.name not in e and f.default is f.default_factory:  # both MISSING: required
            raise ConfigError(f"{name}.{f.name}: required for a {kind}")
    try:
        return cls(**e)
    except (TypeError, ValueError) as err:
        raise ConfigError(f"{name}: {err}") from None


def max_sample_spacing(obstacle: Obstacle) -> float:
    """Largest spacing of sample points [scene units] that keeps a segment between two
    samples out of the obstacle when both samples keep the margin (see the module notes);
    ``inf`` for a half-space."""
    m = obstacle.margin
    if isinstance(obstacle, HalfSpace):
        return math.inf
    r = obstacle.radius if isinstance(obstacle, Sphere) else 0.0
    return 2.0 * math.sqrt(m * (2.0 * r + m))
