"""Generate C for CasADi Functions, compile it once, cache it, load it back.

A library is keyed by everything that determines its machine code: the problem shape
(``ProblemShape.key()``, which includes the CasADi version), the names of the functions in
it, the compiler and its version, the fixed flags, and a hash of the package modules that
build the symbolic graphs (so that a change of a formula never loads stale code). It lives
in ``<cache>/<key>/`` (``cache_root``): ``<group>.so`` and ``info.json`` (what built it,
compile times, the library's size and SHA-256), written last; entries unused for 30 days are
pruned (``prune_cache``).

Ownership. The cache folder gets a marker file (``CACHE_MARKER``) when nlpplan creates it
(or finds it empty, or holding nothing but cache entries of an older version). A folder
with other files and no marker (``NLPPLAN_CACHE`` pointing at a home or temporary folder by
mistake) is never written or pruned: ``CacheError``, so ``compile_problem`` warns once and
runs the virtual machine. Pruning removes only names the cache itself creates (an entry
``<20 hex digits>/`` holding its ``info.json``, ``.<key>.lock``, ``.<key>.tmp-*``), never a
plain file.

Trust. A hit is loaded only when its library has the size and SHA-256 its ``info.json``
records. Those are recorded after the fresh library was loaded in a child process
(``probe``): a library that would kill the process (SIGBUS, SIGSEGV on a truncated or
damaged file) kills the child instead, and is never loaded here. A damaged entry (truncated,
zeroed, emptied, another library copied over it, ``info.json`` missing) is rebuilt with one
warning, or, where the cache is read-only, the virtual machine runs (one warning).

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
import re
import shutil
import signal
import stat
import subprocess
import sys
import tempfile
import time
import warnings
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
PROBE_TIMEOUT_S = 60.0  # limit of the child process that loads a new library [s]
CACHE_MARKER = ".nlpplan-cache"  # the file that makes a folder nlpplan's compile cache
# Names the cache creates in its folder (a key is 20 hex digits): nothing else is pruned.
_KEY = r"[0-9a-f]{20}"
ENTRY_NAME = re.compile(rf"{_KEY}")
LOCK_NAME = re.compile(rf"\.{_KEY}\.lock")
TMP_NAME = re.compile(rf"\.{_KEY}\.tmp-[A-Za-z0-9_]+")
# The child process of ``probe``: load the library and call each function's n_in/n_out.
_PROBE = ("import ctypes, sys\nlib = ctypes.CDLL(sys.argv[1])\nfor name in sys.argv[2:]:\n"
          "    for suffix in ('_n_in', '_n_out'):\n"
          "        f = getattr(lib, name + suffix)\n        f.restype = ctypes.c_longlong\n"
          "        f()\n")
# Modules whose code defines the generated graphs: part of the cache key.
GRAPH_MODULES = ("model.camera", "model.information", "model.cost", "model.criteria",
                 "model.constraints", "model.obstacles", "model.segments", "model.marginal",
                 "model.marginal_blas",
                 "problem.base", "problem.viewpath", "problem.marginal", "problem.poses",
                 "problem.views", "problem.terms.base", "problem.terms.visibility",
                 "problem.terms.known_poses", "problem.terms.estimated_poses",
                 "problem.terms.path", "problem.terms.turning", "codegen.compiled")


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


def compile_shared(compiler: str, source: Path, target: Path, flags=FLAGS) -> float:
    """Compile ``source`` into the shared library ``target`` with ``flags``; seconds taken.

    Raises
    ------
    CompileError
        With the command and the compiler's output, if it fails.
    """
    cmd = [compiler, *flags, "-o", str(target), str(source), "-lm"]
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
    generated first (CasADi is not thread-safe), then the compilers run in parallel. A hit
    is checked (``entry_problem``) before it is trusted; a damaged one is rebuilt."""
    root = cache_root()
    try:
        writable = _claim(root)
    except OSError as err:
        raise CacheError(f"compile cache {root} is not usable ({err.strerror or err}); "
                         "set NLPPLAN_CACHE to a writable folder") from None
    jobs = []
    for group, names, make in specs:
        names = list(names)
        key = library_key(shape_key, group, names, compiler)
        jobs.append((group, names, make, key, root / key))
    damaged: dict[str, str] = {}
    missing = [job for job in jobs if _needs_build(job, damaged, writable)]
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
                todo = [job for job in missing if _needs_build(job, {}, True)]
                for rec in _build(todo, compiler, describe):
                    built[rec.key] = rec
        except OSError as err:  # the compiler's own failures are CompileErrors already
            why = "".join(f"; entry {root / k} is damaged ({r}) and cannot be rebuilt"
                          for k, r in damaged.items())
            raise CacheError(f"compile cache {root} is not usable ({err.strerror or err})"
                             f"{why}; set NLPPLAN_CACHE to a writable folder") from None
    for key, reason in damaged.items():
        if key in built:
            warnings.warn(f"solver.compiled: compile cache entry {root / key} was damaged "
                          f"({reason}); it was rebuilt", RuntimeWarning, stacklevel=3)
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


