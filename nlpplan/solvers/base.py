"""What every solver returns, the interface they share, and their typed options.

``SolverOptions`` is what every solver receives; ``OwnedOptions`` is the base of the frozen
dataclasses of the options a solver owns (``solver.options`` of solvers without a backend
to pass them to), validated by ``OwnedOptions.of``.
"""

from __future__ import annotations

import contextlib
import enum
import io
import math
import re
import sys
from abc import ABC, abstractmethod
from collections.abc import Mapping
from dataclasses import MISSING, dataclass, field, fields
from types import MappingProxyType
from typing import Any

import casadi as ca
import numpy as np

from nlpplan.errors import SolverError, raise_deferred_interrupt
from nlpplan.model import criteria
from nlpplan.problem import Problem, ProblemData
from nlpplan.solvers.iterations import IterationCallback

MAX_ITER_LIMIT = 2**31 - 1  # largest C int: IPOPT's max_iter (larger wraps to negative)


class SolveStatus(str, enum.Enum):
    """Outcome of a solve, in words (the value is what ``result.json`` stores)."""

    SUCCESS = "success"
    ACCEPTABLE = "acceptable"  # converged to the solver's relaxed tolerance
    MAX_ITER = "max_iter"  # stopped by solver.max_iter: the best iterate is returned
    TIME_LIMIT = "time_limit"  # stopped by solver.time_limit: the best iterate is returned
    INFEASIBLE = "infeasible"
    NONFINITE = "nonfinite"  # a NaN or infinity appeared: the last finite iterate is returned
    STOPPED = "stopped"  # the iteration callback asked to stop: the last iterate is returned
    FAILED = "failed"

    @property
    def converged(self) -> bool:
        return self in (SolveStatus.SUCCESS, SolveStatus.ACCEPTABLE)


@dataclass
class SolveResult:
    """Result of one solve.

    Attributes
    ----------
    w : the variables: (3K,) free waypoints [scene units], then the orientation variables
        [rad] when ``camera.orientation`` is not look-at; path : (M, 3) start to goal.
    rotations : (M, 3, 3) world-to-camera rotations of the cameras, start to goal (the
        start's its look-at rotation; see ``Problem.rotations``).
    cost, uncertainty, path_cost, obstacle_cost : C, U, D, Phi at ``w`` (smooth visibility,
        the minimized cost).
    status : SolveStatus; message : the backend's own status text.
    iterations : iterations taken; solve_time_s : wall time [s].
    history : cost ``C`` at the start (``history[0]``) and after each iteration (unscaled).
    solver : solver name; extra : backend data (multipliers for warm starts, ...).
    multistart : with ``solver.multistart > 0``, one JSON-ready entry per start (see
        ``nlpplan.solvers.multistart.solve_multistart``); empty otherwise.
    improved : whether the path's hard-visibility cost is below that of the path the solve
        started from (set by ``Planner.plan``, which returns the start path instead of a
        worse one; a solver alone leaves it True).
    note : why the start path was returned or nothing improved ("" otherwise).
    """

    w: np.ndarray
    path: np.ndarray
    cost: float
    uncertainty: float
    path_cost: float
    obstacle_cost: float
    status: SolveStatus
    message: str
    iterations: int
    solve_time_s: float
    history: list[float] = field(default_factory=list)
    solver: str = ""
    extra: dict = field(default_factory=dict)
    multistart: list[dict] = field(default_factory=list)
    improved: bool = True
    note: str = ""
    rotations: np.ndarray | None = None

    def summary(self) -> dict:
        """JSON-ready dict of the scalar fields."""
        return {
            "solver": self.solver, "status": self.status.value, "message": self.message,
            "iterations": self.iterations, "solve_time_s": self.solve_time_s,
            "cost": self.cost, "uncertainty": self.uncertainty, "path_cost": self.path_cost,
            "obstacle_cost": self.obstacle_cost, "improved": self.improved,
            **({"note": self.note} if self.note else {}),
            **({"multistart": self.multistart} if self.multistart else {}),
        }


