"""A view-path problem whose Functions run as compiled C (``solver.compiled``).

``CompiledProblem`` implements the ``nlpplan.problem.Problem`` protocol of the problem it
is built from: the Functions ``cost, residual, residual_jac, gradient, gn_hessian,
constraints, evaluate_hard`` are compiled (``casadi.external`` of a cached shared library,
see ``build``), so every solver works unchanged and runs compiled; the shape, layout,
symbols and symbolic expressions are the base problem's (the same objects), and so is the
constraint Hessian (small, SX, kept in the virtual machine). Besides:

- ``hessian(w, p) -> H``, the exact Hessian of ``C`` (``hessian: exact``), is compiled on
  first use, in its own library (seconds of gcc at benchmark sizes).
- ``objective`` is the compiled cost called on the symbols ``w_sym, p_sym``, for an
  ``nlpsol`` that evaluates compiled (``C_expr`` stays the symbolic cost, so solvers that
  differentiate it keep working, in the virtual machine). It carries no derivatives: a
  solver using it supplies its own (gradients, Jacobians and Hessians from the Functions
  above) and passes ``nlpsol_options`` (``no_nlp_grad``: CasADi otherwise differentiates
  the objective once more, for ``lam_p``). Timings: benchmarks/README.md.

The estimated-pose problem with the numpy coupling (``model.marginal_blas``: its callbacks
do not code-generate) compiles its ``leaves`` instead, the mapped per-point SX Functions,
into one library, and is rebuilt on their compiled twins (``LeafCompiledProblem``): the
per-point work compiled, the dense products and the 6F x 6F solve in numpy, the rest of
each Function's graph (small) in the virtual machine.

``compile_problem`` decides: compile when asked (``True``) or by default where a compiler
is found (``None``); without a compiler, if it fails or times out, or if the compile cache
cannot be written, it warns once (per cause) and returns the virtual-machine problem.
"""

from __future__ import annotations

import warnings

import casadi as ca

from nlpplan.codegen import build
from nlpplan.errors import ConfigError
from nlpplan.problem import Problem, ViewPathProblem
from nlpplan.problem.marginal import MarginalViewPathProblem

CORE_FUNCTIONS = ("cost", "residual", "residual_jac", "gradient", "gn_hessian", "constraints",
                  "evaluate_hard")
EXACT_FUNCTIONS = ("cost_hessian",)
NLPSOL_OPTIONS = {"no_nlp_grad": True, "calc_lam_p": False}

_warned: set[str] = set()


def _warn_once(kind: str, message: str) -> None:
    if kind not in _warned:
        _warned.add(kind)
        warnings.warn(message, RuntimeWarning, stacklevel=3)