def _needs_build(job, damaged: dict, writable: bool) -> bool:
    """Whether the entry of ``job`` must be (re)built; a damaged one's reason goes to
    ``damaged``. An entry of an older version (no checksum) that loads in a child process
    gets its checksum recorded (where the cache is writable) and counts as a hit."""
    group, names, _, key, entry = job
    if not entry.exists():
        return True
    reason = entry_problem(entry, group, names, record=writable)
    if reason is not None:
        damaged[key] = reason
    return reason is not None


# Libraries of this process already checked: path -> (size, mtime_ns) when checked.
_VERIFIED: dict[str, tuple[int, int]] = {}


def _digest(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def entry_problem(entry: Path, group: str, names, record: bool = False) -> str | None:
    """What is wrong with the cache entry ``entry`` of library ``group`` (None: it may be
    loaded): no ``info.json`` or one that does not describe this library, a library whose
    size or SHA-256 differs from the recorded ones. An entry without a recorded checksum
    (older versions) is loaded in a child process first (``probe``); with ``record`` its
    checksum is then written into its ``info.json``."""
    lib = entry / f"{group}.so"
    try:
        st = lib.stat()
        if _VERIFIED.get(str(lib)) == (st.st_size, st.st_mtime_ns):
            return None
        info = json.loads((entry / "info.json").read_text())
        if not isinstance(info, dict):
            raise ValueError("not an object")
    except FileNotFoundError as err:
        return f"{Path(err.filename).name} is missing"
    except (OSError, ValueError) as err:
        return f"info.json cannot be read ({err})"
    if info.get("group") != group or info.get("functions", list(names)) != list(names):
        return "info.json describes another library"
    if "sha256" not in info:  # written by an older version: check it the first time
        problem = probe(lib, names)
        if problem is not None:
            return problem
        if record:
            with contextlib.suppress(OSError):
                _write_info(entry, {**info, "size": st.st_size, "sha256": _digest(lib)})
    elif st.st_size != info.get("size"):
        return f"{lib.name} has {st.st_size} bytes, info.json records {info.get('size')}"
    elif _digest(lib) != info["sha256"]:
        return f"the SHA-256 of {lib.name} differs from the one info.json records"
    _VERIFIED[str(lib)] = (st.st_size, st.st_mtime_ns)
    return None


def probe(lib: Path, names) -> str | None:
    """Load the shared library ``lib`` in a child process and call each function's
    ``<name>_n_in``/``<name>_n_out``; None if that works, else what went wrong (a library
    that crashes the child with SIGBUS or SIGSEGV is never loaded into this process)."""
    cmd = [sys.executable, "-I", "-S", "-c", _PROBE, str(lib), *names]  # stdlib only: fast
    try:
        out = _run(cmd, PROBE_TIMEOUT_S)
    except (OSError, subprocess.SubprocessError) as err:
        return f"it could not be checked in a child process ({err})"
    if out.returncode == 0:
        return None
    if out.returncode < 0:
        with contextlib.suppress(ValueError):
            return f"loading it kills a process with {signal.Signals(-out.returncode).name}"
        return f"loading it kills a process with signal {-out.returncode}"
    last = (out.stderr.strip().splitlines() or ["no message"])[-1]
    return f"it cannot be loaded ({last})"


def _write_info(folder: Path, info: dict) -> None:
    """Write ``folder/info.json`` atomically (a temporary file renamed over it)."""
    fd, tmp = tempfile.mkstemp(prefix=".info.tmp-", dir=folder)
    try:
        with os.fdopen(fd, "w") as f:
            json.dump(info, f, indent=2, default=str)
        os.chmod(tmp, 0o666 & ~_umask())
        os.replace(tmp, folder / "info.json")
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


def _cache_like(path: Path) -> bool:
    """Whether ``path`` has a name the cache creates (an entry, a lock, a temporary)."""
    name = path.name
    return bool(ENTRY_NAME.fullmatch(name) or LOCK_NAME.fullmatch(name)
                or TMP_NAME.fullmatch(name) or name == CACHE_MARKER)


def _claim(root: Path) -> bool:
    """Make sure ``root`` is nlpplan's cache (``CACHE_MARKER``; the module notes); returns
    whether it can be written. A missing folder is left for the first build to create.

    Raises
    ------
    CacheError
        A folder with files nlpplan did not write and no marker.
    """
    marker = root / CACHE_MARKER
    if marker.is_file() or not root.is_dir():
        return os.access(root, os.W_OK | os.X_OK) if root.is_dir() else True
    others = [p.name for p in root.iterdir() if not _cache_like(p)]
    if others:
        raise CacheError(
            f"compile cache {root} holds files nlpplan did not write ({len(others)}, e.g. "
            f"{sorted(others)[0]!r}) and no {CACHE_MARKER}; nlpplan writes and prunes only a "
            "folder it created: set NLPPLAN_CACHE to a new or empty folder")
    writable = os.access(root, os.W_OK | os.X_OK)
    if writable:  # empty, or a cache of an older version: adopt it
        with contextlib.suppress(OSError):
            _write_marker(root)
    return writable


def _write_marker(root: Path) -> None:
    (root / CACHE_MARKER).write_text(
        "nlpplan compile cache: nlpplan creates, checks and prunes the entries of this "
        "folder (<key>/, .<key>.lock, .<key>.tmp-*); remove the folder to clear it\n")


def _usable(root: Path) -> None:
    """Create the cache folder (with its marker) if needed and check that entries can be
    written in it; ``OSError`` if not (a file in the way, no write permission)."""
    if root.exists() and not root.is_dir():
        raise NotADirectoryError(20, "a file, not a folder", str(root))
    root.mkdir(parents=True, exist_ok=True)  # NotADirectoryError under a file
    if not os.access(root, os.W_OK | os.X_OK):
        raise PermissionError(13, "no write permission", str(root))
    if not (root / CACHE_MARKER).is_file():  # new, or found empty by ``_claim``
        _write_marker(root)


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
    before its first compilation (entries of other shapes, sources or versions pile up).

    Only in a folder with ``CACHE_MARKER``, and only what the cache creates: folders named
    by a key that hold an ``info.json`` of that key, ``.<key>.lock`` files and
    ``.<key>.tmp-*`` folders; any other file or folder is left alone, whatever its age."""
    root = cache_root()
    now = time.time()
    removed: list[Path] = []
    if not (root / CACHE_MARKER).is_file():
        return removed
    for path in root.iterdir():
        name = path.name
        try:
            if TMP_NAME.fullmatch(name) and path.is_dir() and not path.is_symlink():
                stale = now - path.stat().st_mtime > 86400.0
            elif ENTRY_NAME.fullmatch(name) and path.is_dir() and not path.is_symlink():
                info = path / "info.json"
                if json.loads(info.read_text()).get("key") != name:
                    continue  # not an entry this cache wrote
                stale = now - info.stat().st_mtime > max_age_days * 86400.0
            elif LOCK_NAME.fullmatch(name) and path.is_file() and not path.is_symlink():
                stale = now - path.stat().st_mtime > max_age_days * 86400.0
            else:
                continue
        except (OSError, ValueError, AttributeError):  # unreadable: left for its next build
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
            lib = tmp / f"{group}.so"
            problem = probe(lib, names)  # never load a library that would crash us
            if problem is not None:
                raise CompileError(f"the library {compiler} built for {group} is not usable: "
                                   f"{problem}")
            info = {"key": key, "group": group, "functions": names, "flags": list(FLAGS),
                    "compiler": compiler_identity(compiler), "casadi": ca.__version__,
                    "generate_s": gen_s, "compile_s": comp_s, **(describe or {}),
                    "size": lib.stat().st_size, "sha256": _digest(lib)}
            _write_info(tmp, info)  # last: an entry with a valid info.json is complete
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
    """The compiled Function ``name`` of a library (``casadi.external``); ``CompileError``
    (the virtual machine then runs, with a warning) if CasADi cannot load it."""
    try:
        return ca.external(name, str(rec.path))
    except RuntimeError as err:
        text = (str(err).strip().splitlines() or [""])[0]
        raise CompileError(f"cannot load {name} from {rec.path}: {text}") from None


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

    The same cache rules as ``build_libraries``: the cache's marker, a hit checked
    (``entry_problem``: size and SHA-256) before it is trusted, a damaged entry rebuilt with
    one warning, a new library loaded in a child process first, ``info.json`` written last,
    locking and atomic placement. ``CacheError`` if the cache cannot be written,
    ``CompileError`` if the compiler fails or its library cannot be loaded.
    """
    flags = list(flags)
    key = hashlib.sha256(json.dumps({
        "group": group, "text": key_text, "compiler": compiler_identity(compiler),
        "flags": flags, "machine": platform.machine()}, sort_keys=True).encode()
    ).hexdigest()[:20]
    root = cache_root()
    entry = root / key
    try:
        writable = _claim(root)
        reason = entry_problem(entry, group, [], record=writable) if entry.exists() else ""
        if reason is None:
            _touch(entry)
            rec = BuildRecord(key, group, entry / f"{group}.so", compiled=False)
            BUILD_LOG.append(rec)
            return rec
        _usable(root)
        with _exclusive(root / f".{key}.lock"):
            again = entry_problem(entry, group, [], record=True) if entry.exists() else ""
            rec = (BuildRecord(key, group, entry / f"{group}.so", compiled=False)
                   if again is None else
                   _build_c(group, source, key, entry, compiler, flags, describe))
    except OSError as err:
        raise CacheError(f"compile cache {root} is not usable ({err.strerror or err}); "
                         "set NLPPLAN_CACHE to a writable folder") from None
    if reason and rec.compiled:
        warnings.warn(f"solver.compiled: compile cache entry {entry} was damaged ({reason}); "
                      "it was rebuilt", RuntimeWarning, stacklevel=2)
    BUILD_LOG.append(rec)
    return rec


def _build_c(group, source, key, entry, compiler, flags, describe) -> BuildRecord:
    """Write, compile, check and move into place one ``build_c_library`` entry."""
    if entry.exists():  # damaged (``entry_problem``): rebuild it
        shutil.rmtree(entry, ignore_errors=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{key}.tmp-", dir=entry.parent))
    try:
        t0 = time.perf_counter()
        (tmp / f"{group}.c").write_text(source())
        gen_s = time.perf_counter() - t0
        comp_s = compile_shared(compiler, tmp / f"{group}.c", tmp / f"{group}.so", flags)
        (tmp / f"{group}.c").unlink()
        lib = tmp / f"{group}.so"
        problem = probe(lib, [])  # never load a library that would crash us
        if problem is not None:
            raise CompileError(f"the library {compiler} built for {group} is not usable: "
                               f"{problem}")
        _write_info(tmp, {  # last: an entry with a valid info.json is complete
            "key": key, "group": group, "functions": [], "flags": flags,
            "compiler": compiler_identity(compiler), "generate_s": gen_s, "compile_s": comp_s,
            **(describe or {}), "size": lib.stat().st_size, "sha256": _digest(lib)})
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
