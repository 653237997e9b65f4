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

Masking (the per-point weight contract of ``ProblemData``: ``point_weights`` (N,) and
``n_effective``; the criterion ``(1/n_effective) sum_i rho_i c_i``; a point of weight 0
changes neither the cost nor any derivative). When ``ProblemData`` has ``point_weights``
(detected with ``dataclasses.fields``), padded slots get weight 0, identity prior and the
interest point as position, and ``n_effective = N``: the padded problem is exactly the
unpadded one. Without it, the padding is exact only in the limit: the padded slots get a
prior ``PAD_INFORMATION_SCALE`` times larger than the largest real one (their traces and
their derivatives vanish to that relative order), and since the problem averages over B,
alpha and beta are scaled by N / B (as ``cost.subset`` does): the padded cost is
``(N / B) C`` plus the vanishing padding, with the same minimizer.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from nlpplan.errors import SessionError
from nlpplan.model.information import trace_inv_sym3_array
from nlpplan.problem import ProblemData

# Information of a padded slot relative to the largest real prior eigenvalue scale (limit
# padding, without point weights).
PAD_INFORMATION_SCALE = 1e10
IDENTITY6 = np.array([1.0, 0.0, 0.0, 1.0, 0.0, 1.0])  # SYM3 of I: (00, 01, 02, 11, 12, 22)


def weights_supported() -> bool:
    """Whether ``ProblemData`` takes ``point_weights`` and ``n_effective`` (exact masking)."""
    names = {f.name for f in dataclasses.fields(ProblemData)}
    return {"point_weights", "n_effective"} <= names


def bucket_size(n: int, base: int = 256, growth: float = 2.0) -> int:
    """The smallest bucket ``ceil(base * growth^k) >= n`` (k >= 0)."""
    if int(base) != base or base < 1:
        raise SessionError(f"bucket base must be an integer >= 1, got {base!r}")
    if not (np.isfinite(growth) and growth > 1):
        raise SessionError(f"bucket growth must be a number > 1, got {growth!r}")
    b, k = int(base), 0
    while b < n:
        k += 1
        b = int(math.ceil(base * growth ** k))
    return b


def pad_data(data: ProblemData, capacity: int) -> ProblemData:
    """``data`` (N points) padded with masked points to ``capacity`` points (see the module
    notes: exact with point weights, else exact in the limit)."""
    n = data.points.shape[0]
    if capacity < n:
        raise SessionError(f"bucket capacity {capacity} is smaller than the map ({n} points)")
    if capacity == n and not weights_supported():
        return data
    pad = capacity - n
    points = np.vstack([data.points, np.repeat(data.interest[None, :], pad, axis=0)])
    kw = dict(start=data.start, goal=data.goal, interest=data.interest, q=data.q,
              offset=data.offset, sharpness=data.sharpness, sigma=data.sigma)
    if weights_supported():
        prior = np.vstack([data.prior6, np.repeat(IDENTITY6[None, :], pad, axis=0)])
        base_w = getattr(data, "point_weights", None)
        w = np.ones(n) if base_w is None else np.asarray(base_w, float)
        n_eff = getattr(data, "n_effective", None)
        return ProblemData(points=points, prior=prior, alpha=data.alpha, beta=data.beta,
                           point_weights=np.concatenate([w, np.zeros(pad)]),
                           n_effective=float(n if n_eff is None else n_eff), **kw)
    scale = PAD_INFORMATION_SCALE / max(float(np.min(trace_inv_sym3_array(data.prior6))),
                                        1e-300)
    prior = np.vstack([data.prior6, np.repeat(scale * IDENTITY6[None, :], pad, axis=0)])
    ratio = n / capacity
    return ProblemData(points=points, prior=prior, alpha=data.alpha * ratio,
                       beta=data.beta * ratio, **kw)
