"""Experiments: one config -> scene, plan, straight-path comparison, output folder.

``run(cfg, out_dir)`` is what ``nlpplan run`` calls. The output folder is written
atomically: everything goes to a temporary sibling folder that is renamed at the end, so an
interrupted or failed run leaves no half result.
"""

from __future__ import annotations

import itertools
import json
import math
import os
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np

from .camera import rotation_numeric
from .information import information_from_views, matrix_from_sym3
from .planner import Planner, prior_uncertainty
from .scenarios import Scene, build_scene, interest_point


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


def plan_scene(cfg, scene: Scene) -> dict:
    """Plan on ``scene`` and compare with the straight path (one run, no sweep)."""
    t0 = time.perf_counter()
    planner = Planner(cfg, scene.n_points)
    start = scene.history[-1]
    goal = np.asarray(cfg.path.goal, dtype=float)
    interest = interest_point(cfg.path.interest, scene.points)
    data = planner.data(scene.points, scene.prior, start, goal, interest)
    problem, _ = planner.problem_and_solver()
    build_s = time.perf_counter() - t0
    bounds = planner.bounds(data)
    w_straight = problem.straight_waypoints(start, goal)
    sol = planner.plan(data, w_straight, bound=bounds["L"])
    optimized = planner.evaluate(sol.w, data)
    optimized.update(
        status=sol.status.value, message=sol.message, iterations=sol.iterations,
        solve_time_s=sol.solve_time_s, smooth_cost=sol.cost, history=sol.history,
        inside_bound=bool(_inside_bound(optimized["path"], bounds["L"])),
    )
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
        "optimized": optimized,
        "straight": straight,
    }
    if cfg.receding.enabled:
        from .receding import run_receding

        result["receding"] = run_receding(cfg, scene, planner)
    return result


def _inside_bound(path, L: float) -> bool:
    P = np.asarray(path)
    s = np.linalg.norm(P[1:-1] - P[0], axis=1) + np.linalg.norm(P[1:-1] - P[-1], axis=1)
    return bool(np.all(s <= L * (1 + 1e-9))) if math.isfinite(L) else True


def sweep_grid(sweep) -> list[dict]:
    """All combinations of a ``sweep: {dotted.key: [values]}`` section, in key order."""
    keys = list(sweep)
    combos = itertools.product(*(sweep[k] for k in keys))
    return [dict(zip(keys, combo, strict=True)) for combo in combos]


def run_one(cfg) -> dict:
    """Scene and plan of one grid point; an error becomes an ``error`` entry."""
    try:
        return plan_scene(cfg, build_scene(cfg))
    except (ValueError, RuntimeError, ArithmeticError) as err:
        return {"error": f"{type(err).__name__}: {err}"}


def run_sweep(cfg) -> dict:
    """Every grid point of ``cfg.sweep``, sequentially: ``{"sweep": [{"overrides",
    "result"}, ...]}``."""
    runs = []
    for overrides in sweep_grid(cfg.sweep):
        sub = cfg.with_overrides({**overrides, "sweep": {}})
        runs.append({"overrides": overrides, "result": run_one(sub)})
    return {"name": cfg.name, "sweep": runs}


def _write_scene(path: Path, scene: Scene, interest) -> None:
    arrays = {"points": scene.points, "prior": matrix_from_sym3(scene.prior),
              "history": scene.history, "interest": np.asarray(interest, float)}
    if scene.points_true is not None:
        arrays["points_true"] = scene.points_true
    np.savez(path, **arrays)


def default_out_dir(cfg) -> Path:
    return Path(cfg.output.dir) if cfg.output.dir else Path("runs") / cfg.name


def run(cfg, out_dir: str | os.PathLike | None = None) -> dict:
    """Run the experiment of ``cfg`` and write its folder (``result.json``, ``scene.npz``,
    figures). Returns the result dict. A sweep runs every grid point; a failed grid point
    is recorded with its error and the sweep goes on."""
    out = Path(out_dir) if out_dir is not None else default_out_dir(cfg)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.tmp-", dir=out.parent))
    try:
        if cfg.sweep:
            result = run_sweep(cfg)
        else:
            scene = build_scene(cfg)
            result = plan_scene(cfg, scene)
            interest = interest_point(cfg.path.interest, scene.points)
            _write_scene(tmp / "scene.npz", scene, interest)
            if cfg.output.figures:
                from .plotting import write_run_figures

                result["figures"] = write_run_figures(cfg, scene, result, tmp)
        result["config"] = cfg.to_dict()
        with open(tmp / "result.json", "w") as f:
            json.dump(json_safe(result), f, indent=2, allow_nan=False)
        _replace_dir(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return result


def _replace_dir(tmp: Path, out: Path) -> None:
    """Move ``tmp`` to ``out``, replacing an older ``out`` only once the new one is whole."""
    if out.exists():
        old = out.with_name(f".{out.name}.old-{os.getpid()}")
        os.replace(out, old)
        os.replace(tmp, out)
        shutil.rmtree(old, ignore_errors=True)
    else:
        os.replace(tmp, out)
