"""Sweeps: every combination of ``sweep: {dotted.key: [values]}``, on a chosen backend.

Backends: in this process (``workers=1``), a local process pool (``workers > 1``) or an
existing Dask cluster (``dask="tcp://host:port"``, the optional extra ``nlpplan[dask]``).
Each grid point is one independent ``runs.run_one`` of a config that carries its own
seed, so the numbers do not depend on the backend or on the order runs finish in; results
are returned in grid order. A failed run is recorded with its error and the sweep goes on.

A sweep of receding-horizon runs also gets a ``table``: one row per grid point with the
means over trials and 95% intervals of the Table 1 quantities (see ``receding_table``).
"""

from __future__ import annotations

import itertools
import math
import multiprocessing
import signal
import sys
import time
import traceback
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed

from nlpplan.app.config import config_from_dict
from nlpplan.app.interrupts import reraise_pending
from nlpplan.app.runs import run_one
from nlpplan.errors import ConfigError, MissingExtraError

QUANTITIES = ("relative_error", "reconstruction_error")
DASK_CONNECT_TIMEOUT_S = 30.0  # how long to wait for the Dask scheduler [s]
TRACEBACK_FRAMES = 3  # innermost frames of a failed grid point's traceback kept in its entry
ERROR_CELL_CHARS = 160  # longest error message in a table cell
WORKER_JOIN_S = 5.0  # how long a terminated pool worker may take to exit before a kill [s]
# Most grid points of one sweep: each is a full run, and the grid and its results are held
# in memory (a few KB each); a larger grid is refused before anything is built.
MAX_GRID_POINTS = 100_000


def grid_size(sweep) -> int:
    """Number of grid points of a ``sweep`` section (the product of its list lengths),
    without building the grid; ``ConfigError`` above ``MAX_GRID_POINTS``."""
    sizes = {k: len(v) for k, v in sweep.items()}
    total = math.prod(sizes.values())
    if total > MAX_GRID_POINTS:
        parts = " x ".join(f"{n} ({k})" for k, n in sizes.items())
        raise ConfigError(f"sweep: {total:.3g} grid points ({parts}) is more than the "
                          f"{MAX_GRID_POINTS} one sweep may have; split it into several "
                          "sweeps or give fewer values")
    return total


def sweep_grid(sweep) -> list[dict]:
    """All combinations of a ``sweep: {dotted.key: [values]}`` section, in key order (the
    last key varies fastest); ``ConfigError`` for more than ``MAX_GRID_POINTS`` (checked
    before anything is built)."""
    grid_size(sweep)
    keys = list(sweep)
    combos = itertools.product(*(sweep[k] for k in keys))
    return [dict(zip(keys, combo, strict=True)) for combo in combos]


def grid_configs(cfg) -> list[tuple[dict, object]]:
    """``(overrides, config)`` of every grid point; the configs have no sweep."""
    return [(o, cfg.with_overrides({**o, "sweep": {}})) for o in sweep_grid(cfg.sweep)]


def run_payload(payload: tuple[dict, str]) -> dict:
    """Run one grid point from ``(config dict, base_dir)``: what a worker receives (plain
    data pickles the same under every backend). Any exception becomes an ``error`` entry."""
    data, base_dir = payload
    try:
        return run_one(config_from_dict(data, base_dir=base_dir))
    except Exception as err:  # a sweep records every failure and goes on
        reraise_pending()  # but an interrupt (even one a library turned into an error) stops it
        return {"error": f"{type(err).__name__}: {err}",
                "traceback": traceback.format_exc(limit=-TRACEBACK_FRAMES)}


class Progress:
    """A one-line progress bar on stderr: redrawn in place on a terminal, one line per
    finished run otherwise (logs)."""

    def __init__(self, total: int, enabled: bool = True, stream=None, width: int = 30):
        self.total, self.done, self.failed = total, 0, 0
        self.stream = stream or sys.stderr
        self.enabled = enabled and total > 0
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.width = width
        self.t0 = time.perf_counter()

    def update(self, failed: bool) -> None:
        self.done += 1
        self.failed += int(failed)
        if not self.enabled:
            return
        filled = round(self.width * self.done / self.total)
        bar = "#" * filled + "." * (self.width - filled)
        fail = f", {self.failed} failed" if self.failed else ""
        line = (f"sweep [{bar}] {self.done}/{self.total} runs{fail}, "
                f"{time.perf_counter() - self.t0:.1f} s")
        end = "" if self.tty and self.done < self.total else "\n"
        try:
            self.stream.write(("\r" if self.tty else "") + line + end)
            self.stream.flush()
        except (BrokenPipeError, ValueError):  # a closed pipe: the bar ends, the sweep goes on
            self.enabled = False


