"""The config's sections: frozen dataclasses, one per YAML section (see
docs/architecture.md), and the structure of dotted keys (``_check_dotted``, ``_with_key``).

Every value is validated and normalized when its dataclass is constructed (lists become
tuples, integers become floats where floats are meant, relative file names become absolute),
so an invalid ``Config`` cannot exist. Building one reads no input but the existence of the
files it names; the camera of a COLMAP model is filled in afterwards by
``nlpplan.app.resolve.resolve_config``.

The name lists are their owners': solver names and Hessian kinds from ``nlpplan.solvers``,
residual forms from ``nlpplan.model.cost``, scene kinds from ``nlpplan.scenes.scene``,
obstacle kinds from ``nlpplan.model.obstacles``.
"""

from __future__ import annotations

import dataclasses
import itertools
import os
from collections.abc import Mapping
from dataclasses import InitVar, dataclass, field
from typing import TYPE_CHECKING, Any, ClassVar

from nlpplan.app.config.fields import (
    FrozenDict,
    _auto_boolean,
    _boolean,
    _choice,
    _coefficients,
    _existing,
    _fail,
    _field,
    _history,
    _integer,
    _interest,
    _mapping,
    _number,
    _obstacles,
    _options,
    _percentile,
    _plain_name,
    _rotation,
    _show,
    _string,
    _thaw,
    _unknown_key,
    _vector,
    _within,
)
from nlpplan.app.config.keys import yaml_keys
from nlpplan.app.config.rig import rig_cameras, rig_entries
from nlpplan.app.resolve import resolve_config
from nlpplan.errors import ConfigError
from nlpplan.loop.session import HORIZONS
from nlpplan.model.camera import CAMERA_MODELS, ORIENTATIONS
from nlpplan.model.cost import RESIDUAL_FORMS
from nlpplan.model.criteria import CRITERIA, PHI_P_MAX, has_lower_bound
from nlpplan.planner import POSE_MODES
from nlpplan.problem.base import (
    GOAL_ORIENTATIONS,
    VISIBILITY_MODELS,
    check_goal_rotation,
    check_orientation,
)
from nlpplan.scenes.colmap_filters import (
    DEFAULT_MAX_REPROJECTION_ERROR,
    DEFAULT_MIN_TRIANGULATION_ANGLE,
)
from nlpplan.scenes.scene import SCENE_KINDS
from nlpplan.solvers import SOLVERS, Solver

if TYPE_CHECKING:
    from nlpplan.model.camera import Intrinsics

SOLVER_NAMES = tuple(SOLVERS)
# every solver's valid ``solver.hessian``, the base class's default (gauss-newton) first
HESSIANS = tuple(dict.fromkeys(itertools.chain(
    Solver.hessians, *(cls.hessians for cls in SOLVERS.values()))))
BOUND_KINDS = ("paper", "tight", "none")
POINT_FILE_SUFFIXES = (".npy", ".csv", ".npz")
# Upper limits of sizes that grow the symbolic problem: the graph, its compile time and the
# exact Hessian grow with K^2 and N K, so a typo (waypoints: 1548658) would exhaust memory
# instead of failing with a message.
MAX_WAYPOINTS = 100
MAX_POINTS = 1_000_000
MAX_GRID = 1000  # scene.rows, scene.cols
MAX_SEGMENT_SAMPLES = 100
MAX_MULTISTART = 10000
MAX_TRIALS = 100000
# camera.sigma [px]: the information scales with sigma^-2, which must stay finite and
# well above zero for the prior's eigen-decomposition (1e-300 overflows to inf).
SIGMA_RANGE = (1e-6, 1e6)
# cost.pose_prior_sigma [rad, scene units]: the pose information scales with sigma^-2 and
# enters products with the point information; outside this range those overflow.
POSE_SIGMA_RANGE = (1e-8, 1e8)
INTRINSICS_SOURCES = ("model", "config")
# Scene kinds whose map carries observations (which images saw which points): the learned
# visibility model can be fitted there (``visibility.model``).
OBSERVED_SCENE_KINDS = ("colmap",)
# scene.* keys of COLMAP's point filters: on by default, so only a changed value is an error
# for another scene kind.
COLMAP_FILTER_KEYS = ("max_reprojection_error", "positive_depth", "min_triangulation_angle")
# path.history of the non-COLMAP scenes when the config gives none (a COLMAP scene's default
# history is its own cameras)
DEFAULT_HISTORY = ((6.0, 0.0, 0.0), (5.0, 0.0, 0.0))


def _pose_sigmas(name: str, value: Any) -> tuple[float, float]:
    """Two numbers in ``POSE_SIGMA_RANGE``: the rotation [rad] and position [scene units]
    standard deviations of a measured pose."""
    sig = _vector(2, gt=0)(name, value)
    low, high = POSE_SIGMA_RANGE
    if not all(low <= v <= high for v in sig):
        _fail(name, f"two numbers from {low:g} to {high:g} [rad, scene units] (the pose "
              "information scales with sigma^-2; beyond these it overflows)", value)
    return sig


def _sweep(name: str, value: Any) -> FrozenDict:
    value = _mapping(name, {} if value is None else value, "a mapping of dotted keys to lists")
    for key, values in value.items():
        _check_dotted(key, where=name)
        if key == "sweep" or key.startswith("sweep."):
            raise ConfigError(f"{name}: cannot sweep '{key}'")
        if not isinstance(values, tuple) or not values:  # lists are frozen to tuples
            _fail(f"{name}.{key}", "a non-empty list of values", values)
    return value


