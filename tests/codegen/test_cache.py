"""The compile cache: unusable caches and hanging compilers fall back to the virtual machine
with one warning; new entries are shared as the umask allows."""

from __future__ import annotations

import os
import stat
import time
import warnings
from pathlib import Path

import casadi as ca
import pytest

from nlpplan.codegen import build
from nlpplan.codegen import compiled as compiled_module
from nlpplan.codegen.compiled import compile_problem
from nlpplan.model.camera import Intrinsics
from nlpplan.problem import ProblemShape, ViewPathProblem

INTR = Intrinsics(520.0, 480.0, 310.0, 250.0, 640.0, 480.0)
COMPILER = build.find_compiler()


@pytest.fixture()
def problem(monkeypatch):
    monkeypatch.setattr(compiled_module, "_warned", set())
    return ViewPathProblem(ProblemShape(3, 1, INTR, edge_inset=0.0))


def _falls_back_once(problem, match):
    with pytest.warns(RuntimeWarning, match=match) as rec:
        assert compile_problem(problem, None) is problem
    assert len([w for w in rec if issubclass(w.category, RuntimeWarning)]) == 1
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # once per process
        assert compile_problem(problem, True) is problem


def _some_compiler(monkeypatch, tmp_path):
    # the cache is refused before anything is compiled: any executable will do
    cc = COMPILER or str(tmp_path / "no-cc")
    monkeypatch.setattr(build, "find_compiler", lambda: cc)


@pytest.mark.parametrize("under", [False, True])
def test_a_cache_that_is_a_file_falls_back(problem, tmp_path, monkeypatch, under):
    blocker = tmp_path / "cache-file"
    blocker.write_text("not a folder")
    monkeypatch.setenv("NLPPLAN_CACHE", str(blocker / "sub" if under else blocker))
    _some_compiler(monkeypatch, tmp_path)
    _falls_back_once(problem, rf"compile cache {blocker}.* is not usable .*NLPPLAN_CACHE")
    assert blocker.read_text() == "not a folder"


def test_a_read_only_cache_falls_back(problem, tmp_path, monkeypatch):
    # chmod stops everyone but root; as root (CI containers) os.access is made to say what
    # it would say for another user, for this folder only
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o555)
    real = os.access
    monkeypatch.setattr(build.os, "access",
                        lambda p, mode, **kw: False if Path(p) == ro else real(p, mode, **kw))
    monkeypatch.setenv("NLPPLAN_CACHE", str(ro))
    _some_compiler(monkeypatch, tmp_path)
    _falls_back_once(problem, r"compile cache .*ro is not usable \(no write permission\)")
    assert list(ro.iterdir()) == []


def test_a_hanging_compiler_is_killed_at_the_time_limit(problem, tmp_path, monkeypatch):
    # a compiler driver whose child holds the output pipes, for --version too
    pids = tmp_path / "pids"
    cc = tmp_path / "hanging-cc"
    cc.write_text(f"#!/bin/sh\nsleep 120 &\necho $! >> {pids}\nwait\n")
    cc.chmod(0o755)
    monkeypatch.setenv("CC", str(cc))
    monkeypatch.setenv("NLPPLAN_CC_TIMEOUT", "1")
    monkeypatch.setenv("NLPPLAN_CACHE", str(tmp_path / "cache"))
    t0 = time.monotonic()
    _falls_back_once(problem, r"C compiler .*hanging-cc still running after 1 s, killed")
    assert time.monotonic() - t0 < 100  # not the 120 s of the compiler's sleep
    sleepers = [int(p) for p in pids.read_text().split()]
    assert len(sleepers) >= 2  # --version, then the compilation
    time.sleep(0.2)
    for pid in sleepers:  # the whole process group was killed, not only the driver
        assert _gone(pid), pid
    assert not [p for p in (tmp_path / "cache").iterdir() if ".tmp-" in p.name]


def _gone(pid: int) -> bool:
    """No such process, or a killed one not yet reaped (a zombie: state Z)."""
    try:
        text = Path(f"/proc/{pid}/stat").read_text()
    except FileNotFoundError:
        return True
    return text.rsplit(")", 1)[1].split()[0] in ("Z", "X")


@pytest.mark.parametrize("value", ["abc", "0", "-1", "inf"])
def test_a_bad_compiler_time_limit_is_named(monkeypatch, value):
    monkeypatch.setenv("NLPPLAN_CC_TIMEOUT", value)
    with pytest.raises(build.CompileError, match="NLPPLAN_CC_TIMEOUT must be a number of "
                                                 "seconds > 0"):
        build.compiler_timeout()
    monkeypatch.delenv("NLPPLAN_CC_TIMEOUT")
    assert build.compiler_timeout() == build.CC_TIMEOUT_S


@pytest.mark.compiler
@pytest.mark.skipif(COMPILER is None, reason="no C compiler")
def test_new_entries_honour_the_umask_and_a_setgid_cache(tmp_path, monkeypatch):
    root = tmp_path / "shared"
    root.mkdir()
    root.chmod(0o2775)  # a group's cache folder
    monkeypatch.setenv("NLPPLAN_CACHE", str(root))
    old = os.umask(0o002)
    try:
        x = ca.SX.sym("x")
        rec = build.build_library("perm", ["perm_f"],
                                  lambda: [ca.Function("perm_f", [x], [x * x])],
                                  "perm-test", COMPILER)
    finally:
        os.umask(old)
    assert rec.compiled and float(build.load(rec, "perm_f")(3.0)) == 9.0
    entry = rec.path.parent
    assert stat.S_IMODE(entry.stat().st_mode) == 0o2775  # was 0700 from mkdtemp
    assert stat.S_IMODE((entry / "info.json").stat().st_mode) == 0o664
    assert stat.S_IMODE(rec.path.stat().st_mode) & 0o070 == 0o070  # group rwx
    old = os.umask(0o077)
    try:
        rec = build.build_library("perm2", ["perm_g"],
                                  lambda: [ca.Function("perm_g", [x], [x + 1])],
                                  "perm-test", COMPILER)
    finally:
        os.umask(old)
    assert stat.S_IMODE(rec.path.parent.stat().st_mode) == 0o2700  # a private umask
