"""Backend options checked against the backends' own option lists before a solve.

``solver.options`` is passed to CasADi untouched (``solvers/ipopt.py``, ``solvers/sqp.py``),
and CasADi reports a bad option late and obscurely (``Assertion "is_int()" failed: type
mismatch``, ``Invalid options were detected by Ipopt.``) or not at all: ``max_iter: 3.5``
is truncated, ``max_iter: 2**63`` wraps, ``hessian_approximation: bogus`` is ignored, an
IPOPT integer beyond the C ``int`` is refused without naming it. Here every option is
checked against

- CasADi's option tables (``casadi.nlpsol_option_type`` / ``nlpsol_option_info``, the
  plugin's ``nlpsol_options`` plus the options common to all nlpsol, read once from
  ``print_options`` of a trivial solver), for ``sqpmethod``, for the CasADi-level options
  of the ``ipopt`` plugin and (``conic_*``) for ``qpsol_options``;
- IPOPT's registered options, read once per process from IPOPT itself: a trivial
  one-variable NLP solved with ``print_options_documentation`` in the doxygen format, whose
  text states every option's type (real, integer, string), range and valid strings.
  IPOPT keeps a few options out of its documentation (``sb``); a name missing from it is
  asked of IPOPT directly (a trivial solver built with just that option) before it is
  called unknown. If the documentation cannot be read, names and values pass unchecked.

Errors are ``SolverError`` with one line naming the option (as the dotted config key),
the value and what is valid; an unknown name comes with its close matches and the command
that lists all: ``python -m nlpplan.solvers.backend_options ipopt`` (or ``ipopt-casadi``
for the CasADi-level options of the ipopt plugin, ``sqpmethod``, ``qrqp``).
"""

from __future__ import annotations

import contextlib
import difflib
import functools
import io
import math
import re
import subprocess
import sys
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import casadi as ca

from nlpplan.errors import SolverError

# The core's name of the backend options (an error's ``key``; the app says solver.options).
OPTIONS_KEY = "SolverOptions.options"
OPTIONS_PREFIX = OPTIONS_KEY + "."

INT_MIN, INT_MAX = -(2**31), 2**31 - 1  # IPOPT's Index is a C int
INT64_MIN, INT64_MAX = -(2**63), 2**63 - 1  # casadi_int
_LIST_HINT = "python -m nlpplan.solvers.backend_options"


@dataclass(frozen=True)
class IpoptOption:
    """One registered IPOPT option.

    Attributes
    ----------
    name : the option's name.
    kind : ``"real"``, ``"integer"`` or ``"string"``.
    lower, upper : bounds (None: unbounded); ``lower_strict``/``upper_strict``: ``<``.
    values : valid strings of a string option (lower case; empty: any string).
    """

    name: str
    kind: str
    lower: float | None = None
    upper: float | None = None
    lower_strict: bool = False
    upper_strict: bool = False
    values: tuple[str, ...] = ()

    def describe(self) -> str:
        """What is valid, e.g. ``an integer with 0 <= max_iter`` or ``one of 'a', 'b'``."""
        if self.kind == "string":
            return ("one of " + ", ".join(repr(v) for v in self.values)) if self.values \
                else "a string"
        what = "an integer" if self.kind == "integer" else "a number"
        lo = "" if self.lower is None else \
            f"{_num(self.lower)} {'<' if self.lower_strict else '<='} "
        hi = "" if self.upper is None else \
            f" {'<' if self.upper_strict else '<='} {_num(self.upper)}"
        return what + (f" with {lo}{self.name}{hi}" if lo or hi else "")


def _num(x: float) -> str:
    return str(int(x)) if float(x).is_integer() and abs(x) < 1e15 else repr(float(x))


# --------------------------------------------------------------------------------------------
# IPOPT's option list

_PROBE = ("import casadi as ca, sys\n"
          "x = ca.SX.sym('x')\n"
          "S = ca.nlpsol('s', 'ipopt', {'x': x, 'f': x**2}, {'print_time': False, 'ipopt': %r})\n"
          "S(x0=1)\n")
