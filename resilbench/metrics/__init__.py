"""The paper's metrics as pure functions over arrays and Q-functions (see ``docs/metrics.md``).

- returns (Section 4.3): :func:`mean_return`, :func:`mean_return_by_condition`,
  :func:`moving_average`, :func:`learning_curve`, :func:`episodes_to_target`,
  :func:`steps_to_target`;
- CLEVER-Q (Section 3.5, Theorem 1, Eq. 4): :func:`clever_q`;
- AC-Rate (Section 4.4): :func:`ac_rate`;
- interference-label accuracy (appendix D): :func:`label_accuracy`;
- treatment effects (appendix C, Eqs. 9-10): :func:`treatment_effects`, :func:`refute_ate`;
- p-values between agents over seeds (appendix D): :func:`significance_test`;
- aggregates over runs and tasks (rliable): :func:`aggregate_estimates`, :func:`iqm`,
  :func:`median`, :func:`mean`, :func:`probability_of_improvement`,
  :func:`probability_of_improvement_estimate`, :func:`stratified_bootstrap`.

Names are imported from their modules (``resilbench.metrics.clever_q``, ...)
on first use, so ``import resilbench.metrics`` loads neither torch nor scipy.
"""

from __future__ import annotations

import importlib
from typing import Any

_EXPORTS = {
    "Estimate": "intervals",
    "mean_interval": "intervals",
    "mean_return": "returns",
    "mean_return_by_condition": "returns",
    "moving_average": "returns",
    "episodes_to_target": "returns",
    "steps_to_target": "returns",
    "learning_curve": "returns",
    "LearningCurve": "returns",
    "clever_q": "clever_q",
    "CleverQResult": "clever_q",
    "ac_rate": "ac_rate",
    "ACRate": "ac_rate",
    "greedy_actions": "ac_rate",
    "label_accuracy": "label_accuracy",
    "LabelAccuracy": "label_accuracy",
    "treatment_effects": "treatment",
    "TreatmentEffects": "treatment",
    "refute_ate": "treatment",
    "RefutationReport": "treatment",
    "significance_test": "significance",
    "SignificanceTest": "significance",
    "aggregate_estimates": "aggregate",
    "iqm": "aggregate",
    "median": "aggregate",
    "mean": "aggregate",
    "probability_of_improvement": "aggregate",
    "probability_of_improvement_estimate": "aggregate",
    "stratified_bootstrap": "aggregate",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'resilbench.metrics' has no attribute {name!r}")
    value = getattr(importlib.import_module(f"resilbench.metrics.{module}"), name)
    globals()[name] = value  # later lookups skip __getattr__
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