class CompiledProblem(Problem):
    """The problem ``base`` with its Functions compiled (see the module notes).

    Parameters
    ----------
    base : the symbolic problem.
    compiler : path of the C compiler.
    exact_hessian : compile the exact Hessian's library now, in parallel with the others
        (else on first use of ``hessian``).
    """

    compiled = True

    def __init__(self, base: Problem, compiler: str, exact_hessian: bool = False):
        if base.leaves:
            raise ConfigError("CompiledProblem: this problem calls numpy (the estimated-pose "
                              "term's numpy coupling), which does not code-generate; use "
                              "compile_problem (it compiles the problem's leaves) or the "
                              "coupling 'casadi'")
        self.base = base
        self.compiler = compiler
        self.records: list[build.BuildRecord] = []
        # The protocol's attributes are the base problem's, the same objects (what is not
        # compiled, and what the solvers switch on: e.g. ``pose_aware``).
        self._attributes = {name: getattr(base, name) for name in Problem.ATTRIBUTES}
        for name, value in self._attributes.items():
            if name != "cache_key":
                setattr(self, name, value)
        specs = [("core", CORE_FUNCTIONS,
                  lambda: [base.function(name) for name in CORE_FUNCTIONS])]
        if exact_hessian:
            specs.append(self._exact_spec())
        recs = self._libraries(specs)
        self._functions = {name: build.load(recs[0], name) for name in CORE_FUNCTIONS}
        self._functions["constraint_hessian"] = base.constraint_hessian
        self._exact = build.load(recs[1], "cost_hessian") if exact_hessian else None
        self._objective = self._functions["cost"](base.w_sym, base.p_sym)[0]

    def function(self, name: str) -> ca.Function:
        if name == "hessian":
            return self._exact_hessian()
        return self._functions[name]

    @property
    def objective(self) -> ca.MX:
        """The compiled cost called on ``w_sym, p_sym`` (no derivatives)."""
        return self._objective

    @property
    def nlpsol_options(self) -> dict:
        # For nlpsol on ``objective`` (no derivatives): skip the Lagrangian gradient CasADi
        # builds for lam_p; the solvers here never use lam_p.
        return dict(NLPSOL_OPTIONS)

    def _exact_spec(self):
        return ("exact", EXACT_FUNCTIONS, lambda: [self.base.hessian])

    def _libraries(self, specs) -> list[build.BuildRecord]:
        shape = self.base.shape
        # a pose-aware problem has the same shape and Function names: its own key
        key = self.base.cache_key
        recs = build.build_libraries(specs, key, self.compiler,
                                     describe={"shape": repr(shape),
                                               "problem": type(self.base).__name__})
        self.records.extend(recs)
        return recs

    def _exact_hessian(self) -> ca.Function:
        """Exact Hessian of ``C``, ``H = hessian(w, p)``, compiled on first use (the
        problem's own, in the virtual machine, if that compilation fails)."""
        if self._exact is None:
            try:
                (rec,) = self._libraries([self._exact_spec()])
            except build.CacheError as err:
                _warn_once("cache-unusable", f"solver.compiled: {err}; running CasADi's "
                           "virtual machine instead")
                self._exact = self.base.hessian
            except build.CompileError as err:
                _warn_once("compile-failed", f"solver.compiled: compilation failed, running "
                           f"CasADi's virtual machine instead: {err}")
                self._exact = self.base.hessian
            else:
                self._exact = build.load(rec, "cost_hessian")
        return self._exact

    @property
    def cache_key(self) -> str:
        """The base problem's (the libraries' key)."""
        return self._attributes["cache_key"]

    @property
    def compile_time_s(self) -> float:
        """Seconds spent generating and compiling for this problem (0 when all cached)."""
        return sum(r.generate_s + r.compile_s for r in self.records)


class LeafCompiledProblem(MarginalViewPathProblem):
    """The estimated-pose problem ``base`` (numpy coupling) rebuilt on its compiled leaves
    (module notes); the protocol's Functions are CasADi's virtual machine around them,
    ``nlpsol_options`` the base's (no derivatives of the objective)."""

    compiled = True

    def __init__(self, base: ViewPathProblem, compiler: str):
        names = tuple(sorted(base.leaves))
        self.records = build.build_libraries(
            [("leaves", names, lambda: [base.leaves[n] for n in names])], base.cache_key,
            compiler, describe={"shape": repr(base.shape), "problem": "leaves"})
        loaded = {name: build.load(self.records[0], name) for name in names}
        super().__init__(base.shape, leaves=loaded)

    @property
    def compile_time_s(self) -> float:
        """Seconds spent generating and compiling the leaves (0 when cached)."""
        return sum(r.generate_s + r.compile_s for r in self.records)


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
        if problem.leaves:  # the numpy coupling: its leaves compiled
            return LeafCompiledProblem(problem, compiler)
        return CompiledProblem(problem, compiler, exact_hessian)
    except build.CacheError as err:
        _warn_once("cache-unusable", f"solver.compiled: {err}; running CasADi's virtual "
                   "machine instead")
        return problem
    except build.CompileError as err:
        _warn_once("compile-failed", f"solver.compiled: compilation failed, running CasADi's "
                   f"virtual machine instead: {err}")
        return problem