_DOC_OPTIONS = {"print_options_documentation": "yes", "print_options_mode": "doxygen",
                "print_advanced_options": "yes", "sb": "yes", "max_iter": 0,
                "print_user_options": "no"}


def _ipopt_documentation() -> str:
    """IPOPT's option documentation (doxygen format), '' if it cannot be had."""
    x = ca.SX.sym("x")
    buf = io.StringIO()
    try:
        # CasADi writes IPOPT's journal through Python's sys.stdout
        with contextlib.redirect_stdout(buf):
            S = ca.nlpsol("nlpplan_ipopt_doc", "ipopt", {"x": x, "f": x**2},
                          {"print_time": False, "ipopt": dict(_DOC_OPTIONS)})
            S(x0=1)
    except Exception:  # noqa: BLE001 - any failure: try the subprocess, then give up
        pass
    text = buf.getvalue()
    if "\\anchor OPT_" in text:
        return text
    try:  # a build printing to the C stdout instead: capture a child's
        out = subprocess.run([sys.executable, "-c", _PROBE % (_DOC_OPTIONS,)],
                             capture_output=True, text=True, timeout=30)
        return out.stdout
    except (OSError, subprocess.SubprocessError):
        return ""


_SUP = re.compile(r"^([-+]?)(\d+(?:\.\d+)?)<sup>([-+]?\d+)</sup>$")


def _parse_number(token: str) -> float:
    m = _SUP.match(token)  # "10<sup>-08</sup>" is 10^-8; "2.5<sup>..." would be 2.5 * 10^...
    if m:
        sign, mant, exp = m.groups()
        base = float(mant)
        value = 10.0 ** int(exp) if base == 10 else base * 10.0 ** int(exp)
        return -value if sign == "-" else value
    return float(token)


def parse_ipopt_documentation(text: str) -> dict[str, IpoptOption]:
    """Options of IPOPT's ``print_options_mode doxygen`` documentation, by name."""
    out: dict[str, IpoptOption] = {}
    for block in text.split("\\anchor OPT_")[1:]:
        name = block.split(None, 1)[0] if block.strip() else ""
        kind = re.search(r"this (real|integer|string) option", block)
        if not name or not kind:
            continue
        kind = kind.group(1)
        if kind == "string":
            values = []
            if "Possible values:" in block:
                for line in block.split("Possible values:", 1)[1].splitlines():
                    m = re.match(r"^ - (.+?)(?::\s|:$|$)", line)
                    if m:
                        values.append(m.group(1).strip().lower())
            # "*" stands for any string (file names)
            out[name] = IpoptOption(name, kind, values=() if "*" in values else tuple(values))
            continue
        rng = re.search(r"option is (.*?) and its default", block, re.S)
        lo = hi = None
        lo_s = hi_s = False
        if rng and rng.group(1).strip() != "unrestricted":
            r = rng.group(1).replace("&le;", "<=").replace("&lt;", "<").split()
            try:
                i = r.index(name)
                if i >= 2:
                    lo, lo_s = _parse_number(r[i - 2]), r[i - 1] == "<"
                if len(r) >= i + 3:
                    hi, hi_s = _parse_number(r[i + 2]), r[i + 1] == "<"
            except ValueError:
                pass  # an unreadable range: check the type only
        out[name] = IpoptOption(name, kind, lo, hi, lo_s, hi_s)
    return out


@functools.lru_cache(maxsize=1)
def ipopt_option_specs() -> dict[str, IpoptOption] | None:
    """IPOPT's registered options (cached per process); None if they cannot be read."""
    try:
        specs = parse_ipopt_documentation(_ipopt_documentation())
    except Exception:  # noqa: BLE001 - never let the option list break a solve
        specs = {}
    # a few hundred options exist; far fewer means the text was not what was expected
    return specs if len(specs) >= 50 else None


def _ipopt_probe(name: str, value) -> str | None:
    """IPOPT's verdict on one option (also the undocumented ones, e.g. ``sb``): None if a
    trivial solver builds with it, else CasADi's error text."""
    x = ca.SX.sym("x")
    buf = io.StringIO()
    try:
        with contextlib.redirect_stdout(buf):
            ca.nlpsol("nlpplan_ipopt_probe", "ipopt", {"x": x, "f": x**2},
                      {"print_time": False, "ipopt": {name: value}})
    except Exception as err:  # noqa: BLE001 - RuntimeError, or a value SWIG cannot convert
        return str(err) or type(err).__name__
    return None


