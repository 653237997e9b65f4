"""Exact clearance of straight path segments from obstacles.

The clearance of a segment ``[a, b]`` from an obstacle is the minimum over ``t`` in
``[0, 1]`` of the obstacle's signed distance at ``x(t) = a + t (b - a)`` [scene units]:
negative when the segment enters the obstacle, with the conventions of
``model/obstacles.py`` (sphere ``|x - c| - r``, half-space ``n . (x - point)`` with the unit
normal pointing into the free side, box: exact Euclidean distance outside and minus the
distance to the nearest face inside). A segment keeps an obstacle's ``margin`` when its
clearance is ``>= margin``, so ``margin - clearance <= 0`` is the hard constraint.

- Sphere: closed form. The nearest point of the line to the centre is at
  ``t* = (c - a) . d / |d|^2`` (``d = b - a``); clamped to ``[0, 1]`` it is the nearest
  point of the segment, and the clearance is ``|a + t* d - c| - r``.
- Half-space: the signed distance is linear in ``t``: the smaller endpoint value.
- Box: the signed distance of a convex set is convex, so ``f(t)`` is convex, and it is
  piecewise simple: outside the box ``f^2`` is a quadratic in ``t`` between the
  ``t`` where a coordinate crosses a face plane, inside ``f`` is the largest of six
  linear functions (minus the face distances). The minimum is at an end point, a
  crossing, the vertex of a quadratic piece or where two of the linear functions meet;
  evaluating the exact distance at these <= 30 candidates gives the exact minimum,
  vectorized over segments.

Symbolic (CasADi) versions, usable as NLP constraints:

- ``sphere_segment_clearance``: the clamp uses ``fmin/fmax`` and the division a guarded
  ``|d|^2 + GUARD_EPS^2`` (a zero-length segment gives ``t* = 0``, its end point). The
  result is C1 in ``a, b`` although ``t*`` has kinks: it is ``min_t`` of a smooth function
  with a unique minimizer (Danskin), so ``d f / d t* = 0`` wherever ``t*`` is interior and
  the kink of ``t*`` at 0 or 1 meets a zero derivative. Only its second derivative jumps
  there, which IPOPT tolerates (as it does for ``fmax`` in ``Obstacle.psi``).
- ``halfspace_segment_clearance``: ``fmin`` of the end point values. As constraints the
  two end point values are the smooth equivalent, and they are the vertex constraints
  the path already has: a half-space needs nothing per segment
  (``halfspace_segment_constraints``).
- Boxes: sampled constraints made exact by a Lipschitz margin, see ``box_sample_margin``.
"""

from __future__ import annotations

import math

import casadi as ca
import numpy as np

from nlpplan.errors import ConfigError
from nlpplan.model.camera import GUARD_EPS, guarded_norm


def _segments(a, b) -> tuple[np.ndarray, np.ndarray]:
    A = np.asarray(a, dtype=float).reshape(-1, 3)
    B = np.asarray(b, dtype=float).reshape(-1, 3)
    A, B = np.broadcast_arrays(A, B)
    return A, B


# --------------------------------------------------------------------------------------------
# numpy, exact


def sphere_segment_clearance(a, b, center, radius: float) -> np.ndarray:
    """Exact minimum signed distance of segments ``[a, b]`` from a sphere.

    Parameters
    ----------
    a, b : array_like, (n, 3) or (3,)
        Segment end points [scene units].
    center : array_like, (3,)
        Sphere centre [scene units].
    radius : float
        Sphere radius [scene units].

    Returns
    -------
    (n,) ndarray
        ``min_t |a + t (b - a) - c| - r`` [scene units]; negative: the segment enters it.
    """
    A, B = _segments(a, b)
    c = np.asarray(center, dtype=float).reshape(3)
    d = B - A
    dd = np.einsum("ij,ij->i", d, d)
    num = np.einsum("ij,ij->i", c - A, d)
    # a zero-length segment is its end point: t = 0
    t = np.clip(np.divide(num, dd, out=np.zeros_like(num), where=dd > 0), 0.0, 1.0)
    return np.linalg.norm(A + t[:, None] * d - c, axis=1) - float(radius)


