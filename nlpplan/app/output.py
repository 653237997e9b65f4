"""Output files: plain-JSON values and output folders written atomically.

The one place results are cleaned for JSON (``json_safe``: ``result.json`` of ``nlpplan
run`` and ``bench.json`` of ``nlpplan bench``) and the temporary-folder-then-rename
pattern every output folder uses (``atomic_dir``).
"""

from __future__ import annotations

import contextlib
import math
import os
import shutil
import tempfile
from pathlib import Path

import numpy as np

__all__ = ["atomic_dir", "json_safe"]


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


@contextlib.contextmanager
def atomic_dir(out: Path):
    """A temporary sibling folder of ``out`` that becomes ``out`` only when the block ends
    without an exception (an older ``out`` is replaced once the new one is whole); on an
    exception or interrupt it is removed, so no half result is ever left."""
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.tmp-", dir=out.parent))
    # mkdtemp makes the folder private (0700); the result folder gets the usual mode
    mask = os.umask(0o022)
    os.umask(mask)
    os.chmod(tmp, 0o777 & ~mask)
    try:
        yield tmp
        if out.exists():
            old = out.with_name(f".{out.name}.old-{os.getpid()}")
            os.replace(out, old)
            os.replace(tmp, out)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
