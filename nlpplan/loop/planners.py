"""The planners of an online session, one per map size or per capacity bucket.

Where the point kernels cover the problem (``codegen.backend``: the default for known poses
and look-at cameras), the point count is a runtime value: the session plans on a planner
of exactly the map's size (no padding) and every planner shares one ``ProblemBuilder``, so
each waypoint count K compiles once, and ``warm_up`` compiles all of them before the first
plan: a growing map then never compiles. Elsewhere (CasADi's generated code, the virtual
machine) a problem has a fixed point count, and the session plans on capacity buckets
(``buckets``: masked padding), one planner per bucket.

``builds`` lists every build as ``(bucket, K, seconds)``: bucket 0 is the point kernels
(any N), a bucket's build is that shape's problem (compiled, or loaded from the cache).
"""

from __future__ import annotations

import time

from nlpplan.codegen.backend import ProblemBuilder
from nlpplan.loop.buckets import bucket_size
from nlpplan.planner import Planner, PlannerOptions

KERNELS_BUCKET = 0  # the bucket of the point kernels' builds (any point count)


class SessionPlanners:
    """Planners by map size (see the module notes).

    Parameters
    ----------
    options : the session's PlannerOptions.
    bucket_base, bucket_growth : the capacity buckets where the kernels do not apply.
    """

    def __init__(self, options: PlannerOptions, bucket_base: int, bucket_growth: float):
        self.options = options
        self.bucket_base, self.bucket_growth = bucket_base, bucket_growth
        self.builder = ProblemBuilder(options.solver.kernels, options.solver.compiled)
        self._template = Planner(options, 1, builder=self.builder)  # shapes without N
        self.buckets: dict[int, Planner] = {}
        self._sized: tuple[int, Planner] | None = None  # the kernels' planner of the last N
        self.builds: list[tuple[int, int, float]] = []
        # what warm_up did: {"seconds", "n_builds"} (None before it ran)
        self.warmed: dict | None = None

    def kernels(self, K: int) -> bool:
        """Whether plans of K free waypoints run on the point kernels (any N)."""
        shape = self._template.shape(max(int(K), 1))
        return self.builder.backend(shape, self.options.poses.mode) == "kernels"

    def planner(self, n_points: int, K: int) -> tuple[Planner, int]:
        """``(planner, B)`` of a plan on ``n_points`` points with K free waypoints: B the
        points it plans on (``n_points`` on the kernels, else the capacity bucket)."""
        n = int(n_points)
        if self.kernels(K):
            if self._sized is None or self._sized[0] != n:
                self._sized = (n, Planner(self.options, n, builder=self.builder))
            return self._sized[1], n
        B = bucket_size(n, self.bucket_base, self.bucket_growth)
        if B not in self.buckets:
            self.buckets[B] = Planner(self.options, B, builder=self.builder)
        return self.buckets[B], B

    def prepare(self, planner: Planner, B: int, K: int) -> tuple[bool, float]:
        """Build ``planner``'s problems of K waypoints (and those of its simpler stages):
        ``(built, seconds)``, built: whether anything was compiled (the kernels) or a
        bucket's problem shape was built (recorded in ``builds``)."""
        kernels = self.kernels(K)
        n0, new_shape = len(self.builder.builds), not planner.has_problem(K)
        t0 = time.perf_counter()
        q = planner
        while q is not None:
            q.problem_and_solver(K)
            q = q.simpler()
        seconds = time.perf_counter() - t0
        built = len(self.builder.builds) > n0 if kernels else new_shape
        if built:
            self.builds.append((KERNELS_BUCKET if kernels else B, K, seconds))
        return built, seconds if built else 0.0

    def warm_up(self, n_points: int, Ks) -> float:
        """Build every K in ``Ks`` for a map of ``n_points`` points (all map sizes on the
        kernels; that size's bucket elsewhere, nothing before the map has a point);
        returns the seconds it took."""
        t0, n0 = time.perf_counter(), len(self.builds)
        for K in Ks:
            if not self.kernels(K) and n_points < 1:
                continue  # no map yet: its first bucket is unknown
            planner, B = self.planner(max(int(n_points), 1), K)
            self.prepare(planner, B, K)
        seconds = time.perf_counter() - t0
        self.warmed = {"seconds": seconds, "n_builds": len(self.builds) - n0}
        return seconds