EXPORTS = ("colmap", "tum", "mission", "ros2_bag")
FRAME_KEYS = ("origin", "up", "north", "scale", "geo")


def _exports(name: str, value: Any) -> tuple[str, ...] | None:
    """``output.exports``: null (every export that can be written) or a list of
    ``EXPORTS``, each at most once."""
    if value is None:
        return None
    if isinstance(value, str) or not isinstance(value, (list, tuple)):
        _fail(name, f"null or a list of {', '.join(EXPORTS)}", value)
    out = tuple(_choice(EXPORTS)(f"{name}[{i}]", v) for i, v in enumerate(value))
    if len(set(out)) != len(out):
        _fail(name, "each export at most once", value)
    return out


def _frame(name: str, value: Any) -> FrozenDict | None:
    """``output.frame``: where the map is on the earth (``origin`` the map point of home,
    ``up`` and ``north`` map directions, ``scale`` [m per map unit], ``geo`` home's
    ``[lat_deg, lon_deg, alt_m]``), or null."""
    if value is None:
        return None
    raw = _mapping(name, value)
    for key in raw:
        if key not in FRAME_KEYS:
            raise _unknown_key(key, list(FRAME_KEYS), name)
    missing = [k for k in FRAME_KEYS if k not in raw and k != "scale"]
    if missing:
        _fail(name, f"a mapping with {', '.join(FRAME_KEYS)} (scale defaults to 1); "
              f"missing {', '.join(missing)}", value)
    out = {k: _vector(3, nonzero=k != "origin")(f"{name}.{k}", raw[k])
           for k in ("origin", "up", "north")}
    out["scale"] = _number(gt=0)(f"{name}.scale", raw.get("scale", 1.0))
    geo = _vector(3)(f"{name}.geo", raw["geo"])
    if not (-90 <= geo[0] <= 90 and -180 <= geo[1] <= 180):
        _fail(f"{name}.geo", "[lat_deg in [-90, 90], lon_deg in [-180, 180], alt_m]", value)
    out["geo"] = geo
    from nlpplan.model.earth import enu_basis

    enu_basis(out["up"], out["north"])  # refuses north parallel to up
    return FrozenDict(out)


class _Section:
    """Shared validation and serialization of the config dataclasses."""

    _section: ClassVar[str] = ""  # dotted prefix used in messages

    def __post_init__(self) -> None:
        self._check_fields()
        self._validate()

    def _name(self, key: str) -> str:
        return f"{self._section}.{key}" if self._section else key

    def _check_fields(self) -> None:
        for f in dataclasses.fields(self):
            check = f.metadata.get("check")
            if check is not None:
                # frozen dataclass: normalization has to bypass __setattr__
                object.__setattr__(self, f.name, check(self._name(f.name), getattr(self, f.name)))

    def _validate(self) -> None:
        """Checks across fields, run after every field is normalized."""

    def to_dict(self) -> dict[str, Any]:
        """Plain, JSON-serialisable dict of this section (tuples become lists)."""
        return {f.name: _thaw(getattr(self, f.name))
                for f in dataclasses.fields(self)
                if f.metadata.get("yaml", True)}


@dataclass(frozen=True)
class CameraConfig(_Section):
    """Camera intrinsics, image noise and the world's up direction.

    Attributes
    ----------
    fx, fy : float
        Focal lengths [px], > 0.
    cx, cy : float
        Principal point [px].
    width, height : float
        Image size [px], > 0.
    model : str
        Camera model, one of ``nlpplan.model.camera.CAMERA_MODELS``: ``pinhole``,
        ``radial`` (the default), ``opencv``, ``opencv_fisheye``.
    distortion : tuple of float
        The model's distortion coefficients on normalized coordinates, in its order:
        ``radial`` ``[k1, k2]``, ``opencv`` ``[k1, k2, p1, p2]``, ``opencv_fisheye``
        ``[k1, k2, k3, k4]``, ``pinhole`` ``[]`` (or zeros).
    sigma : float
        Standard deviation of the isotropic pixel noise [px], in ``SIGMA_RANGE``
        (1e-6 to 1e6).
    up : tuple of 3 float
        World up direction used by the look-at rotation, nonzero.
    orientation : str
        How the free cameras turn, one of ``nlpplan.model.camera.ORIENTATIONS``:
        ``"look-at"`` (default: each looks at the interest point), ``"yaw"`` (a heading per
        camera about the up vector, pitch ``pitch``, zero roll), ``"yaw-pitch"`` (heading
        and pitch within ``pitch_limits``, zero roll), ``"free"`` (a rotation vector
        relative to the look-at rotation).
    pitch : float
        The fixed pitch of ``orientation: yaw`` [rad], positive looking up, within
        (-pi/2, pi/2).
    pitch_limits : tuple of 2 float
        ``[lower, upper]`` pitch of ``orientation: yaw-pitch`` [rad], within (-pi/2, pi/2).
    max_turn : float or None
        Largest rotation angle between consecutive cameras [rad], in (0, pi] (a constraint
        per segment: solvers ipopt and sqp); None (default): no limit.
    """

    _section = "camera"

    fx: float = _field(500.0, _number(gt=0))
    fy: float = _field(500.0, _number(gt=0))
    cx: float = _field(320.0, _number())
    cy: float = _field(240.0, _number())
    width: float = _field(640.0, _number(gt=0))
    height: float = _field(480.0, _number(gt=0))
    model: str = _field("radial", _choice(tuple(CAMERA_MODELS)))
    distortion: tuple[float, ...] = _field((0.0, 0.0), _coefficients)
    sigma: float = _field(1.0, _within(_number(gt=0), *SIGMA_RANGE,
                                       "pixels; the information scales with sigma^-2"))
    up: tuple[float, float, float] = _field((0.0, 0.0, 1.0), _vector(3, nonzero=True))
    orientation: str = _field("look-at", _choice(ORIENTATIONS))
    pitch: float = _field(0.0, _number())
    pitch_limits: tuple[float, float] = _field((-1.2, 1.2), _vector(2))
    max_turn: float | None = _field(None, _number(gt=0, optional=True))

    def _validate(self) -> None:
        with yaml_keys():
            check_orientation(self.orientation, self.pitch, self.pitch_limits, "look-at")
        if self.max_turn is not None and not self.max_turn <= 3.141592653589793:
            raise ConfigError(f"camera.max_turn must be an angle in (0, pi] rad or null, got "
                              f"{self.max_turn!r}")
        names = CAMERA_MODELS[self.model]
        if self.model == "pinhole" and not any(self.distortion):
            return
        if len(self.distortion) != len(names):
            raise ConfigError(
                f"camera.distortion: camera.model {self.model!r} takes {len(names)} "
                f"coefficients ({', '.join(names) or 'none'}), got {_show(self.distortion)}; "
                "the models and their coefficients: " + "; ".join(
                    f"{m}: [{', '.join(n)}]" for m, n in CAMERA_MODELS.items()))

    def intrinsics(self) -> Intrinsics:
        """The camera model's ``Intrinsics`` of this section."""
        from nlpplan.model.camera import Intrinsics

        dist = () if self.model == "pinhole" else self.distortion
        return Intrinsics.of(self.model, self.fx, self.fy, self.cx, self.cy, self.width,
                             self.height, dist)


