"""Config -> typed options of the library's parts (the only place that reads a config for
them): ``planner_options`` (``planner.PlannerOptions``), ``receding_options``
(``loop.receding.RecedingOptions``), and ``receding_result``, the receding horizon of a
config as the plain dict of ``result.json["receding"]``."""

from __future__ import annotations

from nlpplan.loop.receding import RecedingOptions, run_receding
from nlpplan.planner import Planner, PlannerOptions
from nlpplan.scenes.base import Scene
from nlpplan.solvers import SolverOptions

__all__ = ["planner_options", "receding_options", "receding_result"]


def planner_options(cfg) -> PlannerOptions:
    """The ``PlannerOptions`` of a config (obstacles built with
    ``model.obstacles.build_obstacles``)."""
    obstacles = ()
    if cfg.obstacles:
        from nlpplan.model.obstacles import build_obstacles

        obstacles = tuple(build_obstacles(cfg.obstacles))
    cam, cost = cfg.camera, cfg.cost
    return PlannerOptions(
        intrinsics=cam.intrinsics(), up=tuple(float(u) for u in cam.up), sigma=cam.sigma,
        alpha=cost.alpha, q=cost.q, offset=cost.offset, beta=cost.beta,
        residual=cost.residual, subset=cost.subset, sharpness=cfg.visibility.sharpness,
        segment_samples=cfg.path.segment_samples, obstacles=obstacles, bound=cfg.bound,
        solver=SolverOptions.of(cfg.solver), seed=int(cfg.seed),
        waypoints=int(cfg.path.waypoints), poses=cost.poses,
        pose_prior_sigma=tuple(float(v) for v in cost.pose_prior_sigma))


def receding_options(cfg) -> RecedingOptions:
    """The ``RecedingOptions`` of a config (``path``, ``receding``, ``scene.regularization``,
    ``seed``)."""
    interest = cfg.path.interest
    if not isinstance(interest, str):
        interest = tuple(float(v) for v in interest)
    return RecedingOptions(
        goal=tuple(float(v) for v in cfg.path.goal), waypoints=int(cfg.path.waypoints),
        interest=interest, trials=int(cfg.receding.trials),
        update_interest=bool(cfg.receding.update_interest),
        regularization=cfg.scene.regularization, seed=int(cfg.seed))


def receding_result(cfg, scene: Scene, planner: Planner | None = None,
                    frames: list | None = None) -> dict:
    """The receding horizon of ``cfg`` on ``scene`` (the simulator of its truth, bundle
    adjustment), as ``result.json["receding"]`` (numpy arrays inside)."""
    planner = planner or Planner(planner_options(cfg), scene.n_points)
    return run_receding(receding_options(cfg), scene, planner, frames=frames).to_dict()
