"""The pose coupling of the marginal criterion with its dense products in numpy (BLAS).

``model.marginal`` builds ``V = tr(S^-1 G)`` and its adjoint gradient as CasADi graphs:
the per-point blocks (SX, mapped over the points) and the dense products over the 3N
columns, ``M = Bt Wt^T``, ``G = Wt diag(rho) Wt^T`` and ``[P; Q] Bt`` (6F x 3N inner
dimensions), which run in CasADi's naive ``mtimes`` loop, in the virtual machine and in
generated C alike. Here the per-point blocks stay the same mapped SX Functions (compiled or
not: the caller passes them) and the coupling is a ``casadi.Callback`` that does the
products and the 6F x 6F solve in numpy:

- ``value_callback``: ``V = f(Bt, Wt, Cp, rho3, rotation_sigma, position_sigma)``.
- ``adjoint_callback``: ``(V, Abar, Abar_trace, Rbar, Qd) = f(Bt, Wt, Cp, rho3, Ainv,
  rotation_sigma, position_sigma)``, the bars of ``model.marginal.point_adjoint_function``
  for every point, the inputs of ``point_bars_adjoint_function``: with ``P = S^-1``,
  ``Q = P G P``, ``PB = P Bt``, ``QB = Q Bt``, ``Rbar_i = 2 (rho_i PB_i A_i^-1 + QB_i)
  A_i^-1`` (6F x 3N), ``Abar_i = -A_i^-1 Bt_i^T (2 rho_i PB_i A_i^-1 + QB_i) A_i^-1``
  symmetrized (6 x N, SYM3), ``Abar_trace = Abar - rho A^-2`` (the whole weighted trace's)
  and ``Qd`` the diagonal 6x6 blocks of ``Q`` side by side. The per-point 3x3 products run
  here batched, not in the per-point SX (a third of its instructions).
- ``traces_callback``: ``quad = f(Bt, Wt, Cp, rotation_sigma, position_sigma)``, the
  per-point ``tr(W_i S^-1 W_i^T)`` (1 x N) of ``model.marginal.marginal_traces``.

The callbacks carry no derivatives: the gradient of ``V`` is the adjoint identity of
``model.marginal.coupling_gradient_function`` (``gradient_expressions`` chains the second
map over the points), and the problem's Hessian of ``V`` differences that gradient. Same
formulas and masks as ``model.marginal`` (one formula, one place: the blocks, the prior and
the triu layout come from there); the results agree to rounding (the 6F x 6F solve is LU
here, QR there).
"""

from __future__ import annotations

import ctypes
import functools

import casadi as ca
import numpy as np

from nlpplan.model import marginal as mg
from nlpplan.model.information import matrix_from_sym3, sym3_from_matrix

POSE_DOF = mg.POSE_DOF


def _schur(Bt, Wt, Cp, rs, ps, F):
    """``S = blockdiag_j(prior + Cp_j) - Bt Wt^T`` (6F x 6F, numpy, symmetrized)."""
    M = Bt @ Wt.T
    S = -0.5 * (M + M.T)
    prior = np.array([rs**-2] * 3 + [ps**-2] * 3)
    for j in range(F):
        k = slice(POSE_DOF * j, POSE_DOF * (j + 1))
        S[k, k] += mg.sym_from_triu(Cp[:, j], POSE_DOF) + np.diag(prior)
    return S


def _inverse(S):
    """``S^-1``, symmetrized (S is the Schur complement of a positive definite matrix)."""
    P = np.linalg.solve(S, np.eye(S.shape[0]))
    return 0.5 * (P + P.T)


@functools.lru_cache(maxsize=1)
def _thread_setter():
    """OpenBLAS's ``openblas_set_num_threads_local`` of the library numpy loaded (None if
    numpy's BLAS is not OpenBLAS). The coupling's products are small (6F x 3N by 3N x 6F):
    one thread runs them at BLAS speed, while OpenBLAS's threads spin against other work on
    a loaded machine (benchmarks/pose_aware.md: 100-200x slower there)."""
    try:
        with open("/proc/self/maps") as maps:
            paths = sorted({line.split()[-1] for line in maps
                            if "openblas" in line.lower() and "/" in line})
        for path in paths:
            lib = ctypes.CDLL(path)
            if hasattr(lib, "openblas_set_num_threads_local"):
                fn = lib.openblas_set_num_threads_local
                fn.restype, fn.argtypes = ctypes.c_int, [ctypes.c_int]
                return fn
    except OSError:
        pass
    return None


def _view(buf, rows: int, cols: int):
    """A dense CasADi buffer (column-major) as a rows x cols numpy view (None: zeros)."""
    if buf is None:
        return np.zeros((rows, cols))
    return np.frombuffer(buf, dtype=float).reshape(cols, rows).T