def _check_undocumented(name: str, value, where: str, specs) -> object:
    err = _ipopt_probe(name, value)
    if err is None:
        return value
    if "No such IPOPT option" in err:
        raise _unknown(where[: -len(name)], name, sorted(specs), "IPOPT", "ipopt")
    if isinstance(value, bool) and _ipopt_probe(name, "yes" if value else "no") is None:
        return "yes" if value else "no"  # YAML 1.1 reads `yes`/`no` as booleans
    raise SolverError(f"{where}: IPOPT refuses {_show(value)} "
                      f"({backend_error_message(err, plugin='ipopt')})")


# --------------------------------------------------------------------------------------------
# value checks


def _unknown(prefix: str, name: str, names: Sequence[str], what: str, listing: str) -> SolverError:
    close = difflib.get_close_matches(name, list(names), n=4, cutoff=0.6)
    hint = f"did you mean {', '.join(close)}? " if close else ""
    return SolverError(f"{prefix}{name}: unknown {what} option; {hint}"
                       f"list them with '{_LIST_HINT} {listing}'")


def _show(value) -> str:
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def _as_int(value, lo: int, hi: int):
    """``value`` as an int in [lo, hi] (integral floats accepted), or None."""
    if isinstance(value, bool):
        return None
    if isinstance(value, float) and value.is_integer():
        value = int(value)
    if isinstance(value, int) and lo <= value <= hi:
        return value
    return None


def _as_float(value):
    if isinstance(value, bool) or not isinstance(value, (int, float)) or \
            (isinstance(value, float) and math.isnan(value)):
        return None
    return float(value)


def _check_ipopt_value(spec: IpoptOption, value, where: str):
    if spec.kind == "string":
        if isinstance(value, bool) and {"yes", "no"} <= set(spec.values):
            return "yes" if value else "no"  # YAML 1.1 reads `yes`/`no` as booleans
        if not isinstance(value, str):
            raise SolverError(f"{where}: expected {spec.describe()}, got {_show(value)}")
        if spec.values and value.lower() not in spec.values:  # IPOPT ignores case here
            raise SolverError(f"{where}: expected {spec.describe()}, got {_show(value)}")
        return value
    if spec.kind == "integer":
        v = _as_int(value, INT64_MIN, INT64_MAX)
        if v is not None and not INT_MIN <= v <= INT_MAX:
            raise SolverError(f"{where}: {value!r} is beyond IPOPT's integers (a C int, "
                              f"{INT_MIN} to {INT_MAX})")
    else:
        v = _as_float(value)
    if v is None:
        raise SolverError(f"{where}: expected {spec.describe()}, got {_show(value)}")
    if spec.lower is not None and (v < spec.lower or (spec.lower_strict and v == spec.lower)) or \
            spec.upper is not None and (v > spec.upper or (spec.upper_strict and v == spec.upper)):
        raise SolverError(f"{where}: {_show(value)} is out of range: expected {spec.describe()}")
    return v


def validate_ipopt_options(options: Mapping, *, prefix: str = OPTIONS_PREFIX + "ipopt.") -> dict:
    """Check IPOPT's own options (the ``ipopt`` dict CasADi passes on).

    Parameters
    ----------
    options : Mapping
        IPOPT option names to values, e.g. ``{"max_iter": 3, "mu_strategy": "adaptive"}``.
    prefix : str
        Prepended to a name in messages (the options' dotted name).

    Returns
    -------
    dict
        The options with normalized values: integers as ``int`` (``3.0`` -> ``3``), reals
        as ``float``, ``True``/``False`` as ``"yes"``/``"no"`` for yes/no options.

    Raises
    ------
    SolverError
        Unknown name (with close matches), a nested mapping, a wrong type, a value out of
        IPOPT's range or beyond the C int.
    """
    if not isinstance(options, Mapping):
        raise SolverError(f"{prefix.rstrip('.')}: expected a mapping of IPOPT options, got "
                          f"{_show(options)}")
    specs = ipopt_option_specs()
    out = {}
    for name, value in options.items():
        where = f"{prefix}{name}"
        if not isinstance(name, str):
            raise SolverError(f"{where}: option names are strings")
        if isinstance(value, Mapping):
            inner = next(iter(value), "max_iter")
            raise SolverError(f"{where}: IPOPT options are not nested; write "
                              f"'{prefix}{inner}: ...' instead of a mapping under '{name}'")
        if specs is None:  # no option list: pass through (CasADi and IPOPT still check)
            out[name] = value
            continue
        spec = specs.get(name)
        if spec is None:  # undocumented (e.g. sb) or unknown: ask IPOPT
            out[name] = _check_undocumented(name, value, where, specs)
            continue
        out[name] = _check_ipopt_value(spec, value, where)
    return out


