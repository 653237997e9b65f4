"""Atomic outputs (a leaf: the app's run folders, its recordings and the C export use it).

One writer per output. ``writer_lock(target)`` holds an advisory lock (POSIX ``flock``,
released by the kernel if the process dies) on ``.<name>.lock`` beside the target for the
whole write: a second nlpplan process writing the same target is refused at once with an
``OutputError`` naming it (and the holder's pid), writes nothing and leaves nothing. The
lock file is removed when the write ends; one left by a killed process is simply taken
over. Under the lock no other writer is running, so leftovers of killed writers (the
temporaries ``.<name>.tmp-*`` and swap folders ``.<name>.old-*``) are removed then.
"""

from __future__ import annotations

import contextlib
import os
import re
import shutil
import tempfile
from collections.abc import Callable
from pathlib import Path

from nlpplan.errors import OutputError

__all__ = ["atomic_file", "atomic_folder", "writer_lock"]


def _lock_path(target: Path) -> Path:
    return target.with_name(f".{target.name}.lock")


@contextlib.contextmanager
def writer_lock(target: Path, what: str = "output"):
    """Hold the writer lock of ``target`` (its parent must exist) inside the block.

    Raises
    ------
    OutputError
        Another process holds it (naming its pid), or the lock file cannot be created
        (a read-only or full folder: naming the folder and the reason).
    """
    try:
        import fcntl
    except ImportError:  # Windows: the unique temporaries keep each writer whole anyway
        yield
        return
    target = Path(target)
    lock = _lock_path(target)
    while True:
        try:
            fd = os.open(lock, os.O_RDWR | os.O_CREAT, 0o666)
        except OSError as err:
            raise OutputError(f"{what}: cannot write in {str(target.parent)!r} "
                              f"({err.strerror or err}); nothing was written") from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            holder = os.pread(fd, 32, 0).decode(errors="replace").strip()
            os.close(fd)
            pid = f" (pid {holder})" if holder.isdigit() else ""
            raise OutputError(f"{what}: another nlpplan process{pid} is writing "
                              f"{str(target)!r}; this one wrote nothing (wait for it to "
                              "finish, or choose another name)") from None
        try:  # the previous holder may have removed the file between open and flock
            same = os.fstat(fd).st_ino == os.stat(lock).st_ino
        except FileNotFoundError:
            same = False
        if same:
            break
        os.close(fd)
    try:
        with contextlib.suppress(OSError):
            os.ftruncate(fd, 0)
            os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        clean_leftovers(target)
        yield
    finally:
        with contextlib.suppress(OSError):
            os.unlink(lock)
        os.close(fd)


def clean_leftovers(target: Path) -> list[Path]:
    """Remove what killed writers of ``target`` left beside it: ``.<name>.tmp-<random>``
    (folders or files) and, while ``target`` exists, ``.<name>.old-<pid>`` folders; only
    under ``writer_lock`` (no other writer is running). Returns what was removed."""
    target = Path(target)
    pattern = re.compile(rf"\.{re.escape(target.name)}\.(tmp-[A-Za-z0-9_]{{8}}(\.[A-Za-z0-9]+)?"
                         r"|old-[0-9]+)")
    removed = []
    try:
        entries = list(target.parent.iterdir())
    except OSError:
        return removed
    for p in entries:
        m = pattern.fullmatch(p.name)
        if m is None or (m.group(1).startswith("old-") and not target.exists()):
            continue  # an old-* swap folder without the target is the only copy: kept
        with contextlib.suppress(OSError):
            if p.is_dir() and not p.is_symlink():
                shutil.rmtree(p)
            else:
                p.unlink()
            removed.append(p)
    return removed


@contextlib.contextmanager
def atomic_folder(out: Path, hold: Callable = contextlib.nullcontext,
                  finish: Callable[[Path], None] | None = None,
                  check: Callable[[], None] | None = None, what: str = "output"):
    """A temporary sibling folder of ``out`` (its parent must exist) that becomes ``out``
    only when the block ends without an exception: an older ``out`` is replaced once the
    new one is whole; on an exception or interrupt the temporary folder is removed. The
    writer lock of ``out`` is held throughout (``writer_lock``).

    Parameters
    ----------
    out : the folder to write.
    hold : context manager held during the swap and the cleanup (the command line's
        signal deferral), so that neither is cut in half.
    finish : called with the temporary folder after the block, before the swap (e.g. to
        write the output marker inside it).
    check : called once the lock is held (whether ``out`` may be replaced: the target may
        have changed since it was first checked); raises to refuse.
    what : the output's name in messages (``--out``).
    """
    out = Path(out)
    with writer_lock(out, what):
        if check is not None:
            check()
        tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.tmp-", dir=out.parent))
        try:
            mask = os.umask(0o022)  # mkdtemp makes the folder private: give it the usual mode
            os.umask(mask)
            os.chmod(tmp, 0o777 & ~mask)
            yield tmp
            if finish is not None:
                finish(tmp)
            with hold():
                if out.exists():
                    old = out.with_name(f".{out.name}.old-{os.getpid()}")
                    os.replace(out, old)
                    os.replace(tmp, out)
                    shutil.rmtree(old, ignore_errors=True)
                else:
                    os.replace(tmp, out)
        except BaseException:
            with hold():
                shutil.rmtree(tmp, ignore_errors=True)
            raise


@contextlib.contextmanager
def atomic_file(path: Path, hold: Callable = contextlib.nullcontext,
                check: Callable[[], None] | None = None, what: str = "output"):
    """A temporary file name beside ``path`` (its parent must exist; same suffix) that
    replaces ``path`` only when the block ends without an exception; removed otherwise.
    The writer lock of ``path`` is held throughout; ``check`` as in ``atomic_folder``."""
    path = Path(path)
    with writer_lock(path, what):
        if check is not None:
            check()
        fd, name = tempfile.mkstemp(prefix=f".{path.name}.tmp-", suffix=path.suffix,
                                    dir=path.parent)
        os.close(fd)
        tmp = Path(name)
        try:
            yield tmp
            with hold():
                mask = os.umask(0o022)
                os.umask(mask)
                os.chmod(tmp, 0o666 & ~mask)  # mkstemp's file is private: the usual mode
                os.replace(tmp, path)
        except BaseException:
            with hold():
                tmp.unlink(missing_ok=True)
            raise
