"""Config -> typed options of the library's parts (the only place that reads a config for
them): ``planner_options`` (``planner.PlannerOptions``), ``receding_options``
(``loop.receding.RecedingOptions``), ``session_options`` (``loop.session.SessionOptions``)
and ``session_from_config``, and ``receding_result``, the receding horizon of a
config as the plain dict of ``result.json["receding"]``."""

from __future__ import annotations

import dataclasses

from nlpplan.app.config.keys import yaml_keys
from nlpplan.app.config.rig import rig_cameras
from nlpplan.errors import ConfigError
from nlpplan.loop.receding import RecedingOptions, run_receding
from nlpplan.loop.session import Session, SessionOptions
from nlpplan.loop.session_map import MapOptions
from nlpplan.model.criteria import criterion_name
from nlpplan.planner import (
    CostOptions,
    ObstacleOptions,
    OrientationOptions,
    Planner,
    PlannerOptions,
    PoseOptions,
    VisibilityOptions,
)
from nlpplan.scenes.base import Scene
from nlpplan.solvers import SolverOptions

__all__ = ["planner_options", "receding_options", "receding_result", "session_from_config",
           "session_options", "solver_options"]


@yaml_keys()
def solver_options(cfg) -> SolverOptions:
    """The ``SolverOptions`` of a config's ``solver`` section."""
    s = cfg.solver
    return SolverOptions(name=s.name, max_iter=s.max_iter, tol=s.tol, time_limit=s.time_limit,
                         multistart=s.multistart, compiled=s.compiled, kernels=s.kernels,
                         hessian=s.hessian,
                         options=s.options)


@yaml_keys()
def planner_options(cfg, map_points=None, ellipsoid=None,
                    visibility_model: str | None = None) -> PlannerOptions:
    """The ``PlannerOptions`` of a config (obstacles built with
    ``model.obstacles.build_obstacles``; with ``map_points`` (N, 3), the scene's points,
    ``kind: map`` entries too, culled to ``ellipsoid`` ``(start, goal, L)`` when given:
    ``model.map_obstacle.build_with_map``, see ``app.map_obstacles``); ``visibility_model``
    replaces the config's (``Config.visibility_model``) when given."""
    obstacles = ()
    if cfg.obstacles and map_points is not None:
        from nlpplan.model.map_obstacle import build_with_map

        obstacles = build_with_map(cfg.obstacles, map_points, ellipsoid)
    elif cfg.obstacles:
        from nlpplan.model.obstacles import build_obstacles

        obstacles = tuple(build_obstacles(cfg.obstacles))
    cam, cost, vis = cfg.camera, cfg.cost, cfg.visibility
    visibility = VisibilityOptions(sharpness=vis.sharpness, inset=vis.inset,
                                   continuation=vis.continuation, gap_tol=vis.gap_tol,
                                   model=visibility_model or cfg.visibility_model,
                                   **({} if vis.edge is None else {"edge": vis.edge}))
    return PlannerOptions(
        intrinsics=cam.intrinsics(), up=tuple(float(u) for u in cam.up), sigma=cam.sigma,
        cost=CostOptions(alpha=cost.alpha, q=cost.q, offset=cost.offset, beta=cost.beta,
                         gamma=float(cost.gamma), residual=cost.residual,
                         criterion=criterion_name(cost.criterion, cost.criterion_p),
                         subset=cost.subset),
        visibility=visibility,
        orientation=OrientationOptions(
            mode=cam.orientation, pitch=float(cam.pitch),
            pitch_limits=tuple(float(v) for v in cam.pitch_limits),
            goal=cfg.path.goal_orientation, goal_rotation=cfg.path.goal_rotation,
            max_turn=cam.max_turn),
        poses=PoseOptions(mode=cost.poses,
                          prior_sigma=tuple(float(v) for v in cost.pose_prior_sigma)),
        obstacles=ObstacleOptions(items=obstacles, segment_samples=cfg.path.segment_samples),
        solver=solver_options(cfg), bound=cfg.bound, seed=int(cfg.seed),
        waypoints=int(cfg.path.waypoints), rig=rig_cameras(cfg))


@yaml_keys()
def receding_options(cfg) -> RecedingOptions:
    """The ``RecedingOptions`` of a config (``path``, ``receding``, ``scene.regularization``,
    ``seed``). ``ConfigError`` for ``receding.horizon: fixed``: the simulated loop flies the
    shrinking horizon (its recorded numbers), the fixed one is the sessions'."""
    if cfg.receding.horizon != "shrinking":
        raise ConfigError(
            f"receding.horizon: {cfg.receding.horizon!r} is used by online sessions (nlpplan "
            "replay, nlpplan.Session, loop.session.fly_simulated); the simulated receding "
            "loop of nlpplan run flies 'shrinking' only")
    interest = cfg.path.interest
    if not isinstance(interest, str):
        interest = tuple(float(v) for v in interest)
    return RecedingOptions(
        goal=tuple(float(v) for v in cfg.path.goal), waypoints=int(cfg.path.waypoints),
        interest=interest, trials=int(cfg.receding.trials),
        update_interest=bool(cfg.receding.update_interest),
        regularization=cfg.scene.regularization, seed=int(cfg.seed))


@yaml_keys()
def receding_result(cfg, scene: Scene, planner: Planner | None = None,
                    frames: list | None = None) -> dict:
    """The receding horizon of ``cfg`` on ``scene`` (the simulator of its truth, bundle
    adjustment), as ``result.json["receding"]`` (numpy arrays inside)."""
    planner = planner or Planner(planner_options(cfg), scene.n_points)
    return run_receding(receding_options(cfg), scene, planner, frames=frames).to_dict()


@yaml_keys()
def session_options(cfg) -> SessionOptions:
    """The ``SessionOptions`` of a config (``path.goal``, ``path.interest``,
    ``receding.horizon``, ``receding.spacing``, the ``session`` section)."""
    interest = cfg.path.interest
    if not isinstance(interest, str):
        interest = tuple(float(v) for v in interest)
    s = cfg.session
    return SessionOptions(
        goal=tuple(float(v) for v in cfg.path.goal), horizon=cfg.receding.horizon,
        spacing=cfg.receding.spacing, interest=interest,
        map=MapOptions(min_views=int(s.min_views), min_parallax_deg=float(s.min_parallax_deg),
                       max_reprojection_px=s.max_reprojection_px,
                       full_every=int(s.full_every), compiled=bool(s.compiled_map),
                       visibility_every=int(s.visibility_every),
                       visibility_min_pairs=int(s.visibility_min_pairs)),
        bucket_base=int(s.bucket_base), bucket_growth=float(s.bucket_growth))


@yaml_keys()
def session_from_config(cfg) -> Session:
    """``Session(planner_options(cfg), session_options(cfg))``: an empty online session;
    its visibility model is ``visibility.model``, by default (None) ``learned``: a session's
    map carries its observations."""
    po = planner_options(cfg)
    if cfg.visibility.model is None:
        po = dataclasses.replace(po, visibility=dataclasses.replace(po.visibility,
                                                                    model="learned"))
    return Session(po, session_options(cfg))
