"""Following a solve iteration by iteration: ``IterationInfo``, the caller's callback and
the CasADi iteration callback of the nlpsol solvers (IPOPT, SQP).

Every solver calls ``Solver.on_iteration(info)`` (when set) once per iteration, the start
included (iteration 0), the returned iterate last. A callback that returns True, or raises
``KeyboardInterrupt``, stops the solve: it ends with ``SolveStatus.STOPPED`` and the last
iterate, never with an exception (``ask_to_stop``).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass

import casadi as ca
import numpy as np


@dataclass(frozen=True)
class IterationInfo:
    """One iteration of a solve.

    solver : the solver's name; iteration : 0 at the start, then one per iteration (LM's
    step attempts, IPOPT's and SQP's iterations), increasing.
    cost : ``C`` of the iterate (unscaled; the smooth visibility the solve minimizes).
    step_norm : ``|x_k - x_(k-1)|`` of the variables (None at the start, and where the
        iterate did not move: a rejected LM step).
    gradient_norm : the max-norm of the projected gradient of ``C``
        (``model.constraints.projected_gradient``) where the solver has it (LM,
        Gauss-Newton, paper-lm) [1 / scene unit]; None for IPOPT and SQP.
    """

    solver: str
    iteration: int
    cost: float
    step_norm: float | None = None
    gradient_norm: float | None = None


IterationCallback = Callable[[IterationInfo], "bool | None"]


def ask_to_stop(callback: IterationCallback | None, info: IterationInfo) -> bool:
    """Whether ``callback`` asks the solve to stop at ``info``: it returned True or raised
    ``KeyboardInterrupt``; False without a callback."""
    if callback is None:
        return False
    try:
        return bool(callback(info))
    except KeyboardInterrupt:
        return True


class Monitor(ca.Callback):
    """The nlpsol ``iteration_callback`` of IPOPT and SQP: records the (scaled) cost of every
    iteration, reports each to the solver's ``on_iteration`` and stops at a deadline
    (``time_limit``, SQP's: IPOPT has its own) or when the callback asks to."""

    def __init__(self, name: str, n_x: int, n_g: int, n_p: int):
        ca.Callback.__init__(self)
        self._sp = {"x": ca.Sparsity.dense(n_x, 1), "f": ca.Sparsity.dense(1, 1),
                    "g": ca.Sparsity.dense(n_g, 1), "lam_x": ca.Sparsity.dense(n_x, 1),
                    "lam_g": ca.Sparsity.dense(n_g, 1), "lam_p": ca.Sparsity.dense(n_p, 1)}
        self.solver = name
        self.reset()
        self.construct(f"{name}_monitor", {})

    def reset(self, time_limit: float | None = None, scale: float = 1.0,
              callback: IterationCallback | None = None, to_w=None) -> None:
        """Before a solve: ``scale`` the cost's (``C = f / scale``), the caller's
        ``callback``, ``to_w`` the problem's variables of the solver's (``Units.to_w``;
        None: the same)."""
        self.objs: list[float] = []
        self.deadline = None if time_limit is None else time.perf_counter() + time_limit
        self.timed_out = False
        self.stopped = False
        self.scale = float(scale)
        self.callback = callback
        self.to_w = to_w
        self._x: np.ndarray | None = None

    def get_n_in(self):
        return ca.nlpsol_n_out()

    def get_n_out(self):
        return 1

    def get_name_in(self, i):
        return ca.nlpsol_out(i)

    def get_name_out(self, i):
        return "ret"

    def get_sparsity_in(self, i):
        return self._sp.get(ca.nlpsol_out(i), ca.Sparsity(0, 0))

    def eval(self, arg):
        self.objs.append(float(arg[1]))
        if self.callback is not None:
            x = np.asarray(arg[0], dtype=float).ravel()
            x = x if self.to_w is None else self.to_w(x)
            step = None if self._x is None else float(np.linalg.norm(x - self._x))
            self._x = x
            cost = self.objs[-1] / self.scale if math.isfinite(self.scale) else self.objs[-1]
            info = IterationInfo(self.solver, len(self.objs) - 1, cost, step)
            if ask_to_stop(self.callback, info):
                self.stopped = True
                return [1]  # nonzero: stop
        if self.deadline is not None and time.perf_counter() >= self.deadline:
            self.timed_out = True
            return [1]
        return [0]