@dataclass(frozen=True)
class SceneConfig(_Section):
    """Which structure to plan for.

    Attributes
    ----------
    kind : str
        One of ``SCENE_KINDS``.
    n_points : int
        Number of points of the ``cloud`` and ``random`` scenes, >= 1.
    center : tuple of 3 float
        Center of the generated scene [scene units].
    extent : tuple of 3 float
        Full widths of the generated scene's box [scene units], each > 0.
    rows, cols : int
        Grid of the ``doorway`` scene, each >= 2.
    door_width, door_height : float
        Size of the doorway [scene units], > 0.
    points : str or None
        ``kind: file``: a ``.npy``, ``.csv`` or ``.npz`` file (required). Stored absolute.
    path : str or None
        ``kind: colmap``: a COLMAP model folder (required). Stored absolute.
    regularization : float
        ``lambda`` >= 0 added as ``lambda I`` to every point's prior [1 / scene unit^2].
    intrinsics : str
        ``kind: colmap``: ``"model"`` (default) plans with the camera of the model's last
        image (``Config`` copies its intrinsics and distortion into ``camera``; setting a
        different ``camera.fx`` ... is then an error), ``"config"`` with ``camera`` as given.
    min_track : int or None
        ``kind: colmap``: drop points seen in fewer distinct images, >= 1.
    max_error : float or None
        ``kind: colmap``: drop points with a larger COLMAP reprojection error [px], > 0.
    box_percentile : float or None
        ``kind: colmap``: q in [0, 50); drop points outside the box of the q-th to
        (100-q)-th percentile on every axis (after the other filters).
    max_reprojection_error : float or None
        ``kind: colmap``: remove observations farther than this from their point's
        projection [px], > 0 (default 4, COLMAP's; null: off); points left with fewer
        than 2 images are dropped. Applied first (``scenes.colmap_filters``).
    positive_depth : bool
        ``kind: colmap``: drop points behind or at the centre of an observing image
        (default true).
    min_triangulation_angle : float or None
        ``kind: colmap``: drop points whose largest angle between two observing rays is
        smaller [deg], in [0, 180) (default 1.5, COLMAP's; null: off).
    base_dir : str
        Init-only, not stored: the folder relative ``points`` and ``path`` are resolved
        against (the config file's folder; the working directory by default).
    """

    _section = "scene"

    kind: str = _field("cloud", _choice(SCENE_KINDS))
    n_points: int = _field(200, _integer(ge=1, le=MAX_POINTS))
    center: tuple[float, float, float] = _field((0.0, 4.0, 0.0), _vector(3))
    extent: tuple[float, float, float] = _field((4.0, 1.0, 2.0), _vector(3, gt=0))
    rows: int = _field(5, _integer(ge=2, le=MAX_GRID))
    cols: int = _field(5, _integer(ge=2, le=MAX_GRID))
    door_width: float = _field(1.0, _number(gt=0))
    door_height: float = _field(2.0, _number(gt=0))
    points: str | None = _field(None, _string(optional=True))
    path: str | None = _field(None, _string(optional=True))
    regularization: float = _field(0.0, _number(ge=0))
    intrinsics: str = _field("model", _choice(INTRINSICS_SOURCES))
    min_track: int | None = _field(None, _integer(ge=1, optional=True))
    max_error: float | None = _field(None, _number(gt=0, optional=True))
    box_percentile: float | None = _field(None, _percentile)
    max_reprojection_error: float | None = _field(DEFAULT_MAX_REPROJECTION_ERROR,
                                                  _number(gt=0, optional=True))
    positive_depth: bool = _field(True, _boolean)
    min_triangulation_angle: float | None = _field(
        DEFAULT_MIN_TRIANGULATION_ANGLE,
        _within(_number(ge=0, optional=True), 0, 179.999, "degrees"))
    base_dir: InitVar[str] = "."

    def __post_init__(self, base_dir: str = ".") -> None:
        self._check_fields()
        base = os.fspath(base_dir)
        # a file given for another kind would be silently ignored: almost surely a mistake
        for key, kind, what in (("points", "file", "file"), ("path", "colmap", "folder")):
            value = getattr(self, key)
            if value is None:
                if self.kind == kind:
                    hint = "a .npy, .csv or .npz file" if kind == "file" else "a COLMAP folder"
                    raise ConfigError(f"scene.{key}: required when scene.kind is '{kind}' "
                                      f"({hint})")
                continue
            if self.kind != kind:
                raise ConfigError(f"scene.{key}: only used when scene.kind is '{kind}', "
                                  f"got {_show(value)} with scene.kind '{self.kind}'")
            if key == "points" and not value.lower().endswith(POINT_FILE_SUFFIXES):
                _fail("scene.points", "a .npy, .csv or .npz file", value)
            object.__setattr__(self, key, _existing(f"scene.{key}", value, base, what))
        for key in ("min_track", "max_error", "box_percentile"):
            value = getattr(self, key)
            if value is not None and self.kind != "colmap":
                raise ConfigError(f"scene.{key}: only used when scene.kind is 'colmap', got "
                                  f"{_show(value)} with scene.kind '{self.kind}'")
        for f in dataclasses.fields(self):
            if f.name in COLMAP_FILTER_KEYS and self.kind != "colmap" \
                    and getattr(self, f.name) != f.default:
                raise ConfigError(f"scene.{f.name}: only used when scene.kind is 'colmap', "
                                  f"got {_show(getattr(self, f.name))} with scene.kind "
                                  f"'{self.kind}'")


