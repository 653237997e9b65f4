"""Measuring: wall and CPU time per call, peak resident memory, the machine, and the
``scipy.optimize.least_squares`` baseline with its time cap.
"""

from __future__ import annotations

import contextlib
import math
import os
import platform
import resource
import statistics
import sys
import time

import casadi as ca
import numpy as np

# Batches of ``time_per_call``: their number, and the shortest wall time of one call
# assumed [s] (a guard against a zero clock difference).
TIMING_BATCHES = 5
MIN_CALL_S = 1e-7

def rss_reset() -> bool:
    """Reset the kernel's peak-RSS mark of this process (Linux >= 4.0); False if not."""
    try:
        with open("/proc/self/clear_refs", "w") as f:
            f.write("5")
        return True
    except OSError:
        return False


def rss_peak_mb() -> float:
    """Peak resident memory [MB]: ``VmHWM`` since the last reset, else ``ru_maxrss``."""
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return peak / (1024.0 * 1024.0) if sys.platform == "darwin" else peak / 1024.0


def median(values):
    values = [v for v in values if v is not None]
    return float(statistics.median(values)) if values else None


def time_per_call(f, min_time: float = 0.2, max_calls: int = 2000) -> tuple[float, int]:
    """Median time of one call of ``f`` [s] over batches filling ``min_time``; calls made."""
    f()
    t0 = time.perf_counter()
    f()
    one = max(time.perf_counter() - t0, MIN_CALL_S)
    per_batch = max(1, min(max_calls // TIMING_BATCHES, int(min_time / TIMING_BATCHES / one)))
    times = []
    for _ in range(TIMING_BATCHES):
        t0 = time.perf_counter()
        for _ in range(per_batch):
            f()
        times.append((time.perf_counter() - t0) / per_batch)
    return float(statistics.median(times)), TIMING_BATCHES * per_batch + 2


class _Capped(Exception):
    """Raised inside scipy's residual callback at the time cap."""


def scipy_solve(problem, data, w0, time_cap: float) -> dict:
    """``scipy.optimize.least_squares`` with its defaults on the problem's residual.

    Unconstrained: scipy has no ellipsoid constraint (by Theorem 1 the bound is inactive at
    any path cheaper than the straight one). At ``time_cap`` [s] the best point evaluated
    so far is returned with ``capped`` True.
    """
    from scipy.optimize import least_squares

    pd = ca.DM(problem.pack(data))
    res = problem.residual
    best = {"cost": math.inf, "x": np.array(w0, dtype=float)}
    deadline = time.perf_counter() + time_cap

    def fun(x):
        if time.perf_counter() > deadline:
            raise _Capped
        r = np.asarray(res(ca.DM(x), pd)).ravel()
        c = float(r @ r)
        if c < best["cost"]:
            best.update(cost=c, x=np.array(x, dtype=float))
        return r

    t0 = time.perf_counter()
    try:
        sol = least_squares(fun, np.asarray(w0, dtype=float))
        status = "success" if sol.success else f"failed (scipy status {sol.status})"
        x, its, capped = sol.x, int(sol.njev), False
    except _Capped:
        x, its, status, capped = best["x"], None, "time cap", True
    seconds = time.perf_counter() - t0
    cost = float(problem.cost(ca.DM(x), pd)[0])
    return {"w": x, "cost": cost, "iterations": its, "status": status, "capped": capped,
            "seconds": seconds}


def fmt_s(x) -> str:
    """Seconds as ``12.3 ms`` below a second, ``1.23 s`` above; ``-`` for None."""
    if x is None:
        return "-"
    return f"{x * 1e3:.3g} ms" if x < 1 else f"{x:.3g} s"


def machine_info() -> dict:
    """What the numbers were measured on."""
    info = {"python": platform.python_version(), "platform": platform.platform(),
            "machine": platform.machine(), "cores": os.cpu_count(),
            "casadi": ca.__version__, "numpy": np.__version__}
    with contextlib.suppress(AttributeError):
        info["cores_usable"] = len(os.sched_getaffinity(0))
    try:
        with open("/proc/cpuinfo") as f:
            names = [ln.split(":", 1)[1].strip() for ln in f if ln.startswith("model name")]
        if names:
            info["cpu"] = names[0]
    except OSError:
        pass
    try:
        with open("/proc/meminfo") as f:
            info["memory_gb"] = round(int(f.readline().split()[1]) / 1024**2, 1)
    except (OSError, ValueError, IndexError):
        pass
    with contextlib.suppress(ImportError):
        import scipy

        info["scipy"] = scipy.__version__
    from nlpplan.codegen import find_compiler
    from nlpplan.codegen.build import compiler_identity

    cc = find_compiler()
    info["compiler"] = compiler_identity(cc) if cc else None
    with contextlib.suppress(OSError):
        info["load_average_start"] = list(os.getloadavg())
    return info