_ENUM = re.compile(r"^([\w-]+(?:\|[\w-]+)+)(?:[.\s]|$)")  # "limited-memory|exact"


@functools.cache
def casadi_option_names(kind: str, plugin: str) -> tuple[str, ...]:
    """All option names of a CasADi ``nlpsol`` or ``conic`` plugin, incl. the common ones.

    The plugin lists (``nlpsol_options``) omit the options every nlpsol/conic has
    (``print_time``, ``error_on_fail``, ...); ``print_options`` of a trivial instance
    lists all. Cached per process.
    """
    names = set(ca.nlpsol_options(plugin) if kind == "nlpsol" else ca.conic_options(plugin))
    buf = io.StringIO()
    try:
        with contextlib.redirect_stdout(buf):
            x = ca.SX.sym("x")
            if kind == "nlpsol":
                opts = {"print_time": False}
                if plugin == "sqpmethod":  # qrqp: no qpOASES banner, no extra library
                    opts.update(qpsol="qrqp", print_header=False)
                f = ca.nlpsol("nlpplan_options", plugin, {"x": x, "f": x**2}, opts)
            else:
                f = ca.qpsol("nlpplan_options", plugin, {"x": x, "f": x**2}, {})
            f.print_options()
    except Exception:  # noqa: BLE001 - the plugin list alone still serves
        pass
    names.update(re.findall(r'^> "([^"]+)"', buf.getvalue(), re.M))
    return tuple(sorted(names))


def _casadi_type(kind: str, plugin: str, name: str) -> str | None:
    try:
        if kind == "nlpsol":
            return ca.nlpsol_option_type(plugin, name)
        return ca.conic_option_type(plugin, name)
    except RuntimeError:  # "Option ... does not exist"
        return None


def _casadi_info(kind: str, plugin: str, name: str) -> str:
    try:
        return (ca.nlpsol_option_info if kind == "nlpsol" else ca.conic_option_info)(plugin, name)
    except RuntimeError:
        return ""


_SCALAR_TYPES = {"OT_INT": "an integer", "OT_DOUBLE": "a number", "OT_BOOL": "a boolean",
                 "OT_STRING": "a string", "OT_DICT": "a mapping",
                 "OT_FUNCTION": "a casadi.Function"}


def _check_casadi_scalar(otype: str, value):
    """Normalized ``value`` for a scalar CasADi type, or raise ValueError."""
    if otype == "OT_INT":
        v = _as_int(value, INT64_MIN, INT64_MAX)  # casadi_int is 64-bit
    elif otype == "OT_DOUBLE":
        v = _as_float(value)
    elif otype == "OT_BOOL":
        # CasADi also takes 0 and 1; nothing else is a boolean
        v = bool(value) if isinstance(value, bool) or (type(value) is int and value in (0, 1)) \
            else None
    elif otype == "OT_STRING":
        v = value if isinstance(value, str) else None
    elif otype == "OT_DICT":
        v = dict(value) if isinstance(value, Mapping) else None
    elif otype == "OT_FUNCTION":
        v = value if isinstance(value, ca.Function) else None
    else:
        return value
    if v is None:
        raise ValueError(_SCALAR_TYPES[otype])
    return v


