"""A ``ViewPathProblem`` whose Functions run as compiled C (``solver.compiled``).

``CompiledProblem`` has every attribute of the problem it wraps, with the Functions
``cost, residual, residual_jac, gradient, gn_hessian, constraints, evaluate_hard`` replaced
by their compiled versions (``casadi.external`` of a cached shared library, see ``build``),
so every solver works unchanged and runs compiled. Two additions:

- ``hessian(w, p) -> H``, the exact Hessian of ``C`` (``hessian: exact``), is compiled on
  first use, in its own library (1.7 s of gcc at N = 1000, K = 10).
- ``C_call``: the compiled cost called on the symbols ``w_sym, p_sym``, for an ``nlpsol``
  objective that evaluates compiled (``C_expr`` stays the symbolic cost, so solvers that
  differentiate it keep working, in the virtual machine). ``C_call`` carries no
  derivatives: a solver using it supplies its own (gradients, Jacobians and Hessians from
  the Functions above) and passes ``nlpsol_options`` (``no_nlp_grad``: CasADi otherwise
  differentiates the objective once more, for ``lam_p``). Measured at N = 1000, K = 10:
  SQP 0.23 s with ``C_expr``, 0.11 s with ``C_call``; LM 0.26 s and 0.14 s.

``compile_problem`` decides: compile when asked (``True``) or by default where a compiler
is found (``None``); without a compiler, or if it fails, it warns once and returns the
virtual-machine problem.
"""

from __future__ import annotations

import functools
import warnings

import casadi as ca

from nlpplan.codegen import build
from nlpplan.problem import ViewPathProblem

CORE_FUNCTIONS = ("cost", "residual", "residual_jac", "gradient", "gn_hessian", "constraints",
                  "evaluate_hard")
EXACT_FUNCTIONS = ("cost_hessian",)

_warned: set[str] = set()


def _warn_once(kind: str, message: str) -> None:
    if kind not in _warned:
        _warned.add(kind)
        warnings.warn(message, RuntimeWarning, stacklevel=3)


class CompiledProblem:
    """The problem ``base`` with its Functions compiled (see the module notes).

    Parameters
    ----------
    base : the symbolic problem.
    compiler : path of the C compiler.
    exact_hessian : compile the exact Hessian's library now, in parallel with the others
        (else on first use of ``hessian``).
    """

    compiled = True
    # For nlpsol on ``C_call`` (no derivatives): skip the Lagrangian gradient CasADi builds
    # for lam_p; the solvers here never use lam_p.
    nlpsol_options = {"no_nlp_grad": True, "calc_lam_p": False}

    def __init__(self, base: ViewPathProblem, compiler: str, exact_hessian: bool = False):
        self.base = base
        self.compiler = compiler
        self.records: list[build.BuildRecord] = []
        specs = [("core", CORE_FUNCTIONS,
                  lambda: [getattr(base, name) for name in CORE_FUNCTIONS])]
        if exact_hessian:
            specs.append(self._exact_spec())
        recs = self._libraries(specs)
        for name in CORE_FUNCTIONS:
            setattr(self, name, build.load(recs[0], name))
        if exact_hessian:  # what the cached property would compute
            self.__dict__["hessian"] = build.load(recs[1], "cost_hessian")
        self.C_call = self.cost(base.w_sym, base.p_sym)[0]

    def _exact_spec(self):
        return ("exact", EXACT_FUNCTIONS, lambda: [self.base.hessian])

    def _libraries(self, specs) -> list[build.BuildRecord]:
        shape = self.base.shape
        recs = build.build_libraries(specs, shape.key(), self.compiler,
                                     describe={"shape": repr(shape)})
        self.records.extend(recs)
        return recs

    @functools.cached_property
    def hessian(self) -> ca.Function:
        """Exact Hessian of ``C``, ``H = hessian(w, p)``, compiled on first use (the
        problem's own, in the virtual machine, if that compilation fails)."""
        try:
            (rec,) = self._libraries([self._exact_spec()])
        except build.CompileError as err:
            _warn_once("compile-failed", f"solver.compiled: compilation failed, running "
                       f"CasADi's virtual machine instead: {err}")
            return self.base.hessian
        return build.load(rec, "cost_hessian")

    @property
    def compile_time_s(self) -> float:
        """Seconds spent generating and compiling for this problem (0 when all cached)."""
        return sum(r.generate_s + r.compile_s for r in self.records)

    def __getattr__(self, name):
        # Everything not compiled (shape, layout, pack, w_sym, ...) is the base problem's.
        if name == "base":
            raise AttributeError(name)
        return getattr(self.base, name)


def compile_problem(problem: ViewPathProblem, compiled: bool | None = None,
                    exact_hessian: bool = False):
    """``problem`` compiled, or itself.

    Parameters
    ----------
    problem : the symbolic problem.
    compiled : ``solver.compiled``: False keeps the virtual machine; True or None (the
        default: wherever a C compiler is found) compile. Without a compiler, or when it
        fails, the virtual machine is kept with one warning per process.
    exact_hessian : the solver will use the exact Hessian: compile it now, in parallel
        (it is compiled on first use otherwise).

    Returns
    -------
    CompiledProblem or ``problem``.
    """
    if compiled is False:
        return problem
    compiler = build.find_compiler()
    if compiler is None:
        _warn_once("no-compiler", "solver.compiled: no C compiler found (cc, gcc, clang or $CC); "
                   "running CasADi's virtual machine, 3-9x slower (install one, or set "
                   "solver.compiled: false to silence this)")
        return problem
    try:
        return CompiledProblem(problem, compiler, exact_hessian)
    except build.CompileError as err:
        _warn_once("compile-failed", f"solver.compiled: compilation failed, running CasADi's "
                   f"virtual machine instead: {err}")
        return problem
