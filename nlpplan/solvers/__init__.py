"""Solvers of the view-path NLP; all return ``SolveResult``.

``make_solver(name, problem, config)`` selects one by ``solver.name``:

- ``ipopt``: IPOPT (Gauss-Newton, exact or L-BFGS Hessian), warm starts with multipliers.
- ``lm``: Levenberg-Marquardt / Gauss-Newton on the residual form, exact CasADi Jacobians.
- ``sqp``: CasADi ``sqpmethod`` + ``qrqp`` with a Gauss-Newton Hessian (code-generatable).
- ``trust-region``: Newton's method with the exact Hessian in a trust region (the exact
  subproblem), which follows negative curvature; LM's bounds and stopping tests.
- ``paper-lm``: the paper's LM (section 6.1) in numpy, forward differences with the
  information bookkeeping of 4 evaluations per camera.

``SOLVER_NAMES`` and ``HESSIANS`` are the valid ``solver.name`` and ``solver.hessian``
values (each solver's own are its class's ``hessians``, default first).
"""

from __future__ import annotations

from nlpplan.errors import SolverError
from nlpplan.solvers.base import OwnedOptions, Solver, SolveResult, SolverOptions, SolveStatus
from nlpplan.solvers.ipopt import IpoptSolver
from nlpplan.solvers.iterations import IterationInfo
from nlpplan.solvers.lm import DampingOptions, LMOptions, LMSolver
from nlpplan.solvers.paper_lm import PaperLMOptions, PaperLMSolver
from nlpplan.solvers.sqp import SqpSolver
from nlpplan.solvers.trust_region import TrustRegionOptions, TrustRegionSolver

SOLVERS: dict[str, type[Solver]] = {
    "ipopt": IpoptSolver, "lm": LMSolver, "sqp": SqpSolver, "paper-lm": PaperLMSolver,
    "trust-region": TrustRegionSolver,
}
SOLVER_NAMES: tuple[str, ...] = tuple(SOLVERS)
# The union of the solvers' valid solver.hessian values: most widely offered first, ties in
# order of first appearance (("gauss-newton", "exact", "lbfgs")).
_OFFERED = [h for cls in SOLVERS.values() for h in cls.hessians]
HESSIANS: tuple[str, ...] = tuple(sorted(dict.fromkeys(_OFFERED), key=_OFFERED.count,
                                         reverse=True))


def make_solver(name: str, problem, config) -> Solver:
    """Solver ``name`` for ``problem`` with options ``config`` (a ``SolverConfig``)."""
    try:
        cls = SOLVERS[name]
    except KeyError:
        raise SolverError(f"SolverOptions.name must be one of {SOLVER_NAMES}, got {name!r}",
                          key="SolverOptions.name") from None
    return cls(problem, SolverOptions.of(config))


__all__ = ["HESSIANS", "SOLVERS", "SOLVER_NAMES", "DampingOptions", "IterationInfo", "LMOptions",
           "OwnedOptions", "PaperLMOptions", "SolveResult", "SolveStatus", "Solver",
           "SolverOptions", "TrustRegionOptions", "TrustRegionSolver", "make_solver"]
