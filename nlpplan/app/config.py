"""Experiment configuration: frozen dataclasses, YAML loading, validation and dotted overrides.

A configuration is a tree of frozen dataclasses, one per YAML section (DESIGN.md section 3).
Every value is validated and normalized when its dataclass is constructed (lists become
tuples, integers become floats where floats are meant, relative file names become absolute),
so an invalid ``Config`` cannot exist. Every error is a ``ConfigError`` whose one-line message
names the dotted field, the bad value and what is accepted.

Typical use::

    cfg = load_config("configs/doorway.yaml", ["cost.alpha=2e-7"])
    runs = [cfg.with_overrides({"cost.alpha": a}) for a in cfg.sweep.get("cost.alpha", ())]
"""

from __future__ import annotations

import dataclasses
import difflib
import math
import numbers
import os
import re
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import InitVar, dataclass, field
from typing import TYPE_CHECKING, Any, ClassVar, NoReturn

import numpy as np
import yaml

from nlpplan.errors import ConfigError

if TYPE_CHECKING:  # camera imports casadi; the config must stay importable on its own
    from nlpplan.model.camera import Intrinsics

__all__ = [
    "BOUND_KINDS",
    "HESSIANS",
    "POINT_FILE_SUFFIXES",
    "RESIDUAL_FORMS",
    "SCENE_KINDS",
    "SOLVER_NAMES",
    "CameraConfig",
    "Config",
    "ConfigError",
    "CostConfig",
    "FrozenDict",
    "OutputConfig",
    "PathConfig",
    "RecedingConfig",
    "SceneConfig",
    "SolverConfig",
    "VisibilityConfig",
    "config_from_dict",
    "load_config",
    "parse_override",
]

SCENE_KINDS = ("doorway", "cloud", "random", "file", "colmap")
SOLVER_NAMES = ("ipopt", "lm", "sqp", "paper-lm")
HESSIANS = ("gauss-newton", "exact", "lbfgs")
RESIDUAL_FORMS = ("vector", "scalar")
BOUND_KINDS = ("paper", "tight", "none")
POINT_FILE_SUFFIXES = (".npy", ".csv", ".npz")
# Upper limits of sizes that grow the symbolic problem: the graph, its compile time and the
# exact Hessian grow with K^2 and N K, so a typo (waypoints: 1548658) would exhaust memory
# instead of failing with a message.
MAX_WAYPOINTS = 100
MAX_POINTS = 1_000_000
INTRINSICS_SOURCES = ("model", "config")
OBSTACLE_KINDS = ("sphere", "box", "halfspace")
# path.history of the non-COLMAP scenes when the config gives none (a COLMAP scene's default
# history is its own cameras)
DEFAULT_HISTORY = ((6.0, 0.0, 0.0), (5.0, 0.0, 0.0))


# --------------------------------------------------------------------------------------------
# Immutable containers


class FrozenDict(Mapping[str, Any]):
    """Read-only, hashable mapping; nested dicts and lists are frozen too.

    Used for free-form values (backend options, obstacles, sweeps) so that a frozen ``Config``
    is immutable all the way down and stays hashable. ``to_dict()`` gives plain dicts and lists.
    """

    __slots__ = ("_data",)

    def __init__(self, data: Mapping[str, Any] | None = None) -> None:
        self._data = {key: _freeze(value) for key, value in (data or {}).items()}

    def __getitem__(self, key: str) -> Any:
        return self._data[key]

    def __iter__(self) -> Iterator[str]:
        return iter(self._data)

    def __len__(self) -> int:
        return len(self._data)

    def __hash__(self) -> int:
        return hash(frozenset(self._data.items()))

    def __repr__(self) -> str:
        return f"FrozenDict({self._data!r})"

    def to_dict(self) -> dict[str, Any]:
        """Deep copy as plain ``dict``/``list`` values."""
        return _thaw(self)


def _freeze(value: Any) -> Any:
    if isinstance(value, Mapping):
        return value if isinstance(value, FrozenDict) else FrozenDict(value)
    if isinstance(value, (list, tuple)):
        return tuple(_freeze(v) for v in value)
    if isinstance(value, (set, frozenset)):
        return frozenset(_freeze(v) for v in value)
    if isinstance(value, (np.ndarray, np.generic)):
        return _freeze(value.tolist())
    return value


