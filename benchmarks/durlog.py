"""Per-test wall and CPU seconds of a pytest run (benchmarks/test_durations.md).

As a pytest plugin it appends one line per test, as the test ends, to ``$DURLOG``:
node id, wall seconds, CPU seconds of the test process, CPU seconds of the child processes
it waited for (the C compiler, ``nlpplan`` subprocesses), the process id (one per
pytest-xdist worker). CPU seconds hardly depend on what else the machine runs; wall seconds
do. A test's line includes the module fixtures it set up first::

    DURLOG=/tmp/d.tsv PYTHONPATH=$PWD:benchmarks python -m pytest -p durlog [-n 2] tests/...

As a script it sums such logs per file (markdown rows: tests, wall, CPU, child CPU)::

    python benchmarks/durlog.py /tmp/d.tsv ...
"""

from __future__ import annotations

import os
import resource
import sys
import time
from collections import defaultdict

import pytest


def _cpu() -> tuple[float, float]:
    own = resource.getrusage(resource.RUSAGE_SELF)
    kids = resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime, kids.ru_utime + kids.ru_stime


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_protocol(item, nextitem):
    t0, (own0, kids0) = time.perf_counter(), _cpu()
    yield
    t1, (own1, kids1) = time.perf_counter(), _cpu()
    with open(os.environ.get("DURLOG", "durlog.tsv"), "a") as f:
        f.write(f"{item.nodeid}\t{t1 - t0:.3f}\t{own1 - own0:.3f}\t{kids1 - kids0:.3f}"
                f"\t{os.getpid()}\n")


def summary(paths: list[str]) -> str:
    """Markdown rows per test file, the most CPU first (the last log line of a test wins)."""
    rows: dict[str, list[float]] = {}
    for path in paths:
        with open(path) as f:
            for line in f:
                node, wall, own, kids, _ = line.rstrip("\n").split("\t")
                rows[node] = [float(wall), float(own), float(kids)]
    files: dict[str, list[float]] = defaultdict(lambda: [0, 0.0, 0.0, 0.0])
    for node, (wall, own, kids) in rows.items():
        acc = files[node.split("::")[0]]
        acc[0] += 1
        acc[1] += wall
        acc[2] += own
        acc[3] += kids
    out = ["| file | tests | wall s | CPU s | child CPU s |", "|---|---:|---:|---:|---:|"]
    for name, (n, wall, own, kids) in sorted(files.items(), key=lambda kv: -kv[1][2] - kv[1][3]):
        out.append(f"| {name} | {n} | {wall:.1f} | {own:.1f} | {kids:.1f} |")
    return "\n".join(out)


if __name__ == "__main__":
    print(summary(sys.argv[1:]))