def _sequential(payloads, on_done: Callable[[int, dict], None]) -> None:
    for i, payload in enumerate(payloads):
        on_done(i, run_payload(payload))


def _worker_init() -> None:
    """A pool worker leaves SIGINT to the parent (a terminal's Ctrl-C reaches the whole
    process group): the parent stops the sweep and terminates the workers."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)


def _terminate(pool: ProcessPoolExecutor) -> None:
    """Cancel what has not started and end the running workers now: ``shutdown`` alone
    would wait for each running grid point to finish."""
    workers = list((getattr(pool, "_processes", None) or {}).values())
    pool.shutdown(wait=False, cancel_futures=True)
    for proc in workers:
        proc.terminate()
    for proc in workers:
        proc.join(WORKER_JOIN_S)
        if proc.is_alive():
            proc.kill()
            proc.join(WORKER_JOIN_S)


def _process_pool(payloads, workers: int, on_done: Callable[[int, dict], None]) -> None:
    # spawn: fresh interpreters, no CasADi or BLAS state (threads, locks) inherited by fork
    ctx = multiprocessing.get_context("spawn")
    pool = ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=_worker_init)
    try:
        futures = {pool.submit(run_payload, p): i for i, p in enumerate(payloads)}
        for fut in as_completed(futures):
            on_done(futures[fut], _outcome(fut))
    except BaseException:
        _terminate(pool)
        raise
    pool.shutdown(wait=True)


def _dask(payloads, address: str, on_done: Callable[[int, dict], None]) -> None:
    try:
        from distributed import Client
        from distributed import as_completed as dask_completed
    except ImportError:
        raise MissingExtraError("--dask needs the optional extra: pip install 'nlpplan[dask]' "
                                "(dask[distributed])") from None
    try:
        client = Client(address, timeout=DASK_CONNECT_TIMEOUT_S)
    except (OSError, TimeoutError) as err:
        raise ConfigError(f"--dask {address}: cannot connect to the scheduler ({err})") from None
    try:
        futures = client.map(run_payload, payloads, pure=False)
        index = {f.key: i for i, f in enumerate(futures)}
        try:
            for fut in dask_completed(futures):
                on_done(index[fut.key], _outcome(fut))
        except BaseException:
            client.cancel(futures, force=True)  # an interrupt stops the cluster's tasks too
            raise
    finally:
        client.close()


def _outcome(fut) -> dict:
    """A future's result; a lost worker or pickling failure becomes an ``error`` entry."""
    try:
        return fut.result()
    except Exception as err:  # whatever went wrong is recorded, the sweep goes on
        reraise_pending()  # a worker lost to the signal that stops us is not a failure
        return {"error": f"{type(err).__name__}: {err}"}


def run_grid(cfg, workers: int = 1, dask: str | None = None,
             progress: bool | None = None) -> list[dict]:
    """Run every grid point of ``cfg.sweep``.

    Parameters
    ----------
    cfg : nlpplan.app.config.Config with a non-empty ``sweep``.
    workers : local processes (1: in this process); ignored with ``dask``.
    dask : address of an existing Dask scheduler, e.g. ``"tcp://127.0.0.1:8786"``.
    progress : progress bar on stderr; ``None``: when stderr is a terminal.

    Returns
    -------
    list of ``{"overrides", "result"}`` in grid order; a failed run's result is
    ``{"error": "Type: message", ...}``.
    """
    if int(workers) < 1:
        raise ConfigError(f"--workers must be >= 1, got {workers}")
    grid = grid_configs(cfg)
    payloads = [(sub.to_dict(), sub.base_dir) for _, sub in grid]
    results: list[dict | None] = [None] * len(grid)
    bar = Progress(len(grid), sys.stderr.isatty() if progress is None else progress)

    def on_done(i: int, result: dict) -> None:
        results[i] = result
        bar.update("error" in result)

    if dask:
        _dask(payloads, dask, on_done)
    elif int(workers) == 1 or len(grid) == 1:
        _sequential(payloads, on_done)
    else:
        _process_pool(payloads, min(int(workers), len(grid)), on_done)
    return [{"overrides": o, "result": r} for (o, _), r in zip(grid, results, strict=True)]