def _thaw(value: Any) -> Any:
    if isinstance(value, _Section):
        return value.to_dict()
    if isinstance(value, Mapping):
        return {key: _thaw(v) for key, v in value.items()}
    if isinstance(value, (list, tuple, set, frozenset)):
        return [_thaw(v) for v in value]
    return value


# --------------------------------------------------------------------------------------------
# Value checks: each takes (dotted name, raw value) and returns the normalized value or raises.

Check = Callable[[str, Any], Any]


def _show(value: Any) -> str:
    """YAML-like rendering of a bad value for messages, cut to a readable length."""
    if isinstance(value, (np.ndarray, np.generic)):
        value = value.tolist()
    if value is None:
        return "null"
    if isinstance(value, bool):
        return "true" if value else "false"
    text = repr(_thaw(value))
    return text if len(text) <= 80 else text[:76] + " ..."


def _fail(name: str, expected: str, value: Any) -> NoReturn:
    raise ConfigError(f"{name}: expected {expected}, got {_show(value)}")


def _is_number(value: Any) -> bool:
    # bool is an int subclass, but `alpha: true` is a mistake, never a number
    return (isinstance(value, numbers.Real) and not isinstance(value, bool)
            and math.isfinite(value))


def _limits(gt: float | None, ge: float | None) -> str:
    if gt is not None:
        return f" > {gt:g}"
    if ge is not None:
        return f" >= {ge:g}"
    return ""


def _in_limits(x: float, gt: float | None, ge: float | None) -> bool:
    return (gt is None or x > gt) and (ge is None or x >= ge)


def _number(gt: float | None = None, ge: float | None = None, optional: bool = False) -> Check:
    expected = ("a number" + _limits(gt, ge) if gt is not None or ge is not None
                else "a finite number") + (" or null" if optional else "")

    def check(name: str, value: Any) -> float | None:
        if value is None and optional:
            return None
        if not _is_number(value) or not _in_limits(float(value), gt, ge):
            _fail(name, expected, value)
        return float(value)

    return check


def _integer(ge: int | None = None, optional: bool = False, le: int | None = None) -> Check:
    expected = ("an integer" + _limits(None, ge) + (f" and <= {le}" if le is not None else "")
                + (" or null" if optional else ""))

    def check(name: str, value: Any) -> int | None:
        if value is None and optional:
            return None
        # 4.0 is accepted as 4 (YAML and numpy produce such floats); 4.5 is not
        if not _is_number(value) or not float(value).is_integer():
            _fail(name, expected, value)
        number = int(value)
        if not _in_limits(number, None, ge) or (le is not None and number > le):
            _fail(name, expected, value)
        return number

    return check


def _boolean(name: str, value: Any) -> bool:
    if not isinstance(value, (bool, np.bool_)):  # 0 and 1 are not booleans
        _fail(name, "true or false", value)
    return bool(value)


def _auto_boolean(name: str, value: Any) -> bool | None:
    # null means "decide where it is used" (solver.compiled: wherever a C compiler is found)
    return None if value is None else _boolean(name, value)


def _string(optional: bool = False) -> Check:
    expected = "a non-empty string" + (" or null" if optional else "")

    def check(name: str, value: Any) -> str | None:
        if value is None and optional:
            return None
        if isinstance(value, os.PathLike):
            value = os.fspath(value)
        if not isinstance(value, str) or not value:
            _fail(name, expected, value)
        return value

    return check


def _choice(choices: tuple[str, ...], optional: bool = False) -> Check:
    expected = "one of " + ", ".join(f"'{c}'" for c in choices) + (" or null" if optional else "")

    def check(name: str, value: Any) -> str | None:
        if optional and value is None:
            return None
        if isinstance(value, str) and value in choices:
            return value
        hint = difflib.get_close_matches(value, choices, n=1) if isinstance(value, str) else []
        suffix = f" (did you mean '{hint[0]}'?)" if hint else ""
        raise ConfigError(f"{name}: expected {expected}, got {_show(value)}{suffix}")

    return check


