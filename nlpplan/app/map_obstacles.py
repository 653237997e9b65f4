"""The structure as an obstacle in a run (``obstacles: [{kind: map, margin, hard, weight}]``).

The map obstacle is built from the scene's points (``model.map_obstacle``), culled to the
points that can come within the margin of a path in the Theorem-1 ellipsoid
``|x - start| + |x - goal| <= L`` of the plan. ``L`` comes from the straight path's cost,
which includes the map's own potential there (``cost.beta Phi(P0)``), so it is computed
first with the map culled to the straight path's neighbourhood (``L = |goal - start|``:
every point within the margin of the straight path is kept, so ``Phi(P0)`` is the full
map's, and so is ``L``): ``culling_bound``. The run's planner then holds the points of
that ellipsoid; ``plan_scene`` checks that its own bound is not larger (it is larger only
when the straight path breaks the full map's hard constraint but not the culled one's: the
planner is then rebuilt with every point, ``L = inf``).

No culling (every point of the scene) where no bound confines the path: ``bound: none``,
a straight path that breaks a hard map obstacle (no Theorem-1 bound holds then), and the
receding horizon (its later plans start elsewhere, outside the first plan's ellipsoid).

Reports: ``segment_clearance`` of a path is over every point of the scene, not the culled
ones (``map_segment_clearance``, exact), beside the other obstacles' entries.
"""

from __future__ import annotations

import math

import numpy as np

from nlpplan.app.options import planner_options
from nlpplan.errors import ConfigError
from nlpplan.model.map_obstacle import build_with_map, cull_to_ellipsoid
from nlpplan.model.obstacles import MAP_KIND
from nlpplan.model.segments import path_segment_clearance
from nlpplan.planner import Planner
from nlpplan.solvers import SOLVERS

__all__ = ["check_map_solver", "culling_bound", "has_map", "map_options",
           "segment_clearance"]


def map_entries(cfg) -> list[tuple[int, dict]]:
    """``(i, entry)`` of the config's ``kind: map`` obstacles."""
    return [(i, dict(e)) for i, e in enumerate(cfg.obstacles) if e.get("kind") == MAP_KIND]


def has_map(cfg) -> bool:
    """Whether the config has a map obstacle."""
    return bool(map_entries(cfg))


def check_map_solver(cfg) -> None:
    """``ConfigError`` for a hard map obstacle with a solver that keeps no constraints
    (``lm``, ``paper-lm``), before any problem is built."""
    name = cfg.solver.name
    cls = SOLVERS.get(name)
    if cls is None or cls.handles_constraints:
        return
    for i, e in map_entries(cfg):
        if e["hard"]:
            ok = ", ".join(n for n, c in SOLVERS.items() if c.handles_constraints)
            raise ConfigError(
                f"obstacles[{i}].hard: true makes the map a constraint on every segment, and "
                f"solver.name {name!r} keeps no constraints but the ellipsoid bound: use "
                f"solver.name {ok}, or obstacles[{i}].hard: false (a potential weighted by "
                "cost.beta)")


def culling_bound(cfg, scene, start, goal, interest, start_rotation=None,
                  model: str | None = None) -> float:
    """``L`` [scene units] of the ellipsoid the map obstacle is culled to (module notes):
    the run's Theorem-1 bound, from a virtual-machine planner whose map holds the points
    near the straight path; ``inf`` with ``bound: none`` or the receding horizon;
    ``model`` the run's visibility model (``app.scene.visibility_model``)."""
    if cfg.bound == "none" or cfg.receding.enabled:
        return math.inf
    s, g = np.asarray(start, float), np.asarray(goal, float)
    near = (s, g, float(np.linalg.norm(g - s)))
    vm = cfg.with_overrides({"solver.compiled": False})
    planner = Planner(planner_options(vm, scene.points, near, model), scene.n_points)
    data = planner.data(scene.points, scene.prior, s, g, interest,
                        start_rotation=start_rotation, **scene.visibility_data())
    return float(planner.bounds(data)["L"])


def map_options(cfg, scene, start, goal, bound: float, model: str | None = None):
    """The run's ``PlannerOptions`` with the map culled to the ellipsoid ``(start, goal,
    bound)`` (``inf``: every point), with the visibility model ``model``."""
    ell = (np.asarray(start, float), np.asarray(goal, float), float(bound))
    return planner_options(cfg, scene.points, ell, model)


def segment_clearance(cfg, points, path, start=None, goal=None,
                      bound: float = math.inf) -> list[dict]:
    """``segment_clearance`` of ``path`` (M, 3) for every config obstacle, the map's over
    every one of ``points`` (exact, ``segments.path_segment_clearance``) with ``points``
    (how many) and ``planned_points`` (how many the problem held: those of the ellipsoid
    ``(start, goal, bound)``)."""
    obstacles = build_with_map(cfg.obstacles, points)
    out = path_segment_clearance(path, obstacles)
    X = np.asarray(points, float).reshape(-1, 3)
    for entry, ob in zip(out, obstacles, strict=True):
        if ob.kind == MAP_KIND:
            kept = X.shape[0] if start is None else int(
                cull_to_ellipsoid(X, start, goal, bound, ob.margin).sum())
            entry.update(points=int(X.shape[0]), planned_points=kept)
    return out
