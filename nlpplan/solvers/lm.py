"""Levenberg-Marquardt (and Gauss-Newton) on the residual form, with exact CasADi Jacobians.

One loop (``levenberg_marquardt``) minimizes ``C = |r|^2`` with two exchangeable parts:

- the *model* of the cost at the iterate: ``NormalEquations`` (``H = J^T J``, ``g = J^T r``
  from one call at every accepted point; Gauss-Newton and the paper's LM) or
  ``LazyHessian`` (the exact Hessian, evaluated only where a step is taken and kept while
  the steps converge quadratically: a damped Newton method with Hessian reuse);
- the *step rule*: ``MadsenNielsen`` damping (Madsen, Nielsen and Tingleff, *Methods for
  non-linear least squares problems*, 2004, algorithm 3.16): step ``(H + mu I) h = -g``,
  gain ratio ``rho`` of actual to predicted decrease, accept when the cost decreases and
  then ``mu *= max(1/3, 1 - (2 rho - 1)^3)``, else ``mu *= nu, nu *= 2``; or
  ``LineSearch`` (``damping: none``, Gauss-Newton): the minimum-norm solution of
  ``H h = -g``, halved until the gain ratio is at least ``GN_ACCEPT_RATIO`` (the GN model
  underestimates the curvature of U, so a lax Armijo test accepts overshooting steps).

The loop is shared with ``paper-lm``, which supplies a finite-difference Jacobian.

The ellipsoid bound ``|w_k - start| + |w_k - goal| <= L`` holds for every iterate, exactly
(not up to a tolerance, and there is no barrier that would move the optimum):

- every trial point is the Euclidean projection of ``x + h`` onto the ellipsoid, waypoint by
  waypoint (``nlpplan.model.constraints.Ellipsoid.project``; a convex set: projected LM,
  Kanzow, Yamashita and Fukushima 2004); the start is projected too;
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
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from nlpplan.errors import SolverError
from nlpplan.model.constraints import TINY, Ellipsoid, PoseSet, projected_gradient
from nlpplan.problem import BufferedFunction, ProblemData, numeric_evaluator
from nlpplan.solvers.base import (
    OwnedOptions,
    Solver,
    SolveResult,
    SolveStatus,
    choice,
    positive,
    raise_if_interrupted,
)
from nlpplan.solvers.iterations import IterationCallback, IterationInfo, ask_to_stop
from nlpplan.solvers.units import numeric_units

DAMPINGS = ("madsen-nielsen", "none")

GN_ACCEPT_RATIO = 0.25  # line search: accept a step with gain ratio >= this
GN_MIN_STEP = 1e-6  # line search: smallest step fraction (at most 20 halvings)
DAMPING_MAX = 1e20  # mu above this times max(diag(H)): the damping has overflowed
DAMPING_MIN = 1e-12  # smallest mu (times max(diag(H))) when damping an indefinite model
RHO_NEUTRAL = 0.5  # gain ratio that leaves mu unchanged (used when no decrease is predicted)
LSTSQ_RCOND = 1e-14  # cut-off of the minimum-norm solution of a singular step system


@dataclass(frozen=True)
class DampingOptions(OwnedOptions):
    """Options of the damped loop, owned by ``lm`` and ``paper-lm`` (``solver.options``)."""

    damping: str = choice("madsen-nielsen", DAMPINGS,
                          '"none": Gauss-Newton with a line search')
    tau: float = positive(1e-3, "initial mu = tau max(diag(J^T J)) (Madsen-Nielsen)")
    tau_warm: float = positive(1e-6, "the same on a warm start (the start is close)")
    acceptable_tol: float = positive(1e-6, "relative projected gradient for ACCEPTABLE on a "
                                     "stall")
    xtol: float = positive(1e-12, "relative step below which the iteration has stalled")

    def initial_tau(self, warm: SolveResult | None) -> float:
        """``tau`` of a solve: the warm result's final one, clipped to ``[tau_warm, tau]``."""
        if warm is None:
            return self.tau
        return min(max(warm.extra.get("tau", self.tau_warm), self.tau_warm), self.tau)


