"""Size limits on YAML text, checked before anything is constructed from it.

PyYAML shares the node of an anchor among its aliases, so loading an alias bomb ("billion
laughs": ``a: &a [x, x, ...]``, ``b: &b [*a, *a, ...]``, ... nine levels in 477 bytes) is
cheap, but every consumer that walks the result (validation, ``FrozenDict`` conversion,
``to_dict``, JSON dumps of result.json) visits each alias again: 9^9 = 387 million nodes.
``check_yaml`` walks the parser's event stream (no node tree, no recursion) and counts the
nodes the document expands to, every alias counted with the size of what its anchor
expands to, and stops at the first limit exceeded. Time and memory are linear in the text
and bounded by the budgets, whatever the text.

Budgets (``DEFAULT_*``): the repository's configs are ~1.2 kB with ~100-200 nodes; a sweep
grid or an inline initial path with a few hundred waypoints has a few thousand. 64 KiB,
20000 expanded nodes and 32 levels of nesting leave a margin of ten over that, while every
walk of a config within them stays in the millisecond range. Config files are not data
files: point clouds come from ``.npy``/``.csv``/COLMAP files.
"""

from __future__ import annotations

import yaml

from nlpplan.errors import ConfigError

DEFAULT_MAX_BYTES = 64 * 1024
DEFAULT_MAX_NODES = 20_000
DEFAULT_MAX_DEPTH = 32

_NODE_EVENTS = (yaml.ScalarEvent, yaml.SequenceStartEvent, yaml.MappingStartEvent)
_END_EVENTS = (yaml.SequenceEndEvent, yaml.MappingEndEvent)


def _where(event) -> str:
    mark = event.start_mark
    return f" (at line {mark.line + 1}, column {mark.column + 1})" if mark else ""


def _check_size(text, max_bytes: int, source: str) -> None:
    """``ConfigError`` when ``text`` has more than ``max_bytes`` UTF-8 bytes."""
    # A str of n characters has at least n UTF-8 bytes: skip encoding a huge one.
    size = len(text) if isinstance(text, bytes) or len(text) > max_bytes else \
        len(text.encode("utf-8", "surrogatepass"))
    if size > max_bytes:
        raise ConfigError(f"{source}: {size} bytes exceeds the limit of {max_bytes} bytes")


def check_yaml(text: str | bytes, *, max_bytes: int = DEFAULT_MAX_BYTES,
               max_nodes: int = DEFAULT_MAX_NODES, max_depth: int = DEFAULT_MAX_DEPTH,
               source: str = "YAML") -> int:
    """Refuse YAML text that is too large, expands to too many nodes or nests too deeply.

    Call it on the raw text before ``yaml.load``. Syntax errors are left to the loader (it
    reports them with their line): the walk stops at the first one.

    Parameters
    ----------
    text : str or bytes
        The YAML document(s).
    max_bytes : int
        Largest accepted size of the text [bytes, UTF-8].
    max_nodes : int
        Largest accepted number of nodes (scalars, sequences, mappings, keys included) of
        the expanded document: an alias counts as many nodes as its anchor expands to.
    max_depth : int
        Deepest accepted nesting of sequences and mappings (the top-level mapping is 1).
    source : str
        What the text is, for the message (e.g. ``"config file 'a.yaml'"``).

    Returns
    -------
    int : the expanded node count (up to the first syntax error, if any).

    Raises
    ------
    ConfigError
        One line naming the limit exceeded and its value; also for an alias to an anchor
        whose collection is still open (a recursive structure no config needs).
    """
    _check_size(text, max_bytes, source)
    try:
        loader = yaml.SafeLoader(text)
    except yaml.YAMLError:  # e.g. a control character: the loader reports it
        return 0
    sizes: dict[str, int] = {}  # anchor -> expanded node count of its node
    open_anchors: list[tuple[str | None, int]] = []  # per open collection: anchor, count at start
    count = 0  # nodes so far (aliases as their anchor's size)
    try:
        while True:
            try:
                if not loader.check_event():
                    break
                event = loader.get_event()
            except yaml.YAMLError:
                break  # the loader reports syntax errors with their position
            if isinstance(event, yaml.AliasEvent):
                if event.anchor in sizes:
                    count += sizes[event.anchor]
                elif any(a == event.anchor for a, _ in open_anchors):
                    raise ConfigError(f"{source}: alias *{event.anchor}{_where(event)} refers to "
                                      "its own enclosing anchor (a recursive structure)")
                else:
                    count += 1  # undefined alias: the loader reports it
            elif isinstance(event, _NODE_EVENTS):
                count += 1
                if isinstance(event, yaml.ScalarEvent) and event.anchor is not None:
                    sizes[event.anchor] = 1
                elif not isinstance(event, yaml.ScalarEvent):
                    open_anchors.append((event.anchor, count - 1))
                    if len(open_anchors) > max_depth:
                        raise ConfigError(f"{source}: nesting deeper than the limit of "
                                          f"{max_depth} levels{_where(event)}")
                    if event.anchor is not None:
                        sizes.pop(event.anchor, None)  # redefined: an alias inside is recursive
            elif isinstance(event, yaml.DocumentEndEvent):
                sizes.clear()  # anchors do not cross documents
            elif isinstance(event, _END_EVENTS):
                anchor, start = open_anchors.pop()
                if anchor is not None:
                    sizes[anchor] = count - start
            if count > max_nodes:
                raise ConfigError(f"{source}: expands to more than the limit of {max_nodes} "
                                  f"nodes{_where(event)} (aliases count as the size of their "
                                  "anchor)")
    finally:
        loader.dispose()
    return count