@dataclass(frozen=True)
class PathConfig(_Section):
    """Cameras already taken, the goal and the number of free waypoints.

    Attributes
    ----------
    history : tuple of (x, y, z), or None
        Camera positions already seen [scene units], at least one; the last is the current
        position, the start of the path. None (the default): the scene's own history, the
        cameras of a COLMAP model, ``DEFAULT_HISTORY`` for every other kind (``Config``
        fills it in).
    goal : tuple of 3 float
        Final camera position [scene units], different from the start.
    waypoints : int
        Number ``K`` of free waypoints between start and goal, >= 1.
    interest : str or tuple of 3 float
        ``"centroid"`` of the current structure estimate, or a fixed point [scene units].
    segment_samples : int
        Interior points of every segment where the obstacles are evaluated (besides the
        cameras), >= 1. Two samples ``s`` apart that keep the margin ``m`` of a sphere of
        radius ``r`` keep the segment between them out of it while
        ``s <= 2 sqrt(m (2 r + m))`` (``nlpplan.model.obstacles.max_sample_spacing``).
    goal_orientation : str
        ``"look-at"`` (default: the goal camera looks at the interest point), ``"free"``
        (oriented like the waypoints, by ``camera.orientation``) or ``"given"``
        (``goal_rotation``).
    goal_rotation : tuple of 3 tuples of 3 float or None
        The goal camera's world-to-camera rotation (three rows; orthonormal, det +1) with
        ``goal_orientation: given`` (needed then, refused otherwise). In the yaw modes it
        must be one the camera can take: zero roll and ``camera.pitch`` (``yaw``) or a
        pitch within ``camera.pitch_limits`` (``yaw-pitch``).
    """

    _section = "path"

    history: tuple[tuple[float, float, float], ...] | None = _field(None, _history)
    goal: tuple[float, float, float] = _field((-5.0, 0.0, 0.0), _vector(3))
    waypoints: int = _field(4, _integer(ge=1, le=MAX_WAYPOINTS))
    interest: str | tuple[float, float, float] = _field("centroid", _interest)
    segment_samples: int = _field(4, _integer(ge=1, le=MAX_SEGMENT_SAMPLES))
    goal_orientation: str = _field("look-at", _choice(GOAL_ORIENTATIONS))
    goal_rotation: tuple[tuple[float, float, float], ...] | None = _field(None, _rotation)

    @property
    def start(self) -> tuple[float, float, float] | None:
        """The current camera position, the first point of the path [scene units]; None
        while the history is the scene's own."""
        return None if self.history is None else self.history[-1]

    def _validate(self) -> None:
        if self.start is not None and self.goal == self.start:
            raise ConfigError(f"path.goal: expected a position different from the start (the "
                              f"last path.history camera), got {_show(self.goal)}")
        given = self.goal_orientation == "given"
        if given and self.goal_rotation is None:
            raise ConfigError("path.goal_orientation: given needs path.goal_rotation (a 3 x 3 "
                              "world-to-camera rotation, three rows), got none")
        if not given and self.goal_rotation is not None:
            raise ConfigError("path.goal_rotation is used only with path.goal_orientation: "
                              f"given, got goal_orientation {self.goal_orientation!r}")