def halfspace_segment_clearance(a, b, point, normal) -> np.ndarray:
    """Exact minimum signed distance of segments ``[a, b]`` from a half-space.

    Parameters
    ----------
    a, b : array_like, (n, 3) or (3,)
        Segment end points [scene units].
    point : array_like, (3,)
        A point of the boundary plane [scene units].
    normal : array_like, (3,)
        Normal pointing into the free side (normalized here).

    Returns
    -------
    (n,) ndarray
        ``min(n . (a - p), n . (b - p))`` [scene units]: the distance is linear along a
        segment, so its minimum is at an end point.
    """
    A, B = _segments(a, b)
    n = np.asarray(normal, dtype=float).reshape(3)
    n = n / np.linalg.norm(n)
    p = np.asarray(point, dtype=float).reshape(3)
    return np.minimum((A - p) @ n, (B - p) @ n)


def box_signed_distance(X, lower, upper) -> np.ndarray:
    """Exact signed distance (n,) of points ``X`` (n, 3) from the box [lower, upper]
    (as ``Box.distance``: Euclidean outside, minus the nearest face distance inside)."""
    X = np.asarray(X, dtype=float)
    q = np.maximum(np.asarray(lower, dtype=float) - X, X - np.asarray(upper, dtype=float))
    return np.linalg.norm(np.maximum(q, 0.0), axis=-1) + np.minimum(q.max(axis=-1), 0.0)


def box_segment_clearance(a, b, lower, upper, return_t: bool = False):
    """Exact minimum signed distance of segments ``[a, b]`` from an axis-aligned box.

    Parameters
    ----------
    a, b : array_like, (n, 3) or (3,)
        Segment end points [scene units].
    lower, upper : array_like, (3,)
        Box corners [scene units], ``lower < upper``.
    return_t : bool
        Also return the minimizing ``t`` in [0, 1].

    Returns
    -------
    (n,) ndarray
        ``min_t sd(a + t (b - a))`` [scene units] (and the ``t`` of it, (n,)).

    Notes
    -----
    ``sd`` is convex along the segment; its minimum is at one of the candidates: the end
    points, the 6 face-plane crossings, the vertex of the quadratic ``sd^2`` of each of
    the 7 pieces between them (outside), and the 15 meeting points of the 6 linear face
    functions ``lo_i - x_i``, ``x_i - hi_i`` (inside). Exact up to rounding.
    """
    A, B = _segments(a, b)
    lo = np.asarray(lower, dtype=float).reshape(3)
    hi = np.asarray(upper, dtype=float).reshape(3)
    d = B - A
    n = len(A)
    with np.errstate(divide="ignore", invalid="ignore"):
        # crossings of the face planes (t where x_i(t) = lo_i or hi_i); none if d_i = 0
        cross = np.concatenate([(lo - A) / d, (hi - A) / d], axis=1)
        cross = np.where(np.isfinite(cross), np.clip(cross, 0.0, 1.0), 0.0)
        knots = np.sort(np.concatenate([np.zeros((n, 1)), np.ones((n, 1)), cross], axis=1),
                        axis=1)  # (n, 8)
        t0, t1 = knots[:, :-1], knots[:, 1:]  # the 7 pieces
        mid = A[:, None, :] + (0.5 * (t0 + t1))[..., None] * d[:, None, :]
        # on each piece the clamped coordinates are fixed: sd^2 = sum (a_i + t d_i - c_i)^2
        c = np.clip(mid, lo, hi)
        active = (mid < lo) | (mid > hi)
        dd = np.where(active, d[:, None, :] ** 2, 0.0).sum(axis=2)
        db = np.where(active, d[:, None, :] * (A[:, None, :] - c), 0.0).sum(axis=2)
        vertex = np.where(dd > 0, -db / dd, t0)
        vertex = np.clip(np.where(np.isfinite(vertex), vertex, t0), t0, t1)
        # inside: the face functions g_j(t) = alpha_j + beta_j t, all pairs meeting
        alpha = np.concatenate([lo - A, A - hi], axis=1)  # (n, 6)
        beta = np.concatenate([-d, d], axis=1)
        j, k = np.triu_indices(6, 1)
        meet = (alpha[:, k] - alpha[:, j]) / (beta[:, j] - beta[:, k])
        meet = np.where(np.isfinite(meet), np.clip(meet, 0.0, 1.0), 0.0)
    t = np.concatenate([knots, vertex, meet], axis=1)  # (n, 30)
    X = A[:, None, :] + t[..., None] * d[:, None, :]
    sd = box_signed_distance(X, lo, hi)
    i = np.argmin(sd, axis=1)
    best = sd[np.arange(n), i]
    return (best, t[np.arange(n), i]) if return_t else best


