"""Uncertainty criteria: what ``U`` measures of the point covariances (``cost.criterion``).

Every criterion is a weighted mean of one closed-form measure ``c_i`` of each point's 3x3
information ``L_i`` (the prior plus the future views):
``U = (1/n_eff) sum_i rho_i c_i`` with per-point weights ``rho_i >= 0`` and a normalizer
``n_eff > 0`` (the problem's parameters ``rho`` and ``n_eff``; all 1 and N by default).

- ``a-opt``: ``c_i = trace(L_i^-1)`` [unit^2], ``rho_i = 1`` (the mean trace; the paper's).
- ``relative-a``: the same ``c_i`` with ``rho_i = 1 / trace(L0_i^-1)``, so
  ``U = mean_i trace(Sigma_i) / trace(Sigma0_i)`` (1 with the prior alone): every point
  counts by its own relative improvement, not by its absolute size, so a few far,
  ill-conditioned points no longer decide the plan.
- ``d-opt``: ``c_i = log det(L_i^-1) = -log det L_i`` [log unit^6], ``rho_i = 1``.

Residual form (Gauss-Newton, LM, SQP, the C export): ``r_i = sqrt(rho_i c_i / n_eff)``
needs ``c_i >= 0``: true for the traces; ``log det Sigma_i`` has no lower bound (a camera
close to a point makes its information as large as you like), so no shift makes every
term nonnegative for all paths, and ``d-opt`` has no residual form (``RESIDUAL``).

Ellipsoid bound (Theorem 1): ``alpha D(P*) <= C(P0) - U(P*)`` bounds the path by
``C(P0) / alpha`` only when ``U >= 0``: true for the two trace criteria with
``rho >= 0``; ``d-opt`` has no lower bound, so it takes ``bound: none`` only
(``LOWER_BOUND``).
"""

from __future__ import annotations

import numpy as np

from nlpplan.errors import ConfigError
from nlpplan.model.information import logdet_sym3, trace_inv_sym3

CRITERIA = ("a-opt", "relative-a", "d-opt")
# The per-point measure of each criterion (part of the problem's shape: the graph differs).
MEASURE = {"a-opt": "trace", "relative-a": "trace", "d-opt": "logdet"}
MEASURES = ("trace", "logdet")
# Whether sqrt(rho_i c_i / n_eff) is a residual (c_i >= 0 for every path), by measure.
RESIDUAL = {"trace": True, "logdet": False}
# Whether U >= 0 for every path (Theorem 1's bound is valid), by criterion.
LOWER_BOUND = {"a-opt": True, "relative-a": True, "d-opt": False}


def check_criterion(criterion: str) -> str:
    """``criterion`` if it is one of ``CRITERIA``, else ``ConfigError`` naming the choices."""
    if criterion not in CRITERIA:
        raise ConfigError(f"cost.criterion must be one of {CRITERIA}, got {criterion!r}")
    return criterion


def point_measure(measure: str, l6):
    """``c_i`` of one point's total information ``l6`` (its six SYM3 entries: a CasADi
    6-vector, or 6 x N for N points, or a numpy array (..., 6), elementwise):
    ``trace(L^-1)`` [unit^2] or ``-log det L`` [log unit^6]."""
    entries = [l6[..., k] for k in range(6)] if isinstance(l6, np.ndarray) else \
        [l6[k, :] for k in range(6)]
    if measure == "trace":
        return trace_inv_sym3(*entries)
    if measure == "logdet":
        return -logdet_sym3(*entries)
    raise ConfigError(f"measure must be one of {MEASURES}, got {measure!r}")


def criterion_weights(criterion: str, prior6: np.ndarray, weights=None) -> np.ndarray:
    """Weights ``rho`` (N) of ``criterion`` for the prior ``prior6`` (N, 6), times the given
    per-point ``weights`` (N; None: all 1): the given ones for ``a-opt`` and ``d-opt``
    (an exact copy), divided by ``trace(L0_i^-1)`` for ``relative-a``."""
    check_criterion(criterion)
    prior6 = np.asarray(prior6, dtype=float).reshape(-1, 6)
    base = np.ones(prior6.shape[0]) if weights is None else np.asarray(weights, float)
    if criterion != "relative-a":
        return np.array(base, dtype=float)
    return base / point_measure("trace", prior6)


def criterion_value(measure: str, info6: np.ndarray, weights=None,
                    n_effective: float | None = None) -> float:
    """``U = (1/n_eff) sum_i rho_i c_i`` of the informations ``info6`` (N, 6) in numpy
    (``weights`` None: all 1; ``n_effective`` None: N). With the prior alone it is
    ``U_0`` under the same criterion."""
    c = point_measure(measure, np.asarray(info6, dtype=float).reshape(-1, 6))
    rho = np.ones_like(c) if weights is None else np.asarray(weights, float)
    if weights is None and n_effective is None:
        return float(np.mean(c))
    n = c.shape[0] if n_effective is None else float(n_effective)
    return float(np.sum(rho * c) / n)
