"""Run every shipped config (small) and compare two sets of result.json files.

A refactoring must not change any number: run this on the code before the change and on the
code after it, then compare (timings, which the shared machine makes noisy, are skipped).

    python experiments/compare_configs.py run OUT [--code DIR] [--set KEY=VALUE ...]
    python experiments/compare_configs.py compare BEFORE AFTER [--exact]  # one a line

``run`` runs ``nlpplan run configs/NAME.yaml --out OUT/NAME`` for every shipped config with
the overrides of ``OVERRIDES`` (fewer receding trials, no figures: the runs must stay small
on a shared machine; the same overrides before and after), with ``--code DIR`` on the front of
``PYTHONPATH`` (default: this checkout), so that an older checkout's code can produce the
"before" set; ``--set`` adds overrides to every run (e.g. ``visibility.model=fov``, a key the
older code may not know, on the "after" run only). ``compare`` walks both JSON trees; keys
that are timings (``TIMING``) are skipped, numbers equal within ``RTOL`` relative (or
``ATOL`` absolute; ``--exact``: none) count as equal, and the data files of two checkouts
are the same file. It exits 1 when anything differs.
"""

from __future__ import annotations

import json
import math
import os
import re
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
CONFIGS = sorted((ROOT / "configs").glob("*.yaml"))
# Small runs: one receding trial; table1's sweep keeps its three alphas.
OVERRIDES = {
    "doorway": ["receding.trials=1"],
    "localization": ["receding.trials=1"],
    "table1": ["receding.trials=1"],
}
COMMON = ["output.figures=false"]
TIMING = re.compile(r"(time|seconds|_s$|elapsed|duration|date|version|build_s)")
RTOL, ATOL = 1e-9, 1e-15


def run(out: Path, code: Path, extra: list | None = None) -> None:
    """Run every shipped config into ``out/<name>`` with the code of ``code`` (``extra``:
    more ``KEY=VALUE`` overrides for every config)."""
    env = dict(os.environ, PYTHONPATH=f"{code}{os.pathsep}{os.environ.get('PYTHONPATH', '')}")
    for cfg in CONFIGS:
        name = cfg.stem
        sets = []
        for kv in COMMON + OVERRIDES.get(name, []) + list(extra or []):
            sets += ["--set", kv]
        cmd = [sys.executable, "-m", "nlpplan", "run", str(cfg), "--out", str(out / name),
               "--quiet", *sets]
        print(" ".join(cmd), flush=True)
        proc = subprocess.run(cmd, env=env, cwd=code, capture_output=True, text=True)
        if proc.returncode != 0:
            print(f"  {name}: exit {proc.returncode}\n{proc.stderr[-2000:]}", flush=True)


def diff(a, b, path: str, out: list) -> None:
    """Append to ``out`` one line per difference between the JSON values ``a`` and ``b``."""
    if isinstance(a, dict) and isinstance(b, dict):
        for k in sorted(set(a) | set(b)):
            if TIMING.search(k):
                continue
            if k not in a or k not in b:
                out.append(f"{path}.{k}: only in {'after' if k in b else 'before'}")
                continue
            diff(a[k], b[k], f"{path}.{k}", out)
    elif isinstance(a, list) and isinstance(b, list):
        if len(a) != len(b):
            out.append(f"{path}: length {len(a)} -> {len(b)}")
        for i, (x, y) in enumerate(zip(a, b, strict=False)):
            diff(x, y, f"{path}[{i}]", out)
    elif (isinstance(a, (int, float)) and isinstance(b, (int, float))
          and not isinstance(a, bool) and not isinstance(b, bool)):
        if not (a == b or (math.isnan(a) and math.isnan(b))
                or abs(a - b) <= ATOL + RTOL * max(abs(a), abs(b))):
            rel = abs(a - b) / max(abs(a), abs(b))
            out.append(f"{path}: {a!r} -> {b!r} (relative {rel:.2e})")
    elif a != b and not _same_file(a, b):
        out.append(f"{path}: {str(a)[:80]!r} -> {str(b)[:80]!r}")


def _same_file(a, b) -> bool:
    """Whether ``a`` and ``b`` are the same file of two checkouts (the config's resolved
    data paths: ``.../data/x`` in both)."""
    return (isinstance(a, str) and isinstance(b, str) and "/data/" in a and "/data/" in b
            and a.split("/data/", 1)[1] == b.split("/data/", 1)[1])


def compare(before: Path, after: Path) -> int:
    """Print the differences of every config's result.json; the number of differences."""
    n = 0
    for cfg in CONFIGS:
        a, b = before / cfg.stem / "result.json", after / cfg.stem / "result.json"
        if not a.exists() or not b.exists():
            print(f"{cfg.stem}: missing {'before' if not a.exists() else 'after'}")
            n += 1
            continue
        lines: list = []
        diff(json.loads(a.read_text()), json.loads(b.read_text()), cfg.stem, lines)
        print(f"{cfg.stem}: {'same' if not lines else f'{len(lines)} differences'}")
        for line in lines:
            print("  " + line)
        n += len(lines)
    return n


if __name__ == "__main__":
    if len(sys.argv) >= 3 and sys.argv[1] == "run":
        code = Path(sys.argv[sys.argv.index("--code") + 1]) if "--code" in sys.argv else ROOT
        extra = [sys.argv[i + 1] for i, a in enumerate(sys.argv[:-1]) if a == "--set"]
        run(Path(sys.argv[2]).resolve(), code.resolve(), extra)
    elif len(sys.argv) in (4, 5) and sys.argv[1] == "compare":
        if sys.argv[4:] == ["--exact"]:
            RTOL, ATOL = 0.0, 0.0
        sys.exit(1 if compare(Path(sys.argv[2]), Path(sys.argv[3])) else 0)
    else:
        sys.exit(__doc__)