def obstacle_segment_clearance(a, b, obstacle) -> np.ndarray:
    """Exact clearance (n,) of segments ``[a, b]`` from an obstacle of
    ``model/obstacles.py`` (chosen by its ``kind``: sphere, box, halfspace) or the map
    (``model/map_obstacle.py``: the nearest point's exact distance)."""
    kind = getattr(obstacle, "kind", "")
    if kind == "sphere":
        return sphere_segment_clearance(a, b, obstacle.center, obstacle.radius)
    if kind == "box":
        return box_segment_clearance(a, b, obstacle.lower, obstacle.upper)
    if kind == "halfspace":
        return halfspace_segment_clearance(a, b, obstacle.point, obstacle.normal)
    if kind == "map":
        from nlpplan.model.map_obstacle import map_segment_clearance

        return map_segment_clearance(a, b, obstacle.points)[0]
    raise TypeError(f"no segment clearance for an obstacle of kind {kind!r}")


def path_segment_clearance(path, obstacles) -> list[dict]:
    """Exact smallest signed distance of every obstacle to a polyline (``segment_clearance``
    of a path in result.json, ``Planner.evaluate``).

    Parameters
    ----------
    path : (M, 3) array_like
        Camera positions [scene units], M >= 1 (a single point is a zero-length segment).
    obstacles : iterable of obstacle objects.

    Returns
    -------
    One dict per obstacle: ``kind``, ``clearance`` [scene units] (negative: the path enters
    the obstacle), ``margin``, ``keeps_margin`` (``clearance >= margin`` up to 1e-6
    relative), ``segment`` (index of the nearest segment).
    """
    P = np.asarray(path, dtype=float).reshape(-1, 3)
    A, B = (P[:-1], P[1:]) if len(P) > 1 else (P, P)
    out = []
    for ob in obstacles:
        d = obstacle_segment_clearance(A, B, ob)
        k = int(np.argmin(d))
        c = float(d[k])
        out.append({"kind": ob.kind, "clearance": c, "margin": ob.margin,
                    "keeps_margin": bool(c >= ob.margin * (1 - 1e-6)), "segment": k})
    return out


# --------------------------------------------------------------------------------------------
# CasADi, for constraints


def _dm(v):
    if isinstance(v, (ca.SX, ca.MX, ca.DM)):
        return v
    return ca.DM(np.asarray(v, dtype=float).reshape(3))


def sphere_segment_clearance_expr(a, b, center, radius):
    """CasADi ``min_t |a + t (b - a) - c| - r`` of one segment (3-vectors ``a``, ``b``).

    ``t`` is clamped with ``fmin/fmax``; ``|d|^2 + GUARD_EPS^2`` guards a zero-length
    segment (then ``t = 0``); the norm is ``guarded_norm`` as in ``Sphere``. C1 in ``a``
    and ``b`` (see the module notes); equal to the numpy value to ~1e-9 relative.
    Constraint: ``margin - sphere_segment_clearance_expr(...) <= 0``.
    """
    c = _dm(center)
    d = b - a
    t = ca.fmin(ca.fmax(ca.dot(c - a, d) / (ca.sumsqr(d) + GUARD_EPS**2), 0), 1)
    return guarded_norm(a + t * d - c) - radius


