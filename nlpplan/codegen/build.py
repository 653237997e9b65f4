"""Generate C for CasADi Functions, compile it once, cache it, load it back.

A library is keyed by everything that determines its machine code: the problem shape
(``ProblemShape.key()``, which includes the CasADi version), the names of the functions in
it, the compiler and its version, the fixed flags, and a hash of the package modules that
build the symbolic graphs (so that a change of a formula never loads stale code). It lives
in ``<cache>/<key>/`` (``cache_root``): ``<group>.so`` and ``info.json`` (what built it,
compile times); entries unused for 30 days are pruned (``prune_cache``).

Builds are atomic: everything is written into a temporary folder beside the entry and
renamed into place. Processes asking for the same library at once (a sweep's process pool)
take turns on a lock file (``<cache>/.<key>.lock``), so the first compiles and the others
load its result; where locks are unavailable both compile and the loser's copy is dropped.
The compiler runs from an argument list, never through a shell, with fixed flags: no user
text reaches its command line. It runs in its own process group with a time limit
(``$NLPPLAN_CC_TIMEOUT`` seconds, default ``CC_TIMEOUT_S``); past it the whole group (the
driver and its cc1, as) is killed and ``CompileError`` says so, so a hanging ``$CC`` makes
nlpplan fall back to the virtual machine instead of hanging with it.

Sharing. Entries honour the umask as ``mkdir`` and ``open`` do (the temporary build folder,
0700 from ``mkdtemp``, is set to ``0777 & ~umask`` before it is renamed into place): with a
group umask (002) and a setgid cache folder (``chmod 2775``), entries are 2775 and files
0664 and a group shares one cache. A cache that cannot be created or written (a file, a
read-only folder) raises ``CacheError``; ``compile_problem`` then warns once and runs the
virtual machine. Reading hits needs no write access.
"""

from __future__ import annotations

import contextlib
import functools
import hashlib
import json
import math
import os
import platform
import shutil
import signal
import stat
import subprocess
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import casadi as ca

from nlpplan.errors import CacheError, CompileError

# -O2: -O3 and -march=native compile slower and evaluate no faster (benchmarks/README.md);
# -march=native also contracts to FMA, so results leave the virtual
# machine's by rounding, and -ffp-contract=off keeps them bitwise equal on every target
# (aarch64 gcc contracts by default).
FLAGS = ("-O2", "-ffp-contract=off", "-fPIC", "-shared")
COMPILER_NAMES = ("cc", "gcc", "clang")
PRUNE_AFTER_DAYS = 30.0  # cache entries unused this long are removed
CC_TIMEOUT_S = 300.0  # default compiler time limit [s] (``$NLPPLAN_CC_TIMEOUT``)
VERSION_TIMEOUT_S = 30.0  # limit of ``cc --version`` [s] (never above the compiler's)
# Modules whose code defines the generated graphs: part of the cache key.
GRAPH_MODULES = ("model.camera", "model.information", "model.cost", "model.criteria",
                 "model.constraints", "model.obstacles", "model.segments", "model.marginal",
                 "problem.base", "problem.viewpath", "problem.marginal", "codegen.compiled")


@dataclass
class BuildRecord:
    """One library request: what was asked and whether it compiled.

    Attributes
    ----------
    key : cache key; group : function group; path : the shared library.
    compiled : True if this request ran the compiler, False on a cache hit.
    generate_s, compile_s : seconds spent generating C and compiling (0 on a hit) [s].
    """

    key: str
    group: str
    path: Path
    compiled: bool
    generate_s: float = 0.0
    compile_s: float = 0.0


# Every request of this process, in order (for reports and the cache-hit test).
BUILD_LOG: list[BuildRecord] = []
_pruned = False


def find_compiler() -> str | None:
    """Absolute path of the system C compiler, or None.

    ``$CC`` is honoured when it names one executable (a name on ``PATH`` or a path); it is
    run directly, never through a shell. Otherwise the first of ``cc``, ``gcc``, ``clang``.
    """
    env = os.environ.get("CC", "").strip()
    candidates = ([env] if env and not any(ch.isspace() for ch in env) else []) + list(
        COMPILER_NAMES)
    for name in candidates:
        path = shutil.which(name)
        if path:
            return os.path.realpath(path)
    return None


