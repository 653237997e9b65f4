"""What every solver returns, and the interface they share."""

from __future__ import annotations

import enum
import math
from abc import ABC, abstractmethod
from dataclasses import dataclass, field

import numpy as np

from ..problem import ProblemData, ViewPathProblem


class SolveStatus(str, enum.Enum):
    """Outcome of a solve, in words (the value is what ``result.json`` stores)."""

    SUCCESS = "success"
    ACCEPTABLE = "acceptable"  # converged to the solver's relaxed tolerance
    MAX_ITER = "max_iter"  # stopped by solver.max_iter: the best iterate is returned
    TIME_LIMIT = "time_limit"  # stopped by solver.time_limit: the best iterate is returned
    INFEASIBLE = "infeasible"
    NONFINITE = "nonfinite"  # a NaN or infinity appeared: the last finite iterate is returned
    FAILED = "failed"

    @property
    def converged(self) -> bool:
        return self in (SolveStatus.SUCCESS, SolveStatus.ACCEPTABLE)


@dataclass
class SolveResult:
    """Result of one solve.

    Attributes
    ----------
    w : (3K,) free waypoints [scene units]; path : (M, 3) start to goal.
    cost, uncertainty, path_cost, obstacle_cost : C, U, D, Phi at ``w`` (smooth visibility,
        the minimized cost).
    status : SolveStatus; message : the backend's own status text.
    iterations : iterations taken; solve_time_s : wall time [s].
    history : cost after each iteration (C, unscaled).
    solver : solver name; extra : backend data (multipliers for warm starts, ...).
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

    def summary(self) -> dict:
        """JSON-ready dict of the scalar fields."""
        return {
            "solver": self.solver, "status": self.status.value, "message": self.message,
            "iterations": self.iterations, "solve_time_s": self.solve_time_s,
            "cost": self.cost, "uncertainty": self.uncertainty, "path_cost": self.path_cost,
            "obstacle_cost": self.obstacle_cost,
        }


class Solver(ABC):
    """A solver of one ``ViewPathProblem``; built once, ``solve`` called many times."""

    name = ""

    def __init__(self, problem: ViewPathProblem, config):
        self.problem = problem
        self.config = config

    @abstractmethod
    def solve(self, data: ProblemData, w0: np.ndarray, bound: float = math.inf,
              warm: SolveResult | None = None) -> SolveResult:
        """Minimize ``C`` from ``w0`` subject to the ellipsoid bound ``L = bound``.

        ``warm``: a previous result on a problem of the same shape whose multipliers may be
        reused (the parameters may have changed).
        """

    def result(self, w, data: ProblemData, p, status: SolveStatus, message: str,
               iterations: int, seconds: float, history, extra=None) -> SolveResult:
        """Assemble a ``SolveResult``, evaluating the cost terms at ``w``; a non-finite
        iterate is reported as such instead of raised."""
        w = np.asarray(w, dtype=float).reshape(-1)
        terms = [float(v) for v in self.problem.cost(w, p)]
        if not (np.all(np.isfinite(w)) and all(math.isfinite(v) for v in terms)):
            status = SolveStatus.NONFINITE
        return SolveResult(
            w=w, path=self.problem.path(w, data.start, data.goal), cost=terms[0],
            uncertainty=terms[1], path_cost=terms[2], obstacle_cost=terms[3], status=status,
            message=message, iterations=int(iterations), solve_time_s=float(seconds),
            history=[float(h) for h in history], solver=self.name, extra=extra or {},
        )
