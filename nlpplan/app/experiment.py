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

from nlpplan.app.interrupts import reraise_pending
from nlpplan.app.output import atomic_dir, atomic_output_file, check_recording, json_safe
from nlpplan.app.progress import as_reporter
from nlpplan.app.runs import plan_scene, point_gains, run_one
from nlpplan.app.scene import build_scene
from nlpplan.app.sweep import receding_table, run_grid, sweep_grid, table_markdown
from nlpplan.errors import ResultError
from nlpplan.model.information import matrix_from_sym3
from nlpplan.scenes.scene import Scene, interest_point

__all__ = ["atomic_dir", "check_result", "json_safe", "plan_scene", "run", "run_one",
           "run_sweep", "sweep_grid"]

# The reported numbers of one run that must be finite (else ``check_result`` fails it).
FINITE_KEYS = ("relative_uncertainty", "uncertainty", "path_cost", "cost")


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
    """``scene.npz``: the scene (``history_rotations``: the history cameras' world-to-camera
    rotations, the last the plans' start camera's) and, for the plans of ``result``, what
    recomputes U with
    the hard visibility test: ``path_<plan>`` (M x 3), ``rotations_<plan>`` (M x 3 x 3,
    world-to-camera), ``intrinsics`` (fx, fy, cx, cy, width, height, k1, k2), the camera
    model ``camera_model`` (``camera.CAMERA_MODELS``) with its ``distortion`` coefficients
    in the model's order (``Intrinsics.distortion``: COLMAP's order after fx, fy, cx, cy;
    all of them, e.g. p1, p2 of ``opencv``, k3, k4 of ``opencv_fisheye``) and ``sigma``
    [px]; a plan with the learned visibility model adds the points' ``visibility_params``
    (N x 7, ``visibility_model.POINT_PARAMS``) and ``visibility_globals`` (far_coef,
    axis_coef)."""
    arrays = {"points": scene.points, "prior": matrix_from_sym3(scene.prior),
              "history": scene.history, "history_rotations": scene.history_rotations,
              "interest": np.asarray(interest, float)}
    for plan in ("optimized", "straight"):
        rep = (result or {}).get(plan) or {}
        if "rotations" in rep:
            arrays[f"path_{plan}"] = np.asarray(rep["path"], float)
            arrays[f"rotations_{plan}"] = np.asarray(rep["rotations"], float)
    if (result or {}).get("visibility", {}).get("model") == "learned":
        arrays["visibility_params"] = scene.visibility.params
        arrays["visibility_globals"] = np.array([scene.visibility.far_coef,
                                                 scene.visibility.axis_coef])
    if cfg is not None:
        intr = cfg.camera.intrinsics()
        arrays["intrinsics"] = np.array([intr.fx, intr.fy, intr.cx, intr.cy, intr.width,
                                         intr.height, intr.k1, intr.k2])
        arrays["camera_model"] = np.array(intr.model)
        arrays["distortion"] = np.array(intr.distortion, dtype=float)
        arrays["sigma"] = np.float64(cfg.camera.sigma)
    if scene.points_true is not None:
        arrays["points_true"] = scene.points_true
    np.savez(path, **arrays)


def add_times(cfg, result: dict) -> None:
    """``times`` [s, from 0 at the start, one per path point] and ``duration_s`` of the
    optimized and the straight path (``plan_export.plan_times``, ``cfg.trajectory``)."""
    from nlpplan.app.run_exports import plan_times

    for key in ("optimized", "straight"):
        t = plan_times(cfg, result[key])
        result[key]["times"], result[key]["duration_s"] = t, float(t[-1])


def _export_plan(cfg, scene: Scene, result: dict, gain, uncertainty, folder: Path) -> dict:
    """The exports of ``output.exports`` (``plan_export.write_run_exports``) of the
    optimized plan (``result["optimized"]``, also for a receding run: the first plan) with
    the map's points; a COLMAP scene planned with its model's camera writes that camera as
    it is."""
    from nlpplan.app.run_exports import write_run_exports

    if cfg.rig:  # one camera per rig camera, one image per camera and waypoint
        from nlpplan.app.config.rig import rig_cameras
        from nlpplan.app.rig_export import export_rig_plan

        return export_rig_plan(folder, rig_cameras(cfg), result["optimized"]["path"],
                               result["optimized"]["rotations"], scene.points)
    camera = cfg.camera.intrinsics()
    if cfg.scene.kind == "colmap" and cfg.scene.intrinsics == "model":
        from nlpplan.scenes.colmap_pycolmap import planning_camera_any

        camera = planning_camera_any(cfg.scene.path)
    return write_run_exports(cfg, camera, result, scene.points, gain, uncertainty, folder)


