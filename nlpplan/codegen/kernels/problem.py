"""A view-path problem evaluated by the point kernels, with the point count ``N`` a runtime
value: one compiled shape serves every map size, a growing map never recompiles.

``PointKernels(shape, compiler)`` compiles, once per shape without its point count
(``library.point_shape``), the point kernels (``source``) and the *frame*: a CasADi Function
(compiled C from the cache of ``codegen.build``) of the variables and the few parameters
that are not per point, giving the future cameras' poses, the pose Jacobian and the path
terms. ``PointKernels.problem(n_points)`` is then a ``KernelProblem`` (no compilation, no
graph of N points), implementing the ``nlpplan.problem.Problem`` protocol:

- ``buffered(name)``: an evaluator with the interface of ``BufferedFunction`` (``w``,
  ``p``, ``out``, call): frame, kernel, and the few products with the path terms in
  numpy; the kernels read ``X``, ``L0``, ``rho`` (and, with the learned visibility
  model, the points' ``vis``) in place in ``p``. Besides the
  protocol's names, ``lm_normal``: LM's normal equations ``|r|^2, Jr^T r, Jr^T Jr`` in one
  pass.
- ``function(name)``: a CasADi Function of the same values (a ``Callback`` on raw buffers,
  no conversion), for solvers that call the problem's Functions on symbols (IPOPT's
  ``grad_f`` and ``hess_lag``, ``objective``). The constraints and their Hessian are small
  SX graphs in the virtual machine, differentiable (``e_expr``).

The formulas are those of ``viewpath.ViewPathProblem`` (its helpers build the frame and the
kernels' bodies); the values equal its compiled Functions to rounding (tests).
"""

from __future__ import annotations

import hashlib
from pathlib import Path

import casadi as ca
import numpy as np

from nlpplan.codegen import build
from nlpplan.codegen.kernels.library import KernelLibrary, point_shape
from nlpplan.errors import Terminated, defer_interrupt
from nlpplan.model.visibility_model import GLOBAL_PARAMS
from nlpplan.problem.base import SCALARS, BufferedFunction, ParamLayout, Problem, ProblemShape
from nlpplan.problem.poses import future_poses as _future_poses
from nlpplan.problem.poses import initial_function as _initial_function
from nlpplan.problem.terms.clearance import clearance_function, has_clearance
from nlpplan.problem.terms.path import _constraint_hessian
from nlpplan.problem.terms.path import path_terms as _path_terms

# Entries of the frame's small parameter vector, in order (slices of ``ParamLayout``).
SMALL = ("start", "goal", "interest", *SCALARS, "n_eff", "start_rotation", "goal_rotation")
FRAME_OUT = ("Pf", "Rf", "J", "D", "rD", "JD", "psi", "Jpsi", "e", "Je", "HD", "HPhi", "rB",
             "JB", "HB")


def _frame_function(shape: ProblemShape) -> ca.Function:
    """``frame(x, s)``: the outputs ``FRAME_OUT`` (dense) of the variables ``x`` and the
    small parameters ``s`` (``SMALL``)."""
    lay = ParamLayout(1).slices
    sizes = [lay[k].stop - lay[k].start for k in SMALL]
    x = ca.SX.sym("x", shape.n_variables)
    s = ca.SX.sym("s", sum(sizes))
    parts = dict(zip(SMALL, ca.vertsplit(s, list(np.cumsum([0] + sizes))), strict=True))
    Pf, Rf, J = _future_poses(shape)(x, parts["start"], parts["goal"], parts["interest"],
                                     parts["goal_rotation"])
    D, rD, JD, psi, Jpsi, e, Je, HD, HPhi = _path_terms(shape)(
        x, parts["start"], parts["goal"], parts["q"], parts["offset"])
    # the interest clearance (terms.clearance): per waypoint, not per point; exact zeros
    # (and unused) without it
    rB, JB, HB = clearance_function(shape)(x, parts["start"], parts["goal"], parts["interest"])
    outs = [Pf, Rf, J, D, rD, JD, psi, Jpsi, e, Je, HD, HPhi, rB, JB, HB]
    return ca.Function("kernel_frame", [x, s], [ca.densify(o) for o in outs], ["x", "s"],
                       list(FRAME_OUT))


