"""Atomic output folders (a leaf: the app's run folders and the C export both use it)."""

from __future__ import annotations

import contextlib
import os
import shutil
import tempfile
from collections.abc import Callable
from pathlib import Path


@contextlib.contextmanager
def atomic_folder(out: Path, hold: Callable = contextlib.nullcontext,
                  finish: Callable[[Path], None] | None = None):
    """A temporary sibling folder of ``out`` (its parent must exist) that becomes ``out``
    only when the block ends without an exception: an older ``out`` is replaced once the
    new one is whole; on an exception or interrupt the temporary folder is removed.

    Parameters
    ----------
    out : the folder to write.
    hold : context manager held during the swap and the cleanup (the command line's
        signal deferral), so that neither is cut in half.
    finish : called with the temporary folder after the block, before the swap (e.g. to
        write the output marker inside it).
    """
    out = Path(out)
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
