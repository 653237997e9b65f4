"""Plain values for output and messages: frozen config values thawed to dicts and lists,
and a bad value rendered for a one-line message (YAML-like, cut to a readable length).

The lowest module of ``app`` (numpy only): the config and ``resolve`` share it.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

__all__ = ["show", "thaw"]

# Longest rendering of a bad value in a message; longer ones are cut.
MAX_SHOWN = 80


def thaw(value: Any) -> Any:
    """Deep copy of a (frozen) config value as plain ``dict``/``list`` values."""
    if not isinstance(value, Mapping) and hasattr(value, "to_dict"):  # a config section
        return value.to_dict()
    if isinstance(value, Mapping):
        return {key: thaw(v) for key, v in value.items()}
    if isinstance(value, (list, tuple, set, frozenset)):
        return [thaw(v) for v in value]
    return value



def show(value: Any) -> str:
    """YAML-like rendering of a bad value for messages, cut to a readable length."""
    if isinstance(value, (np.ndarray, np.generic)):
        value = value.tolist()
    if value is None:
        return "null"
    if isinstance(value, bool):
        return "true" if value else "false"
    text = repr(thaw(value))
    return text if len(text) <= MAX_SHOWN else text[:MAX_SHOWN - 4] + " ..."