@dataclass(frozen=True)
class SolverOptions:
    """Options every solver reads (typed; the app builds them from the config's ``solver``).

    Attributes
    ----------
    name : str
        Solver name, a key of ``nlpplan.solvers.SOLVERS``.
    max_iter : int
        Iteration limit, 1 <= max_iter <= 2**31 - 1 (IPOPT's is a C ``int``; one range
        for every solver, checked here so that no backend wraps it around).
    tol : float
        Convergence tolerance, > 0 (ipopt, lm, trust-region: in the unit-free variables of
        ``solvers.units``, so the same on a map in any unit).
    time_limit : float or None
        Wall-clock limit per solve [s]; None: no limit.
    multistart : int
        Extra initial paths sampled inside the ellipsoid bound, >= 0.
    compiled : bool or None
        Run compiled C of the problem's functions; None: wherever a C compiler is found.
    kernels : bool or None
        Run the point kernels (``codegen.kernels``, ``codegen.backend``) where compiled C
        runs; None: wherever they cover the shape (else CasADi's generated code); True:
        required (``ConfigError`` where they do not cover it); False: CasADi's code.
    hessian : str or None
        One of the solver's ``hessians``; None: the solver's default (its first).
    options : Mapping
        Backend options (IPOPT's, sqpmethod's) or the solver's own, passed through.
    """

    name: str = "ipopt"
    max_iter: int = 200
    tol: float = 1e-8
    time_limit: float | None = None
    multistart: int = 0
    compiled: bool | None = None
    kernels: bool | None = None
    hessian: str | None = None
    options: Mapping[str, Any] = field(default_factory=lambda: MappingProxyType({}))

    def __post_init__(self):
        m = self.max_iter
        if (isinstance(m, bool) or not isinstance(m, (int, np.integer))
                or not 1 <= int(m) <= MAX_ITER_LIMIT):
            raise SolverError(f"SolverOptions.max_iter: expected an integer with 1 <= max_iter "
                              f"<= {MAX_ITER_LIMIT} (IPOPT's C int), got {m!r}",
                              key="SolverOptions.max_iter")

    @classmethod
    def of(cls, obj) -> SolverOptions:
        """``obj`` checked to be ``SolverOptions`` (the app builds them from a config:
        ``nlpplan.app.options.solver_options``)."""
        if not isinstance(obj, cls):
            raise TypeError(f"solvers take SolverOptions, got {type(obj).__name__}")
        return obj


# IPOPT's and sqpmethod's status when the solve was stopped from outside: CasADi turns a
# SIGINT (Ctrl-C) during nlpsol into it, as it does a Python exception in an IPOPT
# iteration callback. nlpplan's own stop (sqp's time limit) is told apart by its solver.
USER_STOP = "User_Requested_Stop"


def raise_if_interrupted(err: BaseException) -> None:
    """Raise ``KeyboardInterrupt`` if ``err`` is CasADi's report of one: a Ctrl-C, or a
    ``KeyboardInterrupt`` raised in Python code CasADi called (a callback), reaches Python
    as a ``RuntimeError`` whose text ends in ``KeyboardInterrupt``. An interrupted solve
    is never a result."""
    if "KeyboardInterrupt" in str(err):
        raise KeyboardInterrupt("solve interrupted") from err


# CasADi's warning lines: 'CasADi - <time> WARNING("<text>") [<source>:<line>]'
_CASADI_WARNING = re.compile(r'WARNING\("(.*?)"\)(?: \[[^\]]*\])?')


@contextlib.contextmanager
def casadi_warnings():
    """Keep CasADi's ``WARNING(...)`` lines (NaN in an evaluation, multipliers not
    computed, ...) off stderr during a solve; yields a list that holds their texts on exit.

    CasADi writes them through Python's ``sys.stderr``, so redirecting it catches them;
    anything else written meanwhile is passed on to the real stderr unchanged. The solver
    reports them in its message (``with_warnings``): the status already says what happened.
    """
    buf = io.StringIO()
    found: list[str] = []
    try:
        with contextlib.redirect_stderr(buf):
            yield found
    finally:
        rest = []
        for line in buf.getvalue().splitlines(keepends=True):
            m = _CASADI_WARNING.search(line)
            if m:
                text = m.group(1)  # "<solver>:nlp_grad_f failed: ..." -> "nlp_grad_f ..."
                found.append((text.split(":", 1)[1] if ":nlp_" in text else text)
                             .strip().rstrip("."))
            else:
                rest.append(line)
        if rest:
            sys.stderr.write("".join(rest))


def with_warnings(message: str, warned: list[str]) -> str:
    """``message`` with the first CasADi warning of the solve and how many there were."""
    if not warned:
        return message
    more = f"; {len(warned) - 1} more" if len(warned) > 1 else ""
    return f"{message} (CasADi warned: {warned[0]}{more})"


def check_choice(option: str, value, choices, key: str | None = None) -> None:
    """Raise ``SolverError`` naming ``option`` and the valid ``choices`` if ``value`` is not
    one (``key``: the error's, the argument ``option`` names)."""
    if value not in choices:
        raise SolverError(f"{option} must be one of {tuple(choices)}, got {value!r}", key=key)