def _check_casadi_value(otype: str, value, info: str, where: str):
    vec = {"OT_BOOLVECTOR": "OT_BOOL", "OT_INTVECTOR": "OT_INT", "OT_DOUBLEVECTOR": "OT_DOUBLE",
           "OT_STRINGVECTOR": "OT_STRING", "OT_FUNCTIONVECTOR": "OT_FUNCTION",
           "OT_DICTVECTOR": "OT_DICT"}.get(otype)
    try:
        if vec is not None:
            if isinstance(value, (str, bytes, Mapping)) or not isinstance(value, Sequence):
                raise ValueError(f"a list of {_SCALAR_TYPES[vec].split(' ', 1)[1]}s")
            try:
                return [_check_casadi_scalar(vec, v) for v in value]
            except ValueError:
                raise ValueError(f"a list of {_SCALAR_TYPES[vec].split(' ', 1)[1]}s") from None
        value = _check_casadi_scalar(otype, value)
    except ValueError as err:
        raise SolverError(f"{where}: expected {err} ({otype}), got {_show(value)}") from None
    m = _ENUM.match(info) if otype == "OT_STRING" else None
    if m:  # an enumeration; CasADi's upper case marks the default, compare case-blind
        valid = m.group(1).split("|")
        if value.lower() not in [v.lower() for v in valid]:
            raise SolverError(f"{where}: expected one of "
                              f"{', '.join(repr(v.lower()) for v in valid)}, got {_show(value)}")
    return value


def _listing(kind: str, plugin: str) -> str:
    return "ipopt-casadi" if kind == "nlpsol" and plugin == "ipopt" else plugin


def _validate_casadi(kind: str, plugin: str, options: Mapping, prefix: str, what: str) -> dict:
    if not isinstance(options, Mapping):
        raise SolverError(f"{prefix.rstrip('.')}: expected a mapping of {what} options, got "
                          f"{_show(options)}")
    out = {}
    for name, value in options.items():
        where = f"{prefix}{name}"
        otype = _casadi_type(kind, plugin, name) if isinstance(name, str) else None
        if otype is None:
            raise _unknown(prefix, str(name), casadi_option_names(kind, plugin), what,
                           _listing(kind, plugin))
        out[name] = _check_casadi_value(otype, value, _casadi_info(kind, plugin, name), where)
    return out


def validate_nlpsol_options(plugin: str, options: Mapping, *,
                            prefix: str = OPTIONS_PREFIX) -> dict:
    """Check CasADi-level options of the nlpsol ``plugin`` (``"ipopt"``, ``"sqpmethod"``).

    A nested plugin dict (``{"ipopt": {...}}``) and dotted ``"ipopt.xxx"`` keys go to
    ``validate_ipopt_options``; ``qpsol_options`` to the conic options of ``qpsol``.

    Returns
    -------
    dict
        The options with normalized values (same keys).
    """
    if not isinstance(options, Mapping):
        return _validate_casadi("nlpsol", plugin, options, prefix, "CasADi " + plugin)
    out, rest = {}, {}
    for key, value in options.items():
        if plugin == "ipopt" and key == "ipopt" and isinstance(value, Mapping):
            out[key] = validate_ipopt_options(value, prefix=f"{prefix}ipopt.")
        elif plugin == "ipopt" and isinstance(key, str) and key.startswith("ipopt."):
            name = key[len("ipopt."):]
            out[key] = validate_ipopt_options({name: value}, prefix=f"{prefix}ipopt.")[name]
        else:
            rest[key] = value
    checked = _validate_casadi("nlpsol", plugin, rest, prefix, "CasADi " + plugin)
    if isinstance(checked.get("qpsol_options"), Mapping):
        qpsol = checked.get("qpsol", "qpoases")  # CasADi's default QP solver
        checked["qpsol_options"] = _validate_casadi(
            "conic", qpsol, checked["qpsol_options"], f"{prefix}qpsol_options.", qpsol)
    return {**checked, **out}


