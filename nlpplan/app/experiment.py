"""Experiments: one config -> scene, plan, straight-path comparison, output folder.

``run(cfg, out_dir)`` is what ``nlpplan run`` calls. The output folder is written
atomically: everything goes to a temporary sibling folder that is renamed at the end, so an
interrupted or failed run leaves no half result. Sweeps run on the backends of ``sweep``.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np

from nlpplan.app.options import planner_options, receding_result
from nlpplan.app.sweep import receding_table, run_grid, sweep_grid, table_markdown
from nlpplan.model.camera import rotation_numeric
from nlpplan.model.information import information_from_views, matrix_from_sym3
from nlpplan.planner import Planner, prior_uncertainty
from nlpplan.scenes.scene import Scene, build_scene, interest_point

__all__ = ["expected_information", "json_safe", "plan_scene", "run", "run_one", "run_sweep",
           "sweep_grid"]


def json_safe(obj):
    """Plain-JSON version of ``obj``: numpy to lists/floats; a non-finite float becomes
    ``None`` (strict JSON has no NaN), so readers see a missing value, not a number."""
    if isinstance(obj, dict):
        return {str(k): json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_safe(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return json_safe(obj.tolist())
    if isinstance(obj, (np.floating, float)):
        return float(obj) if math.isfinite(obj) else None
    if isinstance(obj, (np.integer,)):
        return int(obj)
    if isinstance(obj, (np.bool_,)):
        return bool(obj)
    if hasattr(obj, "value") and isinstance(obj.value, str):  # enums
        return obj.value
    return obj


def expected_information(cfg, scene: Scene, path: np.ndarray, interest) -> np.ndarray:
    """Prior plus the hard-visibility information of the future cameras of ``path``
    (all but the start), (N, 6): the expected information after flying the path."""
    intr = cfg.camera.intrinsics()
    cams = np.asarray(path)[1:]
    Rs = [rotation_numeric(p, interest, cfg.camera.up) for p in cams]
    return scene.prior + information_from_views(intr, scene.points, Rs, cams, cfg.camera.sigma)


def plan_scene(cfg, scene: Scene, frames: list | None = None) -> dict:
    """Plan on ``scene`` and compare with the straight path (one run, no sweep); with
    ``receding.enabled`` also fly the receding horizon (``result["receding"]``, see
    ``options.receding_result``; ``frames`` collects its plans for figures)."""
    t0 = time.perf_counter()
    planner = Planner(planner_options(cfg), scene.n_points)
    start = scene.history[-1]
    goal = np.asarray(cfg.path.goal, dtype=float)
    interest = interest_point(cfg.path.interest, scene.points)
    data = planner.data(scene.points, scene.prior, start, goal, interest)
    problem, _ = planner.problem_and_solver()
    build_s = time.perf_counter() - t0
    bounds = planner.bounds(data)
    w_straight = problem.straight_waypoints(start, goal)
    sol = _solve_safely(planner, data, w_straight, bounds["L"])
    optimized = planner.evaluate(sol.w, data)
    optimized.update(
        status=sol.status.value, message=sol.message, iterations=sol.iterations,
        solve_time_s=sol.solve_time_s, smooth_cost=sol.cost, history=sol.history,
        inside_bound=bool(_inside_bound(optimized["path"], bounds["L"])),
    )
    if sol.multistart:  # every start's local minimum (cost, path, status), best first
        optimized["multistart"] = sol.multistart
    straight = planner.evaluate(w_straight, data)
    straight.update(status="straight", message="straight line, not optimized", iterations=0,
                    solve_time_s=0.0)
    result = {
        "name": cfg.name,
        "scene": {"kind": cfg.scene.kind, "n_points": scene.n_points, "notes": scene.notes},
        "u_prior": prior_uncertainty(scene.prior),
        "bound": bounds,
        "build_time_s": build_s,
        "solver": cfg.solver.name,
        **({"subset": {"planned_points": planner.n_planned, "points": scene.n_points,
                       "rule": "largest prior trace(L0^-1), chosen per solve",
                       "note": "smooth_cost and history are the subset problem's (alpha "
                               "and beta scaled by N/K); the other numbers are over all "
                               "points"}}
           if planner.n_planned < scene.n_points else {}),
        "optimized": optimized,
        "straight": straight,
    }
    if cfg.receding.enabled:
        result["receding"] = receding_result(cfg, scene, planner, frames)
    return result


def _solve_safely(planner, data, w0, bound: float):
    """``planner.plan`` that reports a numerical failure instead of raising it.

    A solver exception (CasADi raises ``RuntimeError`` on some evaluation errors) becomes
    status ``failed`` at ``w0``; a non-finite iterate becomes status ``nonfinite`` with
    ``w0``, the last path known to be finite. Either way ``result.json`` is written and its
    message says what happened. Configuration errors (``ValueError``) still propagate.
    """
    from nlpplan.solvers import SolveStatus

    problem, solver = planner.problem_and_solver()
    data = planner.planning_data(data)  # the cost.subset the solve sees (or data itself)
    p = problem.pack(data)
    t0 = time.perf_counter()
    try:
        sol = planner.plan(data, w0, bound=bound)
    except (RuntimeError, ArithmeticError, np.linalg.LinAlgError) as err:
        text = (str(err).strip().splitlines() or [""])[0]
        return solver.result(w0, data, p, SolveStatus.FAILED,
                             f"solver raised {type(err).__name__}: {text}; the initial path "
                             "is reported", 0, time.perf_counter() - t0, [])
    if not np.all(np.isfinite(sol.w)):
        return solver.result(w0, data, p, SolveStatus.NONFINITE,
                             f"{sol.message}; the solver's iterate is not finite, the initial "
                             "path is reported", sol.iterations, sol.solve_time_s, sol.history)
    return sol


def _inside_bound(path, L: float) -> bool:
    P = np.asarray(path)
    s = np.linalg.norm(P[1:-1] - P[0], axis=1) + np.linalg.norm(P[1:-1] - P[-1], axis=1)
    return bool(np.all(s <= L * (1 + 1e-9))) if math.isfinite(L) else True


def run_one(cfg) -> dict:
    """Scene and plan of one grid point; an error becomes an ``error`` entry."""
    try:
        return plan_scene(cfg, build_scene(cfg))
    except (ValueError, RuntimeError, ArithmeticError) as err:
        return {"error": f"{type(err).__name__}: {err}"}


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


def _write_scene(path: Path, scene: Scene, interest) -> None:
    arrays = {"points": scene.points, "prior": matrix_from_sym3(scene.prior),
              "history": scene.history, "interest": np.asarray(interest, float)}
    if scene.points_true is not None:
        arrays["points_true"] = scene.points_true
    np.savez(path, **arrays)


def default_out_dir(cfg) -> Path:
    return Path(cfg.output.dir) if cfg.output.dir else Path("runs") / cfg.name


def run(cfg, out_dir: str | os.PathLike | None = None, workers: int = 1,
        dask: str | None = None, progress: bool | None = None) -> dict:
    """Run the experiment of ``cfg`` and write its folder (``result.json``, ``scene.npz``,
    figures). Returns the result dict.

    A sweep runs every grid point on ``workers`` local processes or the Dask scheduler at
    ``dask`` (``progress``: bar on stderr, default when it is a terminal); a failed grid
    point is recorded with its error and the sweep goes on. A receding-horizon sweep also
    writes its table as ``<name>.md`` and, with figures, ``paths.png`` (the paths flown)."""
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
            _write_scene(tmp / "scene.npz", scene, interest)
            if cfg.output.figures:
                from nlpplan.app.plotting import write_receding_figure, write_run_figures

                result["figures"] = write_run_figures(cfg, scene, result, tmp)
                if frames:
                    result["figures"] += write_receding_figure(cfg, scene, frames, tmp)
        result["config"] = cfg.to_dict()
        with open(tmp / "result.json", "w") as f:
            json.dump(json_safe(result), f, indent=2, allow_nan=False)
    return result


@contextlib.contextmanager
def atomic_dir(out: Path):
    """A temporary sibling folder of ``out`` that becomes ``out`` only when the block ends
    without an exception (an older ``out`` is replaced once the new one is whole); on an
    exception or interrupt it is removed, so no half result is ever left."""
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.tmp-", dir=out.parent))
    # mkdtemp makes the folder private (0700); the result folder gets the usual mode
    mask = os.umask(0o022)
    os.umask(mask)
    os.chmod(tmp, 0o777 & ~mask)
    try:
        yield tmp
        if out.exists():
            old = out.with_name(f".{out.name}.old-{os.getpid()}")
            os.replace(out, old)
            os.replace(tmp, out)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