def _write(buf, rows: int, cols: int, value) -> None:
    """Write ``value`` into an output buffer (None: the output is not needed)."""
    if buf is not None:
        np.frombuffer(buf, dtype=float).reshape(cols, rows).T[...] = value


class _Coupling(ca.Callback):
    """A numpy function of the dense blocks as a CasADi Function (``kind``: ``value``,
    ``adjoint`` or ``traces``, see the module notes) for N points and F poses; evaluated on
    CasADi's buffers (no copies), an output only when asked for."""

    def __init__(self, kind: str, n_points: int, n_future: int):
        ca.Callback.__init__(self)
        self.kind, self.N, self.F = kind, int(n_points), int(n_future)
        n, N3 = POSE_DOF * self.F, 3 * self.N
        ins = [(n, N3), (n, N3), (21, self.F)] + ([(1, N3)] if kind != "traces" else [])
        self._in = ins + ([(6, self.N)] if kind == "adjoint" else []) + [(1, 1), (1, 1)]
        self._out = {"value": [(1, 1)],
                     "adjoint": [(1, 1), (6, self.N), (6, self.N), (n, N3), (POSE_DOF, n)],
                     "traces": [(1, self.N)]}[kind]
        self.construct(f"marginal_coupling_{kind}_blas", {})

    def get_n_in(self):
        return len(self._in)

    def get_n_out(self):
        return len(self._out)

    def get_sparsity_in(self, i):
        return ca.Sparsity.dense(*self._in[i])

    def get_sparsity_out(self, i):
        return ca.Sparsity.dense(*self._out[i])

    def has_eval_buffer(self):
        return True

    def eval_buffer(self, arg, res):
        setter = _thread_setter()
        previous = setter(1) if setter is not None else None
        try:
            values = self._evaluate([_view(b, *s) for b, s in zip(arg, self._in, strict=True)],
                                    [r is not None for r in res])
        finally:
            if previous is not None:
                setter(previous)
        for buf, shape, value in zip(res, self._out, values, strict=True):
            _write(buf, *shape, value)
        return 0

    def _evaluate(self, a, wanted):
        """The outputs (None where not ``wanted``) of the inputs ``a`` (numpy)."""
        Bt, Wt, Cp = a[0], a[1], a[2]
        rs, ps = float(a[-2][0, 0]), float(a[-1][0, 0])
        P = _inverse(_schur(Bt, Wt, Cp, rs, ps, self.F))
        if self.kind == "traces":
            quad = np.sum(Wt * (P @ Wt), axis=0)  # 3N
            return [quad.reshape(self.N, 3).sum(axis=1).reshape(1, self.N)]
        G = (Wt * a[3]) @ Wt.T  # Wt diag(rho3) Wt^T
        G = 0.5 * (G + G.T)
        V = float(np.sum(P * G))
        if self.kind == "value":
            return [V]
        Q = P @ G @ P
        Qd = np.hstack([Q[POSE_DOF * j:POSE_DOF * (j + 1), POSE_DOF * j:POSE_DOF * (j + 1)]
                        for j in range(self.F)])
        if not any(wanted[1:4]):
            return [V, None, None, None, Qd]
        return [V, *self._bars(Bt, P, Q, a[3][0, ::3], a[4], wanted), Qd]

    def _bars(self, Bt, P, Q, rho, ainv6, wanted):
        """``Abar``, ``Abar_trace`` (6 x N, SYM3) and ``Rbar`` (6F x 3N): module notes."""
        N, n = self.N, POSE_DOF * self.F
        Ainv = matrix_from_sym3(ainv6.T)  # N x 3 x 3

        def per_point(M):  # n x 3N -> N x n x 3
            return M.reshape(n, N, 3).transpose(1, 0, 2)

        PQB = np.vstack([P, Q]) @ Bt
        PBA, QB = per_point(PQB[:n]) @ Ainv, per_point(PQB[n:])
        Wbar = 2 * rho[:, None, None] * PBA + QB  # dV/dWt_i
        Rbar = ((Wbar + QB) @ Ainv).transpose(1, 0, 2).reshape(n, 3 * N)
        Abar = -Ainv @ (per_point(Bt).transpose(0, 2, 1) @ Wbar) @ Ainv
        Abar = 0.5 * (Abar + Abar.transpose(0, 2, 1))
        Abar_t = Abar - rho[:, None, None] * (Ainv @ Ainv) if wanted[2] else None
        return (sym3_from_matrix(Abar).T if wanted[1] else None,
                sym3_from_matrix(Abar_t).T if wanted[2] else None, Rbar)


@functools.lru_cache(maxsize=64)
def _callback(kind: str, n_points: int, n_future: int) -> _Coupling:
    # cached: a Callback must outlive every Function that calls it
    return _Coupling(kind, n_points, n_future)


def value_callback(n_points: int, n_future: int) -> ca.Function:
    """``V = f(Bt, Wt, Cp, rho3, rotation_sigma, position_sigma)`` (module notes)."""
    return _callback("value", n_points, n_future)