def compiler_timeout() -> float:
    """The compiler's time limit [s]: ``$NLPPLAN_CC_TIMEOUT`` if set, else ``CC_TIMEOUT_S``.

    Raises ``CompileError`` (so the virtual machine runs, with the warning) for a value that
    is not a number of seconds > 0."""
    text = os.environ.get("NLPPLAN_CC_TIMEOUT", "").strip()
    if not text:
        return CC_TIMEOUT_S
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not (value > 0 and math.isfinite(value)):
        raise CompileError(f"NLPPLAN_CC_TIMEOUT must be a number of seconds > 0, got {text!r}")
    return value


def _run(cmd: list[str], timeout: float) -> subprocess.CompletedProcess:
    """Run ``cmd`` (no shell) in its own process group, capturing its output; past
    ``timeout`` [s] kill the whole group (a compiler driver's children hold the pipes: killing
    the driver alone would leave ``communicate`` waiting for them) and raise
    ``subprocess.TimeoutExpired``."""
    with subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                          start_new_session=True) as proc:
        try:
            out, err = proc.communicate(timeout=timeout)
        except subprocess.TimeoutExpired:
            with contextlib.suppress(OSError):
                os.killpg(proc.pid, signal.SIGKILL)
            proc.communicate()
            raise
        except BaseException:  # Ctrl-C: do not leave the compiler running
            with contextlib.suppress(OSError):
                os.killpg(proc.pid, signal.SIGKILL)
            raise
    return subprocess.CompletedProcess(cmd, proc.returncode, out, err)


@functools.lru_cache(maxsize=8)
def compiler_identity(compiler: str) -> str:
    """First line of ``compiler --version`` (part of the cache key)."""
    try:
        out = _run([compiler, "--version"], min(VERSION_TIMEOUT_S, compiler_timeout()))
    except (OSError, subprocess.SubprocessError, CompileError) as err:
        return f"{compiler} (version unknown: {err})"
    first = (out.stdout or out.stderr).strip().splitlines()
    return f"{compiler} {first[0] if first else ''}"


def cache_root() -> Path:
    """Cache folder: ``$NLPPLAN_CACHE``, else ``$XDG_CACHE_HOME/nlpplan``, else
    ``~/.cache/nlpplan``."""
    env = os.environ.get("NLPPLAN_CACHE")
    if env:
        return Path(env).expanduser()
    xdg = os.environ.get("XDG_CACHE_HOME")
    base = Path(xdg).expanduser() if xdg else Path.home() / ".cache"
    return base / "nlpplan"


@functools.lru_cache(maxsize=1)
def source_hash() -> str:
    """Hash of the modules that build the symbolic graphs (``GRAPH_MODULES``)."""
    import importlib

    h = hashlib.sha256()
    for name in GRAPH_MODULES:
        try:
            module = importlib.import_module(f"nlpplan.{name}")
        except ImportError:  # an optional module that does not exist yet
            h.update(f"{name}: absent".encode())
            continue
        h.update(name.encode())
        h.update(Path(module.__file__).read_bytes())
    return h.hexdigest()[:16]