@dataclass(frozen=True)
class CostConfig(_Section):
    """Weights and form of ``C = U + alpha D + beta Phi``.

    Attributes
    ----------
    alpha : float
        Path weight [1 / scene unit^(q+2)], > 0.
    q : float
        Path exponent, >= 1.
    offset : float
        Segment length offset ``d`` [scene units], >= 0.
    beta : float
        Obstacle weight, >= 0.
    gamma : float
        Turning weight, >= 0 (default 0: none): ``C = U + alpha D + beta Phi + gamma T``
        with ``T = (M-1) sum_j 4 sin^2(theta_j / 2)`` over the rotation angles
        ``theta_j`` [rad] between consecutive cameras (``nlpplan.model.cost.turning_cost``).
    residual : str
        Path residual per segment: ``"vector"`` (3 entries) or ``"scalar"``.
    subset : int or None
        Plan on a subset of this many points when given, >= 1.
    criterion : str
        What ``U`` measures (``nlpplan.model.criteria``): ``"a-opt"`` (the mean trace of
        the point covariances, default), ``"relative-a"`` (the mean of each point's
        trace relative to its prior's), ``"d-opt"`` (the mean log det; needs
        ``bound: none`` and a solver with an exact or L-BFGS Hessian) or ``"phi-p"``
        (Kiefer's phi_p: the mean of ``(tr(Sigma_i^p) / 3)^(1/p)``, ``p = criterion_p``).
    criterion_p : int
        ``p`` of ``phi-p``, an integer in [1, 64] (default 1: a third of a-opt's U; large p
        approaches each point's largest variance).
    poses : str
        Future camera poses ``"known"`` (default) or ``"estimated"`` with the points (the
        marginal U of ``model.marginal``; the receding horizon then flies with a full
        bundle adjustment, ``loop.gtsam_ba``).
    pose_prior_sigma : (float, float)
        Pose prior of every future camera with ``poses: estimated``: rotation [rad] and
        position [scene units] standard deviations, both > 0.
    """

    _section = "cost"

    alpha: float = _field(1e-7, _number(gt=0))
    q: float = _field(2.0, _number(ge=1))
    offset: float = _field(0.0, _number(ge=0))
    beta: float = _field(1.0, _number(ge=0))
    residual: str = _field("vector", _choice(RESIDUAL_FORMS))
    subset: int | None = _field(None, _integer(ge=1, optional=True))
    criterion: str = _field("a-opt", _choice(CRITERIA))
    criterion_p: int = _field(1, _integer(ge=1, le=PHI_P_MAX))
    poses: str = _field("known", _choice(POSE_MODES))
    pose_prior_sigma: tuple[float, float] = _field((0.02, 0.2), _pose_sigmas)
    gamma: float = _field(0.0, _number(ge=0))


@dataclass(frozen=True)
class VisibilityConfig(_Section):
    """Smooth visibility weights (``model.information.visibility_weight``).

    Attributes
    ----------
    edge : float or None
        Ramp width of the logistic in-image weight (0.12 to 0.88) as a fraction of the image
        diagonal [-], > 0: scale-free, the same on any image size. None (the default): the
        planner's default edge (``planner.PlannerOptions.edge``), unless ``sharpness`` is
        given.
    sharpness : float or None
        The older, absolute form [1/px], > 0 (ramp ``4 / sharpness`` px): when given it is
        used as written (configs that set it keep their meaning); giving both is an error.
    inset : float
        Centre of the logistic edges this many ramp widths inside the image border, >= 0.
    continuation : bool
        Re-solve warm at sharper visibility until the smooth cost of the plan is within
        ``gap_tol`` of its hard cost (``Planner.sharpen``).
    gap_tol : float
        Relative smooth-vs-hard cost gap that ends the continuation [-], > 0.
    model : str or None
        ``fov`` (the field-of-view test) or ``learned`` (times each point's detection
        probability fitted from the map's observations, ``docs/visibility.md``); None (the
        default): ``learned`` where the map carries observations (``scene.kind: colmap``,
        online sessions and ``nlpplan replay``), ``fov`` otherwise
        (``Config.visibility_model``).
    """

    _section = "visibility"

    edge: float | None = _field(None, _number(gt=0, optional=True))
    sharpness: float | None = _field(None, _number(gt=0, optional=True))
    inset: float = _field(0.5, _number(ge=0))
    continuation: bool = _field(True, _boolean)
    gap_tol: float = _field(2e-3, _number(gt=0))
    model: str | None = _field(None, _choice(VISIBILITY_MODELS, optional=True))

    def _validate(self) -> None:
        if self.edge is not None and self.sharpness is not None:
            raise ConfigError("visibility: give edge (a fraction of the image diagonal) or "
                              "sharpness (1/px), not both")


@dataclass(frozen=True)
class SolverConfig(_Section):
    """Which solver runs and how.

    Attributes
    ----------
    name : str
        One of ``SOLVER_NAMES``.
    max_iter : int
        Iteration limit, >= 1.
    tol : float
        Convergence tolerance, > 0.
    time_limit : float or None
        Wall-clock limit per solve [s], > 0 when given.
    multistart : int
        Number of extra initial paths sampled inside the bound, >= 0.
    compiled : bool or None
        Generate, compile (once per shape, cached) and run C code of the problem's
        functions; None (the default) where a C compiler is found, else CasADi's virtual
        machine (see ``nlpplan.codegen``).
    kernels : bool or None
        Run the point kernels (SIMD C, any number of points per compiled shape:
        ``nlpplan.codegen.backend``) where compiled C runs; None (the default) wherever they
        cover the shape (known poses, ``camera.orientation: look-at``, no turning cost, no
        rig), else CasADi's generated code; true requires them; false: CasADi's code.
    hessian : str or None
        One of ``HESSIANS``; None (the default) takes the solver's own default: ``exact`` for
        IPOPT (its filter line search cycles on some scenes with Gauss-Newton),
        ``gauss-newton`` for lm, sqp and paper-lm, but ``exact`` for lm when
        ``camera.orientation`` is not look-at (``Solver.default_hessian``).
    options : Mapping
        Backend options, passed through untouched (read-only; ``dict(options)`` or
        ``options.to_dict()`` for a plain dict).
    """

    _section = "solver"

    name: str = _field("ipopt", _choice(SOLVER_NAMES))
    max_iter: int = _field(200, _integer(ge=1))
    tol: float = _field(1e-8, _number(gt=0))
    time_limit: float | None = _field(None, _number(gt=0, optional=True))
    multistart: int = _field(0, _integer(ge=0, le=MAX_MULTISTART))
    compiled: bool | None = _field(None, _auto_boolean)
    kernels: bool | None = _field(None, _auto_boolean)
    hessian: str | None = _field(None, _choice(HESSIANS, optional=True))
    options: Mapping[str, Any] = _field(FrozenDict(), _options)