def _is_sequence(value: Any) -> bool:
    return isinstance(value, (list, tuple, np.ndarray))


def _vector(n: int, gt: float | None = None, nonzero: bool = False,
            expected: str | None = None) -> Check:
    what = expected or (f"{n} finite numbers" + _limits(gt, None)
                        + (", not all zero" if nonzero else ""))

    def check(name: str, value: Any) -> tuple[float, ...]:
        items = value.tolist() if isinstance(value, np.ndarray) else value
        if (not _is_sequence(value) or len(items) != n
                or not all(_is_number(v) and _in_limits(float(v), gt, None) for v in items)
                or (nonzero and not any(items))):
            _fail(name, what, value)
        return tuple(float(v) for v in items)

    return check


def _positions(name: str, value: Any) -> tuple[tuple[float, ...], ...]:
    if not _is_sequence(value) or len(value) < 1:
        _fail(name, "a list of at least one [x, y, z] position", value)
    vec3 = _vector(3)
    return tuple(vec3(f"{name}[{i}]", p) for i, p in enumerate(value))


def _history(name: str, value: Any) -> tuple[tuple[float, ...], ...] | None:
    return None if value is None else _positions(name, value)


def _interest(name: str, value: Any) -> str | tuple[float, ...]:
    expected = "'centroid' or 3 finite numbers"
    if isinstance(value, str):
        if value != "centroid":
            _fail(name, expected, value)
        return value
    return _vector(3, expected=expected)(name, value)


def _mapping(name: str, value: Any, what: str = "a mapping") -> FrozenDict:
    if not isinstance(value, Mapping):
        _fail(name, what, value)
    for key in value:
        if not isinstance(key, str):
            raise ConfigError(f"{name}: keys must be strings, got {_show(key)}")
    return FrozenDict(value)


def _options(name: str, value: Any) -> FrozenDict:
    return _mapping(name, {} if value is None else value, "a mapping of backend options")


# Fields of every obstacle: (default, check). ``margin`` is the safety distance [scene
# units] within which the potential is nonzero; ``weight`` scales its potential.
_OBSTACLE_COMMON: dict[str, tuple[Any, Check]] = {
    "margin": (0.1, _number(gt=0)),
    "weight": (1.0, _number(gt=0)),
    "hard": (False, _boolean),
}
# Required fields of each obstacle kind.
_OBSTACLE_FIELDS: dict[str, dict[str, Check]] = {
    "sphere": {"center": _vector(3), "radius": _number(gt=0)},
    "box": {"lower": _vector(3), "upper": _vector(3)},
    "halfspace": {"point": _vector(3), "normal": _vector(3, nonzero=True)},
}


def obstacle_entry(name: str, value: Any) -> FrozenDict:
    """Validate one obstacle mapping and fill in its defaults.

    ``{kind: sphere, center, radius}``, ``{kind: box, lower, upper}`` (axis-aligned,
    ``lower < upper`` on every axis) or ``{kind: halfspace, point, normal}`` (the obstacle
    is the side ``normal`` points away from), each with optional ``margin`` (> 0, default
    0.1), ``weight`` (> 0, default 1) and ``hard`` (default false). ``name`` is the dotted
    name used in messages (``obstacles[i]``).
    """
    value = _mapping(name, value)
    if "kind" not in value:
        raise ConfigError(f"{name}.kind: required, one of "
                          + ", ".join(f"'{k}'" for k in OBSTACLE_KINDS))
    kind = _choice(OBSTACLE_KINDS)(f"{name}.kind", value["kind"])
    fields = _OBSTACLE_FIELDS[kind]
    valid = ["kind", *fields, *_OBSTACLE_COMMON]
    for key in value:
        if key not in valid:
            raise _unknown_key(key, valid, name)
    out: dict[str, Any] = {"kind": kind}
    for key, check in fields.items():
        if key not in value:
            raise ConfigError(f"{name}.{key}: required for a {kind} (a {kind} needs "
                              f"{', '.join(fields)})")
        out[key] = check(f"{name}.{key}", value[key])
    for key, (default, check) in _OBSTACLE_COMMON.items():
        out[key] = check(f"{name}.{key}", value.get(key, default))
    if kind == "box" and not all(lo < hi for lo, hi in zip(out["lower"], out["upper"],
                                                            strict=True)):
        _fail(f"{name}.upper", f"3 numbers each > the lower corner {_show(out['lower'])}",
              value["upper"])
    return FrozenDict(out)


