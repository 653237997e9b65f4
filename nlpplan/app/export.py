"""``nlpplan codegen``: a config's embedded C planner (``nlpplan.codegen.export``).

Builds what the export takes from the config: the scene, the problem of its shape, the
scene's parameter values, the bound kind, the name and the config for ``export.json``.
"""

from __future__ import annotations

import os
import time

import numpy as np

from nlpplan.app.config.keys import yaml_keys
from nlpplan.app.options import planner_options, solver_options
from nlpplan.app.output import check_target, write_marker
from nlpplan.app.runs import check_goal
from nlpplan.app.scene import build_scene, visibility_model
from nlpplan.codegen.export import export_planner
from nlpplan.errors import ConfigError
from nlpplan.planner import Planner
from nlpplan.problem import ViewPathProblem
from nlpplan.problem.marginal import MarginalViewPathProblem
from nlpplan.scenes.scene import interest_point


@yaml_keys()
def export_config(cfg, out_dir: str | os.PathLike, force: bool = False) -> dict:
    """Write the embedded planner of ``cfg``'s scene to ``out_dir`` (replaced atomically).

    ``out_dir`` must be new, empty or an earlier nlpplan output (``output.check_target``;
    any folder with ``force``), never a file; it is checked before the scene is built and
    gets nlpplan's marker after the export.

    Parameters
    ----------
    cfg : nlpplan.app.config.Config; the scene, path (K), cost (``cost.poses: estimated``
        exports the pose-aware problem, its sigmas in the scene file), visibility, bound and
        ``solver.max_iter``/``tol`` are used; the solve is always SQP with the Gauss-Newton
        Hessian (the route that generates self-contained C).
    out_dir : folder to create.

    Returns
    -------
    dict (also ``export.json``), see ``nlpplan.codegen.export.export_planner``; its
    ``config`` entry is the config.
    """
    if cfg.cost.subset is not None:
        raise ConfigError("cost.subset: the C export plans on every point of the scene (its "
                          "subset would have to be chosen in C per solve); remove cost.subset "
                          "or export a scene file holding the subset")
    for i, e in enumerate(cfg.obstacles):
        if e.get("kind") == "map":
            raise ConfigError(
                f"obstacles[{i}]: kind map is not exported to C (its points would be compiled "
                "in as constants, culled to one start's and goal's ellipsoid, while the C API "
                "takes the points, start and goal as inputs); plan with nlpplan run, or "
                "export with geometric obstacles (sphere, box, halfspace)")
    out = check_target(out_dir, force)
    t0 = time.perf_counter()
    scene = build_scene(cfg)
    # The planner only for the shape and the parameter values of the config.
    planner = Planner(planner_options(cfg.with_overrides({"solver.compiled": False}),
                                      visibility_model(cfg, scene)), scene.n_points)
    # the pose-aware problem with cost.poses: estimated (its data carries the sigmas)
    shape = planner.shape(int(cfg.path.waypoints))
    # CasADi's products of the pose coupling: they code-generate (numpy's do not)
    problem = (MarginalViewPathProblem(shape, coupling="casadi") if planner.pose_aware
               else ViewPathProblem(shape))
    start = scene.history[-1]
    interest = interest_point(cfg.path.interest, scene.points)
    check_goal(cfg, cfg.path.goal, interest, start)
    data = planner.data(scene.points, scene.prior, start, np.asarray(cfg.path.goal, float),
                        interest,
                        start_rotation=scene.history_rotations[-1], **scene.visibility_data())
    vis = planner.options.visibility
    info = export_planner(problem, data, solver_options(cfg), out, name=cfg.name,
                          bound_kind=cfg.bound, extra={"config": cfg.to_dict()}, started=t0,
                          criterion=planner.options.cost.criterion,
                          gap_tol=vis.gap_tol if vis.continuation else None,
                          finish=lambda tmp: write_marker(tmp, "codegen"))
    return info
