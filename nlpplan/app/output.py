"""Output files: plain-JSON values and output folders written atomically.

The one place results are cleaned for JSON (``json_safe``: ``result.json`` of ``nlpplan
run`` and ``bench.json`` of ``nlpplan bench``), the temporary-folder-then-rename pattern
every output folder uses (``atomic_dir``) and the rule of what may be replaced
(``check_target``: only folders that hold nlpplan's ``MARKER``, empty ones or new ones).
Single output files (``--rerun FILE.rrd``) follow the same rules (``atomic_output_file``,
``check_file_target``): a file is replaced only if nlpplan wrote it (a rerun recording
whose application id is nlpplan's) or with ``--force``, and only once it is whole. One
writer per output at a time (``_atomic.writer_lock``): a second process is refused at once
with a message, writes nothing and leaves nothing.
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

from nlpplan._atomic import atomic_file, atomic_folder, clean_leftovers, writer_lock
from nlpplan.app.interrupts import deferred
from nlpplan.errors import OutputError

__all__ = ["MARKER", "atomic_dir", "atomic_files", "atomic_output_file", "check_file_target",
           "check_target", "is_output", "json_safe", "write_marker"]

# The file that marks a folder as written by nlpplan (and so replaceable by it).
MARKER = ".nlpplan-output"
# A rerun recording nlpplan wrote: rerun's file magic, and nlpplan's application id
# (``viz.Recorder``: "nlpplan-<name>") in the uncompressed header.
RRD_MAGIC = b"RRF"
RRD_APPLICATION = b"nlpplan-"
RRD_HEADER_BYTES = 4096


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
        with atomic_folder(out, hold=deferred, finish=lambda tmp: write_marker(tmp, kind),
                           check=lambda: check_target(out, force, what), what=what) as tmp:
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
        with writer_lock(out, what):
            clean_leftovers(out / kind)  # a killed writer's .<kind>.tmp-* inside ``out``
            tmp = Path(tempfile.mkdtemp(prefix=f".{kind}.tmp-", dir=out))
            try:
                yield tmp
                write_marker(tmp, kind)
                with deferred():
                    for f in sorted(tmp.iterdir()):
                        os.replace(f, out / f.name)
                    tmp.rmdir()
            except BaseException:
                with deferred():
                    shutil.rmtree(tmp, ignore_errors=True)
                raise
    except BaseException:
        with deferred():
            _remove_empty(made)  # a folder another writer is filling is not empty: kept
        raise


def is_recording(path: Path) -> bool:
    """Whether ``path`` is a rerun recording nlpplan wrote (``RRD_MAGIC`` and nlpplan's
    application id in its first ``RRD_HEADER_BYTES``)."""
    try:
        with open(path, "rb") as f:
            head = f.read(RRD_HEADER_BYTES)
    except OSError:
        return False
    return head.startswith(RRD_MAGIC) and RRD_APPLICATION in head


def check_recording(tmp: Path, what: str = "--rerun") -> None:
    """``OutputError`` unless the temporary recording ``tmp`` is one (``is_recording``):
    a recorder that could not write (a full disk: rerun writes from its own thread and
    does not raise) must not replace the previous file, nor let the run's folder be
    written as if the recording were."""
    if not is_recording(tmp):
        size = tmp.stat().st_size if tmp.exists() else 0
        raise OutputError(f"{what}: the recording was not written ({size} bytes, no rerun "
                          "header); nothing was written, the previous files are kept")


def check_file_target(path, force: bool = False, what: str = "--rerun") -> Path:
    """The output file ``path`` as a ``Path`` if nlpplan may write it, else ``OutputError``.

    Accepted: a name that does not exist, a recording nlpplan wrote (``is_recording``), and
    with ``force`` any regular file. Refused: an empty name, a folder, a symbolic link, a
    special file, and without ``force`` a file nlpplan did not write."""
    if path is None or not os.fspath(path).strip():
        raise OutputError(f"{what}: expected a file name, got an empty path")
    path = Path(path)
    if path.is_symlink():
        raise OutputError(f"{what}: {str(path)!r} is a symbolic link; nlpplan writes only "
                          "plain files (choose a new file name)")
    if path.is_dir():
        raise OutputError(f"{what}: {str(path)!r} is a folder; expected a file name "
                          "(e.g. run.rrd)")
    if path.exists() and not path.is_file():
        raise OutputError(f"{what}: {str(path)!r} is not a regular file")
    if path.is_file() and not force and not is_recording(path):
        raise OutputError(f"{what}: {str(path)!r} exists and is not a recording nlpplan "
                          "wrote; choose a new file name, or pass --force to replace it")
    return path


@contextlib.contextmanager
def atomic_output_file(path, force: bool = False, what: str = "--rerun", inside=None):
    """A temporary file beside ``path`` that replaces it only when the block ends without
    an exception (``check_file_target`` first, and again under the writer lock); on an
    exception or interrupt it is removed with any parent folder created, so an existing
    file is never lost to a failed run. ``None`` yields None (no file asked for).
    ``inside``: an output folder that will be replaced, which ``path`` must not be in."""
    if path is None:
        yield None
        return
    path = check_file_target(path, force, what)
    if inside is not None:
        folder = Path(inside).resolve()
        if folder in path.resolve().parents:
            raise OutputError(f"{what}: {str(path)!r} is inside the output folder "
                              f"{str(inside)!r}, which is replaced whole; choose a file "
                              "outside it")
    try:
        made = _make_parents(path)
    except OSError as err:
        raise OutputError(f"{what}: cannot create the folder {str(path.parent)!r} "
                          f"({err.strerror or err})") from None
    try:
        with atomic_file(path, hold=deferred, what=what,
                         check=lambda: check_file_target(path, force, what)) as tmp:
            yield tmp
    except BaseException:
        with deferred():
            _remove_empty(made)
        raise