def validate_sqpmethod_options(options: Mapping, *, qpsol: str = "qrqp",
                               prefix: str = OPTIONS_PREFIX) -> dict:
    """Check ``sqpmethod`` options as ``solver.options`` holds them for ``solver: sqp``.

    Parameters
    ----------
    options : Mapping
        Top-level sqpmethod keys (``max_iter``, ``beta``, ...), ``qpsol_options`` (a mapping)
        and dotted ``qpsol_options.xxx`` keys (``solvers/sqp.py`` merges both into the QP
        options).
    qpsol : str
        The QP solver the options are for unless ``options`` names one (nlpplan: qrqp).

    Returns
    -------
    dict
        Normalized copy, same keys.

    Raises
    ------
    SolverError
        Unknown name (close matches and how to list them), wrong type (``max_iter: "a"``,
        ``tol_du: [1]``, ``max_iter: 3.5``), an integer beyond 64 bits, a string outside an
        enumeration (``hessian_approximation``), IPOPT options given to sqp.
    """
    if not isinstance(options, Mapping):
        raise SolverError(f"{prefix.rstrip('.')}: expected a mapping of sqpmethod options, got "
                          f"{_show(options)}")
    qp = options.get("qpsol", qpsol)
    top, dotted = {}, {}
    for key, value in options.items():
        if isinstance(key, str) and key.startswith("qpsol_options."):
            dotted[key[len("qpsol_options."):]] = value
        elif isinstance(key, str) and (key == "ipopt" or key.startswith("ipopt.")):
            raise SolverError(f"{prefix}{key}: an IPOPT option, but the solver is sqp "
                              "(sqpmethod); set SolverOptions.name ipopt or remove it",
                              key=("SolverOptions.options", "SolverOptions.name"))
        else:
            top[key] = value
    out = validate_nlpsol_options("sqpmethod", {**top, "qpsol": qp}, prefix=prefix)
    if "qpsol" not in options:
        out.pop("qpsol")
    if dotted:
        if not isinstance(qp, str):
            raise SolverError(f"{prefix}qpsol: expected a string, got {_show(qp)}")
        checked = _validate_casadi("conic", qp, dotted, f"{prefix}qpsol_options.", qp)
        out.update({f"qpsol_options.{k}": v for k, v in checked.items()})
    return {k: out[k] for k in options}  # the caller's order


def validate_solver_options(solver: str, options: Mapping, *,
                            prefix: str = OPTIONS_PREFIX) -> dict:
    """Check ``solver.options`` for nlpplan's ``solver.name`` (``ipopt`` or ``sqp``).

    For ``ipopt``: ``"ipopt.xxx"`` keys are IPOPT's, the others CasADi's nlpsol options; a
    nested ``ipopt: {...}`` would replace nlpplan's whole IPOPT dict (print level,
    tolerance, iteration limit) and is refused with the dotted spelling to use. For
    ``sqp``: see ``validate_sqpmethod_options``. Other solvers own their options
    (``base.owned_options``): returned unchanged.
    """
    try:
        if solver == "sqp":
            return validate_sqpmethod_options(options, prefix=prefix)
        return _validate_ipopt_solver(solver, options, prefix)
    except SolverError as err:
        err.key = err.key or OPTIONS_KEY
        raise


def _validate_ipopt_solver(solver: str, options: Mapping, prefix: str) -> dict:
    """``validate_solver_options`` of a solver other than ``sqp``."""
    if solver != "ipopt":
        return dict(options)
    if not isinstance(options, Mapping):
        raise SolverError(f"{prefix.rstrip('.')}: expected a mapping of backend options, got "
                          f"{_show(options)}")
    if "ipopt" in options:
        value = options["ipopt"]
        inner = next(iter(value), "max_iter") if isinstance(value, Mapping) else "max_iter"
        raise SolverError(f"{prefix}ipopt: write IPOPT options as dotted keys "
                          f"('{prefix}ipopt.{inner}: ...'), not as a nested mapping (it would "
                          "replace nlpplan's whole IPOPT option dict)")
    return validate_nlpsol_options("ipopt", options, prefix=prefix)


# --------------------------------------------------------------------------------------------
# backend errors

_CPP = re.compile(r"^(?:\.\.\.|/)?[^\s:]*\.(?:cpp|hpp|h):\d+:\s*")