def choice(default: str, choices: tuple, doc: str = ""):
    """Field of an ``OwnedOptions``: one of ``choices``."""
    return field(default=default, metadata={"choices": tuple(choices), "doc": doc})


def positive(default: float, doc: str = ""):
    """Field of an ``OwnedOptions``: a finite number > 0 (stored as float)."""
    return field(default=default, metadata={"choices": float, "doc": doc})


@dataclass(frozen=True)
class OwnedOptions:
    """Base of a solver's own options (frozen dataclasses whose fields are ``choice`` or
    ``positive``)."""

    @classmethod
    def of(cls, solver: str, options: Mapping | None = None, exclude: tuple[str, ...] = ()):
        """The options of ``solver`` from a ``solver.options`` mapping, defaults filled in.

        ``exclude``: fields not valid in this use (they keep their defaults). Raises
        ``SolverError`` for an unknown key or a bad value, naming the option and the valid
        keys or values.
        """
        options = dict(options or {})
        valid = [f for f in fields(cls) if f.name not in exclude]
        unknown = sorted(set(options) - {f.name for f in valid})
        if unknown:
            raise SolverError(f"SolverOptions.options for {solver}: unknown option(s) "
                              f"{unknown}; valid options are {sorted(f.name for f in valid)}",
                              key="SolverOptions.options")
        values = {}
        for f in valid:
            if f.name not in options:
                continue
            value, name = options[f.name], f"SolverOptions.options.{f.name}"
            if f.metadata["choices"] is float:
                ok = isinstance(value, (int, float)) and not isinstance(value, bool)
                if not (ok and math.isfinite(value) and value > 0):
                    raise SolverError(f"{name} must be a number > 0, got {value!r}",
                                      key="SolverOptions.options")
                value = float(value)
            else:
                check_choice(name, value, f.metadata["choices"], key="SolverOptions.options")
            values[f.name] = value
        return cls(**values)

    @classmethod
    def defaults(cls) -> dict:
        """``{option: default}`` of every field."""
        return {f.name: f.default for f in fields(cls) if f.default is not MISSING}


