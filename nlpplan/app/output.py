"""Output files: plain-JSON values and output folders written atomically.

The one place results are cleaned for JSON (``json_safe``: ``result.json`` of ``nlpplan
run`` and ``bench.json`` of ``nlpplan bench``), the temporary-folder-then-rename pattern
every output folder uses (``atomic_dir``) and the rule of what may be replaced
(``check_target``: only folders that hold nlpplan's ``MARKER``, empty ones or new ones).
"""

from __future__ import annotations

import contextlib
import math
import os
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np

from nlpplan._atomic import atomic_folder
from nlpplan.app.interrupts import deferred
from nlpplan.errors import OutputError

__all__ = ["MARKER", "atomic_dir", "atomic_files", "check_target", "is_output", "json_safe",
           "write_marker"]

# The file that marks a folder as written by nlpplan (and so replaceable by it).
MARKER = ".nlpplan-output"


def json_safe(obj):
    """Plain-JSON version of ``obj``: numpy to lists/floats; a non-finite float becomes
    ``None`` (strict JSON has no NaN), so readers see a missing value, not a number."""
    if isinstance(obj, dict):
        return {str(k): json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_safe(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return json_safe(obj.tolist())
    if isinstance(obj, (np.floating, float)):
        return float(obj) if math.isfinite(obj) else None
    if isinstance(obj, (np.integer,)):
        return int(obj)
    if isinstance(obj, (np.bool_,)):
        return bool(obj)
    if hasattr(obj, "value") and isinstance(obj.value, str):  # enums
        return obj.value
    return obj


def write_marker(folder: Path, kind: str) -> None:
    """Mark ``folder`` as written by nlpplan (``MARKER``: version, kind, UTC time), so that a
    later command may replace it; a folder without the marker is never replaced."""
    from nlpplan._version import __version__

    stamp = time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())
    (Path(folder) / MARKER).write_text(f"nlpplan {__version__}\nkind: {kind}\n"
                                       f"written: {stamp}\n", encoding="utf-8")


def is_output(folder: Path) -> bool:
    """Whether ``folder`` holds nlpplan's ``MARKER`` (a folder nlpplan wrote)."""
    return (Path(folder) / MARKER).is_file()


def check_target(out, force: bool = False, what: str = "--out") -> Path:
    """The output folder ``out`` as a ``Path`` if nlpplan may write it, else ``OutputError``.

    Accepted: a path that does not exist, an empty folder, a folder nlpplan wrote before
    (it holds ``MARKER``), and with ``force`` any folder. Refused: an empty path, an existing
    file (never replaced, ``force`` or not), a non-empty folder without the marker.
    """
    if out is None or not os.fspath(out).strip():
        raise OutputError(f"{what}: expected a folder name, got an empty path")
    out = Path(out)
    if out.is_symlink() and not out.is_dir():
        raise OutputError(f"{what}: {str(out)!r} is a symbolic link, not a folder; nlpplan "
                          "replaces only folders it wrote")
    if out.exists() and not out.is_dir():
        raise OutputError(f"{what}: {str(out)!r} is a file; nlpplan never replaces a file "
                          "(choose a new folder name)")
    if out.is_dir() and not force and not is_output(out) and any(out.iterdir()):
        raise OutputError(f"{what}: {str(out)!r} is a folder nlpplan did not write (no "
                          f"{MARKER}); choose a new or empty folder, or pass --force to "
                          "replace it")
    return out


def _make_parents(folder: Path) -> list[Path]:
    """Create the missing parents of ``folder``; the ones created, deepest first."""
    made = []
    parent = folder.parent
    while not parent.exists():
        made.append(parent)
        parent = parent.parent
    folder.parent.mkdir(parents=True, exist_ok=True)
    return made


def _remove_empty(folders: list[Path]) -> None:
    for p in folders:  # deepest first: a parent empties once its child is gone
        with contextlib.suppress(OSError):
            p.rmdir()


@contextlib.contextmanager
def atomic_dir(out: Path, force: bool = False, kind: str = "run", what: str = "--out"):
    """A temporary sibling folder of ``out`` that becomes ``out`` only when the block ends
    without an exception (an older ``out`` is replaced once the new one is whole); on an
    exception or interrupt it is removed, with any parent folder it created, so no half
    result is ever left.

    ``out`` is checked first (``check_target``: never a file, never a non-empty folder
    nlpplan did not write unless ``force``); the result gets nlpplan's ``MARKER``
    (``write_marker``, ``kind``: run, sweep, bench, codegen). Signals are held during the
    swap and the cleanup (``interrupts.deferred``).
    """
    out = check_target(out, force, what)
    made = _make_parents(out)
    try:
        with atomic_folder(out, hold=deferred, finish=lambda tmp: write_marker(tmp, kind)) \
                as tmp:
            yield tmp
    except BaseException:
        with deferred():
            _remove_empty(made)
        raise


@contextlib.contextmanager
def atomic_files(out: Path, force: bool = False, kind: str = "bench", what: str = "--out"):
    """Like ``atomic_dir`` for a folder that holds other files too (``nlpplan bench`` writes
    into ``benchmarks/`` beside its README): the files written to the yielded temporary
    folder (inside ``out``) are moved into ``out`` when the block ends without an
    exception, replacing files of the same names only; nothing else in ``out`` is touched.
    On an exception or interrupt the temporary folder and any folder created are removed."""
    out = check_target(out, force, what)
    made = ([] if out.exists() else [out]) + _make_parents(out)  # deepest first
    out.mkdir(exist_ok=True)
    try:
        tmp = Path(tempfile.mkdtemp(prefix=f".{kind}.tmp-", dir=out))
        yield tmp
        write_marker(tmp, kind)
        with deferred():
            for f in sorted(tmp.iterdir()):
                os.replace(f, out / f.name)
            tmp.rmdir()
    except BaseException:
        with deferred():
            if "tmp" in locals():
                shutil.rmtree(tmp, ignore_errors=True)
            _remove_empty(made)
        raise