class PointKernels:
    """The compiled kernels and frame of one shape (any point count).

    Parameters
    ----------
    shape : the problem's shape (its ``n_points`` is ignored); look-at cameras without the
        turning term (``source.check_supported``), with or without the interest clearance
        (in the frame: it is per waypoint), either visibility model.
    compiler : path of the C compiler (``build.find_compiler``).
    isa : ``"native"``, ``"portable"`` or None (``library.kernel_isa``).
    """

    def __init__(self, shape: ProblemShape, compiler: str, isa: str | None = None):
        import dataclasses

        # the library has no interest clearance (``point_shape``); the frame has it
        self.shape = dataclasses.replace(shape, n_points=1)
        self.library = KernelLibrary(point_shape(shape), compiler, isa)
        self.clearance = has_clearance(self.shape)
        # the frame's formulas are this module's (not among build.GRAPH_MODULES)
        own = hashlib.sha256(Path(__file__).read_bytes()).hexdigest()[:16]
        key = f"{self.shape.key()}-kernel-frame-{own}"
        (rec,) = build.build_libraries([("frame", ["kernel_frame"],
                                         lambda: [_frame_function(self.shape)])], key,
                                       compiler, describe={"shape": repr(self.shape)})
        self.frame = build.load(rec, "kernel_frame")
        self.records = [self.library.record, rec]
        self.path_terms = _path_terms(self.shape)
        self.future_poses = _future_poses(self.shape)
        self.initial_function = _initial_function(self.shape)
        self.constraint_hessian_sx = _constraint_hessian(self.shape)

    @property
    def compile_time_s(self) -> float:
        return sum(r.generate_s + r.compile_s for r in self.records)

    def problem(self, n_points: int) -> KernelProblem:
        """The problem of ``n_points`` points (nothing compiled)."""
        return KernelProblem(self, n_points)