def _obstacles(name: str, value: Any) -> tuple[FrozenDict, ...]:
    if value is None:
        return ()
    if not _is_sequence(value):
        _fail(name, "a list of obstacle mappings", value)
    # every entry's shape first, then the contents (a non-mapping is the plainer mistake)
    items = [_mapping(f"{name}[{i}]", item) for i, item in enumerate(value)]
    return tuple(obstacle_entry(f"{name}[{i}]", item) for i, item in enumerate(items))


def _percentile(name: str, value: Any) -> float | None:
    if value is None:
        return None
    if not _is_number(value) or not 0 <= float(value) < 50:
        _fail(name, "a number in [0, 50) or null", value)
    return float(value)


def _sweep(name: str, value: Any) -> FrozenDict:
    value = _mapping(name, {} if value is None else value, "a mapping of dotted keys to lists")
    for key, values in value.items():
        _check_dotted(key, where=name)
        if key == "sweep" or key.startswith("sweep."):
            raise ConfigError(f"{name}: cannot sweep '{key}'")
        if not isinstance(values, tuple) or not values:  # lists are frozen to tuples
            _fail(f"{name}.{key}", "a non-empty list of values", values)
    return value


def _field(default: Any, check: Check) -> Any:
    """Dataclass field whose value is validated and normalized by ``check``."""
    return field(default=default, metadata={"check": check})


