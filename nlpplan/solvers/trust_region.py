"""Trust-region Newton method on the exact Hessian (``solver.name: trust-region``).

The oriented problems are non-convex in the camera angles: at the look-at cameras (and
at the simpler mode's optimum a staged solve starts from) the exact Hessian has negative
eigenvalues in the angle block. A damped Newton method (LM's ``(H + mu I) h = -g``, IPOPT's
inertia correction) raises the damping until the model is convex and then crawls; a trust
region instead takes the model's minimum inside a ball, which follows the negative
curvature out of the saddle to the ball's boundary (Conn, Gould and Toint, *Trust-Region
Methods*, 2000, chapter 7).

The problems are small and dense (``n = 3K + n_theta`` variables, at most a few hundred),
so the subproblem ``min g.d + d.H.d / 2, |d| <= Delta`` is solved exactly (Moré and
Sorensen 1983) from one eigendecomposition of ``H``: the step is ``-(H + lambda I)^-1 g``
with the ``lambda >= max(0, -lambda_min)`` that puts it on the boundary (a scalar root,
Newton's method on ``1/|d(lambda)| - 1/Delta``), the hard case (``g`` orthogonal to the
lowest eigenvector) completed along that eigenvector. Steihaug's truncated CG would give a
cheaper, approximate step; at this size the eigendecomposition costs microseconds next to
one Hessian evaluation, and the exact step is the best a quadratic model offers.

Everything else is LM's loop (``nlpplan.solvers.lm``): the exact Hessian evaluated only
where a step is taken (``LazyHessian``), the ellipsoid bound and the pitch box by
projection, the active waypoints held on the boundary (the step in the null space of
their normals), the stopping tests. Radius update: ``rho < 1/4`` shrinks ``Delta`` to a
quarter of the step, ``rho > 3/4`` with the step on the boundary doubles it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from nlpplan.solvers.base import choice, positive
from nlpplan.solvers.lm import (
    DampingOptions,
    LMSolver,
    _Iterate,
    _negligible,
    _predicted,
)

ETA_ACCEPT = 1e-4  # accept a step whose actual decrease is this share of the predicted
SHRINK_BELOW = 0.25  # rho below this: Delta = SHRINK_FACTOR |d|
SHRINK_FACTOR = 0.25
GROW_ABOVE = 0.75  # rho above this with the step on the boundary: Delta *= GROW_FACTOR
GROW_FACTOR = 2.0
SECULAR_ITER = 60  # Newton steps on the secular equation (it converges in a handful)
SECULAR_RTOL = 1e-10  # relative accuracy of |d| = Delta


@dataclass(frozen=True)
class TrustRegionOptions(DampingOptions):
    """Options of ``trust-region`` (``solver.options``): the initial radius and LM's
    stopping options (``acceptable_tol``, ``xtol``); ``tau`` and ``tau_warm`` are unused
    (the trust region has no damping), ``damping`` names the step rule."""

    damping: str = choice("trust-region", ("trust-region",), "the step rule (only this)")
    radius: float = positive(1.0, "initial trust radius [straight-path waypoint spacings "
                             "and rad, one norm]")
    max_radius: float = positive(1e3, "largest trust radius [the same]")
    hessian_reuse: float = positive(0.1, "keep H while |projected g| drops by this factor "
                                    "per step (LM's LazyHessian)")


def null_space(A: np.ndarray, n: int) -> np.ndarray | None:
    """An orthonormal basis (n, n - rank) of the null space of ``A`` (m, n), or None when
    ``A`` has no rows (the whole space)."""
    if A.shape[0] == 0:
        return None
    _, s, vt = np.linalg.svd(A)
    rank = int(np.sum(s > 1e-12 * max(float(s[0]), 1e-300)))
    return vt[rank:].T


def subproblem(g: np.ndarray, H: np.ndarray, radius: float) -> np.ndarray:
    """The exact minimizer of ``g.d + d.H.d / 2`` over ``|d| <= radius`` (Moré-Sorensen via
    the eigendecomposition of the symmetric ``H``; ``d`` on the boundary unless ``H`` is
    positive definite with its Newton step inside)."""
    lam, Q = np.linalg.eigh(0.5 * (H + H.T))
    gt = Q.T @ g
    scale = max(float(np.max(np.abs(lam))), 1e-300)
    lo = max(0.0, -float(lam[0]))  # the multiplier's lower end
    if lam[0] > 1e-14 * scale:
        d = -gt / lam
        if np.linalg.norm(d) <= radius:
            return Q @ d

    def norm(mu):
        return float(np.linalg.norm(gt / (lam + mu)))

    # The hard case: g (nearly) orthogonal to the lowest eigenspace and the step at the
    # lowest admissible multiplier inside the ball: complete it along that eigenvector.
    low = np.abs(lam - lam[0]) <= 1e-12 * scale
    rest = ~low
    inner = -gt[rest] / (lam[rest] + lo) if np.any(rest) else np.zeros(0)
    if np.linalg.norm(gt[low]) <= 1e-12 * max(float(np.linalg.norm(gt)), 1e-300) \
            and np.linalg.norm(inner) < radius:
        d = np.zeros_like(gt)
        d[rest] = inner
        d[np.argmax(low)] = math.sqrt(max(radius**2 - float(inner @ inner), 0.0))
        return Q @ d
    mu = _secular_root(gt, lam, lo, radius, norm)
    return Q @ (-gt / (lam + mu))


def _secular_root(gt, lam, lo: float, radius: float, norm) -> float:
    """The multiplier ``mu > lo`` with ``|d(mu)| = radius``: Newton's method on
    ``phi(mu) = 1/|d| - 1/radius`` (concave, increasing; Moré-Sorensen), safeguarded by
    bisection in a bracket."""
    a = lo
    b = lo + max(float(np.linalg.norm(gt)) / radius, 1e-300)  # |d(b)| <= radius
    while norm(b) > radius:
        b = lo + 2.0 * (b - lo)
    mu = b
    for _ in range(SECULAR_ITER):
        dn = norm(mu)
        if abs(dn - radius) <= SECULAR_RTOL * radius:
            break
        if dn > radius:
            a = mu
        else:
            b = mu
        w = gt / (lam + mu)
        dphi = float(np.sum(w**2 / (lam + mu))) / dn**3  # d/dmu of 1/|d|
        step = (1.0 / dn - 1.0 / radius) / dphi if dphi > 0 else math.inf
        mu_n = mu - step
        mu = mu_n if a < mu_n < b else 0.5 * (a + b)
    return mu


class TrustRegion:
    """The step rule of LM's loop (``lm.run_loop``): the exact trust-region step in the
    null space of the active normals ``A``, projected into the feasible set; the radius is
    the rule's state (``radius``, read back as the result's ``extra["radius"]``)."""

    def __init__(self, radius: float, max_radius: float, unit: np.ndarray | None = None):
        self.radius = float(radius)
        self.max_radius = float(max_radius)
        # the ball is in the unit-free variables x / unit (``solvers.units``), None: 1
        self.unit = None if unit is None else np.asarray(unit, dtype=float)

    def state(self) -> dict:
        """What a warm start reuses (``extra["radius"]``)."""
        return {"radius": self.radius}

    def step(self, it: _Iterate, Hl, A, ell, trial, xtol: float):
        u = np.ones(it.g.size) if self.unit is None else self.unit
        if self.radius <= xtol * (np.linalg.norm(it.x / u) + xtol):
            return ("stall", "trust radius below xtol")
        # the subproblem in x / u: gradient u g, Hessian u Hl u, active normals A u
        gs, Hs = u * it.g, u[:, None] * Hl * u[None, :]
        Z = null_space(A * u[None, :], it.g.size)
        # LM's half scale: minimizing 2 g.d + d.Hl.d is minimizing g.d + d.Hl.d / 2.
        if Z is None:
            hs = subproblem(gs, Hs, self.radius)
        else:
            hs = Z @ subproblem(Z.T @ gs, Z.T @ Hs @ Z, self.radius)
        h = u * hs
        xt = ell.project_flat(it.x + h)
        d = xt - it.x
        if _negligible(d, it.x, xtol):
            return ("reject", lambda: "step below xtol")
        Ct = trial(xt)
        pred = _predicted(it.g, Hl, d)
        rho = (it.C - Ct) / pred if pred > 0 and math.isfinite(Ct) else -math.inf
        on_boundary = np.linalg.norm(hs) >= 0.99 * self.radius
        if rho < SHRINK_BELOW:
            self.radius = SHRINK_FACTOR * float(np.linalg.norm(d / u))
        elif rho > GROW_ABOVE and on_boundary:
            self.radius = min(GROW_FACTOR * self.radius, self.max_radius)
        if math.isfinite(Ct) and Ct < it.C and rho > ETA_ACCEPT:
            return ("accept", xt, Ct)
        return ("reject", lambda: None)


class TrustRegionSolver(LMSolver):
    """Trust-region Newton on the exact Hessian (see the module notes); the problems,
    bounds and stopping tests of ``lm`` (hard obstacle constraints and ``max_turn`` are not
    supported). A warm start takes the warm result's last Hessian and radius."""

    name = "trust-region"
    hessians = ("exact",)
    options_class = TrustRegionOptions

    def step_rule(self, warm, unit):
        radius = self.options.radius
        if warm is not None and "radius" in warm.extra:
            radius = float(np.clip(warm.extra["radius"], self.config.tol, self.options.radius))
        return TrustRegion(radius, self.options.max_radius, unit)
