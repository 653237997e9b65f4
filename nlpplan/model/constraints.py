"""Constraints: the ellipsoid bound of Theorem 1, its tight variant, and its geometry.

Every point ``w`` of the optimal path satisfies ``|w - p_start| + |w - p_goal| <= L``
(Theorem 1 of the paper; the bounds are ``paper_bound`` and ``tight_bound`` below). ``L``
is computed before solving from the initial path ``P0``. ``Ellipsoid`` is that set in
numbers (projection, active set, sampling) for the solvers that keep every iterate inside
it (``nlpplan.solvers.lm``) and for multi-start sampling.
"""

from __future__ import annotations

import math

import casadi as ca
import numpy as np

from nlpplan.errors import ConfigError
from nlpplan.model.camera import guarded_norm

# Ellipsoid geometry (numeric).
PROJECTION_MAX_NEWTON = 100  # Newton steps of the projection's root finding (monotone)
PROJECTION_RTOL = 1e-15  # ... stopped once every step is this small relative to a^2 + t
DEGENERATE_RTOL = 1e-12  # b <= this * a: the ellipsoid is the segment between the foci
PULL_IN = 1e-12  # relative pull towards the centre of a projection rounded outside
# A path violates a hard obstacle constraint when one exceeds this [scene units]; the
# solvers meet them to their tolerances, far below it (Planner.plan, the C export).
HARD_TOL = 1e-6
# A camera farther than this many times the scene's size from the start is no plan (a
# solver that ran off, e.g. 1e11 units away with no bound to keep it; the guard's rule).
FAR_FACTOR = 1e6
ACTIVE_RTOL = 1e-9  # a waypoint is on the boundary when its sum is >= L (1 - this)
PROJECTED_GRADIENT_MOVE = 1e-6  # step of the projected gradient [scene units, relative]
TINY = 1e-300  # guards divisions by norms and maxima that may be 0


def paper_bound(n_cameras: int, q: float, alpha: float, offset: float, u_prior: float,
                d_initial: float, beta_phi_initial: float = 0.0) -> float:
    """Paper's bound ``L = (M-1)^(1-q) ((U_0 + beta Phi(P0))/alpha + D(P0)) + M - 1``.

    Parameters
    ----------
    n_cameras : M, cameras on the path including start and goal.
    u_prior : U_0, the uncertainty with the prior alone [scene units^2].
    d_initial : D(P0) [scene units^q].
    beta_phi_initial : beta Phi(P0), the obstacle cost of the initial path.

    Notes
    -----
    With an offset ``d`` the same argument bounds ``sum |l_j - d|``; the length is at most
    that plus ``(M-1) d``, which is added here (the paper has no offset in Theorem 1).
    """
    n = n_cameras - 1
    return n ** (1 - q) * ((u_prior + beta_phi_initial) / alpha + d_initial) + n + n * offset


def tight_bound(n_cameras: int, q: float, alpha: float, offset: float, u_initial: float,
                d_initial: float, beta_phi_initial: float = 0.0) -> float:
    """Hoelder bound ``L = ((U(P0) + beta Phi(P0))/alpha + D(P0))^(1/q) + (M-1) d``.

    ``alpha D(P*) <= C(P0)`` and ``sum_j |l_j - d| <= D^(1/q)`` (Hoelder with the
    normalization ``(M-1)^(q-1)``), so the length is at most this ``L``. Never larger than
    ``paper_bound`` because ``U(P0) <= U_0`` (Proposition 1) and ``x^(1/q) <= n^(1-q) x + n``.
    """
    n = n_cameras - 1
    return ((u_initial + beta_phi_initial) / alpha + d_initial) ** (1.0 / q) + n * offset


def ellipsoid_sums(P):
    """``|w_k - p_start| + |w_k - p_goal|`` for the free waypoints of a 3xM path (K-vector)."""
    start, goal = P[:, 0], P[:, -1]
    return ca.vertcat(
        *[guarded_norm(P[:, k] - start) + guarded_norm(P[:, k] - goal)
          for k in range(1, P.shape[1] - 1)]
    )


def obstacle_constraints(P, obstacles, samples_per_segment: int):
    """Hard obstacle constraints ``<= 0`` that hold if and only if (sphere, half-space) or
    only if (box, conservative by at most half a sample spacing) every point of every
    segment of the 3xM path keeps the obstacle's margin; 0x1 without hard obstacles.

    - Sphere: one constraint per segment, ``margin - sphere_segment_clearance_expr``
      (the exact minimum over the segment, ``model/segments.py``).
    - Half-space: the free side is convex, so the vertices suffice: one constraint per free
      waypoint (the start and the goal are fixed; ``endpoint_violations`` checks them
      before a solve).
    - Map (``model/map_obstacle.py``): one constraint per segment, ``margin`` minus a smooth
      minimum of the exact point-segment distances (sufficient, conservative by at most
      ``MAP_SOFTMIN_SLACK * margin``).
    - Box: ``margin + h/2 - sd(s) <= 0`` at the ``samples_per_segment`` interior samples and
      the end points of every segment (``h`` the sample spacing,
      ``segments.box_sample_margin``): sufficient because ``sd`` is 1-Lipschitz, and
      conservative by at most ``h / 2``.
    """
    from nlpplan.model import segments

    if not obstacles:
        return ca.SX(0, 1) if isinstance(P, ca.SX) else ca.MX(0, 1)
    n_seg = P.shape[1] - 1
    rows = []
    for ob in obstacles:
        if ob.kind == "sphere":
            rows += [ob.margin - segments.sphere_segment_clearance_expr(
                P[:, j], P[:, j + 1], ob.center, ob.radius) for j in range(n_seg)]
        elif ob.kind == "halfspace":
            rows += [ob.violation(P[:, k]) for k in range(1, n_seg)]
        elif ob.kind == "map":
            rows += [ob.margin - ob.segment_softmin(P[:, j], P[:, j + 1])
                     for j in range(n_seg)]
        else:
            rows += _box_constraints(P, ob, samples_per_segment)
    return ca.vertcat(*rows)