def backend_error_message(err: BaseException | str, options: Mapping | None = None, *,
                          plugin: str | None = None, prefix: str = OPTIONS_PREFIX) -> str:
    """One line for a CasADi/IPOPT exception raised while building or running a solver.

    Names the option when it can: from CasADi's text (``Unknown option: x``, ``No such IPOPT
    option: x``, ``Illegal type for x``) or, when the text does not name it (``type
    mismatch``, ``Invalid options were detected by Ipopt.``), by checking ``options`` (the
    nlpsol options dict or nlpplan's ``solver.options``) against the option lists.

    Parameters
    ----------
    err : the exception or its text.
    options : the options the solver was built with (optional).
    plugin : ``"ipopt"`` or ``"sqpmethod"``; guessed from the text when None.
    """
    text = str(err)
    lines = [_CPP.sub("", ln).strip() for ln in text.splitlines()]
    lines = [ln for ln in lines if ln and not ln.startswith(">")
             and not ln.startswith("Did you mean") and not ln.startswith("Use print_options")]
    if plugin is None:
        plugin = "ipopt" if "Ipopt" in text or "IPOPT" in text else "sqpmethod"
    # the options first: the check names the dotted key even where the text names none
    if options is not None:
        try:
            if plugin == "ipopt" and "ipopt" in options and isinstance(options["ipopt"], Mapping):
                validate_nlpsol_options("ipopt", options, prefix=prefix)
            elif plugin == "ipopt":
                validate_solver_options("ipopt", options, prefix=prefix)
            else:
                validate_sqpmethod_options(options, prefix=prefix)
        except SolverError as found:
            return str(found)
        except Exception:  # noqa: BLE001 - the original text still serves
            pass
    m = re.search(r"No such IPOPT option: (\S+)", text)
    if m:
        names = sorted(ipopt_option_specs() or ())
        return str(_unknown(prefix + "ipopt.", m.group(1), names, "IPOPT", "ipopt"))
    m = re.search(r"Unknown option: (\S+)", text)
    if m:
        close = re.findall(r'^> "([^"]+)"', text, re.M)[:4]
        hint = f"did you mean {', '.join(close)}? " if close else ""
        return (f"{prefix}{m.group(1)}: unknown CasADi {plugin} option; {hint}"
                f"list them with '{_LIST_HINT} {_listing('nlpsol', plugin)}'")
    m = re.search(r"Illegal type for (\S+): (\S+) cannot be cast to (\S+?)\.?$", text, re.M)
    if m:
        return f"{prefix}{m.group(1)}: expected {m.group(3)}, got {m.group(2)}"
    if "Invalid options were detected by Ipopt" in text:
        return "IPOPT refused an option value (Invalid options were detected by Ipopt)"
    m = re.search(r'Assertion "is_(int|double|string|bool)\(\)" failed', text)
    if m:  # IPOPT's value conversion in CasADi: the option is not named
        want = {"int": "an integer", "double": "a number", "string": "a string",
                "bool": "a boolean"}[m.group(1)]
        return f"type mismatch: an {'IPOPT' if plugin == 'ipopt' else plugin} option expects {want}"
    return lines[-1] if lines else text.strip() or type(err).__name__


# --------------------------------------------------------------------------------------------


def _main(argv: Sequence[str]) -> int:
    """``python -m nlpplan.solvers.backend_options ipopt|ipopt-casadi|sqpmethod|qrqp``."""
    which = argv[0] if argv else "ipopt"
    if which == "ipopt":
        specs = ipopt_option_specs() or {}
        for name in sorted(specs):
            print(f"{name}: {specs[name].describe()}")
        if not specs:
            print("IPOPT's option documentation could not be read", file=sys.stderr)
            return 1
        return 0
    kind = "nlpsol" if which in ("sqpmethod", "ipopt-casadi") else "conic"
    plugin = "ipopt" if which == "ipopt-casadi" else which
    try:
        names = casadi_option_names(kind, plugin)
    except RuntimeError as err:
        print(f"unknown backend {which!r}: {str(err).splitlines()[-1]}", file=sys.stderr)
        return 2
    for name in names:
        print(f"{name}: {_casadi_type(kind, plugin, name)}")
    return 0


if __name__ == "__main__":
    sys.exit(_main(sys.argv[1:]))