class _Core:
    """The numeric evaluations at one parameter vector ``p`` (kept by reference: the
    kernels read its per-point parts in place)."""

    def __init__(self, kernels: PointKernels, layout: ParamLayout):
        self.k, self.lib, self.lay = kernels, kernels.library, layout.slices
        sh = kernels.shape
        self.n, self.F, self.nx = layout.n_points, sh.n_future, sh.n_variables
        self.frame = BufferedFunction(kernels.frame)
        self.learned = sh.learned
        # the learned model's globals after the interest point (``source`` module notes)
        self.S = np.zeros(12 * self.F + 5 + (len(GLOBAL_PARAMS) if self.learned else 0))
        self.acc = np.zeros(1 + 12 * self.F)
        self.normal_out = np.zeros(1 + self.nx + self.nx * self.nx)

    def bind(self, p: np.ndarray):
        """Read the small parameters of ``p`` (C-contiguous float64) and keep its address."""
        lay = self.lay
        self.p = p
        self.frame.p[:] = np.concatenate([p[lay[k]] for k in SMALL])
        self.sc = {k: float(p[lay[k].start]) for k in (*SCALARS, "n_eff")}
        per_point = ("X", "L0", "rho") + (("vis",) if self.learned else ())
        self.addr = {k: p.ctypes.data + 8 * lay[k].start for k in per_point}
        self.addr.setdefault("vis", None)  # NULL: the field-of-view kernels read none
        F = self.F
        self.S[12 * F] = self.sc["sigma"]
        self.S[12 * F + 1] = self.sc["sharpness"]
        self.S[12 * F + 2: 12 * F + 5] = p[lay["interest"]]
        if self.learned:
            self.S[12 * F + 5:] = [p[lay[g].start] for g in GLOBAL_PARAMS]

    def poses(self, x):
        out = self.frame(x)
        F = self.F
        self.S[: 3 * F] = out[0]
        self.S[3 * F: 12 * F] = out[1]
        return out

    def args(self):
        a = self.addr
        return self.n, a["X"], a["L0"], a["vis"], a["rho"], self.S.ctypes.data

    def path(self, fr):
        """``(alpha, beta, D, Phi)`` of the frame outputs."""
        psi = fr[6]
        return self.sc["alpha"], self.sc["beta"], float(fr[3][0]), float(psi @ psi)

    def barrier(self, fr) -> float:
        """``B``, the interest clearance's value (0 without it)."""
        return float(fr[12] @ fr[12]) if self.k.clearance else 0.0

    # ------------------------------------------------------------ evaluations
    def cost(self, x, outs):
        fr = self.poses(x)
        self.lib.cost(*self.args(), self.acc.ctypes.data)
        alpha, beta, D, Phi = self.path(fr)
        U = self.acc[0] / self.sc["n_eff"]
        C = U + alpha * D + beta * Phi + self.barrier(fr)
        outs[0][0], outs[1][0], outs[2][0], outs[3][0] = C, U, D, Phi

    def _path_jac(self, fr):
        nx = self.nx
        rD, psi = fr[4], fr[6]
        return rD, fr[5].reshape(nx, rD.size).T, psi, fr[7].reshape(nx, psi.size).T

    def gradient(self, x, outs):
        fr = self.poses(x)
        self.lib.grad(*self.args(), self.acc.ctypes.data)
        alpha, beta, _, Phi = self.path(fr)
        n_eff, nx = self.sc["n_eff"], self.nx
        J = fr[2].reshape(nx, 12 * self.F).T
        rD, JD, psi, Jpsi = self._path_jac(fr)
        outs[0][0] = self.acc[0] / n_eff + alpha * (rD @ rD) + beta * Phi + self.barrier(fr)
        outs[1][:] = (J.T @ self.acc[1:]) / n_eff + 2 * alpha * (JD.T @ rD) \
            + 2 * beta * (Jpsi.T @ psi)
        if self.k.clearance:
            outs[1][:] += 2 * (self._clearance_jac(fr).T @ fr[12])

    def _clearance_jac(self, fr):
        return fr[13].reshape(self.nx, fr[12].size).T

    def _path_rows(self, fr):
        """The residual rows after the points' and their Jacobian: path length, obstacles,
        the interest clearance (the terms' order, ``viewpath.default_terms``)."""
        rD, JD, psi, Jpsi = self._path_jac(fr)
        a, b = np.sqrt(self.sc["alpha"]), np.sqrt(self.sc["beta"])
        rows, jacs = [a * rD, b * psi], [a * JD, b * Jpsi]
        if self.k.clearance:
            rows.append(fr[12])
            jacs.append(self._clearance_jac(fr))
        return np.concatenate(rows), np.vstack(jacs)

    def residual(self, x, outs):
        fr = self.poses(x)
        r = outs[0]
        S = self.S.ctypes.data
        a = self.addr
        self.lib.trace(self.n, a["X"], a["L0"], a["vis"], S, r.ctypes.data)
        rho = self.p[self.lay["rho"]]
        r[: self.n] = np.sqrt(rho * r[: self.n] / self.sc["n_eff"])
        r[self.n:] = self._path_rows(fr)[0]

    def residual_jac(self, x, outs):
        fr = self.poses(x)
        r, Jr = outs
        n_res = r.size
        self.lib.jac(*self.args(), fr[2].ctypes.data, self.sc["n_eff"], r.ctypes.data,
                     Jr.ctypes.data, n_res)
        rp, Jp = self._path_rows(fr)
        r[self.n:] = rp
        Jr.reshape(self.nx, n_res)[:, self.n:] = Jp.T

    def gn_hessian(self, x, outs):
        fr = self.poses(x)
        H = outs[0]
        self.lib.gn(*self.args(), fr[2].ctypes.data, self.sc["n_eff"], H.ctypes.data)
        _, Jp = self._path_rows(fr)
        Hm = H.reshape(self.nx, self.nx)
        Hm += Jp.T @ Jp
        Hm *= 2.0

    def lm_normal(self, x, outs):
        """LM's normal equations at half scale: ``|r|^2, Jr^T r, Jr^T Jr``."""
        fr = self.poses(x)
        C, g, H = outs
        nx = self.nx
        tmp = self.normal_out
        self.lib.normal(*self.args(), fr[2].ctypes.data, self.sc["n_eff"], tmp.ctypes.data)
        rp, Jp = self._path_rows(fr)
        C[0] = tmp[0] + rp @ rp
        g[:] = tmp[1: 1 + nx] + Jp.T @ rp
        H[:] = (tmp[1 + nx:].reshape(nx, nx) + Jp.T @ Jp).ravel()

    def hessian(self, x, outs):
        fr = self.poses(x)
        H = outs[0]
        nx, K = self.nx, self.k.shape.n_free
        Ss = np.empty(9 * K)
        self.lib.hess(*self.args(), H.ctypes.data, Ss.ctypes.data)
        Hm = H.reshape(nx, nx)
        for j in range(K):
            Hm[3 * j: 3 * j + 3, 3 * j: 3 * j + 3] += Ss[9 * j: 9 * j + 9].reshape(3, 3).T
        Hm /= self.sc["n_eff"]
        Hm += self.sc["alpha"] * fr[10].reshape(nx, nx) + self.sc["beta"] * fr[11].reshape(nx,
                                                                                           nx)
        if self.k.clearance:
            Hm += fr[14].reshape(nx, nx)

    def evaluate_hard(self, x, outs):
        fr = self.poses(x)
        U, traces, D, Phi, crit, values = outs
        a = self.addr
        self.lib.hard(self.n, a["X"], a["L0"], a["vis"], self.S.ctypes.data,
                      values.ctypes.data, traces.ctypes.data)
        rho = self.p[self.lay["rho"]]
        active = rho > 0
        _, _, D[0], Phi[0] = self.path(fr)
        U[0] = np.sum(np.where(active, traces, 0.0)) / np.sum(active)
        crit[0] = np.sum(rho * values) / self.sc["n_eff"]

    def constraints(self, x, outs):
        fr = self.poses(x)
        outs[0][:] = fr[8]
        outs[1][:] = fr[9]