@dataclass(frozen=True)
class RecedingConfig(_Section):
    """Receding-horizon loop.

    Attributes
    ----------
    enabled : bool
        Run the loop (plan, move, image, re-estimate, re-plan) instead of one plan.
    update_interest : bool
        Move the interest point to the new estimate's centroid after each step.
    trials : int
        Number of noise realizations, >= 1.
    horizon : str
        ``shrinking`` (the remaining K waypoints to the goal, one fewer per image) or
        ``fixed`` (K waypoints ``spacing`` apart ahead until the goal is within reach); used
        by online sessions (``nlpplan replay``, ``nlpplan.Session``); the simulated loop of
        ``nlpplan run`` flies ``shrinking``.
    spacing : float or None
        Waypoint spacing of the ``fixed`` horizon [scene units]; null: the distance to the
        goal over K + 1.
    """

    _section = "receding"

    enabled: bool = _field(False, _boolean)
    update_interest: bool = _field(False, _boolean)
    trials: int = _field(1, _integer(ge=1, le=MAX_TRIALS))
    horizon: str = _field("shrinking", _choice(HORIZONS))
    spacing: float | None = _field(None, _number(gt=0, optional=True))


@dataclass(frozen=True)
class SessionConfig(_Section):
    """Map management of an online session (``nlpplan replay``, ``nlpplan.Session``).

    Attributes
    ----------
    min_views : int
        Images that must see a point before it enters the map, >= 2.
    min_parallax_deg : float
        Smallest largest angle between two of a point's viewing rays [deg], >= 0.
    max_reprojection_px : float or None
        Map points with a larger reprojection error in any image are dropped [px]; null
        keeps all.
    bucket_base, bucket_growth : int, float
        Capacity buckets ``ceil(base * growth^k)`` of the compiled problems
        (``nlpplan.loop.buckets``) where the point kernels do not apply (on the kernels a
        plan is on exactly the map's points).
    full_every : int
        The whole map is adjusted every this many images; in between only the points the
        image observed (``loop.session_map``, known poses); 1: after every image. Default
        10 (the maps agree with those adjusted in full after every image to about 1e-10,
        benchmarks/incremental_map.md).
    compiled_map : bool
        The map's projections (its adjustment, priors, outlier and in-view tests) run in
        compiled C (``codegen.kernels.pointwise``) instead of CasADi's virtual machine;
        without a C compiler, CasADi's with one warning. Default true.
    visibility_every : int
        With ``visibility.model: learned`` the model's global weights are refit from the
        map every this many images, >= 1 (``loop.map_evidence``; each point's parameters
        follow every image).
    visibility_min_pairs : int
        Usable (point, image) pairs the first fit needs, >= 1; before it the session plans
        with the field-of-view test (the plan's ``visibility_note`` says so).
    """

    _section = "session"

    min_views: int = _field(2, _integer(ge=2, le=MAX_TRIALS))
    min_parallax_deg: float = _field(1.0, _number(ge=0))
    max_reprojection_px: float | None = _field(4.0, _number(gt=0, optional=True))
    bucket_base: int = _field(256, _integer(ge=1, le=MAX_POINTS))
    bucket_growth: float = _field(2.0, _number(gt=1))
    full_every: int = _field(10, _integer(ge=1))
    compiled_map: bool = _field(True, _boolean)
    visibility_every: int = _field(1, _integer(ge=1))
    visibility_min_pairs: int = _field(100, _integer(ge=1))


@dataclass(frozen=True)
class OutputConfig(_Section):
    """Where results go.

    Attributes
    ----------
    dir : str or None
        Output folder (as given: relative to the working directory of the run).
    figures : bool
        Write PNG figures.
    """

    _section = "output"

    dir: str | None = _field(None, _string(optional=True))
    figures: bool = _field(True, _boolean)
    exports: tuple[str, ...] | None = _field(None, _exports)
    frame: Mapping[str, Any] | None = _field(None, _frame)


@dataclass(frozen=True)
class TrajectoryConfig(_Section):
    """Limits that give the plan's cameras their times (``nlpplan.model.trajectory``:
    rest-to-rest, time-optimal straight segments).

    Attributes
    ----------
    speed : float
        Largest speed [m/s] (map units per second without ``output.frame``).
    acceleration : float
        Largest acceleration and deceleration [m/s^2].
    yaw_rate : float or None
        Largest heading rate about the up axis [rad/s]; null: headings do not limit.
    """

    _section = "trajectory"

    speed: float = _field(2.0, _number(gt=0))
    acceleration: float = _field(1.0, _number(gt=0))
    yaw_rate: float | None = _field(0.5, _number(gt=0, optional=True))


