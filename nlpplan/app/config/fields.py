"""Value checks of the config: each takes (dotted name, raw value) and returns the normalized
value or raises ``ConfigError`` whose message names the field, the value and what is valid.

Also the immutable containers (``FrozenDict``) that free-form values are frozen into, and
the validation of one ``obstacles`` entry (``obstacle_entry``; the kinds are
``nlpplan.model.obstacles.OBSTACLE_KINDS``).
"""

from __future__ import annotations

import difflib
import math
import numbers
import os
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import field
from typing import Any, NoReturn

import numpy as np

from nlpplan.app.values import show as _show
from nlpplan.app.values import thaw as _thaw
from nlpplan.errors import ConfigError
from nlpplan.model.camera import check_rotation
from nlpplan.model.obstacles import CONFIG_OBSTACLE_KINDS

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


# --------------------------------------------------------------------------------------------
# Value checks

Check = Callable[[str, Any], Any]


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


def _within(check: Check, low: float, high: float, why: str) -> Check:
    """``check``, then the range ``[low, high]`` (``why``: the reason, for the message); the
    messages of ``check`` stay as they are."""

    def bounded(name: str, value: Any) -> Any:
        x = check(name, value)
        if x is not None and not low <= x <= high:
            _fail(name, f"a number from {low:g} to {high:g} ({why})", value)
        return x

    return bounded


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


def _plain_name(name: str, value: Any) -> str:
    """A name that becomes one folder name (``runs/<name>``) and figure titles: a non-empty
    string of printable characters, no path separator, not ``.`` or ``..``."""
    expected = ("a non-empty plain name (printable, no slash or backslash, not '.' or "
                "'..'), such as 'doorway'")
    if not isinstance(value, str) or not value.strip() or value in (".", "..") \
            or "/" in value or "\\" in value or (os.altsep and os.altsep in value) \
            or not value.isprintable():
        _fail(name, expected, value)
    try:
        value.encode("utf-8")
    except UnicodeEncodeError:  # a lone surrogate (e.g. a "\udcff" escape)
        _fail(name, expected, value)
    return value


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


# Largest magnitude of a configured coordinate or vector entry [scene units]: far beyond
# any scene, and small enough that squares and products of coordinates stay finite.
COORDINATE_LIMIT = 1e12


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
        if any(abs(float(v)) > COORDINATE_LIMIT for v in items):
            _fail(name, f"{n} finite numbers with |x| <= {COORDINATE_LIMIT:g}", value)
        return tuple(float(v) for v in items)

    return check


def _coefficients(name: str, value: Any) -> tuple[float, ...]:
    """Up to 4 finite numbers (a camera model's distortion; its length is checked against
    the model by the section)."""
    items = value.tolist() if isinstance(value, np.ndarray) else value
    if not _is_sequence(value) or len(items) > 4 or not all(_is_number(v) for v in items):
        _fail(name, "a list of at most 4 finite numbers (the camera model's distortion "
              "coefficients)", value)
    return tuple(float(v) for v in items)


def _positions(name: str, value: Any) -> tuple[tuple[float, ...], ...]:
    if not _is_sequence(value) or len(value) < 1:
        _fail(name, "a list of at least one [x, y, z] position", value)
    vec3 = _vector(3)
    return tuple(vec3(f"{name}[{i}]", p) for i, p in enumerate(value))


def _history(name: str, value: Any) -> tuple[tuple[float, ...], ...] | None:
    return None if value is None else _positions(name, value)


def _rotation(name: str, value: Any) -> tuple[tuple[float, ...], ...] | None:
    """None, or a 3 x 3 world-to-camera rotation (three rows of three numbers; orthonormal
    with determinant +1, ``camera.check_rotation``)."""
    if value is None:
        return None
    rows = value.tolist() if isinstance(value, np.ndarray) else value
    if not (_is_sequence(rows) and len(rows) == 3 and all(
            _is_sequence(r) and len(r) == 3 and all(_is_number(v) for v in r) for r in rows)):
        _fail(name, "a 3 x 3 world-to-camera rotation: three rows of three numbers", value)
    R = check_rotation([[float(v) for v in r] for r in rows], name, ConfigError)
    return tuple(tuple(float(v) for v in r) for r in R)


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
    "map": {},  # the scene's points (model/map_obstacle.py)
}


def obstacle_entry(name: str, value: Any) -> FrozenDict:
    """Validate one obstacle mapping and fill in its defaults.

    ``{kind: sphere, center, radius}``, ``{kind: box, lower, upper}`` (axis-aligned,
    ``lower < upper`` on every axis) or ``{kind: halfspace, point, normal}`` (the obstacle
    is the side ``normal`` points away from) or ``{kind: map}`` (the scene's points), each
    with optional ``margin`` (> 0, default 0.1), ``weight`` (> 0, default 1; >= 0 for the
    map) and ``hard`` (default false). ``name`` is the dotted
    name used in messages (``obstacles[i]``).
    """
    value = _mapping(name, value)
    if "kind" not in value:
        raise ConfigError(f"{name}.kind: required, one of "
                          + ", ".join(f"'{k}'" for k in CONFIG_OBSTACLE_KINDS))
    kind = _choice(CONFIG_OBSTACLE_KINDS)(f"{name}.kind", value["kind"])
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
        if kind == "map" and key == "weight":  # 0: the map is kept hard or only reported
            check = _number(ge=0)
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


def _field(default: Any, check: Check) -> Any:
    """Dataclass field whose value is validated and normalized by ``check``."""
    return field(default=default, metadata={"check": check})


def _existing(name: str, value: str, base_dir: str, what: str) -> str:
    """Absolute path of ``value`` (relative to ``base_dir``), which must be a file/folder."""
    resolved = os.path.abspath(os.path.join(base_dir, os.path.expanduser(value)))
    if not os.path.exists(resolved):
        raise ConfigError(f"{name}: {what} '{value}' not found (resolved to {resolved})")
    if os.path.isdir(resolved) != (what == "folder"):
        raise ConfigError(f"{name}: expected a {what}, got '{value}' (resolved to {resolved})")
    return resolved


def _unknown_key(key: Any, valid: Sequence[str], where: str) -> ConfigError:
    dotted = f"{where}.{key}" if where else str(key)
    if not dotted.isprintable():  # a key with a newline or a control character
        dotted = dotted.encode("unicode_escape").decode("ascii")
    scope = f"in '{where}'" if where else "at the top level"
    hint = difflib.get_close_matches(str(key), valid, n=1)
    suffix = f" (did you mean '{hint[0]}'?)" if hint else ""
    return ConfigError(f"unknown key '{dotted}'; valid keys {scope}: "
                       f"{', '.join(sorted(valid))}{suffix}")