# --------------------------------------------------------------------------------------------
# Sections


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
    distortion : tuple of 2 float
        Radial distortion ``(k1, k2)`` on normalized coordinates.
    sigma : float
        Standard deviation of the isotropic pixel noise [px], > 0.
    up : tuple of 3 float
        World up direction used by the look-at rotation, nonzero.
    """

    _section = "camera"

    fx: float = _field(500.0, _number(gt=0))
    fy: float = _field(500.0, _number(gt=0))
    cx: float = _field(320.0, _number())
    cy: float = _field(240.0, _number())
    width: float = _field(640.0, _number(gt=0))
    height: float = _field(480.0, _number(gt=0))
    distortion: tuple[float, float] = _field((0.0, 0.0), _vector(2))
    sigma: float = _field(1.0, _number(gt=0))
    up: tuple[float, float, float] = _field((0.0, 0.0, 1.0), _vector(3, nonzero=True))

    def intrinsics(self) -> Intrinsics:
        """The camera model's ``Intrinsics`` of this section."""
        from nlpplan.model.camera import Intrinsics

        k1, k2 = self.distortion
        return Intrinsics(self.fx, self.fy, self.cx, self.cy, self.width, self.height, k1, k2)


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
    base_dir : str
        Init-only, not stored: the folder relative ``points`` and ``path`` are resolved
        against (the config file's folder; the working directory by default).
    """

    _section = "scene"

    kind: str = _field("cloud", _choice(SCENE_KINDS))
    n_points: int = _field(200, _integer(ge=1, le=MAX_POINTS))
    center: tuple[float, float, float] = _field((0.0, 4.0, 0.0), _vector(3))
    extent: tuple[float, float, float] = _field((4.0, 1.0, 2.0), _vector(3, gt=0))
    rows: int = _field(5, _integer(ge=2, le=1000))
    cols: int = _field(5, _integer(ge=2, le=1000))
    door_width: float = _field(1.0, _number(gt=0))
    door_height: float = _field(2.0, _number(gt=0))
    points: str | None = _field(None, _string(optional=True))
    path: str | None = _field(None, _string(optional=True))
    regularization: float = _field(0.0, _number(ge=0))
    intrinsics: str = _field("model", _choice(INTRINSICS_SOURCES))
    min_track: int | None = _field(None, _integer(ge=1, optional=True))
    max_error: float | None = _field(None, _number(gt=0, optional=True))
    box_percentile: float | None = _field(None, _percentile)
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


def _existing(name: str, value: str, base_dir: str, what: str) -> str:
    """Absolute path of ``value`` (relative to ``base_dir``), which must be a file/folder."""
    resolved = os.path.abspath(os.path.join(base_dir, os.path.expanduser(value)))
    if not os.path.exists(resolved):
        raise ConfigError(f"{name}: {what} '{value}' not found (resolved to {resolved})")
    if os.path.isdir(resolved) != (what == "folder"):
        raise ConfigError(f"{name}: expected a {what}, got '{value}' (resolved to {resolved})")
    return resolved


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
    """

    _section = "path"

    history: tuple[tuple[float, float, float], ...] | None = _field(None, _history)
    goal: tuple[float, float, float] = _field((-5.0, 0.0, 0.0), _vector(3))
    waypoints: int = _field(4, _integer(ge=1, le=MAX_WAYPOINTS))
    interest: str | tuple[float, float, float] = _field("centroid", _interest)
    segment_samples: int = _field(4, _integer(ge=1, le=100))

    @property
    def start(self) -> tuple[float, float, float] | None:
        """The current camera position, the first point of the path [scene units]; None
        while the history is the scene's own."""
        return None if self.history is None else self.history[-1]

    def _validate(self) -> None:
        if self.start is not None and self.goal == self.start:
            raise ConfigError(f"path.goal: expected a position different from the start (the "
                              f"last path.history camera), got {_show(self.goal)}")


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
    residual : str
        Path residual per segment: ``"vector"`` (3 entries) or ``"scalar"``.
    subset : int or None
        Plan on a subset of this many points when given, >= 1.
    """

    _section = "cost"

    alpha: float = _field(1e-7, _number(gt=0))
    q: float = _field(2.0, _number(ge=1))
    offset: float = _field(0.0, _number(ge=0))
    beta: float = _field(1.0, _number(ge=0))
    residual: str = _field("vector", _choice(RESIDUAL_FORMS))
    subset: int | None = _field(None, _integer(ge=1, optional=True))


@dataclass(frozen=True)
class VisibilityConfig(_Section):
    """Smooth visibility weights.

    Attributes
    ----------
    sharpness : float
        Slope of the logistic in-image weight [1/px], > 0; large tends to the hard test.
    """

    _section = "visibility"

    sharpness: float = _field(0.1, _number(gt=0))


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
    hessian : str or None
        One of ``HESSIANS``; None (the default) takes the solver's own default: ``exact`` for
        IPOPT (its filter line search cycles on some scenes with Gauss-Newton),
        ``gauss-newton`` for lm, sqp and paper-lm.
    options : Mapping
        Backend options, passed through untouched (read-only; ``dict(options)`` or
        ``options.to_dict()`` for a plain dict).
    """

    _section = "solver"

    name: str = _field("ipopt", _choice(SOLVER_NAMES))
    max_iter: int = _field(200, _integer(ge=1))
    tol: float = _field(1e-8, _number(gt=0))
    time_limit: float | None = _field(None, _number(gt=0, optional=True))
    multistart: int = _field(0, _integer(ge=0, le=10000))
    compiled: bool | None = _field(None, _auto_boolean)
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
    """

    _section = "receding"

    enabled: bool = _field(False, _boolean)
    update_interest: bool = _field(False, _boolean)
    trials: int = _field(1, _integer(ge=1, le=100000))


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


_SECTIONS: dict[str, type[_Section]] = {
    "camera": CameraConfig,
    "scene": SceneConfig,
    "path": PathConfig,
    "cost": CostConfig,
    "visibility": VisibilityConfig,
    "solver": SolverConfig,
    "receding": RecedingConfig,
    "output": OutputConfig,
}


@dataclass(frozen=True)
class Config(_Section):
    """A whole, validated experiment configuration.

    Sections may be given as their dataclass, as a mapping (validated like YAML) or omitted.

    Attributes
    ----------
    name : str
        Experiment name.
    seed : int
        Seed of every random choice, >= 0.
    camera, scene, path, cost, visibility, solver, receding, output
        The sections.
    obstacles : tuple of Mapping
        Obstacle descriptions (read-only), validated by the obstacle module.
    bound : str
        Ellipsoid bound, one of ``BOUND_KINDS``.
    sweep : Mapping[str, tuple]
        Dotted config key -> values; one run per combination.
    base_dir : str
        Folder of the config file; not a YAML key, not compared, not in ``to_dict``.
    """

    name: str = _field("nlpplan", _string())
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
    output: OutputConfig = field(default_factory=OutputConfig)
    sweep: Mapping[str, tuple[Any, ...]] = _field(FrozenDict(), _sweep)
    base_dir: str = field(default=".", compare=False, metadata={"yaml": False})

    def __post_init__(self) -> None:
        object.__setattr__(self, "base_dir", _string()("base_dir", self.base_dir))
        raw_camera = self.camera
        for key, cls in _SECTIONS.items():
            object.__setattr__(self, key, _build_section(cls, getattr(self, key), self.base_dir))
        self._check_fields()
        self._scene_defaults(raw_camera)

    def _scene_defaults(self, raw_camera: Any) -> None:
        """Defaults that depend on the scene: the history of non-COLMAP scenes and, for a
        COLMAP scene with ``scene.intrinsics: model``, the model's camera."""
        if self.path.history is None and self.scene.kind != "colmap":
            object.__setattr__(self, "path", dataclasses.replace(self.path,
                                                                 history=DEFAULT_HISTORY))
        if self.scene.kind == "colmap" and self.scene.intrinsics == "model":
            object.__setattr__(self, "camera",
                               _model_camera(self.camera, raw_camera, self.scene.path))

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
        return config_from_dict(data, base_dir=self.base_dir)


def _model_camera(camera: CameraConfig, raw: Any, folder: str) -> CameraConfig:
    """``camera`` with the intrinsics and distortion of the COLMAP model in ``folder``.

    A field the config set (a key of the raw mapping, or a field of a given
    ``CameraConfig`` that differs from its default) must agree with the model. Without
    ``cameras.txt`` the camera is left as it is: building the scene reports the missing model.
    """
    if not os.path.isfile(os.path.join(folder, "cameras.txt")):
        return camera
    from nlpplan.scenes.colmap import ColmapError, planning_camera

    try:
        model = planning_camera(folder)
    except ColmapError as exc:
        raise ConfigError(f"scene.path: {exc}") from None
    fields = model.camera_fields()
    if isinstance(raw, Mapping):
        given = set(raw)
    elif isinstance(raw, CameraConfig):
        given = {f.name for f in dataclasses.fields(CameraConfig)
                 if getattr(raw, f.name) != f.default}
    else:
        given = set()
    for key, value in fields.items():
        mine = np.atleast_1d(getattr(camera, key))
        if key in given and not np.allclose(mine, np.atleast_1d(value), rtol=1e-12, atol=0):
            shown = raw[key] if isinstance(raw, Mapping) else getattr(camera, key)
            raise ConfigError(
                f"camera.{key}: {_show(shown)} differs from the COLMAP model's "
                f"camera ({_show(value)}), which scene.intrinsics 'model' plans with; remove "
                f"camera.{key} or set scene.intrinsics: config")
    return dataclasses.replace(camera, **fields)


def _yaml_keys(cls: type[_Section]) -> list[str]:
    return [f.name for f in dataclasses.fields(cls)
            if f.metadata.get("yaml", True)]


def _unknown_key(key: Any, valid: Sequence[str], where: str) -> ConfigError:
    dotted = f"{where}.{key}" if where else str(key)
    if not dotted.isprintable():  # a key with a newline or a control character
        dotted = dotted.encode("unicode_escape").decode("ascii")
    scope = f"in '{where}'" if where else "at the top level"
    hint = difflib.get_close_matches(str(key), valid, n=1)
    suffix = f" (did you mean '{hint[0]}'?)" if hint else ""
    return ConfigError(f"unknown key '{dotted}'; valid keys {scope}: "
                       f"{', '.join(sorted(valid))}{suffix}")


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
        if (cls is Config and part == "sweep") or (cls is SolverConfig and part == "options"):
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


# --------------------------------------------------------------------------------------------
# YAML


class _Loader(yaml.SafeLoader):
    """``yaml.SafeLoader`` that reads ``1e-7`` as a float and rejects duplicate keys.

    YAML 1.1 (PyYAML) needs a dot in a float, so ``alpha: 1e-7`` would be the string
    ``'1e-7'``, in the config and in backend options alike. Duplicate keys would silently
    keep the last value.
    """

    def construct_mapping(self, node: yaml.MappingNode, deep: bool = False) -> dict:
        if not isinstance(node, yaml.MappingNode):  # e.g. `!!set [1, 2]`
            raise yaml.constructor.ConstructorError(
                None, None, f"expected a mapping node, but found {node.id}", node.start_mark)
        seen: set[Any] = set()
        for key_node, _ in node.value:
            if key_node.tag == "tag:yaml.org,2002:merge":
                continue  # `<<: *base` may legitimately be followed by overriding keys
            key = self.construct_object(key_node, deep=True)
            try:
                duplicate = key in seen
                seen.add(key)
            except TypeError:  # unhashable key: the base class reports it
                continue
            if duplicate:
                raise yaml.constructor.ConstructorError(
                    "while constructing a mapping", node.start_mark,
                    f"found duplicate key {key!r}", key_node.start_mark)
        return super().construct_mapping(node, deep=deep)


_Loader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"^[-+]?(?:[0-9][0-9_]*(?:\.[0-9_]*)?|\.[0-9_]+)[eE][-+]?[0-9]+$"),
    list("-+0123456789."),
)