class KernelEvaluator:
    """One evaluation of a ``KernelProblem`` with ``BufferedFunction``'s interface: set
    ``p`` (in place, ``p[:] = ...``), call with ``x``; the outputs are overwritten by the
    next call."""

    def __init__(self, problem: KernelProblem, name: str):
        f = problem.signature(name)
        self.w = np.zeros(problem.n_variables)
        self.p = np.zeros(problem.layout.size)
        self.out = [np.zeros(f.nnz_out(i)) for i in range(f.n_out())]
        self._core = _Core(problem.kernels, problem.layout)
        self._eval = getattr(self._core, name)
        self._bound = None

    def __call__(self, x) -> list[np.ndarray]:
        self.w[:] = x
        if self._bound is None or not np.array_equal(self._bound, self.p):
            self._core.bind(self.p)
            self._bound = self.p.copy()
        self._eval(self.w, self.out)
        return self.out


class _KernelCallback(ca.Callback):
    """A CasADi Function of ``(w, p)`` evaluated by the kernels on the raw buffers."""

    def __init__(self, problem: KernelProblem, name: str):
        ca.Callback.__init__(self)
        self._sig = problem.signature(name)
        self._core = _Core(problem.kernels, problem.layout)
        self._eval = getattr(self._core, name)
        self._bound = None
        # outputs a caller does not ask for (nlpsol: the cost alone of ``cost``)
        self._scratch = [np.zeros(self._sig.nnz_out(i)) for i in range(self._sig.n_out())]
        self.construct(name, {})

    def get_n_in(self):
        return 2

    def get_n_out(self):
        return self._sig.n_out()

    def get_sparsity_in(self, i):
        return self._sig.sparsity_in(i)

    def get_sparsity_out(self, i):
        return self._sig.sparsity_out(i)

    def get_name_in(self, i):
        return self._sig.name_in(i)

    def get_name_out(self, i):
        return self._sig.name_out(i)

    def has_eval_buffer(self):
        return True

    def eval_buffer(self, arg, res):
        w = np.frombuffer(arg[0], dtype=np.float64)
        p = np.frombuffer(arg[1], dtype=np.float64)
        if self._bound is None or not np.array_equal(self._bound, p):
            self._bound = p.copy()
            self._core.bind(self._bound)
        outs = [s if r is None else np.frombuffer(r, dtype=np.float64)
                for r, s in zip(res, self._scratch, strict=True)]
        try:
            self._eval(w, outs)
        except (KeyboardInterrupt, Terminated) as exc:  # no traceback from CasADi
            defer_interrupt(exc)
            return 1
        return 0


