"""Typed reports of the receding horizon (per step, per run, per experiment) and the
statistics over trials; ``to_dict`` gives the plain values of ``result.json["receding"]``
(numpy arrays inside; ``app.experiment.json_safe`` makes them JSON).

The reconstruction error ``(1/N) sum_i |X_i - X_true_i|`` is reported only where the image
source knows the truth.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from nlpplan.model.information import trace_inv_sym3_array

MODES = ("optimized", "straight")
# Quantities over trials: relative_error always, the reconstruction errors with truth.
TRIAL_KEYS = ("relative_error", "reconstruction_error", "initial_reconstruction_error",
              "position_error", "rotation_error")
# Bisection steps of t_quantile (far more than double precision needs).
T_BISECTIONS = 200


def t_quantile(p: float, df: int) -> float:
    """Quantile ``p`` in (0.5, 1) of Student's t distribution with ``df >= 1`` degrees of
    freedom, by bisection on the closed-form CDF of integer ``df`` (Abramowitz and Stegun
    26.7.3-4), so that no scipy is needed."""
    if not 0.5 < p < 1 or df < 1:
        raise ValueError(f"t_quantile needs 0.5 < p < 1 and df >= 1, got p={p}, df={df}")
    target = 2 * p - 1  # A(t|df) = P(|T| <= t)

    def central(t: float) -> float:
        theta = math.atan(t / math.sqrt(df))
        c, s = math.cos(theta), math.sin(theta)
        if df % 2:  # odd
            total, term = 0.0, c
            for k in range(1, (df - 1) // 2 + 1):
                total += term
                term *= c * c * (2 * k) / (2 * k + 1)
            return 2 / math.pi * (theta + s * total) if df > 1 else 2 * theta / math.pi
        total, term = 0.0, 1.0
        for k in range(1, df // 2 + 1):
            total += term
            term *= c * c * (2 * k - 1) / (2 * k)
        return s * total

    lo, hi = 0.0, 1.0
    while central(hi) < target:
        hi *= 2
    for _ in range(T_BISECTIONS):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if central(mid) < target else (lo, mid)
    return 0.5 * (lo + hi)


def mean_interval(values, level: float = 0.95) -> tuple[float, list[float] | None]:
    """Mean and Student-t confidence interval of the mean (``None`` for one value)."""
    v = np.asarray(values, dtype=float)
    mean = float(np.mean(v))
    if v.size < 2:
        return mean, None
    half = t_quantile(0.5 + level / 2, v.size - 1) * float(np.std(v, ddof=1)) / math.sqrt(v.size)
    return mean, [mean - half, mean + half]


def reconstruction_error(points, truth) -> float | None:
    """``(1/N) sum_i |X_i - X_true_i|`` [scene units]; None without truth."""
    if truth is None:
        return None
    return float(np.mean(np.linalg.norm(np.asarray(points) - np.asarray(truth), axis=1)))


def mean_uncertainty(info6: np.ndarray) -> float:
    """``(1/N) sum_i trace(L_i^-1)`` [scene units^2]; infinite if a point is singular."""
    t = trace_inv_sym3_array(info6)
    return float(np.mean(t)) if np.all(np.isfinite(t) & (t > 0)) else math.inf


@dataclass
class StepReport:
    """One image taken: the plan before the move and the estimate after it.

    ``planned_uncertainty`` is the hard-visibility U of the plan, ``uncertainty`` the U of
    every image so far at the new estimate [scene units^2]; positions [scene units]."""

    step: int
    n_free: int
    status: str = "straight"
    iterations: int = 0
    solve_time_s: float = 0.0
    position: np.ndarray | None = None
    plan: np.ndarray | None = None
    planned_uncertainty: float = math.nan
    uncertainty: float = math.nan
    reconstruction_error: float | None = None
    ba_rms_px: float = math.nan
    n_observed: int = 0
    improved: bool | None = None  # the plan beat its start under hard visibility (None: no solve)
    position_error: float | None = None  # mean over the path images (poses estimated)
    rotation_error: float | None = None  # [rad], likewise

    def to_dict(self) -> dict:
        d = {"step": self.step, "n_free": self.n_free, "status": self.status,
             **({"improved": self.improved} if self.improved is not None else {}),
             "iterations": self.iterations, "solve_time_s": self.solve_time_s,
             "position": self.position, "plan": self.plan,
             "planned_uncertainty": self.planned_uncertainty, "uncertainty": self.uncertainty}
        if self.reconstruction_error is not None:
            d["reconstruction_error"] = self.reconstruction_error
        d.update(ba_rms_px=self.ba_rms_px, n_observed=self.n_observed)
        if self.position_error is not None:
            d.update(position_error=self.position_error, rotation_error=self.rotation_error)
        return d


@dataclass
class TrialStats:
    """Per-trial values of ``TRIAL_KEYS`` (those known), their means and Student-t 95%
    intervals of the mean (None for one trial)."""

    trials: dict
    mean: dict
    ci95: dict

    @classmethod
    def of(cls, per_trial: dict) -> TrialStats:
        stats = {key: mean_interval(v) for key, v in per_trial.items()}
        return cls(per_trial, {k: v[0] for k, v in stats.items()},
                   {k: v[1] for k, v in stats.items()})


@dataclass
class RunReport:
    """One receding-horizon run (see ``receding.RecedingHorizon.fly``): positions and errors
    [scene units], uncertainties [scene units^2], times [s]; the reconstruction errors are
    None without truth. ``stats`` (over all trials) is set on trial 0's report."""

    steps: list[StepReport]
    path: np.ndarray
    final_estimate: np.ndarray
    reconstruction_error: float | None
    initial_reconstruction_error: float | None
    u_initial: float
    u_final: float
    u_history_final: float
    relative_error: float
    total_solve_time_s: float
    notes: list[str] = field(default_factory=list)
    stats: TrialStats | None = None
    position_error: float | None = None  # final mean pose errors (poses estimated) [units]
    rotation_error: float | None = None  # [rad]

    def trial_values(self) -> dict:
        """This run's ``TRIAL_KEYS`` values that are known."""
        return {k: getattr(self, k) for k in TRIAL_KEYS if getattr(self, k) is not None}

    def to_dict(self) -> dict:
        d = {"steps": [s.to_dict() for s in self.steps], "path": self.path,
             "final_estimate": self.final_estimate}
        if self.reconstruction_error is not None:
            d["reconstruction_error"] = self.reconstruction_error
            d["initial_reconstruction_error"] = self.initial_reconstruction_error
        d.update(u_initial=self.u_initial, u_final=self.u_final,
                 u_history_final=self.u_history_final, relative_error=self.relative_error,
                 total_solve_time_s=self.total_solve_time_s, notes=self.notes)
        if self.position_error is not None:
            d.update(position_error=self.position_error, rotation_error=self.rotation_error)
        if self.stats is not None:
            d.update(trials=self.stats.trials, mean=self.stats.mean, ci95=self.stats.ci95)
        return d


@dataclass
class RecedingReport:
    """Every trial of both modes: trial 0 of each in full, with the statistics over trials."""

    trials: int
    update_interest: bool
    seeds: str
    runs: dict[str, RunReport]

    def to_dict(self) -> dict:
        return {"trials": self.trials, "update_interest": self.update_interest,
                "seeds": self.seeds, **{m: self.runs[m].to_dict() for m in MODES}}
