"""The visibility model: how much of a point's information a view delivers.

Per point and camera the model gives a smooth weight in [0, 1] for the optimizer (a
function of the projection, differentiable, with a sharpness [1/px] that the planner's
continuation raises) and a hard weight (0 or 1) for every reported number. The default is
``LogisticVisibility`` (``model.information.visibility_weight``: logistic edges at the
image border and in front of the camera). Another model (a learned one, say) implements
the same two methods and goes into ``ProblemShape.visibility``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

from nlpplan.model.camera import Intrinsics
from nlpplan.model.information import visibility_weight

# The one default of the logistic edges' inset [ramp widths] (``ProblemShape.edge_inset``,
# the planner's ``VisibilityOptions.inset``): half a ramp, so that the whole ramp lies where
# the hard test counts the point (``information.visibility_weight``).
VISIBILITY_INSET = 0.5


class VisibilityModel(Protocol):
    """Weights of the observation of a point at pixel ``uv`` [px], depth ``depth`` [scene
    units] along the optical axis and cosine ``cos`` of the ray to the axis (CasADi)."""

    def smooth(self, intr: Intrinsics, uv, depth, cos, sharpness):
        """Smooth weight in [0, 1] at sharpness ``sharpness`` [1/px] (a symbol)."""
        ...

    def hard(self, intr: Intrinsics, uv, depth, cos):
        """Hard weight, 0 or 1 (what the reports use)."""
        ...

    def weight(self, intr: Intrinsics, uv, depth, cos, sharpness):
        """``smooth`` at ``sharpness``, or ``hard`` when ``sharpness`` is None."""
        ...


@dataclass(frozen=True)
class LogisticVisibility:
    """Logistic edges (``information.visibility_weight``) centred ``inset`` ramp widths
    inside the border (>= 0); the hard test: in front and inside the image."""

    inset: float = VISIBILITY_INSET

    def smooth(self, intr: Intrinsics, uv, depth, cos, sharpness):
        return visibility_weight(intr, uv, depth, cos, sharpness, self.inset)

    def hard(self, intr: Intrinsics, uv, depth, cos):
        return visibility_weight(intr, uv, depth, cos, None, self.inset)

    def weight(self, intr: Intrinsics, uv, depth, cos, sharpness):
        if sharpness is None:
            return self.hard(intr, uv, depth, cos)
        return self.smooth(intr, uv, depth, cos, sharpness)
