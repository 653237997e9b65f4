"""The planner (``planner.Planner``): prepare -> solve -> refine -> guard, with typed
nested ``PlannerOptions`` and one report (``report.PlanReport``)."""

from nlpplan.model.constraints import HARD_TOL
from nlpplan.planner.guard import Reference
from nlpplan.planner.options import (
    BOUND_KINDS,
    POSE_MODES,
    CostOptions,
    ObstacleOptions,
    OrientationOptions,
    PlannerOptions,
    PoseOptions,
    VisibilityOptions,
)
from nlpplan.planner.planner import PlanCallbacks, Planner
from nlpplan.planner.prepare import MarginalPlanningData, PlanningData, prior_uncertainty
from nlpplan.planner.refine import CONTINUATION_FACTOR, CONTINUATION_STAGES
from nlpplan.planner.report import PlanReport, hard_violations, plan_report, turn_angles

__all__ = ["BOUND_KINDS", "CONTINUATION_FACTOR", "CONTINUATION_STAGES", "HARD_TOL",
           "POSE_MODES", "CostOptions", "MarginalPlanningData", "ObstacleOptions",
           "OrientationOptions", "PlanCallbacks", "PlanReport", "Planner", "PlannerOptions",
           "PlanningData", "PoseOptions", "Reference", "VisibilityOptions", "hard_violations",
           "plan_report", "prior_uncertainty", "turn_angles"]