def _short_names(keys: Sequence[str]) -> dict[str, str]:
    """Column names of swept keys: the last dotted part unless two keys share it."""
    last = [k.split(".")[-1] for k in keys]
    return {k: (s if last.count(s) == 1 else k) for k, s in zip(keys, last, strict=True)}


def receding_table(runs: list[dict]) -> list[dict]:
    """Table 1: one row per grid point of a receding-horizon sweep.

    Each row has the swept values under their short names (``alpha`` for ``cost.alpha``),
    ``overrides``, ``trials``, and ``optimized`` / ``straight`` each holding
    ``relative_error`` and ``reconstruction_error`` (means over trials) and their 95%
    intervals ``relative_error_ci95`` / ``reconstruction_error_ci95`` (``None`` for one
    trial), and ``ratio`` (optimized mean / straight mean). A failed run's row has ``error``.
    """
    rows = []
    for run in runs:
        names = _short_names(list(run["overrides"]))
        row = {names[k]: v for k, v in run["overrides"].items()}
        row["overrides"] = run["overrides"]
        rec = run["result"].get("receding")
        if rec is None:
            row["error"] = run["result"].get("error", "no receding-horizon result")
            rows.append(row)
            continue
        row["trials"] = rec["trials"]
        for mode in ("optimized", "straight"):
            r = rec[mode]
            row[mode] = {**{q: r["mean"][q] for q in QUANTITIES},
                         **{f"{q}_ci95": r["ci95"][q] for q in QUANTITIES}}
        row["ratio"] = {q: row["optimized"][q] / row["straight"][q] for q in QUANTITIES}
        rows.append(row)
    return rows


def _num(x) -> str:
    return "-" if x is None or not math.isfinite(x) else f"{x:.4g}"


def _cell(entry: dict, q: str) -> str:
    ci = entry.get(f"{q}_ci95")
    text = _num(entry[q])
    return text + (f" [{_num(ci[0])}, {_num(ci[1])}]" if ci else "")


def table_markdown(rows: list[dict], title: str = "") -> str:
    """Markdown of ``receding_table`` rows: means with 95% intervals, and the ratios."""
    if not rows:
        return ""
    keys = list(rows[0]["overrides"])
    names = _short_names(keys)
    cols = [names[k] for k in keys]
    head = cols + ["optimized rel. err.", "optimized rec. err.", "straight rel. err.",
                   "straight rec. err.", "ratio rel.", "ratio rec."]
    lines = [f"{title}\n" if title else "", "| " + " | ".join(head) + " |",
             "|" + "---|" * len(head)]
    for row in rows:
        vals = [f"{row[c]:g}" if isinstance(row[c], float) else str(row[c]) for c in cols]
        if "error" in row:
            # one line of the message, without the pipes that would split the cell
            first = (str(row["error"]).strip().splitlines() or [""])[0].replace("|", "/")
            cells = vals + [f"failed: {first[:ERROR_CELL_CHARS]}"] + [""] * 5
            lines.append("| " + " | ".join(cells) + " |")
            continue
        o, s, r = row["optimized"], row["straight"], row["ratio"]
        vals += [_cell(o, "relative_error"), _cell(o, "reconstruction_error"),
                 _cell(s, "relative_error"), _cell(s, "reconstruction_error"),
                 _num(r["relative_error"]), _num(r["reconstruction_error"])]
        lines.append("| " + " | ".join(vals) + " |")
    trials = sorted({row["trials"] for row in rows if "trials" in row})
    over = f"over {', '.join(str(t) for t in trials)} noise trials" if trials else "over trials"
    note = (f"\nMeans {over}, 95% Student-t intervals of the mean in brackets; ratio = "
            "optimized / straight. Relative error U_final / U_0, reconstruction error "
            "(1/N) sum |X - X_true| [scene units].\n")
    return "\n".join(line for line in lines if line) + "\n" + note