class Solver(ABC):
    """A solver of one ``Problem`` (``ViewPathProblem`` or a compiled one); built once,
    ``solve`` called many times. ``config``: its ``SolverOptions``."""

    name = ""
    hessians: tuple[str, ...] = ("gauss-newton",)  # valid ``solver.hessian``, default first
    # Whether it keeps hard constraints beyond the ellipsoid bound (hard obstacles,
    # ``camera.max_turn``); the others raise ``SolverError`` on a problem that has them.
    handles_constraints = True

    def __init__(self, problem: Problem, config: SolverOptions):
        self.problem = problem
        self.config = config = SolverOptions.of(config)
        # Called once per iteration with an ``iterations.IterationInfo`` (None: no one
        # follows); True (or a KeyboardInterrupt) stops the solve with ``STOPPED``.
        self.on_iteration: IterationCallback | None = None
        # ``solver.hessian`` unset (None) means this solver's default for the problem.
        self.hessian = config.hessian or self.default_hessian(problem.shape)
        check_choice(f"SolverOptions.hessian (for solver {self.name})", self.hessian,
                     self.hessians, key="SolverOptions.hessian")
        # Gauss-Newton (every solver's "gauss-newton", paper-lm's only) needs |r|^2 = C.
        measure = problem.shape.measure
        if self.hessian == "gauss-newton" and not criteria.has_residual(measure):
            raise SolverError(
                f"solver {self.name} with hessian gauss-newton needs a residual form of the "
                f"measure, and the {measure!r} measure (criterion d-opt) has none "
                "(log det is unbounded below): use solver ipopt with hessian exact or lbfgs, "
                "lm with hessian exact, or sqp with hessian lbfgs", key="criterion")

    @classmethod
    def default_hessian(cls, shape) -> str:
        """The Hessian of an unset ``solver.hessian`` on a problem of ``shape``: the
        solver's first (``hessians[0]``), except ``exact`` where offered when the cameras have
        orientation variables (``shape.n_theta > 0``): at the look-at start every heading
        sits at a maximum of U (negative curvature), which the Gauss-Newton model (a sum of
        gradient outer products, far below the exact curvature in the angles there) does not
        see; with it LM and IPOPT ran into max_iter (benchmarks/orientation_speed.md)."""
        if shape.n_theta and "exact" in cls.hessians:
            return "exact"
        return cls.hessians[0]

    @abstractmethod
    def solve(self, data: ProblemData, w0: np.ndarray | None = None, bound: float = math.inf,
              warm: SolveResult | None = None) -> SolveResult:
        """Minimize ``C`` from ``w0`` subject to the ellipsoid bound ``L = bound``.

        Parameters
        ----------
        data : parameter values of this solve.
        w0 : (3K,) initial free waypoints [scene units]; ``None``: ``warm.w`` if given,
            else the straight path.
        bound : ellipsoid bound ``L`` [scene units]; ``inf`` for none.
        warm : a previous result on a problem of the same shape whose multipliers (or
            damping) are reused; the parameters may have changed.

        Never raises on numerical failure: the status says what happened and ``w`` is the
        best iterate. Calls ``on_iteration`` once per iteration (``iterations``).
        """

    def start_point(self, data: ProblemData, w0, warm: SolveResult | None) -> np.ndarray:
        """Initial waypoints: ``w0``, else the warm result's, else the straight path."""
        if w0 is None:
            w0 = warm.w if warm is not None else self.problem.straight_waypoints(data.start,
                                                                                data.goal)
        w0 = np.asarray(w0, dtype=float).reshape(-1)
        sh = self.problem.shape
        if sh.n_theta and w0.size == 3 * sh.n_free:  # waypoints: cameras start look-at
            w0 = self.problem.initial_variables(w0, data)
        if w0.size != sh.n_variables:
            extra = (f" or {3 * sh.n_free} (the waypoints alone)" if sh.n_theta else "")
            raise SolverError(f"w0 has {w0.size} entries, the problem has "
                              f"{sh.n_variables} (3 per free waypoint, then "
                              f"{sh.n_theta} orientation variables){extra}")
        return w0

    def nlpsol_args(self, data: ProblemData, w0, bound: float, warm: SolveResult | None):
        """Arguments of a CasADi ``nlpsol`` call whose parameter is ``[p; scale]``
        (``ParamLayout.solver_vector``).

        Returns ``(w0, p, c0, scale, args, use_warm)``: the start, the packed parameters
        (numpy: ``Problem.evaluate`` and ``result`` copy them into buffers, no DM), the
        initial cost, the cost scale ``1 / C(w0)``, the call's arguments and whether the
        warm result's multipliers are used (only when their size matches).
        """
        pr = self.problem
        w0 = self.start_point(data, w0, warm)
        p = pr.pack(data)
        c0 = float(pr.evaluate("cost", w0, p)[0][0])
        # 1 / |C(w0)|: a criterion without a lower bound (d-opt) can make C negative.
        scale = 1.0 / abs(c0) if math.isfinite(c0) and c0 != 0 else 1.0
        args = {"x0": w0, "p": ca.DM(pr.layout.solver_vector(p, scale)),
                "lbg": -math.inf, "ubg": pr.constraint_upper(bound)}
        lbx, ubx = pr.variable_bounds()
        if np.isfinite(lbx).any() or np.isfinite(ubx).any():  # the pitch limits
            args["lbx"], args["ubx"] = lbx, ubx
        use_warm = (warm is not None and "lam_g" in warm.extra
                    and np.size(warm.extra["lam_g"]) == pr.n_constraints)
        if use_warm:
            args["lam_g0"] = warm.extra["lam_g"]
            args["lam_x0"] = warm.extra["lam_x"]
        return w0, p, c0, scale, args, use_warm

    def result(self, w, data: ProblemData, p, status: SolveStatus, message: str,
               iterations: int, seconds: float, history, extra=None) -> SolveResult:
        """Assemble a ``SolveResult``, evaluating the cost terms at ``w``; a non-finite
        iterate is reported as such instead of raised. An interrupt that a callback of the
        solve kept (``errors.defer_interrupt``) is raised here: never a result."""
        raise_deferred_interrupt()
        w = np.asarray(w, dtype=float).reshape(-1)
        terms = [float(v[0]) for v in self.problem.evaluate("cost", w, p)]
        if not (np.all(np.isfinite(w)) and all(math.isfinite(v) for v in terms)):
            status = SolveStatus.NONFINITE
        return SolveResult(
            w=w, path=self.problem.path(w, data.start, data.goal), cost=terms[0],
            uncertainty=terms[1], path_cost=terms[2], obstacle_cost=terms[3], status=status,
            message=message, iterations=int(iterations), solve_time_s=float(seconds),
            history=[float(h) for h in history], solver=self.name, extra=extra or {},
            rotations=self.problem.rotations(w, data) if w.size == self.problem.n_variables
            else None,
        )
