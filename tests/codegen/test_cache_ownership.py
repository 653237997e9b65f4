"""The compile cache owns only what it wrote, and never loads a library it has not checked.

Every test works in its own temporary cache folder: user files of old dates next to (or
instead of) cache entries, and libraries damaged in the ways a disk or a person damages
them (truncated, zeroed, emptied, another library copied over).
"""

from __future__ import annotations

import json
import os
import warnings
from pathlib import Path

import casadi as ca
import pytest

from nlpplan.codegen import build
from nlpplan.codegen import compiled as compiled_module
from nlpplan.codegen.compiled import CompiledProblem, compile_problem
from nlpplan.errors import CompileError
from nlpplan.model.camera import Intrinsics
from nlpplan.problem import ProblemShape, ViewPathProblem

INTR = Intrinsics(520.0, 480.0, 310.0, 250.0, 640.0, 480.0)
COMPILER = build.find_compiler()
requires_cc = pytest.mark.skipif(COMPILER is None, reason="no C compiler")
YEAR = 365 * 86400.0
KEY = "0123456789abcdef0123"  # a name of the cache's own pattern (20 hex digits)


@pytest.fixture()
def cache(tmp_path, monkeypatch):
    root = tmp_path / "cache"
    monkeypatch.setenv("NLPPLAN_CACHE", str(root))
    monkeypatch.setattr(compiled_module, "_warned", set())
    monkeypatch.setattr(build, "_pruned", False)
    monkeypatch.setattr(build, "_VERIFIED", {})
    return root


def _old(path: Path) -> float:
    """Give ``path`` a date two years back; returns that mtime."""
    t = os.path.getmtime(path) - 2 * YEAR
    os.utime(path, (t, t))
    return t


def _user_files(folder: Path) -> dict[Path, tuple[bytes | None, float]]:
    """Files and folders a user keeps, all two years old, some named like cache entries."""
    folder.mkdir(parents=True, exist_ok=True)
    made = {}
    for rel, text in [("notes.txt", b"mine"), ("photo.jpg", b"\xff\xd8"),
                      (f".{KEY}.lock", b"my lock-named file"),
                      ("project/info.json", b"{}"), (f"{KEY}/info.json", b'{"key": "other"}'),
                      (f".{KEY}.tmp-abc/data", b"not a build")]:
        p = folder / rel
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_bytes(text)
        made[p] = (text, _old(p))
    for p in [folder / "project", folder / KEY, folder / f".{KEY}.tmp-abc"]:
        made[p] = (None, _old(p))
    return made


def _intact(made) -> None:
    for p, (text, mtime) in made.items():
        assert p.exists(), p
        if text is not None:
            assert p.read_bytes() == text
        assert os.path.getmtime(p) == mtime, p


def _problem():
    return ViewPathProblem(ProblemShape(3, 1, INTR))


def test_a_folder_of_user_files_is_refused_with_one_warning(cache):
    made = _user_files(cache)
    before = sorted(p.name for p in cache.iterdir())
    problem = _problem()
    with pytest.warns(RuntimeWarning) as rec:
        assert compile_problem(problem, True) is problem  # the virtual machine runs
    msgs = [str(w.message) for w in rec if issubclass(w.category, RuntimeWarning)]
    assert len(msgs) == 1
    assert f"compile cache {cache} holds files nlpplan did not write" in msgs[0]
    assert "set NLPPLAN_CACHE to a new or empty folder" in msgs[0]
    _intact(made)
    assert sorted(p.name for p in cache.iterdir()) == before  # no marker, no lock, nothing
    assert build.prune_cache() == []
    _intact(made)


def test_pruning_removes_only_the_caches_own_old_entries(cache):
    made = _user_files(cache)
    (cache / build.CACHE_MARKER).write_text("marker")
    own = cache / "fedcba9876543210fedc"
    own.mkdir()
    (own / "core.so").write_bytes(b"x")
    (own / "info.json").write_text(json.dumps({"key": own.name}))
    fresh = cache / "aaaaaaaaaaaaaaaaaaaa"
    fresh.mkdir()
    (fresh / "info.json").write_text(json.dumps({"key": fresh.name}))
    lock = cache / f".{own.name}.lock"
    lock.write_text("")
    tmp = cache / f".{own.name}.tmp-zz9"
    tmp.mkdir()
    for p in (own / "info.json", lock, tmp):
        _old(p)
    removed = sorted(p.name for p in build.prune_cache())
    # the lock-named user file and the tmp-named user folder are old too: the names match,
    # so those two go (they are the cache's own kinds); the key-named folder whose info.json
    # names another key stays
    assert own.name in removed and lock.name in removed and tmp.name in removed
    assert not own.exists() and fresh.exists()
    for p in [q for q in made if q.name in ("notes.txt", "photo.jpg", "project", KEY)]:
        assert p.exists()
    assert (cache / KEY / "info.json").read_bytes() == b'{"key": "other"}'


@pytest.mark.compiler
@requires_cc
def test_an_empty_folder_becomes_the_cache_and_an_entry_records_its_checksum(cache):
    cache.mkdir()
    prob = compile_problem(_problem(), True)
    assert isinstance(prob, CompiledProblem)
    assert (cache / build.CACHE_MARKER).is_file()
    rec = prob.records[0]
    info = json.loads((rec.path.parent / "info.json").read_text())
    data = rec.path.read_bytes()
    import hashlib

    assert info["size"] == len(data) and info["sha256"] == hashlib.sha256(data).hexdigest()
    assert sorted(p.name for p in rec.path.parent.iterdir()) == ["core.so", "info.json"]