_SECTIONS: dict[str, type[_Section]] = {
    "camera": CameraConfig,
    "scene": SceneConfig,
    "path": PathConfig,
    "cost": CostConfig,
    "visibility": VisibilityConfig,
    "solver": SolverConfig,
    "receding": RecedingConfig,
    "session": SessionConfig,
    "output": OutputConfig,
    "trajectory": TrajectoryConfig,
}


@dataclass(frozen=True)
class Config(_Section):
    """A whole, validated experiment configuration.

    Sections may be given as their dataclass, as a mapping (validated like YAML) or omitted.

    Attributes
    ----------
    name : str
        Experiment name: one folder name (``runs/<name>``), printable, no path separator,
        not ``.`` or ``..``.
    seed : int
        Seed of every random choice, >= 0.
    camera, scene, path, cost, visibility, solver, receding, session, output, trajectory
        The sections.
    obstacles : tuple of Mapping
        Obstacle descriptions (read-only), validated by ``fields.obstacle_entry``; turned
        into objects by ``nlpplan.model.obstacles.build_obstacles``.
    bound : str
        Ellipsoid bound, one of ``BOUND_KINDS``.
    sweep : Mapping[str, tuple]
        Dotted config key -> values; one run per combination.
    rig : tuple of Mapping, or "model"
        The cameras of a multi-camera rig (``app.config.rig``; ``()``: the ``camera``
        alone; ``model``: a COLMAP scene's rig), validated by ``rig.rig_entries``;
        ``rig.rig_cameras`` builds them.
    base_dir : str
        Folder of the config file; not a YAML key, not compared, not in ``to_dict``.
    camera_given : Mapping[str, str]
        The ``camera`` keys the config set (a key of the raw mapping, or a field of a given
        ``CameraConfig`` that differs from its default) -> the value as given, rendered for
        messages; what ``resolve_config`` checks against a COLMAP model's camera. Not an
        argument, not compared, not in ``to_dict``.
    """

    name: str = _field("nlpplan", _plain_name)
    seed: int = _field(0, _integer(ge=0))
    camera: CameraConfig = field(default_factory=CameraConfig)
    scene: SceneConfig = field(default_factory=SceneConfig)
    path: PathConfig = field(default_factory=PathConfig)
    cost: CostConfig = field(default_factory=CostConfig)
    visibility: VisibilityConfig = field(default_factory=VisibilityConfig)
    obstacles: tuple[Mapping[str, Any], ...] = _field((), _obstacles)
    bound: str = _field("tight", _choice(BOUND_KINDS))
    solver: SolverConfig = field(default_factory=SolverConfig)
    receding: RecedingConfig = field(default_factory=RecedingConfig)
    session: SessionConfig = field(default_factory=SessionConfig)
    output: OutputConfig = field(default_factory=OutputConfig)
    trajectory: TrajectoryConfig = field(default_factory=TrajectoryConfig)
    sweep: Mapping[str, tuple[Any, ...]] = _field(FrozenDict(), _sweep)
    rig: tuple[Mapping[str, Any], ...] | str = _field((), rig_entries)
    base_dir: str = field(default=".", compare=False, metadata={"yaml": False})
    camera_given: Mapping[str, str] = field(default=FrozenDict(), init=False, compare=False,
                                            repr=False, metadata={"yaml": False})

    def __post_init__(self) -> None:
        object.__setattr__(self, "base_dir", _string()("base_dir", self.base_dir))
        object.__setattr__(self, "camera_given", _given_camera(self.camera))
        for key, cls in _SECTIONS.items():
            object.__setattr__(self, key, _build_section(cls, getattr(self, key), self.base_dir))
        self._check_fields()
        self._check_criterion_bound()
        rig_cameras(self)  # the rig's cameras against the camera section
        if self.path.goal_rotation is not None:  # the yaw modes' roll and pitch
            cam = self.camera
            with yaml_keys():
                check_goal_rotation(self.path.goal_rotation, cam.orientation, cam.pitch,
                                    cam.pitch_limits, cam.up, ConfigError)
        self._scene_defaults()
        self._check_visibility_model()

    @property
    def visibility_model(self) -> str:
        """The visibility model planned with: ``visibility.model``, or by default
        ``learned`` where the map carries observations (a COLMAP scene), ``fov``
        otherwise."""
        if self.visibility.model is not None:
            return self.visibility.model
        return "learned" if self.scene.kind in OBSERVED_SCENE_KINDS else "fov"

    def _check_visibility_model(self) -> None:
        """``visibility.model: learned`` needs a map with observations."""
        if self.visibility.model != "learned":
            return
        if self.scene.kind not in OBSERVED_SCENE_KINDS:
            raise ConfigError(
                f"visibility.model: learned fits each point's detection probability to the "
                f"map's observations (which images saw which points), and scene.kind "
                f"{self.scene.kind!r} has none; use a map with observations (scene.kind: "
                f"{', '.join(OBSERVED_SCENE_KINDS)}) or visibility.model: fov")

    def _check_criterion_bound(self) -> None:
        """Theorem 1's bound needs a lower bound of the criterion (``criteria.LOWER_BOUND``)."""
        if self.bound != "none" and not has_lower_bound(self.cost.criterion):
            raise ConfigError(
                f"bound: {self.bound!r} needs a lower bound of the criterion, and "
                f"cost.criterion {self.cost.criterion!r} (the mean log det) has none: set "
                "bound: none, or use cost.criterion a-opt or relative-a")

    def _scene_defaults(self) -> None:
        """Defaults that depend on the scene: the history of non-COLMAP scenes. (The camera
        of a COLMAP scene with ``scene.intrinsics: model`` is the model's: filled in by
        ``nlpplan.app.resolve.resolve_config``, which ``config_from_dict`` and
        ``load_config`` run after validation.)"""
        if self.path.history is None and self.scene.kind != "colmap":
            object.__setattr__(self, "path", dataclasses.replace(self.path,
                                                                 history=DEFAULT_HISTORY))

    def with_overrides(self, overrides: Mapping[str, Any]) -> Config:
        """New validated config with dotted keys replaced.

        Parameters
        ----------
        overrides : Mapping[str, Any]
            Dotted key (``"cost.alpha"``, ``"solver.options.mu_init"``, ``"sweep.cost.q"``)
            -> new value. Relative file names resolve against ``base_dir``.

        Returns
        -------
        Config
            The new configuration; ``self`` is unchanged.
        """
        data: dict[str, Any] = self.to_dict()
        for key, value in overrides.items():
            data = _with_key(data, key, value)
        return resolve_config(build_config(data, base_dir=self.base_dir))