def library_key(shape_key: str, group: str, names, compiler: str) -> str:
    """Cache key of one library: shape, function names, compiler, flags, sources."""
    text = json.dumps({
        "shape": shape_key, "group": group, "functions": list(names),
        "compiler": compiler_identity(compiler), "flags": list(FLAGS),
        "casadi": ca.__version__, "sources": source_hash(), "machine": platform.machine(),
    }, sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()[:20]


def compile_shared(compiler: str, source: Path, target: Path) -> float:
    """Compile ``source`` into the shared library ``target`` with ``FLAGS``; seconds taken.

    Raises
    ------
    CompileError
        With the command and the compiler's output, if it fails.
    """
    cmd = [compiler, *FLAGS, "-o", str(target), str(source), "-lm"]
    limit = compiler_timeout()
    t0 = time.perf_counter()
    try:
        out = _run(cmd, limit)
    except OSError as err:
        raise CompileError(f"cannot run the C compiler {compiler}: {err}") from None
    except subprocess.TimeoutExpired:
        raise CompileError(f"C compiler {compiler} still running after {limit:g} s, killed "
                           "(time limit: NLPPLAN_CC_TIMEOUT [s])") from None
    if out.returncode != 0:
        tail = "\n".join((out.stderr or out.stdout).strip().splitlines()[-20:])
        raise CompileError(f"C compiler failed ({' '.join(cmd)}):\n{tail}")
    return time.perf_counter() - t0


def build_library(group: str, names, make, shape_key: str, compiler: str,
                  describe: dict | None = None) -> BuildRecord:
    """The shared library of a group of functions, from the cache or freshly compiled.

    Parameters
    ----------
    group : name of the library (``<group>.so``).
    names : names of the functions in it, in order (the exported symbols; part of the key).
    make : zero-argument callable returning those CasADi Functions; called on a cache miss
        only, so a hit builds nothing.
    shape_key : ``ProblemShape.key()`` of the problem.
    compiler : path of the C compiler (``find_compiler``).
    describe : JSON-ready notes stored in ``info.json`` (the shape, ...).

    Returns
    -------
    BuildRecord (also appended to ``BUILD_LOG``).
    """
    return build_libraries([(group, names, make)], shape_key, compiler, describe)[0]


def build_libraries(specs, shape_key: str, compiler: str,
                    describe: dict | None = None) -> list[BuildRecord]:
    """``build_library`` of several ``(group, names, make)`` at once: the C of every miss is
    generated first (CasADi is not thread-safe), then the compilers run in parallel."""
    root = cache_root()
    jobs = []
    for group, names, make in specs:
        names = list(names)
        key = library_key(shape_key, group, names, compiler)
        jobs.append((group, names, make, key, root / key))
    missing = [job for job in jobs if not (job[4] / f"{job[0]}.so").is_file()]
    built: dict[str, BuildRecord] = {}
    if missing:
        try:
            _usable(root)
            global _pruned
            if not _pruned:
                _pruned = True
                prune_cache()
            # Processes of a sweep wait for the first one's compilation instead of repeating
            # it (locks taken in key order: no deadlock between processes).
            with contextlib.ExitStack() as stack:
                for job in sorted(missing, key=lambda j: j[3]):
                    stack.enter_context(_exclusive(root / f".{job[3]}.lock"))
                todo = [job for job in missing if not (job[4] / f"{job[0]}.so").is_file()]
                for rec in _build(todo, compiler, describe):
                    built[rec.key] = rec
        except OSError as err:  # the compiler's own failures are CompileErrors already
            raise CacheError(f"compile cache {root} is not usable ({err.strerror or err}); "
                             "set NLPPLAN_CACHE to a writable folder") from None
    records = []
    for group, _, _, key, entry in jobs:
        if key in built:
            rec = built[key]
        else:
            _touch(entry)
            rec = BuildRecord(key, group, entry / f"{group}.so", compiled=False)
        BUILD_LOG.append(rec)
        records.append(rec)
    return records


def _usable(root: Path) -> None:
    """Create the cache folder if needed and check that entries can be written in it;
    ``OSError`` if not (a file in the way, no write permission)."""
    if root.exists() and not root.is_dir():
        raise NotADirectoryError(20, "a file, not a folder", str(root))
    root.mkdir(parents=True, exist_ok=True)  # NotADirectoryError under a file
    if not os.access(root, os.W_OK | os.X_OK):
        raise PermissionError(13, "no write permission", str(root))


def _umask() -> int:
    """The process umask, read without changing it where the system tells (Linux), else
    by setting and restoring it."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("Umask:"):
                return int(line.split()[1], 8)
    except (OSError, ValueError, IndexError):
        pass
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def _share(folder: Path) -> None:
    """Give a ``mkdtemp`` folder (0700) the mode ``mkdir`` would: ``0777 & ~umask``, keeping
    its setgid bit (inherited from a setgid cache folder, so the group stays the cache's)."""
    setgid = folder.stat().st_mode & stat.S_ISGID
    os.chmod(folder, (0o777 & ~_umask()) | setgid)


def _touch(entry: Path) -> None:
    """Mark an entry as used now (``prune_cache`` removes long unused ones)."""
    try:
        os.utime(entry / "info.json")
    except OSError:
        pass


def prune_cache(max_age_days: float = PRUNE_AFTER_DAYS) -> list[Path]:
    """Remove cache entries (and lock files) unused for ``max_age_days`` [days] and leftovers
    of interrupted builds older than a day; returns what was removed. Runs once per process,
    before its first compilation (entries of other shapes, sources or versions pile up)."""
    root = cache_root()
    now = time.time()
    removed = []
    if not root.is_dir():
        return removed
    for path in root.iterdir():
        try:
            if ".tmp-" in path.name:
                stale = now - path.stat().st_mtime > 86400.0
            elif path.is_dir():
                stale = now - (path / "info.json").stat().st_mtime > max_age_days * 86400.0
            else:  # lock files
                stale = now - path.stat().st_mtime > max_age_days * 86400.0
        except OSError:  # an entry without info.json is removed by its next build
            continue
        if stale:
            if path.is_dir():
                shutil.rmtree(path, ignore_errors=True)
            else:
                path.unlink(missing_ok=True)
            removed.append(path)
    return removed


@contextlib.contextmanager
def _exclusive(path: Path):
    """Advisory lock on ``path`` (POSIX ``flock``, released if the process dies); a no-op
    where unavailable: the atomic rename keeps concurrent builds correct anyway."""
    try:
        import fcntl
    except ImportError:  # Windows
        yield
        return
    with open(path, "a") as handle:
        fcntl.flock(handle, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(handle, fcntl.LOCK_UN)


def _build(jobs, compiler: str, describe) -> list[BuildRecord]:
    """Generate, compile (in parallel) and move into place cache entries; ``jobs`` are
    ``(group, names, make, key, entry)``."""
    tmps: list[Path] = []
    try:
        gen_times = []
        for group, names, make, key, entry in jobs:
            if entry.exists():  # damaged by hand (entries appear complete): rebuild it
                shutil.rmtree(entry, ignore_errors=True)
            tmps.append(Path(tempfile.mkdtemp(prefix=f".{key}.tmp-", dir=entry.parent)))
            t0 = time.perf_counter()
            fns = list(make())
            if [f.name() for f in fns] != names:
                raise ValueError(f"function names {[f.name() for f in fns]} differ from the "
                                 f"declared {names}")
            cg = ca.CodeGenerator(f"{group}.c", {"with_header": False})
            for f in fns:
                cg.add(f)
            cg.generate(str(tmps[-1]) + os.sep)
            gen_times.append(time.perf_counter() - t0)
        with ThreadPoolExecutor(max_workers=len(jobs) or 1) as pool:
            comp_times = list(pool.map(
                lambda job, tmp: compile_shared(compiler, tmp / f"{job[0]}.c",
                                                tmp / f"{job[0]}.so"), jobs, tmps))
        records = []
        for (group, names, _, key, entry), tmp, gen_s, comp_s in zip(
                jobs, tmps, gen_times, comp_times, strict=True):
            (tmp / f"{group}.c").unlink()  # as large as the library and regenerated at will
            info = {"key": key, "group": group, "functions": names, "flags": list(FLAGS),
                    "compiler": compiler_identity(compiler), "casadi": ca.__version__,
                    "generate_s": gen_s, "compile_s": comp_s, **(describe or {})}
            (tmp / "info.json").write_text(json.dumps(info, indent=2, default=str))
            _share(tmp)
            try:
                os.rename(tmp, entry)  # atomic; fails if another process got there first
            except OSError:
                if not (entry / f"{group}.so").is_file():
                    raise
                shutil.rmtree(tmp, ignore_errors=True)
            records.append(BuildRecord(key, group, entry / f"{group}.so", compiled=True,
                                       generate_s=gen_s, compile_s=comp_s))
        return records
    except BaseException:
        for tmp in tmps:
            shutil.rmtree(tmp, ignore_errors=True)
        raise


def load(rec: BuildRecord, name: str) -> ca.Function:
    """The compiled Function ``name`` of a library (``casadi.external``)."""
    return ca.external(name, str(rec.path))


def build_c_library(group: str, source, key_text: str, compiler: str, flags,
                    describe: dict | None = None) -> BuildRecord:
    """A shared library compiled from C text, from the cache or freshly built (the point
    kernels: their C is nlpplan's own, not CasADi's).

    Parameters
    ----------
    group : name of the library (``<group>.so``).
    source : zero-argument callable returning the C text; called on a cache miss only.
    key_text : everything that determines the text (part of the key, with the compiler,
        ``flags`` and the machine).
    compiler : path of the C compiler; flags : its flags (``-shared -fPIC`` included).
    describe : JSON-ready notes stored in ``info.json``.

    Same cache, locking and atomic placement as ``build_libraries``; ``CacheError`` if the
    cache cannot be written, ``CompileError`` if the compiler fails.
    """
    flags = list(flags)
    key = hashlib.sha256(json.dumps({
        "group": group, "text": key_text, "compiler": compiler_identity(compiler),
        "flags": flags, "machine": platform.machine()}, sort_keys=True).encode()
    ).hexdigest()[:20]
    root = cache_root()
    entry = root / key
    target = entry / f"{group}.so"
    if target.is_file():
        _touch(entry)
        rec = BuildRecord(key, group, target, compiled=False)
        BUILD_LOG.append(rec)
        return rec
    try:
        _usable(root)
        with _exclusive(root / f".{key}.lock"):
            if not target.is_file():
                rec = _build_c(group, source, key, entry, compiler, flags, describe)
            else:
                rec = BuildRecord(key, group, target, compiled=False)
    except OSError as err:
        raise CacheError(f"compile cache {root} is not usable ({err.strerror or err}); "
                         "set NLPPLAN_CACHE to a writable folder") from None
    BUILD_LOG.append(rec)
    return rec


def _build_c(group, source, key, entry, compiler, flags, describe) -> BuildRecord:
    """Write, compile and move into place one ``build_c_library`` entry."""
    tmp = Path(tempfile.mkdtemp(prefix=f".{key}.tmp-", dir=entry.parent))
    try:
        t0 = time.perf_counter()
        (tmp / f"{group}.c").write_text(source())
        gen_s = time.perf_counter() - t0
        cmd = [compiler, *flags, "-o", str(tmp / f"{group}.so"), str(tmp / f"{group}.c"), "-lm"]
        limit = compiler_timeout()
        t0 = time.perf_counter()
        try:
            out = _run(cmd, limit)
        except OSError as err:
            raise CompileError(f"cannot run the C compiler {compiler}: {err}") from None
        except subprocess.TimeoutExpired:
            raise CompileError(f"C compiler {compiler} still running after {limit:g} s, "
                               "killed (time limit: NLPPLAN_CC_TIMEOUT [s])") from None
        if out.returncode != 0:
            tail = "\n".join((out.stderr or out.stdout).strip().splitlines()[-20:])
            raise CompileError(f"C compiler failed ({' '.join(cmd[:-2])} ...):\n{tail}")
        comp_s = time.perf_counter() - t0
        (tmp / f"{group}.c").unlink()
        info = {"key": key, "group": group, "flags": flags, "compiler": compiler_identity(
            compiler), "generate_s": gen_s, "compile_s": comp_s, **(describe or {})}
        (tmp / "info.json").write_text(json.dumps(info, indent=2, default=str))
        _share(tmp)
        try:
            os.rename(tmp, entry)
        except OSError:
            if not (entry / f"{group}.so").is_file():
                raise
            shutil.rmtree(tmp, ignore_errors=True)
        return BuildRecord(key, group, entry / f"{group}.so", compiled=True,
                           generate_s=gen_s, compile_s=comp_s)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
