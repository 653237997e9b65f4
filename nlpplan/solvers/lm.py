"""Levenberg-Marquardt (and Gauss-Newton) on the residual form, with exact CasADi Jacobians.

The loop (``levenberg_marquardt``) minimizes ``C = |r|^2`` from the normal equations
``H = J^T J``, ``g = J^T r`` with the damping update of Madsen, Nielsen and Tingleff
(*Methods for non-linear least squares problems*, 2004, algorithm 3.16): step
``(H + mu I) h = -g``, gain ratio ``rho`` of actual to predicted decrease, accept when
``rho > 0`` and then ``mu *= max(1/3, 1 - (2 rho - 1)^3)``, else ``mu *= nu, nu *= 2``.
``damping: none`` is Gauss-Newton, the zero-damping case of the same loop: the minimum-norm
solution of ``H h = -g``, halved until the gain ratio is at least 0.25 (the GN model
underestimates the curvature of U, so a lax Armijo test accepts overshooting steps). The
loop is shared with ``paper-lm``, which supplies a finite-difference Jacobian, and with
``hessian: exact``, which supplies the exact Hessian (a Levenberg-damped Newton method).

The ellipsoid bound ``|w_k - start| + |w_k - goal| <= L`` holds for every iterate, exactly
(not up to a tolerance, and there is no barrier that would move the optimum):

- every trial point is the Euclidean projection of ``x + h`` onto the ellipsoid, waypoint by
  waypoint (``Ellipsoid.project``; a convex set: projected LM, Kanzow, Yamashita and
  Fukushima 2004); the start is projected too;
- a waypoint on the boundary whose descent direction points out is held there: its step is
  restricted to the tangent plane and the boundary's curvature, weighted by the multiplier
  estimate, is added to the model (``_active_model``: the Hessian of the Lagrangian, which
  makes the projected step a Newton-like step along the boundary; without it LM crawled);
- the gain ratio uses the projected step; convergence is the projected gradient, which is
  the gradient away from the boundary.

By Theorem 1 any path cheaper than the straight one is inside the bound, so the bound is
active only for expensive starts (multi-start samples, warm starts after a change) or for a
bound chosen smaller than Theorem 1's.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import casadi as ca
import numpy as np

from nlpplan.problem import ProblemData
from nlpplan.solvers.base import Solver, SolveResult, SolveStatus, owned_options

DAMPINGS = ("madsen-nielsen", "none")
HESSIANS = ("gauss-newton", "exact")

# Options LM owns, ``{key: (default, choices)}`` (``float``: a number > 0).
LM_OPTIONS = {
    "damping": ("madsen-nielsen", DAMPINGS),  # "none": Gauss-Newton with a line search
    "tau": (1e-3, float),  # initial mu = tau max(diag(J^T J)) (Madsen-Nielsen)
    "tau_warm": (1e-6, float),  # the same on a warm start (the start is close)
    "acceptable_tol": (1e-6, float),  # relative projected gradient for ACCEPTABLE on a stall
    "xtol": (1e-12, float),  # relative step below which the iteration has stalled
}
# Only with ``hessian: exact`` (see ``levenberg_marquardt``'s ``reuse``). Measured at
# N = 1000, K = 10 (cloud scene): cold 3 Newton steps need 3 Hessians at 0.1 (4 with
# a fresh Hessian per step); a warm re-solve takes its first step with the last Hessian.
EXACT_OPTIONS = {
    "hessian_reuse": (0.1, float),  # keep H while |projected g| drops by this factor per step
}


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
        if self.b <= 1e-12 * self.a:  # degenerate: the segment between the foci
            zp = np.clip(z, -self.a, self.a)
            W[outside] = self.centre + zp[:, None] * self.axis
            return W
        t = np.zeros_like(z)
        for _ in range(100):
            u, v = a2 + t, b2 + t
            f = a2 * z**2 / u**2 + b2 * rho**2 / v**2 - 1.0
            df = -2.0 * (a2 * z**2 / u**3 + b2 * rho**2 / v**3)
            step = f / df
            t = t - step
            if np.all(np.abs(step) <= 1e-15 * (a2 + t)):
                break
        zp = a2 * z / (a2 + t)
        scale = b2 / (b2 + t)  # rho' / rho
        Wp = self.centre + zp[:, None] * self.axis + scale[:, None] * perp
        # Rounding may leave a point a few ulps outside: pull it in towards the centre.
        s = self.sums(Wp)
        over = s > self.bound
        if over.any():
            Wp[over] = self.centre + (Wp[over] - self.centre) * (1 - 1e-12)
        W[outside] = Wp
        return W

    def active(self, W, G, rtol: float = 1e-9):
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
        r1 = np.maximum(np.linalg.norm(d1, axis=1), 1e-300)
        r2 = np.maximum(np.linalg.norm(d2, axis=1), 1e-300)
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
            raise ValueError("sampling inside the ellipsoid needs a finite bound L")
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


@dataclass
class LMOutcome:
    """What the loop returns: the best iterate and how it ended."""

    w: np.ndarray
    cost: float
    status: SolveStatus
    message: str
    iterations: int
    history: list
    tau: float  # final mu / max(diag(H)): reused as the initial damping of a warm start
    evaluations: int  # Jacobian (normal-equation) evaluations
    hessian: np.ndarray | None = None  # the last model Hessian (for a warm start's first step)
    hessians: int = 0  # Hessian evaluations (with a separate ``hessian`` callable)


def projected_gradient(ell: Ellipsoid, x: np.ndarray, grad: np.ndarray) -> float:
    """Max-norm of the projected gradient ``(x - P(x - s grad)) / s`` for a step ``s`` that
    moves by ~1e-6 scene units: ``grad`` itself away from the boundary, its part along the
    boundary on it."""
    gmax = float(np.max(np.abs(grad))) if grad.size else 0.0
    if gmax == 0.0 or not math.isfinite(gmax):
        return gmax
    s = 1e-6 * (1.0 + float(np.max(np.abs(x)))) / gmax
    return float(np.max(np.abs(x - ell.project_flat(x - s * grad)))) / s


def _active_model(ell: Ellipsoid, x: np.ndarray, g: np.ndarray, H: np.ndarray):
    """Model Hessian and active-constraint normals at ``x``.

    A waypoint on the boundary whose descent direction points out is held on it: its step
    is restricted to the tangent plane (rows of ``A``), and the curvature of the boundary
    weighted by the multiplier estimate ``lambda = -grad_k . n_k / |n_k|^2`` is added to the
    model (the Lagrangian's Hessian). Without that term the projection back onto the curved
    boundary costs a second-order amount the model does not see, the gain ratio collapses
    and LM crawls along the boundary.

    Returns
    -------
    Hl : (3K, 3K) ``H`` plus the curvature terms (half scale, like ``H = J^T J``).
    A : (m, 3K) normals of the m active waypoints.
    """
    if not ell.bounded:
        return H, np.zeros((0, x.size))
    W = x.reshape(-1, 3)
    G = (2.0 * g).reshape(-1, 3)
    act, normals, hess = ell.active(W, G)
    Hl = H.copy()
    A = np.zeros((act.size, x.size))
    for i, kk in enumerate(act):
        n_k = normals[i]
        lam = max(0.0, -float(G[kk] @ n_k) / float(n_k @ n_k))
        sl = slice(3 * kk, 3 * kk + 3)
        Hl[sl, sl] += 0.5 * lam * hess[i]
        A[i, sl] = n_k
    return Hl, A


def _step(Hl: np.ndarray, A: np.ndarray, g: np.ndarray, mu: float) -> np.ndarray | None:
    """Step ``h`` minimizing ``2 g.h + h.(Hl + mu I).h`` with ``A h = 0``.

    With ``mu > 0`` (LM) ``None`` when ``Hl + mu I`` is not positive definite (an exact
    Hessian away from a minimum): the caller raises the damping. With ``mu = 0``
    (Gauss-Newton) the minimum-norm solution where the system is singular.
    """
    n, m = g.size, A.shape[0]
    B = Hl + mu * np.eye(n)
    if mu > 0:
        try:
            np.linalg.cholesky(B)
        except np.linalg.LinAlgError:
            return None
    if m:
        B = np.block([[B, A.T], [A, np.zeros((m, m))]])
        rhs = np.concatenate([-g, np.zeros(m)])
    else:
        rhs = -g
    try:
        if mu <= 0:
            raise np.linalg.LinAlgError
        sol = np.linalg.solve(B, rhs)
    except np.linalg.LinAlgError:
        sol = np.linalg.lstsq(B, rhs, rcond=1e-14)[0]
    return sol[:n]


def levenberg_marquardt(normal, cost, w0: np.ndarray, ell: Ellipsoid, *, max_iter: int,
                        tol: float, time_limit: float | None, damping: str = "madsen-nielsen",
                        tau: float = 1e-3, acceptable_tol: float = 1e-6,
                        xtol: float = 1e-12, hessian=None, H0: np.ndarray | None = None,
                        reuse: float = 0.0) -> LMOutcome:
    """Minimize ``C(w) = |r(w)|^2`` inside the ellipsoid ``ell``.

    Parameters
    ----------
    normal : callable ``w -> (C, g, H)`` with ``g = J^T r`` (3K,) and ``H = J^T J`` (3K, 3K).
    cost : callable ``w -> C`` (cheaper, for trial points).
    w0 : (3K,) start [scene units]; projected into the ellipsoid first.
    ell : the bound.
    max_iter : iterations (step attempts, accepted or not) before ``MAX_ITER``.
    tol : converged when the projected gradient of ``C`` is at most ``tol C``
        [1 / scene unit] (relative first-order optimality).
    time_limit : wall time [s] before ``TIME_LIMIT``, or None.
    damping : "madsen-nielsen" (LM) or "none" (Gauss-Newton with backtracking).
    tau : initial ``mu = tau max(diag(H))``.
    acceptable_tol : a stall with the relative projected gradient below this is
        ``ACCEPTABLE``, above it ``FAILED``.
    xtol : relative step length below which the iteration has stalled.
    hessian : optional callable ``w -> H`` (half scale, like ``J^T J``). Then ``normal``
        returns only ``(C, g)``, evaluated at every trial point instead of ``cost``, and the
        Hessian only where a step is taken (never at the final iterate): the exact one costs
        ~6x the gradient.
    H0 : with ``hessian``, a Hessian to take the first step with instead of evaluating one
        (a warm start: the previous solve's last Hessian).
    reuse : with ``hessian``, keep the last Hessian for the next step while the accepted
        steps reduce the projected gradient by at least this factor (new <= reuse * old).
        There Newton converges quadratically and the Hessian has changed by O(step), so the
        chord step is almost a Newton step for the price of a gradient. A kept Hessian whose
        step fails is replaced by a fresh one (the damping is left alone). 0: never keep.

    Returns
    -------
    LMOutcome; the cost decreases monotonically, so the last accepted iterate is the best.
    """
    t0 = time.perf_counter()
    x = ell.project_flat(w0)
    lazy = hessian is not None
    if lazy:
        C, g = normal(x)
        H = None if H0 is None else np.asarray(H0, dtype=float)
    else:
        C, g, H = normal(x)
    fresh = not lazy  # H was evaluated at x
    keep = H is not None  # a given H0 takes the first step
    evals, n_hess = 1, 0
    history = [C]
    if not (math.isfinite(C) and np.all(np.isfinite(g))
            and (H is None or np.all(np.isfinite(H)))):
        return LMOutcome(x, C, SolveStatus.NONFINITE, "non-finite residual or Jacobian at the "
                         "start", 0, history, tau, evals, H, n_hess)
    hmax = max(float(np.max(np.diag(H))), 1e-300) if H is not None else 0.0
    mu = tau * hmax
    nu = 2.0
    k = 0
    moved = False
    stat_last = math.inf
    g_trial = g

    def trial(xt):
        # Lazy mode: a Newton step is nearly always accepted and the gradient function
        # returns the cost as well, so a trial point costs one gradient, not cost + gradient.
        nonlocal g_trial, evals
        if not lazy:
            return cost(xt)
        Ct, g_trial = normal(xt)
        evals += 1
        return Ct

    def done(status, message):
        return LMOutcome(x, C, status, message, k, history, mu / max(hmax, 1e-300), evals, H,
                         n_hess)

    def stalled(why, stat):
        ok = stat <= acceptable_tol * C
        return done(SolveStatus.ACCEPTABLE if ok else SolveStatus.FAILED,
                    f"stalled ({why}) with relative projected gradient {stat / C:.2e}")

    while True:
        stat = projected_gradient(ell, x, 2.0 * g)
        if moved:  # quadratic-convergence regime: the last Hessian is still good
            keep = lazy and stat <= reuse * stat_last
            moved = False
        stat_last = stat
        if stat <= tol * C:
            return done(SolveStatus.SUCCESS, f"relative projected gradient {stat / C:.2e} "
                        f"<= tol {tol:.1e}")
        if k >= max_iter:
            return done(SolveStatus.MAX_ITER, f"stopped after max_iter = {max_iter} "
                        f"iterations (relative gradient {stat / C:.2e})")
        if time_limit is not None and time.perf_counter() - t0 >= time_limit:
            return done(SolveStatus.TIME_LIMIT, f"stopped by time_limit = {time_limit} s "
                        f"after {k} iterations")

        k += 1
        if lazy and not (fresh or keep):
            H = np.asarray(hessian(x), dtype=float)
            n_hess += 1
            fresh = True
            if not np.all(np.isfinite(H)):
                history.append(C)
                return done(SolveStatus.NONFINITE, "non-finite Hessian")
            first = hmax == 0.0
            hmax = max(hmax, float(np.max(np.diag(H))), 1e-300)
            if first:
                mu = tau * hmax
        Hl, A = _active_model(ell, x, g, H)
        if damping == "none":
            h = _step(Hl, A, g, 0.0)
            if float(g @ h) >= 0:  # not a descent direction (indefinite exact Hessian)
                h = -g / max(hmax, 1e-300)
            t = 1.0
            accepted = False
            while t >= 1e-6:  # at most 20 halvings: bounded time per iteration
                xt = ell.project_flat(x + t * h)
                d = xt - x
                if np.linalg.norm(d) <= xtol * (np.linalg.norm(x) + xtol):
                    break
                pred = -(2.0 * float(g @ d) + float(d @ Hl @ d))
                Ct = trial(xt)
                # A demanding ratio: the GN model underestimates the curvature of U, and an
                # overshooting full step that passes a lax test makes GN crawl.
                if pred > 0 and math.isfinite(Ct) and C - Ct >= 0.25 * pred:
                    accepted = True
                    break
                t *= 0.5
            if not accepted:
                history.append(C)
                if not fresh:  # a kept Hessian: retry with a fresh one
                    keep = False
                    continue
                return stalled("no decrease along the Gauss-Newton direction", stat)
            x = xt
        else:
            h = _step(Hl, A, g, mu)
            while h is None and mu <= 1e20 * hmax:  # indefinite model: damp more
                mu = max(mu * nu, 1e-12 * hmax)
                nu *= 2.0
                h = _step(Hl, A, g, mu)
            if h is None:
                history.append(C)
                return stalled("damping overflow", stat)
            xt = ell.project_flat(x + h)
            d = xt - x
            if np.linalg.norm(d) <= xtol * (np.linalg.norm(x) + xtol):
                history.append(C)
                if not fresh:
                    keep = False
                    continue
                return stalled("step below xtol", stat)
            Ct = trial(xt)
            pred = -(2.0 * float(g @ d) + float(d @ Hl @ d))
            if math.isfinite(Ct) and Ct < C:
                rho = (C - Ct) / pred if pred > 0 else 0.5  # 0.5 leaves mu unchanged
                mu *= max(1.0 / 3.0, 1.0 - (2.0 * rho - 1.0) ** 3)
                nu = 2.0
                x = xt
            else:
                history.append(C)
                if not fresh:  # the kept Hessian's step failed, not the damping
                    keep = False
                    continue
                mu *= nu
                nu *= 2.0
                if mu > 1e20 * hmax:
                    return stalled("damping overflow", stat)
                continue
        if lazy:
            Cn, gn = Ct, g_trial  # from the trial at x
            Hn = H  # evaluated at the previous iterate, if at all
            fresh, moved = False, True
        else:
            Cn, gn, Hn = normal(x)
            evals += 1
        if not (math.isfinite(Cn) and np.all(np.isfinite(gn)) and np.all(np.isfinite(Hn))):
            history.append(Cn)
            return done(SolveStatus.NONFINITE, "non-finite Jacobian at an accepted point")
        C, g, H = Cn, gn, Hn
        hmax = max(hmax, float(np.max(np.diag(H))))
        history.append(C)


class _Buffered:
    """A CasADi Function of ``(w, p)`` evaluated through one persistent buffer.

    A plain call allocates the work memory on every call (the exact Hessian's is 19 MB at
    N = 1000, K = 10 and 87 MB on lund_door, page-faulted each time: 20-35 % of the call)
    and converts the arguments to DM; here ``w``, ``p`` and the outputs are numpy arrays
    the buffer reads and writes in place. Needs dense inputs and outputs (``usable``).
    The outputs are overwritten by the next call: copy what you keep.
    """

    def __init__(self, f: ca.Function):
        self.w = np.zeros(f.nnz_in(0))
        self.p = np.zeros(f.nnz_in(1))
        self.out = [np.zeros(f.nnz_out(i)) for i in range(f.n_out())]
        self._buf, self._eval = f.buffer()  # the buffer must outlive its trigger
        self._buf.set_arg(0, memoryview(self.w))
        self._buf.set_arg(1, memoryview(self.p))
        for i, o in enumerate(self.out):
            self._buf.set_res(i, memoryview(o))

    @staticmethod
    def usable(f: ca.Function) -> bool:
        return (f.n_in() == 2 and all(f.sparsity_in(i).is_dense() for i in range(2))
                and all(f.sparsity_out(i).is_dense() for i in range(f.n_out())))

    def __call__(self, x) -> list[np.ndarray]:
        self.w[:] = x
        self._eval()
        if self._buf.ret():
            raise RuntimeError(f"evaluation failed (return code {self._buf.ret()})")
        return self.out


class LMSolver(Solver):
    """Levenberg-Marquardt / Gauss-Newton on the problem's residual form.

    The residual form (``ProblemShape.residual_form``, config ``cost.residual``) is the
    problem's: "vector" (default) converges; the paper's "scalar" gives a Gauss-Newton
    matrix that is singular along the path and stalls (see the package notes).

    ``solver.hessian``: "gauss-newton" (``J^T J``, the LM of the paper) or "exact" (the
    problem's exact Hessian in the same damped loop: a Levenberg-damped Newton method whose
    damping also covers indefinite Hessians; needs ``problem.hessian``). With "exact" the
    Hessian is evaluated only where a step is taken, kept while the steps converge
    quadratically (``hessian_reuse``), and a warm start takes its first step with the warm
    result's last Hessian (``extra["hessian"]``).

    Options (``solver.options``, all owned): ``damping`` ("madsen-nielsen" | "none" for
    Gauss-Newton), ``tau``, ``tau_warm``, ``acceptable_tol``, ``xtol`` (see ``LM_OPTIONS``),
    and with "exact" ``hessian_reuse`` (``EXACT_OPTIONS``; e.g. 1e-300 to never keep one).
    Hard obstacle constraints are not supported.
    """

    name = "lm"
    hessians = HESSIANS

    def __init__(self, problem, config):
        super().__init__(problem, config)
        spec = {**LM_OPTIONS, **(EXACT_OPTIONS if self.hessian == "exact" else {})}
        self.options = owned_options(self.name, getattr(config, "options", {}), spec)
        if problem.n_constraints > problem.shape.n_free:
            raise ValueError(f"solver {self.name} handles only the ellipsoid bound, not hard "
                             "obstacle constraints: use solver ipopt or sqp, or soft obstacles")
        w, p = problem.w_sym, problem.p_sym
        # Normal equations inside CasADi: only 3K + (3K)^2 numbers cross into Python. The
        # loop works at half scale: g = J^T r = grad(C)/2, H ~ hess(C)/2.
        if self.hessian == "exact":
            if not hasattr(problem, "hessian"):
                raise ValueError("solver.hessian: exact needs a problem with an exact Hessian")
            self._normal = None  # gradient and Hessian called separately (lazy Hessian)
        else:
            r, J = problem.residual_jac(w, p)
            outs = [ca.sumsqr(r), ca.mtimes(J.T, r), ca.mtimes(J.T, J)]
            self._normal = ca.Function("lm_normal", [w, p], outs, ["w", "p"], ["C", "g", "H"])
        self._cost = problem.cost  # the problem's own (compiled when the problem is)
        self._buffers: dict[str, _Buffered] = {}

    def _evaluator(self, key: str, f: ca.Function, p: np.ndarray):
        """``x -> [outputs]`` of ``f(x, p)`` as flat numpy arrays (column-major), through a
        buffer made once per solver when ``f`` allows it."""
        if not _Buffered.usable(f):
            pd = ca.DM(p)
            return lambda x: [np.asarray(v).ravel(order="F") for v in f(ca.DM(x), pd)]
        if key not in self._buffers:
            self._buffers[key] = _Buffered(f)
        buf = self._buffers[key]
        buf.p[:] = p
        return buf

    def _callbacks(self, p):
        """``(normal, cost, hessian)`` at the parameters ``p`` (numpy or DM); ``hessian`` is
        None for Gauss-Newton (``normal`` returns ``J^T J``)."""
        p = np.asarray(p, dtype=float).ravel()
        n = self.problem.w_sym.numel()
        cost_f = self._evaluator("cost", self._cost, p)

        def cost(x):
            return float(cost_f(x)[0][0])

        if self._normal is None:
            grad_f = self._evaluator("gradient", self.problem.gradient, p)
            hess_f = self._evaluator("hessian", self.problem.hessian, p)

            def normal(x):
                C, g = grad_f(x)
                return float(C[0]), 0.5 * g

            def hessian(x):
                return 0.5 * hess_f(x)[0].reshape(n, n)  # symmetric: order irrelevant

            return normal, cost, hessian

        normal_f = self._evaluator("normal", self._normal, p)

        def normal(x):
            C, g, H = normal_f(x)
            return float(C[0]), g.copy(), H.reshape(n, n).copy()

        return normal, cost, None

    def solve(self, data: ProblemData, w0=None, bound: float = math.inf,
              warm: SolveResult | None = None) -> SolveResult:
        w0 = self.start_point(data, w0, warm)
        pn = self.problem.pack(data)
        p = ca.DM(pn)  # converted once per solve (for the final report)
        normal, cost, hessian = self._callbacks(pn)
        opts = self.options
        tau = opts["tau"]
        H0 = None
        if warm is not None:
            tau = min(max(warm.extra.get("tau", opts["tau_warm"]), opts["tau_warm"]), opts["tau"])
            H0 = warm.extra.get("hessian") if hessian is not None else None
            if H0 is not None and np.shape(H0) != (w0.size, w0.size):
                H0 = None
        t0 = time.perf_counter()
        try:
            out = levenberg_marquardt(
                normal, cost, w0, Ellipsoid(data.start, data.goal, bound),
                max_iter=int(self.config.max_iter), tol=float(self.config.tol),
                time_limit=self.config.time_limit, damping=opts["damping"], tau=tau,
                acceptable_tol=opts["acceptable_tol"], xtol=opts["xtol"], hessian=hessian,
                H0=H0, reuse=opts.get("hessian_reuse", 0.0))
        except (RuntimeError, np.linalg.LinAlgError, FloatingPointError) as err:
            return self.result(w0, data, p, SolveStatus.FAILED, str(err).splitlines()[0], 0,
                               time.perf_counter() - t0, [])
        seconds = time.perf_counter() - t0
        extra = {"tau": out.tau, "jacobians": out.evaluations, "damping": opts["damping"],
                 "warm": warm is not None}
        if hessian is not None:
            extra.update(hessian=out.hessian, hessians=out.hessians)
        return self.result(out.w, data, p, out.status, out.message, out.iterations, seconds,
                           out.history, extra)