@dataclass(frozen=True)
class LMOptions(DampingOptions):
    """Options of ``lm``; ``hessian_reuse`` only with ``solver.hessian: exact`` (see
    ``LazyHessian``; effect measured in benchmarks/README.md)."""

    hessian_reuse: float = positive(0.1, "keep H while |projected g| drops by this factor "
                                    "per step")


_DEFAULTS = DampingOptions()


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
    n = ell.n_positions if isinstance(ell, PoseSet) else x.size  # the waypoints' entries
    W = x[:n].reshape(-1, 3)
    G = (2.0 * g[:n]).reshape(-1, 3)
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
        sol = np.linalg.lstsq(B, rhs, rcond=LSTSQ_RCOND)[0]
    return sol[:n]


@dataclass
class _Iterate:
    """The loop's state, shared with the model and the step rule."""

    x: np.ndarray
    C: float
    g: np.ndarray
    H: np.ndarray | None
    hmax: float  # largest diagonal entry of any model Hessian so far (scales mu)
    tau: float
    mu: float
    nu: float = 2.0
    k: int = 0  # iterations (step attempts)
    history: list = field(default_factory=list)
    step: float | None = None  # |x - x_previous| of the last accepted step (None: none yet)


class NormalEquations:
    """Model ``(C, g, H)`` from one ``normal`` call at every accepted point (``H = J^T J``:
    Gauss-Newton's and LM's); a trial point costs one ``cost`` call."""

    def __init__(self, normal, cost):
        self.normal, self.cost = normal, cost
        self.evaluations = self.hessians = 0

    def start(self, x):
        self.evaluations = 1
        return self.normal(x)

    def observe(self, stat: float) -> None:
        """The projected gradient at the iterate (unused: ``H`` is always fresh)."""

    def curvature(self, it: _Iterate) -> str | None:
        """Make ``it.H`` the Hessian to step with; a message if that failed."""
        return None

    def trial(self, xt) -> float:
        return self.cost(xt)

    def retry(self) -> bool:
        """After a failed step: whether to retry with a fresh Hessian instead of giving up
        (never: it was fresh)."""
        return False

    def accepted(self, it: _Iterate, xt, Ct):
        """``(C, g, H)`` at the accepted point ``xt``."""
        self.evaluations += 1
        return self.normal(xt)


class LazyHessian:
    """Model with the exact Hessian (damped Newton with Hessian reuse).

    ``gradient`` (``x -> (C, g)``) is called at every trial point (a Newton step is nearly
    always accepted, so a trial costs one gradient, not cost + gradient), ``hessian`` only
    where a step is taken (never at the final iterate). The last Hessian is kept for the
    next step while the accepted steps reduce the projected gradient by at least ``reuse``
    (new <= reuse * old): there Newton converges quadratically and the Hessian has changed
    by O(step), so the chord step is almost a Newton step for the price of a gradient. A
    kept Hessian whose step fails is replaced by a fresh one (the damping is left alone).
    ``H0``: a Hessian for the first step (a warm start's), ``reuse`` 0: never keep.
    """

    def __init__(self, gradient, hessian, H0=None, reuse: float = 0.0):
        self.gradient, self.hessian, self.reuse = gradient, hessian, reuse
        self.H0 = None if H0 is None else np.asarray(H0, dtype=float)
        self.evaluations = self.hessians = 0
        self.fresh = False  # the current H was evaluated at the iterate
        self.keep = self.H0 is not None  # step with the current H without a new one
        self.moved = False
        self.stat_last = math.inf
        self.g_trial = None

    def start(self, x):
        C, g = self.gradient(x)
        self.evaluations = 1
        return C, g, self.H0

    def observe(self, stat: float) -> None:
        if self.moved:  # quadratic-convergence regime: the last Hessian is still good
            self.keep = stat <= self.reuse * self.stat_last
            self.moved = False
        self.stat_last = stat

    def curvature(self, it: _Iterate) -> str | None:
        if self.fresh or self.keep:
            return None
        it.H = np.asarray(self.hessian(it.x), dtype=float)
        self.hessians += 1
        self.fresh = True
        if not np.all(np.isfinite(it.H)):
            return "non-finite Hessian"
        first = it.hmax == 0.0
        it.hmax = max(it.hmax, float(np.max(np.diag(it.H))), TINY)
        if first:
            it.mu = it.tau * it.hmax
        return None

    def trial(self, xt) -> float:
        Ct, self.g_trial = self.gradient(xt)
        self.evaluations += 1
        return Ct

    def retry(self) -> bool:
        if self.fresh:
            return False
        self.keep = False
        return True

    def accepted(self, it: _Iterate, xt, Ct):
        self.fresh, self.moved = False, True
        return Ct, self.g_trial, it.H  # H: evaluated at the previous iterate, if at all


