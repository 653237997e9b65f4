"""Reading a config: YAML (floats such as ``1e-7``, no duplicate keys), dotted overrides
(``--set cost.alpha=2e-7``), validation (``schema``) and resolution
(``nlpplan.app.resolve.resolve_config``).
"""

from __future__ import annotations

import os
import re
from collections.abc import Mapping, Sequence
from typing import Any

import yaml

from nlpplan.app.config.schema import Config, _with_key, build_config
from nlpplan.app.resolve import resolve_config
from nlpplan.app.values import show as _show
from nlpplan.app.yaml_guard import check_yaml
from nlpplan.errors import ConfigError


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
    """Validated and resolved ``Config`` from a raw mapping (as read from YAML or given by
    ``to_dict``): ``build_config``, then ``resolve_config`` (a COLMAP scene's camera).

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
    return resolve_config(build_config(data, base_dir))


def parse_override(text: str) -> tuple[str, Any]:
    """Split ``"dotted.key=value"`` and parse the value as YAML.

    ``"[1,2,3]"`` gives a list, ``"true"`` a bool, ``"2e-7"`` a float, an empty value null;
    text that is not valid YAML is kept as a string.

    Raises
    ------
    ConfigError
        Without ``'='``, with an empty key, or a value over the YAML budgets
        (``yaml_guard.check_yaml``: an alias bomb is refused before it is expanded).
    """
    key, sep, raw = text.partition("=")
    key = key.strip()
    if not sep or not key:
        raise ConfigError(f"override '{text}': expected 'dotted.key=value', "
                          f"such as 'cost.alpha=2e-7'")
    check_yaml(raw, source=f"--set {key}")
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
        Missing or unreadable file, invalid YAML, YAML over the size budgets (an alias
        bomb, ``yaml_guard.check_yaml``), unknown key or invalid value.
    """
    name = os.fspath(path)
    try:
        with open(name, encoding="utf-8") as stream:
            text = stream.read()
    except FileNotFoundError:
        raise ConfigError(f"config file '{name}' not found") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"config file '{name}': cannot read it ({exc})") from None
    check_yaml(text, source=f"config file '{name}'")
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
