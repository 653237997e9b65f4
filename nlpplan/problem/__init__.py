"""The parametric view-path NLP, built once per shape (see ``base`` for the data types and
the evaluation protocol, ``viewpath`` for the known-pose problem). Imports no solver."""

from nlpplan.problem.base import (
    PRIOR_EIG_RTOL,
    SCALARS,
    SOLVER_SCALARS,
    BufferedFunction,
    ParamLayout,
    Problem,
    ProblemData,
    ProblemShape,
    SymbolicProblem,
    numeric_evaluator,
    sym3_prior_check,
)
from nlpplan.problem.viewpath import HESSIAN_CHUNK, ViewPathProblem

__all__ = [
    "HESSIAN_CHUNK", "PRIOR_EIG_RTOL", "SCALARS", "SOLVER_SCALARS", "BufferedFunction",
    "ParamLayout", "Problem", "ProblemData", "ProblemShape", "SymbolicProblem",
    "ViewPathProblem",
    "numeric_evaluator", "sym3_prior_check",
]
