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
- ``phi-p`` (Kiefer's phi_p, integer ``p >= 1``, the criterion string ``phi-p:<p>``):
  ``c_i = (trace(Sigma_i^p) / 3)^(1/p)`` [unit^2], ``rho_i = 1``. ``p = 1`` is a third of the
  trace (a-opt's plans with alpha times 3); as ``p`` grows it tends to the largest
  eigenvalue of ``Sigma_i`` (E-optimality: each point's worst direction). Computed as
  ``s (trace(B^p) / 3)^(1/p)`` with ``s = trace(Sigma_i)`` and ``B = Sigma_i / s`` (the
  adjugate over its trace: entries within [-1, 1], so no power overflows), closed form,
  exact derivatives; a residual form (``c_i > 0``) and a lower bound (0).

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

CRITERIA = ("a-opt", "relative-a", "d-opt", "phi-p")
# The per-point measure of each criterion (part of the problem's shape: the graph differs).
MEASURE = {"a-opt": "trace", "relative-a": "trace", "d-opt": "logdet"}
MEASURES = ("trace", "logdet")
# Whether sqrt(rho_i c_i / n_eff) is a residual (c_i >= 0 for every path), by measure.
RESIDUAL = {"trace": True, "logdet": False}
# Whether U >= 0 for every path (Theorem 1's bound is valid), by criterion.
LOWER_BOUND = {"a-opt": True, "relative-a": True, "d-opt": False, "phi-p": True}
# Kiefer's phi_p: the largest p accepted (B^p's entries stay far from underflow).
PHI_P_MAX = 64


def check_criterion(criterion: str) -> str:
    """``criterion`` if it is one of ``CRITERIA`` (a parametrized one as
    ``criterion_name`` writes it), else ``ConfigError`` naming the choices."""
    measure_of(criterion)
    return criterion


def criterion_name(name: str, p: float | None = None) -> str:
    """The criterion ``name`` with its parameter ``p`` where it has one (the planner's
    criterion string, e.g. what the app makes of ``cost.criterion`` and its parameter):
    ``phi-p:<p>``."""
    if name == "phi-p":
        return f"phi-p:{_phi_p(1 if p is None else p)}"
    return name


def _phi_p(p) -> int:
    """``p`` of ``phi-p``: an integer in [1, ``PHI_P_MAX``], else ``ConfigError``."""
    ok = not isinstance(p, bool) and isinstance(p, (int, float, str))
    try:
        v = int(p) if ok and float(p) == int(float(p)) else None
    except ValueError:
        v = None
    if v is None or not 1 <= v <= PHI_P_MAX:
        raise ConfigError(f"the phi-p criterion's p (criterion_p) must be an integer in "
                          f"[1, {PHI_P_MAX}], got {p!r}", key="criterion_p")
    return v


def _split(criterion: str) -> tuple[str, str | None]:
    """``(name, parameter)`` of a criterion string (``parameter`` None without one)."""
    name, _, param = str(criterion).partition(":")
    return name, (param or None)


def measure_of(criterion: str) -> str:
    """The per-point measure of ``criterion`` (part of the problem's shape: the graph
    differs); ``ConfigError`` naming the choices for an unknown one."""
    name, param = _split(criterion)
    if name not in CRITERIA or (param is not None and name != "phi-p"):
        raise ConfigError(f"criterion must be one of {CRITERIA}, got {criterion!r}",
                          key="criterion")
    if name == "phi-p":
        return f"phi-p:{_phi_p(1 if param is None else param)}"
    return MEASURE[name]


def check_measure(measure: str) -> str:
    """``measure`` if it is one of ``MEASURES`` or ``phi-p:<p>``, else ``ConfigError``."""
    name, param = _split(measure)
    if name == "phi-p" and param is not None:
        _phi_p(param)
        return measure
    if measure not in MEASURES:
        raise ConfigError(f"measure must be one of {MEASURES} or phi-p:<p>, got {measure!r}")
    return measure


def has_residual(measure: str) -> bool:
    """Whether ``sqrt(rho_i c_i / n_eff)`` is a residual of ``measure`` (``c_i >= 0``)."""
    return RESIDUAL.get(check_measure(measure), True)  # phi-p: c_i > 0


def has_lower_bound(criterion: str) -> bool:
    """Whether ``U >= 0`` for every path under ``criterion`` (Theorem 1's bound holds)."""
    measure_of(criterion)
    return LOWER_BOUND[_split(criterion)[0]]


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
    if _split(check_measure(measure))[0] == "phi-p":
        return phi_p_measure(entries, int(_split(measure)[1]))
    raise AssertionError(f"measure {measure!r} has no formula")


def phi_p_measure(a, p: int):
    """``(trace(Sigma^p) / 3)^(1/p)`` of ``Sigma = A^-1``, ``A`` the symmetric 3x3 of the six
    SYM3 entries ``a`` (CasADi or numpy, elementwise): ``s (trace(B^p) / 3)^(1/p)`` with
    ``s = trace(Sigma)`` and ``B = adj(A) / trace(adj(A))``."""
    a11, a12, a13, a22, a23, a33 = a
    c11, c22, c33 = a22 * a33 - a23 * a23, a11 * a33 - a13 * a13, a11 * a22 - a12 * a12
    c12, c13, c23 = a13 * a23 - a12 * a33, a12 * a23 - a13 * a22, a12 * a13 - a11 * a23
    t = c11 + c22 + c33  # trace(adj A) = trace(Sigma) det A > 0
    B = [[c11 / t, c12 / t, c13 / t], [c12 / t, c22 / t, c23 / t], [c13 / t, c23 / t, c33 / t]]
    P = B
    for _ in range(p - 1):
        P = [[sum(P[i][k] * B[k][j] for k in range(3)) for j in range(3)] for i in range(3)]
    trace_p = P[0][0] + P[1][1] + P[2][2]
    s = t / (a11 * c11 + a12 * c12 + a13 * c13)  # trace(adj A) / det A
    return s * (trace_p / 3) ** (1.0 / p)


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