def halfspace_segment_clearance_expr(a, b, point, normal):
    """CasADi ``min(n . (a - p), n . (b - p))`` of one segment (``normal`` normalized here).

    Only C0 where both end points are equally far: as constraints prefer
    ``halfspace_segment_constraints`` (the two end point values, smooth and equivalent).
    """
    n = np.asarray(normal, dtype=float).reshape(3)
    n = ca.DM(n / np.linalg.norm(n))
    p = _dm(point)
    return ca.fmin(ca.dot(n, a - p), ca.dot(n, b - p))


def halfspace_segment_constraints(a, b, point, normal, margin: float):
    """Smooth constraints ``<= 0`` equivalent to ``margin - clearance <= 0`` for a
    half-space: ``margin - n . (a - p)`` and ``margin - n . (b - p)`` (2-vector)."""
    n = np.asarray(normal, dtype=float).reshape(3)
    n = ca.DM(n / np.linalg.norm(n))
    p = _dm(point)
    return ca.vertcat(margin - ca.dot(n, a - p), margin - ca.dot(n, b - p))


# --------------------------------------------------------------------------------------------
# boxes: sampled constraints with a Lipschitz margin


def box_sample_margin(margin: float, segment_length, samples_per_segment: int):
    """Margin every sample of a segment must keep so that the whole segment keeps ``margin``.

    Parameters
    ----------
    margin : float
        Clearance the segment must keep [scene units].
    segment_length : float or CasADi expression
        ``|b - a|`` [scene units] (``guarded_norm(b - a)`` in an NLP).
    samples_per_segment : int
        Interior samples ``n`` of the segment (``cost.sample_points``): the segment is cut
        into ``n + 1`` pieces of length ``h = L / (n + 1)``; end points included.

    Returns
    -------
    ``margin + h / 2`` (same type as ``segment_length``).

    Notes
    -----
    The exact signed distance ``sd`` of a box (of any set) is 1-Lipschitz:
    ``|sd(x) - sd(y)| <= |x - y|``. Every point ``x`` of the segment lies within ``h / 2``
    of a sample ``s``, so ``sd(x) >= sd(s) - h / 2``; if every sample has
    ``sd(s) >= margin + h / 2`` then ``sd(x) >= margin`` on the whole segment. The sampled
    constraint ``margin + h/2 - sd(s) <= 0`` is therefore sufficient, and conservative by
    at most ``h / 2``. With ``Box.signed_distance`` (CasADi) it stays sufficient: outside
    it is the exact distance less a 1e-9 guard (the safe side), and inside it is negative,
    where the constraint fails anyway. Contrast ``obstacles.max_sample_spacing``: samples
    that keep only ``margin`` bound a box edge's cut to depth 0 (``s <= 2 m``), not to
    ``margin``.
    """
    return margin + 0.5 * segment_length / (samples_per_segment + 1)


def box_max_sample_spacing(sample_margin: float, margin: float) -> float:
    """Largest sample spacing [scene units] that keeps a segment ``margin`` clear when its
    samples keep ``sample_margin`` (> ``margin``): ``h = 2 (sample_margin - margin)``
    (``box_sample_margin`` solved for ``h``); 0 if ``sample_margin <= margin``."""
    return max(0.0, 2.0 * (sample_margin - margin))


def box_samples_needed(segment_length: float, sample_margin: float, margin: float) -> int:
    """Fewest interior samples ``n`` per segment of ``segment_length`` [scene units] for
    which samples keeping ``sample_margin`` prove the segment keeps ``margin``:
    ``(n + 1) >= L / h_max``. Raises ConfigError if ``sample_margin <= margin``."""
    h = box_max_sample_spacing(sample_margin, margin)
    if not h > 0:
        raise ConfigError(f"sample_margin {sample_margin} must exceed margin {margin}")
    # the tolerance keeps a ratio that is an integer up to rounding from adding a sample
    return max(0, math.ceil(segment_length / h * (1 - 1e-12)) - 1)
