"""The pose-aware view-path NLP: ``ViewPathProblem`` with the estimated-pose uncertainty
term (``terms.estimated_poses``: the formulas, ``MarginalParamLayout`` with the pose prior
sigmas, ``MarginalProblemData``)."""

from __future__ import annotations

from nlpplan.problem.base import ProblemShape
from nlpplan.problem.terms.estimated_poses import (
    HESSIAN_STEP,
    POSE_SCALARS,
    MarginalParamLayout,
    MarginalProblemData,
)
from nlpplan.problem.viewpath import ViewPathProblem

__all__ = ["HESSIAN_STEP", "POSE_SCALARS", "MarginalParamLayout", "MarginalProblemData",
           "MarginalViewPathProblem"]


class MarginalViewPathProblem(ViewPathProblem):
    """``ViewPathProblem(shape, poses="estimated")``: U the marginal mean trace, the
    residual with ``N + 1`` uncertainty rows, ``p`` as ``MarginalParamLayout``;
    ``coupling``, ``leaves`` as ``ViewPathProblem``."""

    def __init__(self, shape: ProblemShape, coupling: str = "numpy",
                 leaves: dict | None = None):
        super().__init__(shape, poses="estimated", coupling=coupling, leaves=leaves)