def _negligible(d, x, xtol: float) -> bool:
    return bool(np.linalg.norm(d) <= xtol * (np.linalg.norm(x) + xtol))


def _predicted(g, Hl, d) -> float:
    """Decrease of the model ``2 g.d + d.Hl.d`` (full scale) along ``d``."""
    return -(2.0 * float(g @ d) + float(d @ Hl @ d))


# A step rule returns ("accept", xt, Ct), ("stall", why) or ("reject", fallback): the step
# failed; unless the model retries with a fresh Hessian, ``fallback()`` says why the
# iteration stalled, or None to go on (with more damping).
class MadsenNielsen:
    """Levenberg-Marquardt damping (see the module notes)."""

    def step(self, it: _Iterate, Hl, A, ell: Ellipsoid, trial, xtol: float):
        h = _step(Hl, A, it.g, it.mu)
        while h is None and it.mu <= DAMPING_MAX * it.hmax:  # indefinite model: damp more
            it.mu = max(it.mu * it.nu, DAMPING_MIN * it.hmax)
            it.nu *= 2.0
            h = _step(Hl, A, it.g, it.mu)
        if h is None:
            return ("stall", "damping overflow")
        xt = ell.project_flat(it.x + h)
        d = xt - it.x
        if _negligible(d, it.x, xtol):
            return ("reject", lambda: "step below xtol")
        Ct = trial(xt)
        pred = _predicted(it.g, Hl, d)
        if math.isfinite(Ct) and Ct < it.C:
            rho = (it.C - Ct) / pred if pred > 0 else RHO_NEUTRAL
            it.mu *= max(1.0 / 3.0, 1.0 - (2.0 * rho - 1.0) ** 3)
            it.nu = 2.0
            return ("accept", xt, Ct)
        return ("reject", lambda: self._more_damping(it))

    @staticmethod
    def _more_damping(it: _Iterate) -> str | None:
        it.mu *= it.nu
        it.nu *= 2.0
        return "damping overflow" if it.mu > DAMPING_MAX * it.hmax else None


class LineSearch:
    """Gauss-Newton (``damping: none``): the minimum-norm step, halved until its gain ratio
    is at least ``GN_ACCEPT_RATIO``."""

    def step(self, it: _Iterate, Hl, A, ell: Ellipsoid, trial, xtol: float):
        h = _step(Hl, A, it.g, 0.0)
        if float(it.g @ h) >= 0:  # not a descent direction (indefinite exact Hessian)
            h = -it.g / max(it.hmax, TINY)
        t = 1.0
        while t >= GN_MIN_STEP:  # bounded time per iteration
            xt = ell.project_flat(it.x + t * h)
            d = xt - it.x
            if _negligible(d, it.x, xtol):
                break
            pred = _predicted(it.g, Hl, d)
            Ct = trial(xt)
            # A demanding ratio: the GN model underestimates the curvature of U, and an
            # overshooting full step that passes a lax test makes GN crawl.
            if pred > 0 and math.isfinite(Ct) and it.C - Ct >= GN_ACCEPT_RATIO * pred:
                return ("accept", xt, Ct)
            t *= 0.5
        return ("reject", lambda: "no decrease along the Gauss-Newton direction")


