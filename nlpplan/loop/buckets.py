"""Capacity buckets: compiled problems for a growing map without a compile per map size.

A problem is built (and compiled) for a fixed number of points. A map that grows by a few
points per image would need a new shape at every image (2.6 s per compile at N = 1000,
K = 10); instead the session plans on a problem of capacity ``B >= N`` (the bucket) and
pads the ``B - N`` unused slots with masked points. One ``Planner`` per bucket caches its
problems per waypoint count, so each (bucket, K) is built once per session (and compiled
once per machine: the compile cache).

Bucket sizes: ``base * growth^k`` (rounded up), by default 256, 512, 1024, ... (growth 2).
Growth 2 against 1.5: a map of N points touches ``log_g(N / base) + 1`` buckets (11,384
points: 7 with g = 2, 11 with g = 1.5), each one a compile of 2.6-3.1 s that blocks a step,
while the padding costs solve time linear in the slots: on average over a map growing
geometrically the problem holds ``(g - 1) / ln g`` times the points (1.44x for g = 2,
1.23x for g = 1.5), i.e. tens of milliseconds per solve at these sizes. A compile costs
more than 20 solves' padding, so the fewer buckets win.

Masking: padded slots get weight 0 in ``ProblemData.point_weights``, an identity prior and
the interest point as position (and with the learned visibility model neutral parameters),
and ``n_effective`` stays the real normalizer; a point of
weight 0 changes neither the cost nor any derivative, so the padded problem is exactly the
unpadded one.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from nlpplan.errors import SessionError
from nlpplan.problem import ProblemData

IDENTITY6 = np.array([1.0, 0.0, 0.0, 1.0, 0.0, 1.0])  # SYM3 of I: (00, 01, 02, 11, 12, 22)
# A padded slot's learned visibility parameters (model.visibility_model.POINT_PARAMS).
PAD_VISIBILITY = np.array([1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0])
# Limits checked before anything is allocated. A bucket is one problem of that many points
# (its arrays and generated code grow with it); a growth near 1 would make nearly every map
# size its own bucket, i.e. a compile per image.
MAX_CAPACITY = 1 << 20  # largest bucket [points]
GROWTH_RANGE = (1.1, 16.0)


def bucket_size(n: int, base: int = 256, growth: float = 2.0) -> int:
    """The smallest bucket ``ceil(base * growth^k) >= n`` (k >= 0), computed without a loop
    over k; ``SessionError`` for a base outside [1, ``MAX_CAPACITY``], a growth outside
    ``GROWTH_RANGE`` or a map larger than ``MAX_CAPACITY`` points."""
    if isinstance(base, bool) or not isinstance(base, (int, np.integer, float)) or \
            not (np.isfinite(base) and int(base) == base and 1 <= base <= MAX_CAPACITY):
        raise SessionError(f"bucket base (SessionOptions.bucket_base) must be an integer in "
                           f"[1, {MAX_CAPACITY}] [points], got {base!r}",
                           key="SessionOptions.bucket_base")
    lo, hi = GROWTH_RANGE
    if isinstance(growth, bool) or not isinstance(growth, (int, float, np.number)) or \
            not (np.isfinite(growth) and lo <= growth <= hi):
        raise SessionError(f"bucket growth (SessionOptions.bucket_growth) must be a number in "
                           f"[{lo:g}, {hi:g}], got {growth!r}",
                           key="SessionOptions.bucket_growth")
    if n > MAX_CAPACITY:
        raise SessionError(f"the map has {n} points, more than the largest bucket a session "
                           f"plans on ({MAX_CAPACITY} points)")
    base = int(base)
    if n <= base:
        return base
    k = max(math.ceil(math.log(n / base) / math.log(growth)) - 1, 0)  # then a step or two
    for _ in range(4):  # rounding of the logarithms: a step or two past the estimate
        if math.ceil(base * growth ** k) >= n:
            break
        k += 1
    return min(int(math.ceil(base * growth ** k)), MAX_CAPACITY)


def pad_data(data: ProblemData, capacity: int) -> ProblemData:
    """``data`` (N points) padded to ``capacity`` points with masked ones: weight 0, an
    identity prior, the interest point as position, ``n_effective`` kept at the real
    normalizer, so that neither the cost nor any derivative changes."""
    n = data.points.shape[0]
    if capacity < n:
        raise SessionError(f"bucket capacity {capacity} is smaller than the map ({n} points)")
    pad = capacity - n
    points = np.vstack([data.points, np.repeat(data.interest[None, :], pad, axis=0)])
    prior = np.vstack([data.prior6, np.repeat(IDENTITY6[None, :], pad, axis=0)])
    extra = {}
    if data.visibility_params is not None:  # any unit direction: the slot has weight 0
        extra["visibility_params"] = np.vstack([data.visibility_params,
                                                np.repeat(PAD_VISIBILITY[None], pad, axis=0)])
    # replace keeps the fields of subclasses (the pose-aware data's pose prior sigmas)
    return dataclasses.replace(data, points=points, prior=prior,
                               point_weights=np.concatenate([data.weights(), np.zeros(pad)]),
                               n_effective=data.normalizer(), **extra)