def _tiny(tag: str):
    x = ca.SX.sym("x", 2)
    return ca.Function(f"f_{tag}", [x], [ca.sumsqr(x) + 1.0])


def _replace(lib: Path, data: bytes) -> None:
    """New bytes for ``lib`` in a new file (a library this process has loaded keeps its
    pages: changing it in place would crash this test, not the code under test)."""
    tmp = lib.with_name(lib.name + ".new")
    tmp.write_bytes(data)
    os.replace(tmp, lib)


def _damage(lib: Path, how: str, other: Path) -> None:
    data = lib.read_bytes()
    if how == "truncated":
        _replace(lib, data[: len(data) // 2])
    elif how == "zeroed":  # same size, the code zeroed: only the checksum tells
        _replace(lib, data[:4096] + bytes(len(data) - 4096))
    elif how == "empty":
        _replace(lib, b"")
    elif how == "wrong":  # another valid library of the cache copied over it
        _replace(lib, other.read_bytes())
    elif how == "no-info":
        (lib.parent / "info.json").unlink()


@pytest.mark.compiler
@requires_cc
@pytest.mark.parametrize("how", ["truncated", "zeroed", "empty", "wrong", "no-info"])
def test_a_damaged_library_is_rebuilt_with_one_warning(cache, how):
    f, g = _tiny("a"), _tiny("b")
    rec = build.build_library("tiny", [f.name()], lambda: [f], "shape-a", COMPILER)
    other = build.build_library("tiny", [g.name()], lambda: [g], "shape-b", COMPILER)
    good = rec.path.read_bytes()
    _damage(rec.path, how, other.path)
    build._VERIFIED.clear()  # a new process
    with pytest.warns(RuntimeWarning) as w:
        again = build.build_library("tiny", [f.name()], lambda: [f], "shape-a", COMPILER)
    msgs = [str(m.message) for m in w]
    assert len(msgs) == 1 and f"entry {rec.path.parent} was damaged" in msgs[0], msgs
    assert "it was rebuilt" in msgs[0]
    assert again.compiled and again.path == rec.path
    assert len(rec.path.read_bytes()) == len(good)
    assert float(build.load(again, f.name())(ca.DM([3, 4]))) == 26.0


@pytest.mark.compiler
@requires_cc
def test_a_damaged_library_in_a_read_only_cache_runs_the_virtual_machine(cache,
                                                                          monkeypatch):
    prob = compile_problem(_problem(), True)
    lib = prob.records[0].path
    _replace(lib, lib.read_bytes()[:1000])  # truncated: loading it would be SIGBUS
    build._VERIFIED.clear()
    real = os.access
    monkeypatch.setattr(build.os, "access", lambda p, mode, **kw: False
                        if Path(p) == cache else real(p, mode, **kw))
    monkeypatch.setattr(compiled_module, "_warned", set())
    problem = _problem()
    with pytest.warns(RuntimeWarning) as w:
        assert compile_problem(problem, True) is problem
    msgs = [str(m.message) for m in w]
    assert len(msgs) == 1, msgs
    assert "is not usable (no write permission)" in msgs[0]
    assert f"entry {lib.parent} is damaged (core.so has 1000 bytes, info.json records" \
        in msgs[0]
    assert lib.stat().st_size == 1000  # left as it was


@pytest.mark.compiler
@requires_cc
@pytest.mark.parametrize("how", ["truncated", "zeroed", "empty"])
def test_a_library_without_a_checksum_is_tried_in_a_child_process_first(cache, how):
    """Entries of older versions have no checksum: a damaged one kills a child process,
    never this one, and is rebuilt."""
    f = _tiny("c")
    rec = build.build_library("tiny", [f.name()], lambda: [f], "shape-c", COMPILER)
    info_path = rec.path.parent / "info.json"
    info = json.loads(info_path.read_text())
    del info["sha256"], info["size"]
    info_path.write_text(json.dumps(info))
    _damage(rec.path, how, rec.path)
    problem = build.probe(rec.path, [f.name()])
    assert problem is not None
    assert problem.startswith(("loading it kills a process with SIG", "it cannot be loaded"))
    build._VERIFIED.clear()
    with pytest.warns(RuntimeWarning, match=f"was damaged \\({problem[:20]}"):
        again = build.build_library("tiny", [f.name()], lambda: [f], "shape-c", COMPILER)
    assert again.compiled
    assert float(build.load(again, f.name())(ca.DM([1, 2]))) == 6.0


@pytest.mark.compiler
@requires_cc
def test_an_old_entry_that_loads_gets_its_checksum_and_is_a_hit(cache, monkeypatch):
    f = _tiny("d")
    rec = build.build_library("tiny", [f.name()], lambda: [f], "shape-d", COMPILER)
    info_path = rec.path.parent / "info.json"
    info = json.loads(info_path.read_text())
    del info["sha256"], info["size"]
    info_path.write_text(json.dumps(info))
    build._VERIFIED.clear()
    monkeypatch.setattr(build, "compile_shared", lambda *a: pytest.fail("recompiled"))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        hit = build.build_library("tiny", [f.name()], lambda: [f], "shape-d", COMPILER)
    assert not hit.compiled
    assert json.loads(info_path.read_text())["size"] == rec.path.stat().st_size


def test_a_library_that_is_not_one_is_refused_by_load(tmp_path):
    lib = tmp_path / "x.so"
    lib.write_bytes(b"\0" * 100)
    rec = build.BuildRecord("k", "x", lib, compiled=False)
    with pytest.raises(CompileError, match="cannot load f from"):
        build.load(rec, "f")

