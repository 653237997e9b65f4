"""Prepare: what a solve sees of the caller's ``ProblemData``.

Criteria (``cost.criterion``, ``model.criteria``): the problem minimizes
``U = (1/n_eff) sum_i rho_i c_i``; ``criterion_data`` sets the weights of the criterion
from the prior of each solve (``relative-a``: ``rho_i = 1 / trace(L0_i^-1)`` times any
``point_weights`` of the data).

Feature subsets (``cost.subset: K``, the paper's section 6.1 suggestion for real time):
every solve plans on the K points whose prior is the most uncertain (largest
``trace(L0_i^-1)``), chosen afresh from the prior of that solve, so the problem is built for
K points whatever N is; the reports still cover all N points. The subset's traces keep
their weight 1/N in the cost (the problem's U averages over its K points, so alpha and beta
are scaled by N/K instead): the subset problem approximates the full cost, whose variable
part the most uncertain points dominate, and alpha keeps its meaning. In the problem's
terms the subset keeps its points' weights ``rho_i`` and takes the normalizer
``n_eff K / N`` (K by default).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from nlpplan.model import criteria
from nlpplan.model.information import trace_inv_sym3_array
from nlpplan.problem import ProblemData
from nlpplan.problem.marginal import MarginalProblemData


@dataclass
class PlanningData(ProblemData):
    """``ProblemData`` as a solve sees it (``planning_data``): the criterion's weights set,
    the subset chosen. A marker, so that preparing it again changes nothing."""


@dataclasses.dataclass
class MarginalPlanningData(MarginalProblemData, PlanningData):
    """``MarginalProblemData`` as a solve sees it (the marker of ``PlanningData``)."""


def prepared(data: ProblemData, **changes) -> ProblemData:
    """``data`` with ``changes``, marked prepared; keeps the pose prior of a
    ``MarginalProblemData``."""
    cls = MarginalPlanningData if isinstance(data, MarginalProblemData) else PlanningData
    kw = {f.name: getattr(data, f.name) for f in dataclasses.fields(cls) if f.init}
    kw["prior"] = data.prior6
    return cls(**{**kw, **changes})


def prior_uncertainty(prior6: np.ndarray) -> float:
    """``U_0 = (1/N) sum_i trace(L0_i^-1)``: the uncertainty with the prior alone."""
    return float(np.mean(trace_inv_sym3_array(prior6)))


def subset_indices(prior6: np.ndarray, n_planned: int) -> np.ndarray:
    """Indices (sorted) of the ``n_planned`` points with the largest prior uncertainty
    ``trace(L0_i^-1)`` (ties by index); all points when there are no more."""
    n = prior6.shape[0]
    if n_planned >= n:
        return np.arange(n)
    t = trace_inv_sym3_array(prior6)
    return np.sort(np.argsort(-t, kind="stable")[:n_planned])


def criterion_data(criterion: str, data: ProblemData) -> ProblemData:
    """``data`` with the criterion's weights (``criteria.criterion_weights`` of its prior
    times its ``point_weights``); ``data`` itself for the criteria without own weights."""
    if criterion != "relative-a" or isinstance(data, PlanningData):
        return data
    rho = criteria.criterion_weights("relative-a", data.prior6, data.point_weights)
    return prepared(data, point_weights=rho)


def planning_data(criterion: str, n_planned: int, data: ProblemData) -> ProblemData:
    """What a solve sees: ``data`` with the criterion's weights, or its ``n_planned`` most
    uncertain points with alpha and beta scaled by N/K and the normalizer by K/N (see the
    module notes). Preparing it twice changes nothing."""
    if isinstance(data, PlanningData):
        return data
    data = criterion_data(criterion, data)
    n = data.points.shape[0]
    if n_planned >= n:
        return data
    idx = subset_indices(data.prior6, n_planned)
    scale = n / n_planned
    rho = None if data.point_weights is None else data.point_weights[idx]
    n_eff = None if data.n_effective is None else data.n_effective * n_planned / n
    vis = {} if data.visibility_params is None else {
        "visibility_params": data.visibility_params[idx]}  # the subset's own parameters
    return prepared(data, points=data.points[idx], prior=data.prior6[idx],
                    alpha=data.alpha * scale, beta=data.beta * scale, point_weights=rho,
                    n_effective=n_eff, **vis)


def criterion_prior(criterion: str, data: ProblemData) -> float:
    """``U_0``: the criterion with the prior alone, at ``data``'s weights (the criterion's
    included: 1 for ``relative-a``)."""
    if criterion == "a-opt" and data.point_weights is None and data.n_effective is None:
        return prior_uncertainty(data.prior6)  # the default, computed as it always was
    data = criterion_data(criterion, data)
    return criteria.criterion_value(criteria.measure_of(criterion), data.prior6,
                                    data.point_weights, data.n_effective)
