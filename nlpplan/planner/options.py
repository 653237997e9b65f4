"""The planner's typed options: nested groups whose defaults are defined once.

``PlannerOptions`` holds the camera (``intrinsics``, ``up``, ``sigma``), the groups
``cost``, ``visibility``, ``orientation``, ``poses``, ``obstacles`` and ``solver``, and the
plan's ``bound``, ``seed`` and ``waypoints``. Every group's defaults live in its own
dataclass (``VisibilityOptions.inset`` is the one default of the visibility inset, read by
the problem's shape through ``Planner.shape``). The flat keywords of earlier versions
(``alpha=``, ``inset=``, ``poses="estimated"``, ``orientation="yaw"``, ...) are accepted
by the constructor and sorted into the groups (``FLAT``).

Errors name the options' own fields (``VisibilityOptions.sharpness``, ``PoseOptions.mode``,
...) in the message and in their ``key``; the app maps them to the config's keys
(``nlpplan.app.config.keys``).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

from nlpplan.errors import ConfigError
from nlpplan.model import criteria
from nlpplan.model.camera import Intrinsics
from nlpplan.model.information import sharpness_from_edge
from nlpplan.model.rig import check_rig
from nlpplan.problem.base import VISIBILITY_MODELS
from nlpplan.problem.terms.visibility import VISIBILITY_INSET
from nlpplan.solvers import SolverOptions

BOUND_KINDS = ("paper", "tight", "none")
POSE_MODES = ("known", "estimated")  # PoseOptions.mode


@dataclass(frozen=True)
class CostOptions:
    """Weights of ``C = V + alpha D + beta Phi + gamma T`` and the criterion ``V``.

    alpha : path weight; q : path exponent; offset : segment offset d [scene units];
    beta : obstacle weight; gamma : turning weight (>= 0; > 0 puts ``T`` in the graph);
    residual : path residual form (``model.cost.RESIDUAL_FORMS``);
    criterion : ``model.criteria.CRITERIA``; subset : plan on this many most uncertain
    points (None: all; see ``prepare``).
    """

    alpha: float = 1e-7
    q: float = 2.0
    offset: float = 0.0
    beta: float = 1.0
    gamma: float = 0.0
    residual: str = "vector"
    criterion: str = "a-opt"
    subset: int | None = None

    def __post_init__(self):
        criteria.check_criterion(self.criterion)


@dataclass(frozen=True)
class VisibilityOptions:
    """The smooth visibility and its continuation.

    sharpness : [1/px]; None: from ``edge`` (a fraction of the image diagonal);
    inset : centre of the logistic edges inside the border [ramp widths];
    continuation : re-solve sharper until the smooth-vs-hard gap is within ``gap_tol``;
    model : ``problem.base.VISIBILITY_MODELS``: ``fov`` (the field-of-view test) or
        ``learned`` (times the points' detection probabilities, whose parameters
        ``Planner.data`` takes: ``visibility_params``, ``visibility_globals``).
    """

    sharpness: float | None = None
    edge: float = 0.05
    inset: float = VISIBILITY_INSET
    continuation: bool = True
    gap_tol: float = 2e-3
    model: str = "fov"

    def __post_init__(self):
        if self.model not in VISIBILITY_MODELS:
            raise ConfigError(f"visibility.model must be one of {VISIBILITY_MODELS}, got "
                              f"{self.model!r}")
        if self.sharpness is not None and not self.sharpness > 0:
            raise ConfigError(f"VisibilityOptions.sharpness must be > 0, got "
                              f"{self.sharpness!r}", key="VisibilityOptions.sharpness")
        if not self.gap_tol > 0:
            raise ConfigError(f"VisibilityOptions.gap_tol must be > 0, got {self.gap_tol!r}",
                              key="VisibilityOptions.gap_tol")
        if not self.inset >= 0:
            raise ConfigError(f"VisibilityOptions.inset must be >= 0, got {self.inset!r}",
                              key="VisibilityOptions.inset")


@dataclass(frozen=True)
class OrientationOptions:
    """How the cameras turn (see ``ProblemShape``; angles [rad]).

    mode : ``camera.ORIENTATIONS``; pitch, pitch_limits : of the yaw modes;
    goal : ``look-at``, ``free`` or ``given`` (``goal_rotation``, 3 x 3);
    max_turn : largest rotation between consecutive cameras, or None.
    staged : start an oriented solve from the plan of the simpler mode (``planner.staged``:
        look-at -> yaw -> yaw-pitch -> free) and guard against it (default True).
    carry_sharpness : a staged solve starts at the visibility sharpness of the simpler
        plan's kept continuation stage, not at the configured one (``staged.
        carried_sharpness``; default False: where the simpler plan keeps a sharp stage, an
        oriented solve started there can end far above the restarted one,
        docs/orientation.md).
    """

    mode: str = "look-at"
    pitch: float = 0.0
    pitch_limits: tuple[float, float] = (-1.2, 1.2)
    goal: str = "look-at"
    goal_rotation: tuple | None = None
    max_turn: float | None = None
    staged: bool = True
    carry_sharpness: bool = False


@dataclass(frozen=True)
class PoseOptions:
    """Whether the future poses are ``known`` or ``estimated`` with the points, and their
    prior standard deviations ``prior_sigma`` (rotation [rad], position [scene units])."""

    mode: str = "known"
    prior_sigma: tuple[float, float] = (0.02, 0.2)
    staged: bool = True  # estimated poses start from the known-pose plan (planner.staged)

    def __post_init__(self):
        if self.mode not in POSE_MODES:
            raise ConfigError(f"PoseOptions.mode must be one of {POSE_MODES}, got "
                              f"{self.mode!r}", key="PoseOptions.mode")
        sig = tuple(float(s) for s in self.prior_sigma)
        if len(sig) != 2 or not all(math.isfinite(s) and s > 0 for s in sig):
            raise ConfigError("PoseOptions.prior_sigma must be two positive numbers [rad, "
                              f"scene units], got {self.prior_sigma!r}",
                              key="PoseOptions.prior_sigma")
        object.__setattr__(self, "prior_sigma", sig)

    @property
    def estimated(self) -> bool:
        return self.mode == "estimated"


@dataclass(frozen=True)
class ObstacleOptions:
    """The built obstacle objects (``model.obstacles.build_obstacles``) and the samples per
    path segment of the soft potential."""

    items: tuple = ()
    segment_samples: int = 4

    def __post_init__(self):
        object.__setattr__(self, "items", tuple(self.items))


# Flat keyword -> (group, field) of the earlier flat constructor.
FLAT = {
    "alpha": ("cost", "alpha"), "q": ("cost", "q"), "offset": ("cost", "offset"),
    "beta": ("cost", "beta"), "gamma": ("cost", "gamma"), "residual": ("cost", "residual"),
    "criterion": ("cost", "criterion"), "subset": ("cost", "subset"),
    "sharpness": ("visibility", "sharpness"), "edge": ("visibility", "edge"),
    "inset": ("visibility", "inset"), "continuation": ("visibility", "continuation"),
    "gap_tol": ("visibility", "gap_tol"), "visibility_model": ("visibility", "model"),
    "orientation": ("orientation", "mode"), "pitch": ("orientation", "pitch"),
    "pitch_limits": ("orientation", "pitch_limits"),
    "goal_orientation": ("orientation", "goal"),
    "goal_rotation": ("orientation", "goal_rotation"), "max_turn": ("orientation", "max_turn"),
    "poses": ("poses", "mode"), "pose_prior_sigma": ("poses", "prior_sigma"),
    "obstacles": ("obstacles", "items"), "segment_samples": ("obstacles", "segment_samples"),
}
GROUPS = {"cost": CostOptions, "visibility": VisibilityOptions,
          "orientation": OrientationOptions, "poses": PoseOptions,
          "obstacles": ObstacleOptions}


@dataclass(frozen=True, init=False)
class PlannerOptions:
    """Everything the planner reads (``nlpplan.app.options.planner_options`` builds it from
    a config).

    Attributes
    ----------
    intrinsics : the planning camera; up : world up of the look-at cameras; sigma : pixel
        noise [px].
    cost, visibility, orientation, poses, obstacles : the groups (their own dataclasses).
    solver : the solver's options.
    bound : ellipsoid bound applied, one of ``BOUND_KINDS``.
    seed : seed of the multistart samples; waypoints : free waypoints K of a plan.
    rig : the cameras of a multi-camera rig (``model.rig.RigCamera``; ``()``: the one
        planning camera); with a rig ``intrinsics`` and ``sigma`` are its first camera's.

    The constructor also takes the flat keywords of ``FLAT`` (``alpha=``, ``inset=``,
    ``poses="estimated"``, ``orientation="yaw"``, ``obstacles=(...)``, ...): each replaces
    that field of its group.
    """

    intrinsics: Intrinsics
    up: tuple[float, float, float] = (0.0, 0.0, 1.0)
    sigma: float = 1.0
    cost: CostOptions = field(default_factory=CostOptions)
    visibility: VisibilityOptions = field(default_factory=VisibilityOptions)
    orientation: OrientationOptions = field(default_factory=OrientationOptions)
    poses: PoseOptions = field(default_factory=PoseOptions)
    obstacles: ObstacleOptions = field(default_factory=ObstacleOptions)
    solver: SolverOptions = field(default_factory=SolverOptions)
    bound: str = "tight"
    seed: int = 0
    waypoints: int = 4
    rig: tuple = ()

    def __init__(self, intrinsics: Intrinsics, up=(0.0, 0.0, 1.0), sigma: float = 1.0,
                 cost=None, visibility=None, orientation=None, poses=None, obstacles=None,
                 solver=None, bound: str = "tight", seed: int = 0, waypoints: int = 4,
                 rig=(), **flat):
        given = {"cost": cost, "visibility": visibility, "orientation": orientation,
                 "poses": poses, "obstacles": obstacles}
        for name in ("orientation", "poses", "obstacles"):  # the flat keywords' values
            if given[name] is not None and not isinstance(given[name], GROUPS[name]):
                flat[name] = given.pop(name)
        unknown = sorted(set(flat) - set(FLAT))
        if unknown:
            raise TypeError(f"PlannerOptions got unknown options {unknown}; the groups are "
                            f"{sorted(GROUPS)}, the flat keywords {sorted(FLAT)}")
        for name, cls in GROUPS.items():
            kw = {FLAT[k][1]: v for k, v in flat.items() if FLAT[k][0] == name}
            group = given.get(name)
            group = cls(**kw) if group is None else dataclasses.replace(group, **kw)
            object.__setattr__(self, name, group)
        object.__setattr__(self, "intrinsics", intrinsics)
        object.__setattr__(self, "up", tuple(float(u) for u in up))
        object.__setattr__(self, "sigma", sigma)
        object.__setattr__(self, "solver", SolverOptions() if solver is None else solver)
        object.__setattr__(self, "bound", bound)
        object.__setattr__(self, "seed", seed)
        object.__setattr__(self, "waypoints", waypoints)
        rig = check_rig(rig)
        object.__setattr__(self, "rig", rig)
        if rig:
            object.__setattr__(self, "intrinsics", rig[0].intrinsics)
            object.__setattr__(self, "sigma", rig[0].sigma)
        self._check()

    def _check(self) -> None:
        if self.bound not in BOUND_KINDS:
            raise ConfigError(f"PlannerOptions.bound must be one of {BOUND_KINDS}, got "
                              f"{self.bound!r}", key="PlannerOptions.bound")
        crit = self.cost.criterion
        if self.bound != "none" and not criteria.has_lower_bound(crit):
            raise ConfigError(
                f"PlannerOptions.bound {self.bound} needs a lower bound of the criterion "
                f"(Theorem 1), and CostOptions.criterion {crit!r} has none: use "
                "PlannerOptions.bound none, or a criterion with one "
                f"({', '.join(c for c in criteria.CRITERIA if criteria.has_lower_bound(c))})",
                key=("PlannerOptions.bound", "CostOptions.criterion"))
        sharpness_from_edge(self.intrinsics, self.visibility.edge)  # validates edge
        if self.poses.estimated and crit not in ("a-opt", "relative-a"):
            raise ConfigError(
                f"CostOptions.criterion {crit!r} with PoseOptions.mode estimated: the marginal "
                "(pose-aware) problem has the criteria linear in the covariances only; use "
                "CostOptions.criterion a-opt or relative-a, or PoseOptions.mode known",
                key=("CostOptions.criterion", "PoseOptions.mode"))

    @property
    def sharpness_px(self) -> float:
        """The sharpness the solves start from [1/px]: ``visibility.sharpness`` if given,
        else the one of ``visibility.edge`` for this camera."""
        if self.visibility.sharpness is not None:
            return float(self.visibility.sharpness)
        return sharpness_from_edge(self.intrinsics, self.visibility.edge)

    @property
    def turning(self) -> bool:
        """Whether the problem has the turning term (``gamma > 0`` or a ``max_turn``)."""
        return bool(self.cost.gamma > 0 or self.orientation.max_turn is not None)
