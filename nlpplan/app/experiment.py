"""Experiments: one config -> scene, plan, straight-path comparison, output folder.

``run(cfg, out_dir)`` is what ``nlpplan run`` calls. The output folder is written
atomically: everything goes to a temporary sibling folder that is renamed at the end, so an
interrupted or failed run leaves no half result (``output.atomic_dir``). One run is
``runs.plan_scene``; sweeps run on the backends of ``sweep``.
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

import numpy as np

from nlpplan.app.output import atomic_dir, json_safe
from nlpplan.app.runs import expected_information, plan_scene, run_one
from nlpplan.app.sweep import receding_table, run_grid, sweep_grid, table_markdown
from nlpplan.model.information import matrix_from_sym3
from nlpplan.scenes.scene import Scene, build_scene, interest_point

__all__ = ["atomic_dir", "expected_information", "json_safe", "plan_scene", "run", "run_one",
           "run_sweep", "sweep_grid"]


def run_sweep(cfg, workers: int = 1, dask: str | None = None,
              progress: bool | None = None) -> dict:
    """Every grid point of ``cfg.sweep`` on the chosen backend (``sweep.run_grid``):
    ``{"name", "sweep": [{"overrides", "result"}, ...], "failed", "sweep_time_s"}``, and
    ``table`` (``sweep.receding_table``) when the runs fly the receding horizon."""
    t0 = time.perf_counter()
    runs = run_grid(cfg, workers=workers, dask=dask, progress=progress)
    result = {"name": cfg.name, "sweep": runs,
              "failed": sum("error" in r["result"] for r in runs),
              "sweep_time_s": time.perf_counter() - t0}
    if cfg.receding.enabled:
        result["table"] = receding_table(runs)
    return result


def _write_scene(path: Path, scene: Scene, interest, cfg=None, result=None) -> None:
    """``scene.npz``: the scene and, for the plans of ``result``, what recomputes U with
    the hard visibility test: ``path_<plan>`` (M x 3), ``rotations_<plan>`` (M x 3 x 3,
    world-to-camera), ``intrinsics`` (fx, fy, cx, cy, width, height, k1, k2) and
    ``sigma`` [px]."""
    arrays = {"points": scene.points, "prior": matrix_from_sym3(scene.prior),
              "history": scene.history, "interest": np.asarray(interest, float)}
    for plan in ("optimized", "straight"):
        rep = (result or {}).get(plan) or {}
        if "rotations" in rep:
            arrays[f"path_{plan}"] = np.asarray(rep["path"], float)
            arrays[f"rotations_{plan}"] = np.asarray(rep["rotations"], float)
    if cfg is not None:
        intr = cfg.camera.intrinsics()
        arrays["intrinsics"] = np.array([intr.fx, intr.fy, intr.cx, intr.cy, intr.width,
                                         intr.height, intr.k1, intr.k2])
        arrays["sigma"] = np.float64(cfg.camera.sigma)
    if scene.points_true is not None:
        arrays["points_true"] = scene.points_true
    np.savez(path, **arrays)


def default_out_dir(cfg) -> Path:
    return Path(cfg.output.dir) if cfg.output.dir else Path("runs") / cfg.name


def run(cfg, out_dir: str | os.PathLike | None = None, workers: int = 1,
        dask: str | None = None, progress: bool | None = None, rerun=None) -> dict:
    """Run the experiment of ``cfg`` and write its folder (``result.json``, ``scene.npz``,
    figures). Returns the result dict.

    A sweep runs every grid point on ``workers`` local processes or the Dask scheduler at
    ``dask`` (``progress``: bar on stderr, default when it is a terminal); a failed grid
    point is recorded with its error and the sweep goes on. A receding-horizon sweep also
    writes its table as ``<name>.md`` and, with figures, ``paths.png`` (the paths flown).
    ``rerun``: also write a rerun recording of a single run to that ``.rrd`` file
    (``viz.record_run``; extra ``nlpplan[viz]``)."""
    out = Path(out_dir) if out_dir is not None else default_out_dir(cfg)
    with atomic_dir(out) as tmp:
        if cfg.sweep:
            result = run_sweep(cfg, workers=workers, dask=dask, progress=progress)
            if "table" in result:
                (tmp / f"{cfg.name}.md").write_text(table_markdown(result["table"],
                                                                   f"# {cfg.name}"))
                if cfg.output.figures:
                    from nlpplan.app.plotting import write_sweep_figures

                    result["figures"] = write_sweep_figures(cfg, result, tmp)
        else:
            scene = build_scene(cfg)
            frames: list = []
            result = plan_scene(cfg, scene, frames)
            interest = interest_point(cfg.path.interest, scene.points)
            _write_scene(tmp / "scene.npz", scene, interest, cfg, result)
            if rerun is not None:
                from nlpplan.app.viz import record_run

                record_run(cfg, scene, result, frames, rerun)
            if cfg.output.figures:
                from nlpplan.app.plotting import write_receding_figure, write_run_figures

                result["figures"] = write_run_figures(cfg, scene, result, tmp)
                if frames:
                    result["figures"] += write_receding_figure(cfg, scene, frames, tmp)
        result["config"] = cfg.to_dict()
        with open(tmp / "result.json", "w") as f:
            json.dump(json_safe(result), f, indent=2, allow_nan=False)
    return result


