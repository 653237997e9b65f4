"""The documentation runs: every code block of README.md (the Python blocks executed, the
``nlpplan`` command lines run; installing and the test commands are what CI itself does),
the Python blocks of docs/library.md, and every script of examples/, each in a scratch
folder that sees the repository's configs/, data/ and examples/ as its own."""

from __future__ import annotations

import os
import re
import shlex
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from nlpplan.app.cli import main

ROOT = Path(__file__).resolve().parents[2]
# command lines of the README's bash blocks that the tests do not run: installing, the
# test suite itself (CI runs both)
NOT_RUN = ("python3 -m venv", "pip ", "python -m pytest")


def blocks(path: Path, lang: str) -> list[str]:
    return re.findall(rf"```{lang}\n(.*?)```", path.read_text(), flags=re.S)


@pytest.fixture
def scratch(tmp_path, monkeypatch):
    for name in ("configs", "data", "examples"):
        (tmp_path / name).symlink_to(ROOT / name)
    monkeypatch.chdir(tmp_path)
    return tmp_path


def test_the_readme_has_code_and_every_line_is_run_or_named():
    readme = ROOT / "README.md"
    assert blocks(readme, "python") and blocks(readme, "bash")
    fences = re.findall(r"(?m)^```(\w*)$", readme.read_text())
    assert set(fences[::2]) <= {"python", "bash"} and not any(fences[1::2])  # opening, closing
    for block in blocks(readme, "bash"):
        for line in filter(None, (ln.split("#")[0].strip() for ln in block.splitlines())):
            assert line.startswith(NOT_RUN) or line.startswith("nlpplan "), line


def _run_command_line(line: str) -> None:
    args = shlex.split(line)
    assert args[0] == "nlpplan"
    assert main(args[1:]) == 0, line


@pytest.mark.slow
def test_readme_commands_run(scratch, capsys):
    for block in blocks(ROOT / "README.md", "bash"):
        for line in filter(None, (ln.split("#")[0].strip() for ln in block.splitlines())):
            if not line.startswith(NOT_RUN):
                _run_command_line(line)
    out = capsys.readouterr().out
    assert "optimized U/U0" in out and "straight  U/U0" in out
    assert (scratch / "runs/pointcloud/plan.png").is_file()
    assert (scratch / "runs/pointcloud/ros2_bag/metadata.yaml").is_file()


@pytest.mark.slow
@pytest.mark.parametrize("page", ["README.md", "docs/library.md"])
def test_python_blocks_run(scratch, page, capsys):
    code = blocks(ROOT / page, "python")
    assert code
    for k, block in enumerate(code):
        exec(compile(block, f"{page}:python-block-{k}", "exec"), {"__name__": "__doc__"})


@pytest.mark.slow
def test_example_plan_on_colmap(scratch, capsys):
    import runpy

    sys_argv = sys.argv
    try:
        sys.argv = ["plan_on_colmap.py", str(ROOT / "data/lund_door"), "runs/colmap_plan"]
        runpy.run_path(str(ROOT / "examples/plan_on_colmap.py"), run_name="__main__")
    finally:
        sys.argv = sys_argv
    out = capsys.readouterr().out
    assert "written to runs/colmap_plan" in out
    assert (scratch / "runs/colmap_plan/colmap_plan/images.txt").is_file()


@pytest.mark.slow
def test_example_session_from_data(scratch, capsys):
    import runpy

    ns = runpy.run_path(str(ROOT / "examples/session_from_data.py"), run_name="example")
    plans = ns["main"]()
    assert plans and all(p.path.shape[1] == 3 for p in plans)
    assert "map points" in capsys.readouterr().out


@pytest.mark.slow
@pytest.mark.compiler
def test_example_c_planner(scratch):
    if shutil.which(os.environ.get("CC", "cc")) is None:
        pytest.skip("no C compiler")
    shim = scratch / "bin"
    shim.mkdir()
    # `nlpplan` as the package under test (not whatever an installed script points to)
    (shim / "nlpplan").write_text(f"#!/bin/sh\nexec {shlex.quote(sys.executable)} -m nlpplan "
                                  '"$@"\n')
    (shim / "nlpplan").chmod(0o755)
    env = {**os.environ, "PATH": f"{shim}{os.pathsep}{os.environ['PATH']}",
           "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}
    done = subprocess.run(["sh", str(ROOT / "examples/c_planner/run.sh"), "runs/c"],
                          env=env, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr
    lines = done.stdout.splitlines()
    assert any(line.startswith("plan 1: status 0") for line in lines)
    assert any(line.startswith("plan 2 (from the first waypoint): status") for line in lines)
