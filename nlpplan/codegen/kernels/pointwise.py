"""Any per-point SX Function evaluated over a runtime number of points in compiled SIMD C
(the lane bodies of ``emit``): the projection and the view information of the session
map's adjustment, which CasADi's virtual machine evaluated point by point.

``PointwiseKernel(f, lane, compiler)``: the inputs of ``f`` listed in ``lane`` differ per
point, the others are shared. A call takes the per-point inputs as (N, n_i) arrays and the
shared ones as values, and returns every output as an (N, n_j) array (column-major entries
of each output, as ``f.nnz_out``). The library is keyed by its C text (the compile cache of
``codegen.build``), so it compiles once per Function (per camera model).
"""

from __future__ import annotations

import ctypes
import functools
import hashlib

import casadi as ca
import numpy as np

from nlpplan.codegen import build
from nlpplan.codegen.kernels.emit import Port, lane_body
from nlpplan.codegen.kernels.library import BASE_FLAGS, ISA_FLAGS, LANES, kernel_isa
from nlpplan.codegen.kernels.source import PRELUDE


def _source(f: ca.Function, lane: tuple[int, ...]) -> tuple[str, int, int, list, list]:
    """C text of ``nlpk_map`` and the row counts of the lane block, shared vector, outputs."""
    ins, rows, shared = [], 0, 0
    for i in range(f.n_in()):
        if i in lane:
            ins.append(Port("A", rows))
            rows += f.nnz_in(i)
        else:
            ins.append(Port("S", shared))
            shared += f.nnz_in(i)
    outs, orows = [], 0
    for j in range(f.n_out()):
        outs.append(Port("O", orows))
        orows += f.sparsity_out(j).numel()
    body = lane_body(f, "body_map", ins, outs, ["A", "O"])
    code = PRELUDE + body.code + f"""
int nlpk_map(int n, const double* in, const double* S, double* out)
{{
    double A[{max(rows, 1)} * NLPK_W], O[{orows} * NLPK_W];
    for (int base = 0; base < n; base += NLPK_W) {{
        for (int l = 0; l < NLPK_W; ++l) {{
            const int i = base + l < n ? base + l : n - 1;
            for (int k = 0; k < {rows}; ++k) A[k * NLPK_W + l] = in[(long){rows} * i + k];
        }}
        body_map(A, O, S);
        for (int l = 0; l < NLPK_W && base + l < n; ++l)
            for (int k = 0; k < {orows}; ++k)
                out[(long){orows} * (base + l) + k] = O[k * NLPK_W + l];
    }}
    return 0;
}}
"""
    sizes = [f.sparsity_out(j).numel() for j in range(f.n_out())]
    return code, rows, shared, sizes, [f.nnz_in(i) for i in range(f.n_in())]


class PointwiseKernel:
    """``f`` over N points, compiled (module notes).

    Parameters
    ----------
    f : SX Function of one point.
    lane : indices of the inputs that differ per point.
    compiler : path of the C compiler.
    """

    def __init__(self, f: ca.Function, lane, compiler: str):
        self.lane = tuple(int(i) for i in lane)
        code, self.rows, self.n_shared, self.sizes, self.n_in = _source(f, self.lane)
        self.isa = kernel_isa(compiler)
        flags = list(BASE_FLAGS) + list(ISA_FLAGS[self.isa]) + [f"-DNLPK_W={LANES}"]
        from nlpplan.codegen.kernels.library import _cpu_identity

        key = hashlib.sha256(code.encode()).hexdigest() + (
            _cpu_identity() if self.isa == "native" else "portable")
        self.record = build.build_c_library(f"pointwise_{f.name()}", lambda: code, key,
                                            compiler, flags, describe={"function": f.name()})
        fn = ctypes.CDLL(str(self.record.path)).nlpk_map
        fn.argtypes = [ctypes.c_int, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p]
        fn.restype = ctypes.c_int
        self._fn = fn
        ends = np.cumsum(self.sizes)
        self._columns = [slice(int(e - k), int(e)) for e, k in zip(ends, self.sizes,
                                                                   strict=True)]

    def __call__(self, *args) -> list[np.ndarray]:
        """Outputs (N, n_j) of the inputs in ``f``'s order: per-point ones (N, n_i)."""
        n = None
        lane, shared = [], []
        for i, a in enumerate(args):
            a = np.asarray(a, dtype=float)
            if i in self.lane:
                a = a.reshape(-1, self.n_in[i])
                n = a.shape[0]
                lane.append(a)
            else:
                shared.append(a.reshape(-1, order="F"))
        A = np.ascontiguousarray(np.hstack(lane)) if len(lane) > 1 else \
            np.ascontiguousarray(lane[0])
        S = np.ascontiguousarray(np.concatenate(shared)) if shared else np.zeros(1)
        out = np.empty((n, sum(self.sizes)))
        if n:
            self._fn(n, A.ctypes.data, S.ctypes.data, out.ctypes.data)
        return [out[:, c] for c in self._columns]


@functools.lru_cache(maxsize=16)
def projection_kernel(intr, compiler: str) -> PointwiseKernel:
    """``camera.projection_function(intr)`` over points: ``(uv, depth, J) = k(X, R, p)``
    with ``X`` (N, 3), ``J`` the column-major entries of ``d uv / d X`` (N, 6)."""
    from nlpplan.model.camera import projection_function

    return PointwiseKernel(projection_function(intr), (0,), compiler)


@functools.lru_cache(maxsize=16)
def information_kernel(intr, compiler: str) -> PointwiseKernel:
    """``information.view_information_function(intr, "all")`` over points:
    ``L6 = k(X, R, p, sigma, sharpness)`` (N, 6)."""
    from nlpplan.model.information import view_information_function

    return PointwiseKernel(view_information_function(intr, "all"), (0,), compiler)