def preflight(cfg) -> None:
    """Refuse, before anything is built or solved, what the run could only fail on later:
    an export that cannot be written (``run_exports.check_exports``) and the receding
    horizon with ``cost.poses: estimated`` without gtsam (its full bundle adjustment,
    extra ``nlpplan[slam]``)."""
    from nlpplan.app.run_exports import check_exports
    from nlpplan.errors import require_extra

    check_exports(cfg)
    if cfg.cost.poses == "estimated" and cfg.receding.enabled:
        require_extra("gtsam", "slam", "the receding horizon with cost.poses: estimated (its "
                      "full bundle adjustment)")


def default_out_dir(cfg) -> Path:
    return Path(cfg.output.dir) if cfg.output.dir else Path("runs") / cfg.name


def run(cfg, out_dir: str | os.PathLike | None = None, workers: int = 1,
        dask: str | None = None, progress: bool | None = None, force: bool = False,
        rerun=None) -> dict:
    """Run the experiment of ``cfg`` and write its folder (``result.json``, ``scene.npz``,
    figures). Returns the result dict.

    A sweep runs every grid point on ``workers`` local processes or the Dask scheduler at
    ``dask`` (``progress``: bar on stderr, default when it is a terminal); a failed grid
    point is recorded with its error and the sweep goes on. A receding-horizon sweep also
    writes its table as ``<name>.md`` and, with figures, ``paths.png`` (the paths flown).

    ``out_dir`` must be new, empty or a folder nlpplan wrote (``output.check_target``; with
    ``force`` any folder), never a file; it is checked before anything runs. ``rerun``: also
    write a rerun recording of a single run to that ``.rrd`` file (``viz.record_run``; extra
    ``nlpplan[viz]``), by the same rules (``output.atomic_output_file``: a file nlpplan did
    not write is replaced only with ``force``, and only by a whole recording)."""
    out = out_dir if out_dir is not None else default_out_dir(cfg)
    with atomic_output_file(rerun, force, inside=out) as rrd, \
            atomic_dir(out, force=force, kind="sweep" if cfg.sweep else "run") as tmp:
        if cfg.sweep:
            preflight(cfg)
            result = run_sweep(cfg, workers=workers, dask=dask,
                               progress=as_reporter(progress).enabled)
            if "table" in result:
                (tmp / f"{cfg.name}.md").write_text(table_markdown(result["table"],
                                                                   f"# {cfg.name}"))
                if cfg.output.figures:
                    from nlpplan.app.plotting import write_sweep_figures

                    result["figures"] = write_sweep_figures(cfg, result, tmp)
        else:
            preflight(cfg)
            report = as_reporter(progress)
            report.note(f"{cfg.name}: building the scene ({cfg.scene.kind})")
            scene = build_scene(cfg)
            frames: list = []
            reports: dict = {}
            result = plan_scene(cfg, scene, frames, report=report.note, reports=reports)
            interest = interest_point(cfg.path.interest, scene.points)
            add_times(cfg, result)
            _write_scene(tmp / "scene.npz", scene, interest, cfg, result)
            gain, uncertainty = point_gains(reports, scene.prior)
            result["exports"] = _export_plan(cfg, scene, result, gain, uncertainty, tmp)
            if rrd is not None:
                from nlpplan.app.viz import record_run

                record_run(cfg, scene, result, frames, rrd)
                check_recording(rrd)
            if cfg.output.figures:
                from nlpplan.app.plotting import write_receding_figure, write_run_figures

                result["figures"] = write_run_figures(cfg, scene, result, tmp, gain=gain)
                if frames:
                    result["figures"] += write_receding_figure(cfg, scene, frames, tmp)
        result["config"] = cfg.to_dict()
        with open(tmp / "result.json", "w") as f:
            json.dump(json_safe(result), f, indent=2, allow_nan=False)
        reraise_pending()  # a signal some library swallowed still leaves no folder
    return result




def check_result(result: dict) -> None:
    """Raise ``ResultError`` (exit status 3) when a finished run is not usable: every grid
    point of a sweep failed, or a reported number of a run (``FINITE_KEYS`` of the optimized
    and the straight path, the prior uncertainty) is not finite. The message names it."""
    if "sweep" in result:
        runs = result["sweep"]
        if runs and result["failed"] == len(runs):
            first = runs[0]["result"]["error"]
            raise ResultError(f"all {len(runs)} sweep points failed (the first: {first}); "
                              "result.json holds every error")
        return
    broken = result["optimized"].get("breaks") or {}
    new = [n for n in broken if n not in (result["straight"].get("breaks") or {})]
    if new:
        raise ResultError(f"{result['name']}: the plan breaks "
                          f"{'; '.join(broken[n] for n in new)}, which the straight path "
                          "keeps; result.json records it (optimized.breaks)")
    values = {"u_prior": result.get("u_prior")}
    for mode in ("optimized", "straight"):
        values.update({f"{mode}.{k}": result[mode].get(k) for k in FINITE_KEYS})
    for name, v in values.items():
        if v is not None and not np.all(np.isfinite(np.asarray(v, dtype=float))):
            raise ResultError(f"{result['name']}: {name} is not finite ({v}); the numbers "
                              "overflow for this config (check cost.q, cost.alpha, scene "
                              "scale); result.json records it as null")