@dataclass(frozen=True)
class _Stopping:
    """The loop's stopping tests (see ``levenberg_marquardt``)."""

    max_iter: int
    tol: float
    time_limit: float | None
    acceptable_tol: float
    xtol: float
    unit: np.ndarray | None = None  # the variables' units (``solvers.units``), None: 1

    def statistic(self, ell, x: np.ndarray, g: np.ndarray) -> float:
        """The tests' projected gradient of ``C`` (``g = J^T r``: half the gradient) in
        the unit-free variables ``x / unit``."""
        return projected_gradient(ell, x, 2.0 * g, self.unit)

    def check(self, it: _Iterate, stat: float, t0: float):
        """``(status, message)`` when the loop ends at this iterate, else None. Relative to
        ``|C|``: a criterion without a lower bound (d-opt) makes C negative; ``stat`` is
        ``statistic``."""
        size = abs(it.C)
        if stat <= self.tol * size:
            return SolveStatus.SUCCESS, (f"relative projected gradient {stat / size:.2e} "
                                         f"<= tol {self.tol:.1e}")
        if it.k >= self.max_iter:
            return SolveStatus.MAX_ITER, (f"stopped after max_iter = {self.max_iter} "
                                          f"iterations (relative gradient {stat / size:.2e})")
        if self.time_limit is not None and time.perf_counter() - t0 >= self.time_limit:
            return SolveStatus.TIME_LIMIT, (f"stopped by time_limit = {self.time_limit} s "
                                            f"after {it.k} iterations")
        return None

    def stalled(self, it: _Iterate, why: str, stat: float):
        size = abs(it.C)
        ok = stat <= self.acceptable_tol * size
        return (SolveStatus.ACCEPTABLE if ok else SolveStatus.FAILED,
                f"stalled ({why}) with relative projected gradient {stat / size:.2e}")


def _finite(C, g, H) -> bool:
    return bool(math.isfinite(C) and np.all(np.isfinite(g))
                and (H is None or np.all(np.isfinite(H))))


class _Follower:
    """Reports the loop's iterates to ``callback`` (``IterationInfo``): ``follow(it,
    stat)`` True when it asks to stop; ``last(it)`` reports an iterate the loop ends at
    without another check (a stall after a rejected step)."""

    def __init__(self, callback: IterationCallback, name: str):
        self.callback, self.name = callback, name
        self.x, self.k, self.stat = None, -1, math.nan

    def __call__(self, it: _Iterate, stat: float) -> bool:
        moved = self.x is not None and not np.array_equal(self.x, it.x)
        self.x, self.k, self.stat = it.x, it.k, float(stat)
        info = IterationInfo(self.name, it.k, float(it.C), it.step if moved else None,
                             float(stat))
        return ask_to_stop(self.callback, info)

    def last(self, it: _Iterate) -> None:
        if it.k > self.k:
            self(it, self.stat)  # the loop ends anyway


def _follower(callback: IterationCallback | None, name: str) -> _Follower | None:
    return None if callback is None else _Follower(callback, name)