def _box_constraints(P, ob, n: int) -> list:
    """``box_sample_margin(margin, |b - a|, n) - sd(s)`` at the ``n + 2`` samples ``s`` of
    every segment ``[a, b]``, end points included: a waypoint is constrained with the margin
    of each of its two segments, and the fixed start and goal too, since their raised margin
    depends on the length of their segment."""
    from nlpplan.model import segments

    rows = []
    for j in range(P.shape[1] - 1):
        a, b = P[:, j], P[:, j + 1]
        m = segments.box_sample_margin(ob.margin, guarded_norm(b - a), n)
        for k in range(n + 2):
            t = k / (n + 1)
            rows.append(m - ob.signed_distance((1 - t) * a + t * b))
    return rows


class Ellipsoid:
    """The set ``{x : |x - start| + |x - goal| <= L}`` (Theorem 1), a prolate spheroid.

    Parameters
    ----------
    start, goal : (3,) foci [scene units].
    bound : L [scene units]; ``inf`` for the whole space. ``L <= |goal - start|`` leaves
        only the segment between the foci.
    """

    def __init__(self, start, goal, bound: float):
        self.start = np.asarray(start, dtype=float).reshape(3)
        self.goal = np.asarray(goal, dtype=float).reshape(3)
        self.bound = float(bound)
        axis = self.goal - self.start
        focal = float(np.linalg.norm(axis))
        self.centre = 0.5 * (self.start + self.goal)
        self.axis = axis / focal if focal > 0 else np.array([1.0, 0.0, 0.0])
        self.a = 0.5 * self.bound  # semi-major axis
        c = 0.5 * focal
        self.b = math.sqrt(max(self.a**2 - c**2, 0.0)) if math.isfinite(self.a) else math.inf
        self.bounded = math.isfinite(self.bound)

    def sums(self, W) -> np.ndarray:
        """``|w - start| + |w - goal|`` of each row of ``W`` (n, 3) [scene units]."""
        W = np.asarray(W, dtype=float).reshape(-1, 3)
        return (np.linalg.norm(W - self.start, axis=1) + np.linalg.norm(W - self.goal, axis=1))

    def _local(self, W):
        d = W - self.centre
        z = d @ self.axis
        perp = d - z[:, None] * self.axis
        return z, perp, np.linalg.norm(perp, axis=1)

    def project(self, W) -> np.ndarray:
        """Euclidean projection of each row of ``W`` (n, 3) onto the ellipsoid.

        In the axial/radial coordinates ``(z, rho)`` the nearest point of the ellipse
        ``z^2/a^2 + rho^2/b^2 = 1`` is ``(a^2 z/(a^2+t), b^2 rho/(b^2+t))`` with ``t >= 0``
        the root of a convex decreasing function, found by Newton's method from ``t = 0``
        (monotone, vectorized over the rows).
        """
        W = np.array(W, dtype=float).reshape(-1, 3)
        if not self.bounded:
            return W
        outside = self.sums(W) > self.bound
        if not outside.any():
            return W
        z, perp, rho = self._local(W[outside])
        a2, b2 = self.a**2, self.b**2
        if self.b <= DEGENERATE_RTOL * self.a:  # degenerate: the segment between the foci
            zp = np.clip(z, -self.a, self.a)
            W[outside] = self.centre + zp[:, None] * self.axis
            return W
        t = np.zeros_like(z)
        for _ in range(PROJECTION_MAX_NEWTON):
            u, v = a2 + t, b2 + t
            f = a2 * z**2 / u**2 + b2 * rho**2 / v**2 - 1.0
            df = -2.0 * (a2 * z**2 / u**3 + b2 * rho**2 / v**3)
            step = f / df
            t = t - step
            if np.all(np.abs(step) <= PROJECTION_RTOL * (a2 + t)):
                break
        zp = a2 * z / (a2 + t)
        scale = b2 / (b2 + t)  # rho' / rho
        Wp = self.centre + zp[:, None] * self.axis + scale[:, None] * perp
        # Rounding may leave a point a few ulps outside: pull it in towards the centre.
        s = self.sums(Wp)
        over = s > self.bound
        if over.any():
            Wp[over] = self.centre + (Wp[over] - self.centre) * (1 - PULL_IN)
        W[outside] = Wp
        return W

    def active(self, W, G, rtol: float = ACTIVE_RTOL):
        """Waypoints (rows of ``W``) on the boundary that the descent direction ``-G``
        (rows: the cost gradient per waypoint) would push out.

        Returns
        -------
        idx : (m,) their indices; normals : (m, 3) gradients ``n`` of the sum
        ``|w - start| + |w - goal|``; hess : (m, 3, 3) its Hessians
        ``sum (I - u u^T) / |w - f|`` over the foci ``f`` (``u`` the unit vector from ``f``).
        """
        W = np.asarray(W, dtype=float).reshape(-1, 3)
        G = np.asarray(G, dtype=float).reshape(-1, 3)
        d1, d2 = W - self.start, W - self.goal
        r1 = np.maximum(np.linalg.norm(d1, axis=1), TINY)
        r2 = np.maximum(np.linalg.norm(d2, axis=1), TINY)
        u1, u2 = d1 / r1[:, None], d2 / r2[:, None]
        n = u1 + u2
        on = (r1 + r2 >= self.bound * (1 - rtol)) & (np.einsum("ij,ij->i", G, n) < 0)
        idx = np.flatnonzero(on)
        eye = np.eye(3)
        hess = ((eye - np.einsum("ki,kj->kij", u1[idx], u1[idx])) / r1[idx, None, None]
                + (eye - np.einsum("ki,kj->kij", u2[idx], u2[idx])) / r2[idx, None, None])
        return idx, n[idx], hess

    def project_flat(self, w) -> np.ndarray:
        """``project`` for flat waypoints (3K,)."""
        return self.project(np.asarray(w, dtype=float).reshape(-1, 3)).reshape(-1)

    def sample(self, rng: np.random.Generator, n: int) -> np.ndarray:
        """``n`` points uniform in the ellipsoid, (n, 3) (needs a finite bound)."""
        if not self.bounded:
            raise ConfigError("sampling inside the ellipsoid needs a finite bound L")
        u = rng.standard_normal((n, 3))
        u /= np.linalg.norm(u, axis=1, keepdims=True)
        u *= rng.uniform(0.0, 1.0, (n, 1)) ** (1.0 / 3.0)
        e1 = self.axis
        helper = np.eye(3)[int(np.argmin(np.abs(e1)))]
        e2 = np.cross(e1, helper)
        e2 /= np.linalg.norm(e2)
        e3 = np.cross(e1, e2)
        pts = self.centre + self.a * u[:, :1] * e1 + self.b * (u[:, 1:2] * e2 + u[:, 2:] * e3)
        return self.project(pts)  # rounding only