def adjoint_callback(n_points: int, n_future: int) -> ca.Function:
    """``(V, Abar, Abar_trace, Rbar, Qd) = f(Bt, Wt, Cp, rho3, Ainv, rotation_sigma,
    position_sigma)`` (module notes)."""
    return _callback("adjoint", n_points, n_future)


def traces_callback(n_points: int, n_future: int) -> ca.Function:
    """``quad = f(Bt, Wt, Cp, rotation_sigma, position_sigma)`` (1 x N)."""
    return _callback("traces", n_points, n_future)


@functools.lru_cache(maxsize=32)
def blocks_map(intr, n_points: int, n_future: int, visibility: str = "soft",
               inset: float = 0.0, parallelization: str = "serial", rig: tuple = (),
               learned: bool = False) -> ca.Function:
    """``model.marginal.point_blocks_function`` mapped over ``n_points`` (``Cp`` summed),
    as ``model.marginal`` maps it; its name names the visibility (one library holds both)."""
    fn = mg.point_blocks_function(intr, n_future, visibility, inset, rig, learned)
    return fn.map(f"marginal_blocks_{visibility}", parallelization, int(n_points),
                  [2, 3, 4, 5] + ([8, 9] if learned else []), [3])


@functools.lru_cache(maxsize=32)
def adjoint_map(intr, n_points: int, n_future: int, inset: float = 0.0,
                parallelization: str = "serial", rig: tuple = (),
                learned: bool = False) -> ca.Function:
    """``model.marginal.point_bars_adjoint_function`` (soft visibility) mapped over
    ``n_points``, the gradients summed (the value's and the whole trace's: by its bars)."""
    fn = mg.point_bars_adjoint_function(intr, n_future, "soft", inset, rig, learned)
    return fn.map("marginal_bars_adjoint", parallelization, int(n_points),
                  [1, 2, 3, 4, 8] + ([10, 11] if learned else []), [0])


def value_expressions(blocks: ca.Function, syms, n_points: int, n_future: int):
    """``(V, t)`` (MX) of the symbols of ``model.marginal.coupling_function`` (``X, L0,
    Pf, Rf, sigma, sharpness, rotation_sigma, position_sigma, rho`` and the learned
    model's three) with the mapped ``blocks`` (``blocks_map`` or its compiled twin)."""
    X, L0, Pf, Rf, sigma, sharp, rs, ps, rho = syms[:9]
    mask = ca.if_else(rho > 0, 1, 0)  # exact zeros for the points of weight 0
    t, Bt, Wt, Cp, _ = blocks(X, L0, Pf, Rf, sigma, sharp, mask, *syms[9:])
    V = value_callback(n_points, n_future)(Bt, Wt, Cp, mg.triple_weights(rho, n_points),
                                           rs, ps)
    return V, t


def gradient_expressions(blocks: ca.Function, adjoint: ca.Function, syms, n_points: int,
                         n_future: int, with_trace: bool = False):
    """``(value, dz)`` (MX) as ``model.marginal.coupling_gradient_function``: ``V`` (with
    ``with_trace`` the whole weighted trace; ``adjoint`` the mapped
    ``point_bars_adjoint_function``, ``adjoint_map`` or its compiled twin) and its exact
    gradient in ``z = [vec(Pf); vec(Rf)]`` (12F)."""
    X, L0, Pf, Rf, sigma, sharp, rs, ps, rho = syms[:9]
    detect = syms[9:]
    mask = ca.if_else(rho > 0, 1, 0)
    t, Bt, Wt, Cp, Ainv6 = blocks(X, L0, Pf, Rf, sigma, sharp, mask, *detect)
    V, Abar, Abar_t, Rbar, Qd = adjoint_callback(n_points, n_future)(
        Bt, Wt, Cp, mg.triple_weights(rho, n_points), Ainv6, rs, ps)
    dz = adjoint(X, Pf, Rf, sigma, sharp, mask, Abar_t if with_trace else Abar, Rbar, Qd,
                 *detect)
    return (V + ca.sum2(rho * t) if with_trace else V), dz


def hard_traces_expressions(blocks_hard: ca.Function, syms, active, n_points: int,
                            n_future: int):
    """Per-point marginal traces ``tr(Sigma_i)`` (1 x N, MX) with the hard-visibility
    mapped blocks ``blocks_hard``; ``active`` (1 x N) the points of the estimate."""
    X, L0, Pf, Rf, sigma, _, rs, ps, _ = syms[:9]
    t, Bt, Wt, Cp, _ = blocks_hard(X, L0, Pf, Rf, sigma, 0, ca.if_else(active, 1, 0),
                                   *syms[9:])
    return t + traces_callback(n_points, n_future)(Bt, Wt, Cp, rs, ps)
