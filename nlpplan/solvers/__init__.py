"""Solvers of the view-path NLP; all return ``SolveResult``.

``make_solver(name, problem, config)`` selects one by ``solver.name``.
"""

from __future__ import annotations

from .base import Solver, SolveResult, SolveStatus
from .ipopt import IpoptSolver

SOLVERS: dict[str, type[Solver]] = {"ipopt": IpoptSolver}


def make_solver(name: str, problem, config) -> Solver:
    """Solver ``name`` for ``problem`` with options ``config`` (a ``SolverConfig``)."""
    try:
        cls = SOLVERS[name]
    except KeyError:
        raise ValueError(
            f"solver.name must be one of {tuple(SOLVERS)}, got {name!r}"
        ) from None
    return cls(problem, config)


__all__ = ["SOLVERS", "SolveResult", "SolveStatus", "Solver", "make_solver"]