def _given_camera(raw: Any) -> FrozenDict:
    """``Config.camera_given`` of the ``camera`` argument as given."""
    if isinstance(raw, Mapping):
        return FrozenDict({str(key): _show(value) for key, value in raw.items()})
    if isinstance(raw, CameraConfig):
        return FrozenDict({f.name: _show(getattr(raw, f.name))
                           for f in dataclasses.fields(CameraConfig)
                           if getattr(raw, f.name) != f.default})
    return FrozenDict()


def _yaml_keys(cls: type[_Section]) -> list[str]:
    return [f.name for f in dataclasses.fields(cls)
            if f.metadata.get("yaml", True)]


def _check_keys(data: Mapping[Any, Any], cls: type[_Section], where: str) -> None:
    valid = _yaml_keys(cls)
    for key in data:
        if key not in valid:
            raise _unknown_key(key, valid, where)


def _build_section(cls: type[_Section], value: Any, base_dir: str) -> _Section:
    if isinstance(value, cls):
        return value
    if value is None:  # an empty YAML section (`cost:`) means all defaults
        value = {}
    if not isinstance(value, Mapping):
        _fail(cls._section, "a mapping", value)
    _check_keys(value, cls, cls._section)
    kwargs = dict(value)
    if cls is SceneConfig:
        kwargs["base_dir"] = base_dir
    return cls(**kwargs)


def _check_dotted(key: Any, where: str = "") -> None:
    """Raise unless ``key`` names a config value: ``cost.alpha``, ``solver.options.x`` ..."""
    prefix = f"{where}: " if where else ""
    parts = key.split(".") if isinstance(key, str) else []
    if not parts or not all(parts):
        raise ConfigError(f"{prefix}invalid key {_show(key)}: expected a dotted name such "
                          f"as 'cost.alpha'")
    cls: type[_Section] = Config
    for i, part in enumerate(parts):
        scope = ".".join(parts[:i])
        if part not in _yaml_keys(cls):
            raise ConfigError(prefix + str(_unknown_key(part, _yaml_keys(cls), scope)))
        if (cls is Config and part == "sweep") or (cls is SolverConfig and part == "options") \
                or (cls is OutputConfig and part == "frame"):
            return  # free-form mappings: any sub-key is fine
        sub = _SECTIONS.get(part) if cls is Config else None
        if sub is None:
            if i + 1 < len(parts):
                raise ConfigError(f"{prefix}invalid key '{key}': "
                                  f"'{'.'.join(parts[:i + 1])}' is a value, not a section")
            return
        cls = sub


def _with_key(data: Mapping[str, Any], key: str, value: Any) -> dict[str, Any]:
    """Copy of the raw config ``data`` with the dotted ``key`` set to ``value``."""
    _check_dotted(key)
    parts = key.split(".")
    if parts[0] == "sweep" and len(parts) > 1:  # sweep keys are dotted names themselves
        _check_dotted(".".join(parts[1:]), where="sweep")
        parts = ["sweep", ".".join(parts[1:])]
    result = dict(data)
    node = result
    for i, part in enumerate(parts[:-1]):
        child = node.get(part)
        if child is None:
            child = {}
        elif not isinstance(child, Mapping):
            _fail(".".join(parts[:i + 1]), "a mapping", child)
        node[part] = dict(child)  # copy on the way down: the caller's data stays untouched
        node = node[part]
    node[parts[-1]] = value
    return result


def build_config(data: Mapping[str, Any] | None, base_dir: str | os.PathLike = ".") -> Config:
    """Validated ``Config`` from a raw mapping, before ``resolve_config`` (which
    ``config_from_dict`` runs): a COLMAP model's camera is not read here.

    Parameters
    ----------
    data : Mapping or None
        Sections and top-level keys; missing ones take their defaults.
    base_dir : str or PathLike
        Folder relative file names are resolved against.

    Returns
    -------
    Config
    """
    if data is None:
        data = {}
    if not isinstance(data, Mapping):
        _fail("config", "a mapping of sections at the top level", data)
    _check_keys(data, Config, "")
    return Config(**data, base_dir=os.path.abspath(os.fspath(base_dir)))
