"""Solvers of the view-path NLP; all return ``SolveResult``.

``make_solver(name, problem, config)`` selects one by ``solver.name``:

- ``ipopt``: IPOPT (Gauss-Newton, exact or L-BFGS Hessian), warm starts with multipliers.
- ``lm``: Levenberg-Marquardt / Gauss-Newton on the residual form, exact CasADi Jacobians.
- ``sqp``: CasADi ``sqpmethod`` + ``qrqp`` with a Gauss-Newton Hessian (code-generatable).
- ``paper-lm``: the paper's LM (section 6.1) in numpy, forward differences with the
  information bookkeeping of 4 evaluations per camera.
"""

from __future__ import annotations

from nlpplan.solvers.base import Solver, SolveResult, SolverOptions, SolveStatus
from nlpplan.solvers.ipopt import IpoptSolver
from nlpplan.solvers.lm import LMSolver
from nlpplan.solvers.paper_lm import PaperLMSolver
from nlpplan.solvers.sqp import SqpSolver

SOLVERS: dict[str, type[Solver]] = {
    "ipopt": IpoptSolver, "lm": LMSolver, "sqp": SqpSolver, "paper-lm": PaperLMSolver,
}


def make_solver(name: str, problem, config) -> Solver:
    """Solver ``name`` for ``problem`` with options ``config`` (a ``SolverConfig``)."""
    try:
        cls = SOLVERS[name]
    except KeyError:
        raise ValueError(
            f"solver.name must be one of {tuple(SOLVERS)}, got {name!r}"
        ) from None
    return cls(problem, SolverOptions.of(config))


__all__ = ["SOLVERS", "SolveResult", "SolveStatus", "Solver", "SolverOptions", "make_solver"]
