"""Compile a shape's point kernels once (the compile cache of ``codegen.build``) and call
them through ``ctypes`` on numpy arrays (no conversion, no copy).

Instruction set, chosen at build time: ``$NLPPLAN_KERNEL_ISA`` = ``native`` (the build
machine's vector units, ``-march=native``: the library is keyed by that machine's CPU) or
``portable`` (the compiler's baseline target: SSE2 on x86-64, NEON on aarch64); unset,
``native`` where the compiler accepts it, else ``portable``. Both compile the same C.
"""

from __future__ import annotations

import ctypes
import functools
import hashlib
import os
import platform
from pathlib import Path

import numpy as np

from nlpplan.codegen import build
from nlpplan.codegen.kernels.source import check_supported, kernel_source
from nlpplan.errors import CompileError, ConfigError
from nlpplan.problem.base import ProblemShape

# -O2 as CasADi's code (what else was tried: benchmarks/kernels.md); -fopenmp-simd honours
# the lane loops' pragma without OpenMP's runtime; -fno-math-errno lets sqrt vectorize (it
# sets no errno, results unchanged).
BASE_FLAGS = ("-O2", "-fopenmp-simd", "-fno-math-errno", "-fPIC", "-shared")
ISA_FLAGS = {"portable": (), "native": ("-march=native",)}
ISAS = tuple(ISA_FLAGS)
LANES = 8  # NLPK_W, points per block

_DP = ctypes.POINTER(ctypes.c_double)
_INT, _DBL, _PTR = ctypes.c_int, ctypes.c_double, ctypes.c_void_p
SIGNATURES = {  # (the source module's notes: vis NULL for the field-of-view test)
    "nlpk_cost": [_INT, _PTR, _PTR, _PTR, _PTR, _PTR, _PTR],
    "nlpk_grad": [_INT, _PTR, _PTR, _PTR, _PTR, _PTR, _PTR],
    "nlpk_trace": [_INT, _PTR, _PTR, _PTR, _PTR, _PTR],
    "nlpk_hard": [_INT, _PTR, _PTR, _PTR, _PTR, _PTR, _PTR],
    "nlpk_jac": [_INT, _PTR, _PTR, _PTR, _PTR, _PTR, _PTR, _DBL, _PTR, _PTR, _INT],
    "nlpk_gn": [_INT, _PTR, _PTR, _PTR, _PTR, _PTR, _PTR, _DBL, _PTR],
    "nlpk_normal": [_INT, _PTR, _PTR, _PTR, _PTR, _PTR, _PTR, _DBL, _PTR],
    "nlpk_hess": [_INT, _PTR, _PTR, _PTR, _PTR, _PTR, _PTR, _PTR],
}


def _cpu_identity() -> str:
    """The CPU's model and feature flags (what ``-march=native`` compiles for)."""
    try:
        text = Path("/proc/cpuinfo").read_text()
    except OSError:
        return platform.processor() or platform.machine()
    keep = [ln for ln in text.splitlines()
            if ln.split(":")[0].strip() in ("model name", "flags", "Features", "CPU part")]
    return hashlib.sha256("\n".join(sorted(set(keep))).encode()).hexdigest()[:16]


@functools.lru_cache(maxsize=8)
def _accepts_native(compiler: str) -> bool:
    """Whether ``compiler`` takes ``-march=native`` (gcc and clang on x86 and arm do)."""
    import subprocess
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        src = Path(tmp) / "probe.c"
        src.write_text("int nlpk_probe(void) { return 0; }\n")
        try:
            out = build._run([compiler, "-march=native", "-c", "-o", str(Path(tmp) / "p.o"),
                              str(src)], min(build.VERSION_TIMEOUT_S,
                                             build.compiler_timeout()))
        except (OSError, subprocess.SubprocessError, CompileError):
            return False
    return out.returncode == 0


def kernel_isa(compiler: str) -> str:
    """The instruction-set choice (module notes); ``ConfigError`` for an unknown
    ``$NLPPLAN_KERNEL_ISA``."""
    env = os.environ.get("NLPPLAN_KERNEL_ISA", "").strip()
    if env:
        if env not in ISAS:
            raise ConfigError(f"NLPPLAN_KERNEL_ISA must be one of {ISAS}, got {env!r}")
        return env
    return "native" if _accepts_native(compiler) else "portable"


@functools.lru_cache(maxsize=1)
def _kernel_source_hash() -> str:
    """Hash of the kernel generator's modules (with ``build.source_hash``, the graphs')."""
    h = hashlib.sha256()
    for name in ("emit.py", "source.py", "library.py"):
        h.update((Path(__file__).parent / name).read_bytes())
    return h.hexdigest()[:16]


def point_shape(shape: ProblemShape) -> ProblemShape:
    """``shape`` with one point and no interest clearance: what the point kernels depend on
    (every point count shares them; the clearance is per waypoint, in the frame of
    ``kernels.problem``)."""
    import dataclasses

    return dataclasses.replace(shape, n_points=1, interest_margin=0.0)


class KernelLibrary:
    """The compiled kernels of a shape (``source`` module notes for the drivers), called
    with numpy arrays (C-contiguous float64; pointers taken once by the caller)."""

    def __init__(self, shape: ProblemShape, compiler: str, isa: str | None = None):
        check_supported(shape)
        self.shape = point_shape(shape)
        self.isa = isa or kernel_isa(compiler)
        flags = list(BASE_FLAGS) + list(ISA_FLAGS[self.isa]) + [f"-DNLPK_W={LANES}"]
        key = "\n".join([self.shape.key(), build.source_hash(), _kernel_source_hash(),
                         _cpu_identity() if self.isa == "native" else "portable"])
        self.record = build.build_c_library(
            "point_kernels", lambda: kernel_source(self.shape).code, key, compiler, flags,
            describe={"shape": repr(self.shape), "isa": self.isa})
        self._lib = ctypes.CDLL(str(self.record.path))
        for name, args in SIGNATURES.items():
            fn = getattr(self._lib, name)
            fn.argtypes, fn.restype = args, _INT
            setattr(self, name[len("nlpk_"):], fn)

    @property
    def compile_time_s(self) -> float:
        return self.record.generate_s + self.record.compile_s


def pointer(a: np.ndarray) -> int:
    """Address of a C-contiguous float64 array (kept alive by the caller)."""
    if a.dtype != np.float64 or not a.flags.c_contiguous:
        raise ValueError("kernel arrays must be C-contiguous float64")
    return a.ctypes.data
