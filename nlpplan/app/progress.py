"""Progress of long work on stderr: one line per stage, only when asked or on a terminal.

``Reporter(enabled)``: ``enabled=None`` shows progress when stderr is a terminal (so logs
and pipes stay silent), ``True``/``False`` force it (``--progress`` / ``--quiet``). The
app passes one reporter down; ``note`` is a plain callable, so a lower layer that offers a
``progress`` hook can be given ``reporter.note`` as it is.
"""

from __future__ import annotations

import sys
import time

__all__ = ["Reporter", "as_reporter"]


class Reporter:
    """Lines ``nlpplan: <message> (<elapsed> s)`` on ``stream`` (default stderr) when
    ``enabled``; ``None``: when the stream is a terminal."""

    def __init__(self, enabled: bool | None = None, stream=None):
        self.stream = stream if stream is not None else sys.stderr
        if enabled is None:
            enabled = bool(getattr(self.stream, "isatty", lambda: False)())
        self.enabled = bool(enabled)
        self.t0 = time.perf_counter()

    def note(self, message: str) -> None:
        """Write one progress line (elapsed time since the reporter was made, [s])."""
        if self.enabled:
            try:
                self.stream.write(f"nlpplan: {message} ({time.perf_counter() - self.t0:.1f} "
                                  "s)\n")
                self.stream.flush()
            except (BrokenPipeError, ValueError):  # a closed pipe: progress ends, work goes on
                self.enabled = False


def as_reporter(progress) -> Reporter:
    """A ``Reporter`` from what callers pass: a reporter, or ``True``/``False``/``None``."""
    return progress if isinstance(progress, Reporter) else Reporter(progress)


def compile_estimate_s(waypoints: int, poses: str = "known", backend: str = "casadi") -> float:
    """A rough compile time [s] of one problem shape with K ``waypoints`` on a 2-core
    machine, for progress lines.

    ``backend`` is ``codegen.backend.ProblemBuilder.backend``'s answer. CasADi's generated
    code (``"casadi"``) is unrolled over the cameras, so it grows with K (measured 1.3 s at
    K = 4, 2.6 s at K = 10, 5.4 s at K = 20, hardly more for larger N); the pose-aware
    problem (``poses: estimated``) about 20 times that (configs/localization.yaml, K = 4:
    38 s to a ready problem). The point kernels (``"kernels"``) compile once per K for
    every N, and their per-pair bodies grow with the pairs of cameras: measured 3.1 s at
    K = 4, 12 s at K = 10, 54 s at K = 20 (fit ``0.5 + 0.13 K^2``). ``"vm"`` compiles
    nothing (0).
    """
    k = max(int(waypoints), 1)
    if backend == "vm":
        return 0.0
    if backend == "kernels":
        return 0.5 + 0.13 * k * k
    return (0.6 + 0.24 * k) * (20.0 if poses == "estimated" else 1.0)
