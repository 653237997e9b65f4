"""An interrupted solve (Ctrl-C) raises KeyboardInterrupt from every solver: never a
SolveResult, never a "failed" status. CasADi turns a KeyboardInterrupt raised in Python
code it calls into IPOPT's User_Requested_Stop or a RuntimeError; both are simulated with
real CasADi callbacks that raise it."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from nlpplan.model.camera import Intrinsics, rotation_numeric
from nlpplan.model.information import information_from_views
from nlpplan.problem import ProblemData, ProblemShape, ViewPathProblem
from nlpplan.solvers import SolverOptions, iterations, make_solver
from nlpplan.solvers import lm as lm_module
from nlpplan.solvers import sqp as sqp_module

INTR = Intrinsics(520.0, 480.0, 310.0, 250.0, 640.0, 480.0)
UP = np.array([0.0, 0.0, 1.0])


@pytest.fixture(scope="module")
def problem():
    return ViewPathProblem(ProblemShape(12, 2, INTR, edge_inset=0.0))


@pytest.fixture(scope="module")
def data():
    rng = np.random.default_rng(0)
    X = rng.uniform([-1.0, 3.0, -0.5], [1.0, 4.0, 0.5], (12, 3))
    c = X.mean(0)
    hist = [np.array([3.0, 0.0, 0.2]), np.array([2.0, 0.0, 0.0])]
    L0 = information_from_views(INTR, X, [rotation_numeric(h, c, UP) for h in hist], hist, 1.0)
    return ProblemData(X, L0, hist[-1], [-3.0, 0.2, 0.1], c, alpha=1e-6, q=2.0)


class _Interrupt(ca.Callback):
    """A CasADi Function of ``n_in`` inputs of the given sparsities that raises
    KeyboardInterrupt on its ``after``-th evaluation (as a Ctrl-C inside CasADi)."""

    def __init__(self, sparsities, after: int = 1, names=None):
        ca.Callback.__init__(self)
        self._sp, self._names, self.after, self.calls = sparsities, names, after, 0
        self.construct("interrupt", {})

    def get_n_in(self):
        return len(self._sp)

    def get_n_out(self):
        return 1

    def get_sparsity_in(self, i):
        return self._sp[i]

    def get_name_in(self, i):
        return self._names[i] if self._names else f"i{i}"

    def get_name_out(self, i):
        return "ret"

    def eval(self, arg):
        self.calls += 1
        if self.calls >= self.after:
            raise KeyboardInterrupt
        return [0]


def test_ipopt_interrupted_in_its_iterations_raises(problem, data, monkeypatch):
    # IPOPT reports a KeyboardInterrupt in its iteration callback (and a Ctrl-C) as
    # User_Requested_Stop; unless the caller's on_iteration asked to stop (the monitor's
    # flag) that status is an interrupt.
    calls = []

    def interrupted(self, arg):
        calls.append(float(arg[1]))
        if len(calls) >= 2:
            raise KeyboardInterrupt
        return [0]

    monkeypatch.setattr(iterations.Monitor, "eval", interrupted)
    solver = make_solver("ipopt", problem, SolverOptions(hessian="gauss-newton"))
    with pytest.raises(KeyboardInterrupt):
        solver.solve(data)
    assert len(calls) == 2  # it did run, and stopped where interrupted


def test_ipopt_user_requested_stop_is_an_interrupt(problem, data, monkeypatch):
    solver = make_solver("ipopt", problem, SolverOptions(hessian="gauss-newton"))
    real = solver._solver(False)

    class Stopped:  # the real solve, its status faked as IPOPT's after a Ctrl-C
        def __call__(self, **args):
            return real(**args)

        def stats(self):
            return {**real.stats(), "return_status": "User_Requested_Stop", "success": False}

    solver._solvers[False] = Stopped()
    with pytest.raises(KeyboardInterrupt):
        solver.solve(data)


def test_sqp_interrupted_in_its_monitor_raises(problem, data, monkeypatch):
    calls = []

    def interrupted(self, arg):
        calls.append(float(arg[1]))
        if len(calls) >= 2:
            raise KeyboardInterrupt
        return [0]

    monkeypatch.setattr(sqp_module.Monitor, "eval", interrupted)
    solver = make_solver("sqp", problem, SolverOptions(name="sqp"))
    with pytest.raises(KeyboardInterrupt):
        solver.solve(data)
    assert len(calls) == 2


def test_sqp_user_stop_without_its_deadline_is_an_interrupt(problem, data, monkeypatch):
    # a callback returning nonzero is sqpmethod's User_Requested_Stop; nlpplan's own stop
    # (the time limit) stays a TIME_LIMIT status, any other is an interrupt
    monkeypatch.setattr(sqp_module.Monitor, "eval", lambda self, arg: [1])
    solver = make_solver("sqp", problem, SolverOptions(name="sqp"))
    with pytest.raises(KeyboardInterrupt):
        solver.solve(data)


def test_sqp_time_limit_stays_a_result(problem, data):
    solver = make_solver("sqp", problem, SolverOptions(name="sqp", time_limit=1e-9))
    assert solver.solve(data).status.value == "time_limit"


@pytest.mark.parametrize("name", ["lm", "paper-lm"])
def test_damped_solvers_interrupted_inside_casadi_raise(name, problem, data, monkeypatch):
    boom = _Interrupt([ca.Sparsity.dense(1, 1)], after=3)
    real = lm_module.levenberg_marquardt

    def wrapped(normal, cost, *args, **kw):
        def cost_interrupted(x):  # the cost goes through a CasADi Function that is stopped
            boom(ca.DM(0.0))
            return cost(x)
        return real(normal, cost_interrupted, *args, **kw)

    monkeypatch.setattr(lm_module, "levenberg_marquardt", wrapped)
    if name == "paper-lm":
        from nlpplan.solvers import paper_lm
        monkeypatch.setattr(paper_lm, "levenberg_marquardt", wrapped)
    solver = make_solver(name, problem, SolverOptions(name=name))
    with pytest.raises(KeyboardInterrupt):
        solver.solve(data)
    assert boom.calls == 3
    # CasADi's report of it is a RuntimeError naming KeyboardInterrupt: confirm the premise
    with pytest.raises(RuntimeError, match="KeyboardInterrupt"):
        boom(ca.DM(0.0))


def test_a_signal_inside_a_casadi_callback_is_kept_for_the_solver():
    """The signal handler raises its interrupt in plain Python, but keeps it while CasADi
    runs a Python callback (raised into CasADi's C++ it would print a traceback and fail
    the evaluation): the callback's Function returns its value and the solver's result
    raises the kept interrupt."""
    import signal
    import sys

    from nlpplan.app import interrupts
    from nlpplan.errors import Terminated, raise_deferred_interrupt

    class Twice(ca.Callback):
        def __init__(self):
            ca.Callback.__init__(self)
            self.construct("twice", {})

        def get_n_in(self):
            return 1

        def get_n_out(self):
            return 1

        def eval(self, arg):
            interrupts._on_signal(signal.SIGTERM, sys._getframe())  # as if it arrived here
            return [2 * arg[0]]

    f = Twice()
    interrupts._pending.clear()
    assert float(f(ca.DM(3.0))) == 6.0
    assert interrupts.pending() == signal.SIGTERM
    with pytest.raises(Terminated):
        raise_deferred_interrupt()
    raise_deferred_interrupt()  # kept once
    with pytest.raises(KeyboardInterrupt):
        interrupts._on_signal(signal.SIGINT, sys._getframe())
    interrupts._pending.clear()