def _parse_yaml(text: str) -> Any:
    return yaml.load(text, Loader=_Loader)  # safe: _Loader is a SafeLoader


def config_from_dict(data: Mapping[str, Any] | None, base_dir: str | os.PathLike = ".") -> Config:
    """Validated ``Config`` from a raw mapping (as read from YAML or given by ``to_dict``).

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


def parse_override(text: str) -> tuple[str, Any]:
    """Split ``"dotted.key=value"`` and parse the value as YAML.

    ``"[1,2,3]"`` gives a list, ``"true"`` a bool, ``"2e-7"`` a float, an empty value null;
    text that is not valid YAML is kept as a string.

    Raises
    ------
    ConfigError
        Without ``'='`` or with an empty key.
    """
    key, sep, raw = text.partition("=")
    key = key.strip()
    if not sep or not key:
        raise ConfigError(f"override '{text}': expected 'dotted.key=value', "
                          f"such as 'cost.alpha=2e-7'")
    try:
        value = _parse_yaml(raw.strip())
    except yaml.YAMLError:
        value = raw.strip()
    return key, value


def load_config(path: str | os.PathLike, overrides: Sequence[str] = ()) -> Config:
    """Read, override and validate a YAML config file.

    Parameters
    ----------
    path : str or PathLike
        The YAML file; relative file names inside resolve against its folder.
    overrides : sequence of str
        ``"dotted.key=value"`` items applied in order to the raw YAML before validation.

    Returns
    -------
    Config

    Raises
    ------
    ConfigError
        Missing or unreadable file, invalid YAML, unknown key or invalid value.
    """
    name = os.fspath(path)
    try:
        with open(name, encoding="utf-8") as stream:
            text = stream.read()
    except FileNotFoundError:
        raise ConfigError(f"config file '{name}' not found") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"config file '{name}': cannot read it ({exc})") from None
    try:
        data = _parse_yaml(text)
    except yaml.MarkedYAMLError as exc:
        mark = exc.problem_mark or exc.context_mark
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark else ""
        raise ConfigError(f"config file '{name}': invalid YAML{where}: {exc.problem}") from None
    except yaml.YAMLError as exc:
        raise ConfigError(f"config file '{name}': invalid YAML: {exc}") from None
    if data is None:  # an empty file: all defaults
        data = {}
    if not isinstance(data, Mapping):
        raise ConfigError(f"config file '{name}': expected a mapping of sections at the top "
                          f"level, got {_show(data)}")
    for item in overrides:
        data = _with_key(data, *parse_override(item))
    return config_from_dict(data, base_dir=os.path.dirname(os.path.abspath(name)))
