"""The parametric view-path NLP, built once per shape: ``base`` (the data types and the
evaluation protocol), ``terms`` (one object per cost term), ``views`` (a waypoint's pose to
its cameras' information), ``poses`` (the cameras of the variables) and ``viewpath`` (the
problem assembled from the terms). Imports no solver."""

from nlpplan.problem.base import (
    SCALARS,
    SOLVER_SCALARS,
    BufferedFunction,
    ParamLayout,
    Problem,
    ProblemData,
    ProblemShape,
    SymbolicProblem,
    numeric_evaluator,
)
from nlpplan.problem.viewpath import HESSIAN_CHUNK, ViewPathProblem

__all__ = [
    "HESSIAN_CHUNK", "SCALARS", "SOLVER_SCALARS", "BufferedFunction",
    "ParamLayout", "Problem", "ProblemData", "ProblemShape", "SymbolicProblem",
    "ViewPathProblem",
    "numeric_evaluator",
]