def projected_gradient(ell: Ellipsoid, x: np.ndarray, grad: np.ndarray,
                       unit: np.ndarray | None = None) -> float:
    """Max-norm of the projected gradient ``(x - P(x - s grad)) / s`` for a step ``s`` that
    moves by ~``PROJECTED_GRADIENT_MOVE`` scene units: ``grad`` itself away from the
    boundary, its part along the boundary on it. With ``unit`` (one per entry of ``x``),
    the max-norm of ``unit`` times it: the gradient in the variables ``x / unit``."""
    gmax = float(np.max(np.abs(grad))) if grad.size else 0.0
    if gmax == 0.0 or not math.isfinite(gmax):
        return gmax
    s = PROJECTED_GRADIENT_MOVE * (1.0 + float(np.max(np.abs(x)))) / gmax
    v = np.abs(x - ell.project_flat(x - s * grad)) / s
    return float(np.max(v if unit is None else unit * v))


class PoseSet:
    """The feasible set of ``x = [w; theta]``: the ellipsoid bound on the waypoints (the
    first ``n_positions`` entries) times the box ``lower <= theta <= upper`` (the pitch
    limits; infinite entries unbounded). A product of convex sets: its projection is the
    ellipsoid's on ``w`` and the clip on ``theta``.

    Parameters
    ----------
    ellipsoid : Ellipsoid of the waypoints.
    n_positions : 3K.
    lower, upper : (n_theta,) bounds of the orientation variables [rad].
    """

    def __init__(self, ellipsoid: Ellipsoid, n_positions: int, lower, upper):
        self.ellipsoid = ellipsoid
        self.n_positions = int(n_positions)
        self.lower = np.asarray(lower, dtype=float).reshape(-1)
        self.upper = np.asarray(upper, dtype=float).reshape(-1)

    @property
    def bounded(self) -> bool:
        """Whether the ellipsoid bound is finite (the box is handled by the projection)."""
        return self.ellipsoid.bounded

    def active(self, W, G):
        """``Ellipsoid.active`` of the waypoints ``W`` (K, 3) with cost gradients ``G``."""
        return self.ellipsoid.active(W, G)

    def project_flat(self, x) -> np.ndarray:
        """Projection of ``x`` (n_positions + n_theta) onto the set."""
        x = np.array(x, dtype=float).reshape(-1)
        n = self.n_positions
        x[:n] = self.ellipsoid.project_flat(x[:n])
        x[n:] = np.clip(x[n:], self.lower, self.upper)
        return x