def run_loop(model, rule, w0: np.ndarray, ell: Ellipsoid, stop: _Stopping,
             tau: float, follow=None) -> LMOutcome:
    """The projected, damped loop of ``model`` (``NormalEquations`` or ``LazyHessian``)
    with ``rule`` (``MadsenNielsen`` or ``LineSearch``); see ``levenberg_marquardt``.
    ``follow(it, stat)`` (``_follower``) sees every iterate; True stops the loop."""
    t0 = time.perf_counter()
    x = ell.project_flat(w0)
    C, g, H = model.start(x)
    if not _finite(C, g, H):
        return LMOutcome(x, C, SolveStatus.NONFINITE, "non-finite residual or Jacobian at the "
                         "start", 0, [C], tau, model.evaluations, H, model.hessians)
    hmax = max(float(np.max(np.diag(H))), TINY) if H is not None else 0.0
    it = _Iterate(x, C, g, H, hmax, tau, mu=tau * hmax, history=[C])

    def done(status, message):
        if follow is not None:
            follow.last(it)
        return LMOutcome(it.x, it.C, status, message, it.k, it.history,
                         it.mu / max(it.hmax, TINY), model.evaluations, it.H, model.hessians)

    while True:
        stat = projected_gradient(ell, it.x, 2.0 * it.g)
        model.observe(stat)
        rel = stat if stop.unit is None else stop.statistic(ell, it.x, it.g)
        ended = stop.check(it, rel, t0)
        if follow is not None and follow(it, stat):  # the returned iterate is seen too
            ended = ended or (SolveStatus.STOPPED, f"stopped by the iteration callback "
                                                   f"after {it.k} iterations")
        if ended:
            return done(*ended)
        it.k += 1
        failure = model.curvature(it)
        if failure:
            it.history.append(it.C)
            return done(SolveStatus.NONFINITE, failure)
        Hl, A = _active_model(ell, it.x, it.g, it.H)
        kind, *out = rule.step(it, Hl, A, ell, model.trial, stop.xtol)
        if kind != "accept":
            it.history.append(it.C)
            if kind == "reject" and model.retry():  # a kept Hessian failed: a fresh one
                continue
            why = out[0]() if kind == "reject" else out[0]
            if why is None:
                continue
            return done(*stop.stalled(it, why, rel))
        xt, Ct = out
        it.step = float(np.linalg.norm(xt - it.x))
        it.x = xt
        Cn, gn, Hn = model.accepted(it, xt, Ct)
        if not _finite(Cn, gn, Hn):
            it.history.append(Cn)
            return done(SolveStatus.NONFINITE, "non-finite Jacobian at an accepted point")
        it.C, it.g, it.H = Cn, gn, Hn
        it.hmax = max(it.hmax, float(np.max(np.diag(it.H))))
        it.history.append(it.C)


def levenberg_marquardt(normal, cost, w0: np.ndarray, ell: Ellipsoid, *, max_iter: int,
                        tol: float, time_limit: float | None,
                        damping: str = _DEFAULTS.damping, tau: float = _DEFAULTS.tau,
                        acceptable_tol: float = _DEFAULTS.acceptable_tol,
                        xtol: float = _DEFAULTS.xtol, hessian=None,
                        H0: np.ndarray | None = None, reuse: float = 0.0,
                        callback: IterationCallback | None = None,
                        name: str = "lm", rule=None,
                        unit: np.ndarray | None = None) -> LMOutcome:
    """Minimize ``C(w) = |r(w)|^2`` inside the ellipsoid ``ell``.

    Parameters
    ----------
    normal : callable ``w -> (C, g, H)`` with ``g = J^T r`` (3K,) and ``H = J^T J`` (3K, 3K).
    cost : callable ``w -> C`` (cheaper, for trial points).
    w0 : (3K,) start [scene units]; projected into the ellipsoid first.
    ell : the bound.
    max_iter : iterations (step attempts, accepted or not) before ``MAX_ITER``.
    tol : converged when the projected gradient of ``C`` is at most ``tol |C|``
        (relative first-order optimality) in the variables ``w / unit``.
    time_limit : wall time [s] before ``TIME_LIMIT``, or None.
    damping : "madsen-nielsen" (LM, ``MadsenNielsen``) or "none" (Gauss-Newton with
        backtracking, ``LineSearch``).
    tau : initial ``mu = tau max(diag(H))``.
    acceptable_tol : a stall with the relative projected gradient below this is
        ``ACCEPTABLE``, above it ``FAILED``.
    xtol : relative step length below which the iteration has stalled.
    hessian : optional callable ``w -> H`` (half scale, like ``J^T J``). Then ``normal``
        returns only ``(C, g)`` and the model is ``LazyHessian`` (which see; ``cost`` is
        unused), else ``NormalEquations``.
    H0 : with ``hessian``, a Hessian to take the first step with instead of evaluating one
        (a warm start: the previous solve's last Hessian).
    reuse : with ``hessian``, the reuse factor of ``LazyHessian`` (0: never keep).
    callback : ``Solver.on_iteration`` (``iterations``): sees every iterate (``name`` the
        solver's); True (or a KeyboardInterrupt) ends the loop with ``STOPPED``.
    rule : a step rule instead of ``damping``'s (``trust_region.TrustRegion``).
    unit : the variables' units (``solvers.units.Units.unit``: the start-goal distance
        for the positions, 1 for the angles): the tests ``tol``, ``acceptable_tol`` are
        then free of the scene's unit; None: per scene unit (``paper-lm``).

    Returns
    -------
    LMOutcome; the cost decreases monotonically, so the last accepted iterate is the best.
    """
    model = (NormalEquations(normal, cost) if hessian is None
             else LazyHessian(normal, hessian, H0, reuse))
    if rule is None:
        rule = LineSearch() if damping == "none" else MadsenNielsen()
    stop = _Stopping(max_iter, tol, time_limit, acceptable_tol, xtol, unit)
    return run_loop(model, rule, w0, ell, stop, tau, _follower(callback, name))


