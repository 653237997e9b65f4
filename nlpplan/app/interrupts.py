"""SIGINT and SIGTERM: raised as exceptions so that every cleanup runs, and remembered.

The command line installs the handlers (``handled``): SIGINT raises ``KeyboardInterrupt``,
SIGTERM raises ``nlpplan.errors.Terminated``; both remember the signal. Code that catches
broad exceptions to record a failure and go on (a failed sweep point, a failed solve) calls
``reraise_pending`` first: an interrupt that a library turned into another exception (CasADi
converts an exception raised inside its C++ code into ``TypeError``/``RuntimeError``) then
still stops the run instead of being recorded as a failure. ``deferred`` holds both signals
off for a few file renames, so an interrupt never splits an output swap. A signal that
arrives while CasADi runs a Python callback (the point kernels, the numpy pose coupling,
the iteration callback) is kept (``errors.defer_interrupt``) and raised when the solve
returns.
"""

from __future__ import annotations

import contextlib
import signal
import threading

from nlpplan.errors import Terminated, defer_interrupt

__all__ = ["EXIT_CODES", "deferred", "handled", "pending", "reraise_pending"]

SIGNALS = (signal.SIGINT, signal.SIGTERM)
# Exit status of an interrupted command: 128 + the signal number, as a shell reports it.
EXIT_CODES = {signal.SIGINT: 130, signal.SIGTERM: 143}

_pending: list[int] = []  # signals received since ``handled`` was entered


def _on_signal(signum, frame) -> None:
    _pending.append(signum)
    exc = KeyboardInterrupt() if signum == signal.SIGINT else Terminated()
    if _in_casadi_callback(frame):
        # raised into CasADi's C++ it prints a traceback and fails the evaluation: kept
        # instead, the solver raises it when the solve returns (``Solver.result``) and the
        # planner's interrupt check before the next solve (``reraise_pending``)
        defer_interrupt(exc)
        return
    raise exc


def _in_casadi_callback(frame) -> bool:
    """Whether ``frame`` (or a frame it was called from) evaluates a ``casadi.Callback``:
    Python called back from a CasADi Function, e.g. the point kernels inside IPOPT. The
    signal can arrive before the callback's own guard (its first instruction)."""
    import casadi as ca

    while frame is not None:
        if isinstance(frame.f_locals.get("self"), ca.Callback):
            return True
        frame = frame.f_back
    return False


def pending() -> int | None:
    """The first signal received under ``handled``, or None."""
    return _pending[0] if _pending else None


def reraise_pending() -> None:
    """Raise the interrupt of a signal already received (else nothing)."""
    sig = pending()
    if sig is not None:
        raise KeyboardInterrupt if sig == signal.SIGINT else Terminated()


@contextlib.contextmanager
def handled():
    """SIGINT -> ``KeyboardInterrupt``, SIGTERM -> ``Terminated`` inside the block (main
    thread only; elsewhere the block runs unchanged); the previous handlers are restored."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    _pending.clear()
    previous = {s: signal.signal(s, _on_signal) for s in SIGNALS}
    try:
        yield
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)


@contextlib.contextmanager
def deferred():
    """SIGINT and SIGTERM are held (delivered when the block ends) inside the block: for the
    renames that swap an output folder and the removal of a temporary one."""
    old = signal.pthread_sigmask(signal.SIG_BLOCK, SIGNALS)
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, old)
