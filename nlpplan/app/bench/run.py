"""``run_bench``: the whole benchmark of ``nlpplan bench``, written to ``bench.json``,
``bench.md`` and ``scaling.png``.
"""

from __future__ import annotations

import contextlib
import gc
import json
import os
import sys
import time
from pathlib import Path

from nlpplan.app.bench.grid import FULL, HISTORY, QUICK, methods
from nlpplan.app.bench.kernels import bench_kernels, kernels_markdown
from nlpplan.app.bench.report import acceptance, markdown, plot
from nlpplan.app.bench.runner import Runner, colmap_rows
from nlpplan.app.bench.timing import machine_info
from nlpplan.app.output import atomic_files, check_target, json_safe
from nlpplan.app.progress import compile_estimate_s


def default_colmap() -> Path | None:
    """``data/lund_door`` below the working directory, if it is there."""
    p = Path("data") / "lund_door"
    return p if (p / "points3D.txt").is_file() else None


def default_out_dir() -> Path:
    """A new run folder ``runs/bench-<UTC date and time>``: a benchmark never writes into
    the committed ``benchmarks/`` records unless asked (``--out benchmarks``)."""
    return Path("runs") / time.strftime("bench-%Y%m%d-%H%M%S", time.gmtime())


def run_bench(quick: bool = True, out_dir: str | os.PathLike | None = None,
              colmap: str | os.PathLike | None = None, seed: int = 0, grid: dict | None = None,
              method_filter=None, log=None, force: bool = False) -> dict:
    """Run the benchmark and write ``bench.json``, ``bench.md`` and ``scaling.png``.

    Parameters
    ----------
    quick : the acceptance grid (``QUICK``); else ``FULL`` (adds N = 16000, more reps).
    out_dir : folder for the three files (created; other files in it are kept; it must be
        new, empty or hold nlpplan's marker, ``output.check_target``, unless ``force``);
        None: ``default_out_dir()``, a new folder under ``runs/``.
    colmap : COLMAP model folder for the real-scene section; None skips it.
    seed : scene seed.
    grid : overrides of the grid options (``QUICK`` keys; tests use a tiny grid).
    method_filter : optional predicate on ``Method`` (tests).
    log : progress callback (default: stderr).

    Returns
    -------
    ``{"rows", "machine", "setup", "summary", "colmap"}`` as written to ``bench.json``.
    """
    log = log or (lambda msg: print(msg, file=sys.stderr, flush=True))
    with contextlib.suppress(ImportError):  # not on the clock of the first scipy solve
        import scipy.optimize  # noqa: F401
    opts = {**(QUICK if quick else FULL), **(grid or {})}
    out_dir = default_out_dir() if out_dir is None else out_dir
    out = check_target(out_dir, force)  # refused before the long work, written at the end
    machine = machine_info()
    t_start = time.perf_counter()
    points = [(n, opts["m_at"]) for n in opts["n_sweep"]]
    points += [(opts["n_at"], m) for m in opts["m_sweep"] if (opts["n_at"], m) not in points]
    rows, changes, compiled_now = [], {}, False
    for i, (n, m) in enumerate(points):
        elapsed = time.perf_counter() - t_start
        left = f", about {elapsed / i * (len(points) - i):.0f} s left" if i else ""
        log(f"grid point {i + 1}/{len(points)}: N = {n}, M = {m} ({elapsed:.0f} s so far"
            f"{left}; building: a new shape compiles in about "
            f"{compile_estimate_s(m - 2):.0f} s per library)")
        runner = Runner(n, m, opts, seed, log)
        ms = [x for x in methods(runner.compiled is not None)
              if method_filter is None or method_filter(x)]
        rows += runner.run(ms)
        rows += runner.eval_rows()
        changes[f"N={runner.N},M={runner.M}"] = runner.change
        compiled_now |= runner.compiled_now
        del runner
        gc.collect()
    kernels = bench_kernels(opts, seed, log)  # None unless compiled (the kernels table)
    col_info = None
    if colmap is not None:
        log(f"real scene {colmap}")
        col_rows, col_info = colmap_rows(colmap, opts, log)
        rows += col_rows
    setup = {
        "quick": quick, **{k: (list(v) if isinstance(v, tuple) else v) for k, v in opts.items()},
        "scene": f"Figure 2 pass-by (cloud), seed {seed}, {HISTORY} history images from x = 7 "
                 "to 5 m, goal x = -15 m, alpha 0.5e-7, q 3, tight bound, tol 1e-8",
        "warm": "re-solve after one more noisy image from the current camera (bundle "
                "adjustment over all images, prior rebuilt, interest at the new centroid), "
                "from the cold solution with its warm data",
        "warm_change": changes,
        "timing": "wall time of Solver.solve (median over reps, interleaved); excludes the "
                  "scene and the bound; build_s: symbolic problem + compile or cache load + "
                  "solver construction",
        "compiled_this_run": compiled_now,
        "total_s": None,
    }
    with contextlib.suppress(OSError):
        machine["load_average_end"] = list(os.getloadavg())
    setup["total_s"] = time.perf_counter() - t_start
    result = {"rows": rows, "machine": machine, "setup": setup,
              "summary": {"acceptance": acceptance(rows, opts["n_at"], opts["m_at"])},
              "colmap": col_info, "kernels": kernels}
    with atomic_files(out, force=force, kind="bench") as tmp:
        (tmp / "bench.json").write_text(json.dumps(json_safe(result), indent=1,
                                                   allow_nan=False))
        (tmp / "bench.md").write_text(markdown(result) + kernels_markdown(kernels))
        plot(result, tmp / "scaling.png")
    result["out_dir"] = str(out)
    return result