class LMSolver(Solver):
    """Levenberg-Marquardt / Gauss-Newton on the problem's residual form.

    The residual form (``ProblemShape.residual_form``, config ``cost.residual``) is the
    problem's: "vector" (default) converges; the paper's "scalar" gives a Gauss-Newton
    matrix that is singular along the path and stalls (see the package notes).

    ``solver.hessian``: "gauss-newton" (``J^T J``, the LM of the paper) or "exact" (the
    problem's exact Hessian in the same damped loop: a Levenberg-damped Newton method whose
    damping also covers indefinite Hessians). With "exact" the Hessian is evaluated only
    where a step is taken, kept while the steps converge quadratically (``hessian_reuse``),
    and a warm start takes its first step with the warm result's last Hessian
    (``extra["hessian"]``).

    Options (``solver.options``, all owned, ``LMOptions``): ``damping`` ("madsen-nielsen" |
    "none" for Gauss-Newton), ``tau``, ``tau_warm``, ``acceptable_tol``, ``xtol``, and with
    "exact" ``hessian_reuse`` (e.g. 1e-300 to never keep one). Hard obstacle constraints are
    not supported.
    """

    name = "lm"
    handles_constraints = False
    hessians = ("gauss-newton", "exact")
    options_class = LMOptions  # the owned solver.options

    def __init__(self, problem, config):
        super().__init__(problem, config)
        exact = self.hessian == "exact"
        self.options = self.options_class.of(self.name, self.config.options,
                                             exclude=() if exact else ("hessian_reuse",))
        if problem.n_constraints > problem.shape.n_free:
            raise SolverError(f"solver {self.name} handles only the ellipsoid bound, not hard "
                              "obstacle constraints nor ProblemShape.max_turn: use solver "
                              "ipopt or sqp, or soft obstacles and no max_turn",
                              key="ProblemShape.max_turn")
        w, p = problem.w_sym, problem.p_sym
        # Normal equations inside CasADi: only 3K + (3K)^2 numbers cross into Python. The
        # loop works at half scale: g = J^T r = grad(C)/2, H ~ hess(C)/2.
        if exact:
            self._normal = None  # gradient and Hessian called separately (lazy Hessian)
        elif "lm_normal" in problem.EXTRA_FUNCTIONS:
            self._normal = problem.function("lm_normal")  # the problem's own, one pass
        else:
            r, J = problem.residual_jac(w, p)
            outs = [ca.sumsqr(r), ca.mtimes(J.T, r), ca.mtimes(J.T, J)]
            self._normal = ca.Function("lm_normal", [w, p], outs, ["w", "p"], ["C", "g", "H"])
        self._buffers: dict[str, tuple] = {}

    def _evaluator(self, key: str, p: np.ndarray):
        """``x -> [outputs]`` at the parameters ``p`` of the problem's Function ``key`` (or
        of LM's own normal equations, ``"normal"``), through a buffer made once per solver
        where the Function allows one."""
        if key not in self._buffers:
            if key == "normal" and "lm_normal" in self.problem.EXTRA_FUNCTIONS:
                f, buf = self._normal, self.problem.buffered("lm_normal")
            elif key == "normal":
                f = self._normal
                buf = BufferedFunction(f) if BufferedFunction.usable(f) else None
            else:
                f, buf = self.problem.function(key), self.problem.buffered(key)
            self._buffers[key] = (f, buf)
        f, buf = self._buffers[key]
        return numeric_evaluator(f, p, buf)

    def _callbacks(self, p):
        """``(normal, cost, hessian)`` at the parameters ``p`` (numpy or DM); ``hessian`` is
        None for Gauss-Newton (``normal`` returns ``J^T J``)."""
        p = np.asarray(p, dtype=float).ravel()
        n = self.problem.w_sym.numel()
        cost_f = self._evaluator("cost", p)

        def cost(x):
            return float(cost_f(x)[0][0])

        if self._normal is None:
            grad_f = self._evaluator("gradient", p)
            hess_f = self._evaluator("hessian", p)

            def normal(x):
                C, g = grad_f(x)
                return float(C[0]), 0.5 * g

            def hessian(x):
                return 0.5 * hess_f(x)[0].reshape(n, n)  # symmetric: order irrelevant

            return normal, cost, hessian

        normal_f = self._evaluator("normal", p)

        def normal(x):
            C, g, H = normal_f(x)
            return float(C[0]), g.copy(), H.reshape(n, n).copy()

        return normal, cost, None

    def step_rule(self, warm: SolveResult | None, unit: np.ndarray):
        """The loop's step rule, or None for the ``damping`` option's (``MadsenNielsen`` or
        ``LineSearch``); a subclass's rule has ``state() -> dict`` for the result's
        ``extra``. ``unit``: the variables' units (``solvers.units``)."""
        return None

    def _feasible_set(self, data: ProblemData, bound: float):
        """The ellipsoid bound on the waypoints; with orientation variables times their
        box (``PoseSet``): the projection acts on the positions and clips the pitches."""
        ell = Ellipsoid(data.start, data.goal, bound)
        if not self.problem.shape.n_theta:
            return ell
        lo, hi = self.problem.variable_bounds()
        n = 3 * self.problem.shape.n_free
        return PoseSet(ell, n, lo[n:], hi[n:])

    def solve(self, data: ProblemData, w0=None, bound: float = math.inf,
              warm: SolveResult | None = None) -> SolveResult:
        w0 = self.start_point(data, w0, warm)
        pn = self.problem.pack(data)
        normal, cost, hessian = self._callbacks(pn)
        opts = self.options
        tau = opts.initial_tau(warm)
        H0 = None
        if warm is not None and hessian is not None:
            H0 = warm.extra.get("hessian")
            if H0 is not None and np.shape(H0) != (w0.size, w0.size):
                H0 = None
        unit = numeric_units(self.problem, data.start, data.goal).unit
        rule = self.step_rule(warm, unit)
        t0 = time.perf_counter()
        try:
            # overflow in numpy (a far-off start) is found by the loop's finiteness checks
            # and reported as NONFINITE, not as RuntimeWarnings on stderr
            with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
                out = levenberg_marquardt(
                    normal, cost, w0, self._feasible_set(data, bound),
                    max_iter=int(self.config.max_iter), tol=float(self.config.tol),
                    time_limit=self.config.time_limit, damping=opts.damping, tau=tau,
                    acceptable_tol=opts.acceptable_tol, xtol=opts.xtol, hessian=hessian,
                    H0=H0, reuse=opts.hessian_reuse if hessian is not None else 0.0,
                    callback=self.on_iteration, name=self.name, rule=rule, unit=unit)
        except (RuntimeError, np.linalg.LinAlgError, FloatingPointError) as err:
            raise_if_interrupted(err)  # Ctrl-C inside a CasADi evaluation
            return self.result(w0, data, pn, SolveStatus.FAILED, str(err).splitlines()[0], 0,
                               time.perf_counter() - t0, [])
        seconds = time.perf_counter() - t0
        extra = {"tau": out.tau, "jacobians": out.evaluations, "damping": opts.damping,
                 "warm": warm is not None}
        if hessian is not None:
            extra.update(hessian=out.hessian, hessians=out.hessians)
        if rule is not None:
            extra.update(rule.state())
        return self.result(out.w, data, pn, out.status, out.message, out.iterations, seconds,
                           out.history, extra)