class KernelProblem(Problem):
    """The view-path problem of ``n_points`` points on a shape's ``PointKernels`` (module
    notes). ``C_expr`` is the cost Function called on the symbols (no derivatives: solvers
    supply their own, as with ``CompiledProblem``)."""

    compiled = True
    EXTRA_FUNCTIONS = ("lm_normal",)  # LM's normal equations in one pass (``Problem``)

    def __init__(self, kernels: PointKernels, n_points: int):
        import dataclasses

        self.kernels = kernels
        self.shape = dataclasses.replace(kernels.shape, n_points=int(n_points))
        self.layout = ParamLayout(self.shape.n_points, self.shape.learned)
        self.path_terms = kernels.path_terms
        self.future_poses = kernels.future_poses
        self.initial_function = kernels.initial_function
        self.build_time_s = 0.0
        self._signatures = self._symbolic()
        self._callbacks: dict[str, ca.Function] = {}
        self._sized: dict[int, KernelProblem] = {}
        self._objective = self.function("cost")(self.w_sym, self.p_sym)[0]
        self.C_expr = self._objective

    def _symbolic(self) -> dict[str, ca.Function]:
        """Signature Functions (sizes and names of every evaluation) and the symbolic
        constraints and their Hessian (SX in the virtual machine)."""
        sh, lay = self.shape, self.layout.slices
        N, nx = sh.n_points, sh.n_variables
        w, p = ca.MX.sym("w", nx), ca.MX.sym("p", self.layout.size)
        start, goal = p[lay["start"]], p[lay["goal"]]
        _, rD, _, psi, _, e, Je, _, _ = self.path_terms(w, start, goal, p[lay["q"]],
                                                         p[lay["offset"]])
        lam = ca.MX.sym("lam_g", e.shape[0])
        self.w_sym, self.p_sym, self.e_expr = w, p, e
        self.n_constraints = int(e.shape[0])
        n_clear = self.shape.n_free if self.kernels.clearance else 0
        self.n_residuals = N + int(rD.shape[0]) + int(psi.shape[0]) + n_clear
        nr = self.n_residuals

        def sig(name, outs, names):
            dense = [ca.MX(ca.Sparsity.dense(*o), 0.0) for o in outs]
            return ca.Function(name, [w, p], dense, ["w", "p"], names)

        return {
            "cost": sig("cost", [(1, 1)] * 4, ["C", "U", "D", "Phi"]),
            "residual": sig("residual", [(nr, 1)], ["r"]),
            "residual_jac": sig("residual_jac", [(nr, 1), (nr, nx)], ["r", "Jr"]),
            "gradient": sig("gradient", [(1, 1), (nx, 1)], ["C", "g"]),
            "gn_hessian": sig("gn_hessian", [(nx, nx)], ["H"]),
            # LM's normal equations (its ``lm_normal``: |r|^2, Jr^T r, Jr^T Jr), one pass
            "lm_normal": sig("lm_normal", [(1, 1), (nx, 1), (nx, nx)], ["C", "g", "H"]),
            "hessian": sig("hessian", [(nx, nx)], ["H"]),
            "constraints": sig("constraints", [(e.shape[0], 1), Je.shape], ["e", "Je"]),
            "evaluate_hard": sig("evaluate_hard", [(1, 1), (1, N), (1, 1), (1, 1), (1, 1),
                                                   (1, N)],
                                 ["U", "traces", "D", "Phi", "criterion", "values"]),
            "constraint_hessian": ca.Function(
                "constraint_hessian", [w, p, lam],
                [self.kernels.constraint_hessian_sx(w, start, goal, lam)],
                ["w", "p", "lam_g"], ["H"]),
        }

    def signature(self, name: str) -> ca.Function:
        return self._signatures[name]

    def with_points(self, n_points: int) -> KernelProblem:
        """The problem of ``n_points`` points on the same kernels (kept: built once)."""
        n = int(n_points)
        if n == self.shape.n_points:
            return self
        if n not in self._sized:
            self._sized[n] = KernelProblem(self.kernels, n)
        return self._sized[n]

    def function(self, name: str) -> ca.Function:
        if name == "constraint_hessian":
            return self._signatures[name]
        if name not in self._callbacks:
            self._callbacks[name] = _KernelCallback(self, name)
        return self._callbacks[name]

    def buffered(self, name: str):
        """A ``KernelEvaluator`` of ``name`` (None for ``constraint_hessian``)."""
        return None if name == "constraint_hessian" else KernelEvaluator(self, name)

    @property
    def objective(self) -> ca.MX:
        return self._objective

    @property
    def nlpsol_options(self) -> dict:
        from nlpplan.codegen.compiled import NLPSOL_OPTIONS

        return dict(NLPSOL_OPTIONS)

    @property
    def compile_time_s(self) -> float:
        return self.kernels.compile_time_s
