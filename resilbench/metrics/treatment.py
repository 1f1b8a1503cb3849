"""Treatment effects of interference on Q-values (Section 4.5 and appendix C, Eqs. 9-10).

The interference label ``i_t`` is the treatment and the Q-value the outcome.
The paper writes

    Q^ITE_t = Q_t(s_t) (1 - p_t) + Q_t(I(s_t)) p_t                                 (Eq. 9)
    ATE = sum_{t=1}^{T} ( E[Q^ITE_t(I(s_t))] - E[Q^ITE_t(s_t)] ) / T                (Eq. 10)

with ``p_t`` "the estimated inference label by the agent". Eq. 9 has no
argument while Eq. 10 evaluates it at two inputs; we read it as follows, which
uses every symbol as written:

- ``Q_t(s_t)`` and ``Q_t(I(s_t))`` are the two potential outcomes of step
  ``t``: the Q-value the agent computes from the clean state and from the
  interfered state (same step, same history). Their difference
  ``ITE_t = Q_t(I(s_t)) - Q_t(s_t)`` is the individual effect of interfering.
- ``Q^ITE_t(x)`` is Eq. 9 with ``p_t = p_t(x)``, the agent's predicted
  probability that its input ``x`` is interfered: the potential outcomes
  mixed by the agent's belief about which one it is facing.
- Eq. 10 is then the mean over steps of
  ``Q^ITE_t(I(s_t)) - Q^ITE_t(s_t) = (p_t(I(s_t)) - p_t(s_t)) * ITE_t``:
  the effect of interference as far as the agent can tell it apart. With a
  perfect label predictor (``p(I(s)) = 1``, ``p(s) = 0``) it equals the
  plain ATE, ``mean_t ITE_t``; an agent without a predictor is scored with
  those true labels. The expectations are over the interference draw; with
  one draw per step, each step contributes one sample.

Q-values given per action are reduced to one outcome per step by ``action``:
the greedy action of the clean state (default: both outcomes are the value of
the same action, the one the agent should take), the maximum of each (the
agent's own value estimate under each input), or given actions (e.g. those
taken).
"""

from __future__ import annotations

import warnings
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
from numpy.typing import ArrayLike

from resilbench.errors import ConfigError, MissingExtraError

ActionChoice = Literal["clean_greedy", "max"]


@dataclass(frozen=True)
class TreatmentEffects:
    """Per-step treatment effects of one episode and their averages."""

    #: (T,) ITE_t = Q_t(I(s_t)) - Q_t(s_t)
    ite: np.ndarray
    #: (T,) Eq. 9 with the agent fed the clean state: (1 - p_t(s_t)) Q_t(s_t) + p_t(s_t) Q_t(I(s_t))
    q_ite_clean: np.ndarray
    #: (T,) Eq. 9 with the agent fed the interfered state
    q_ite_interfered: np.ndarray
    #: Eq. 10: mean_t (q_ite_interfered - q_ite_clean)
    ate: float
    #: mean_t ITE_t, the ATE of the potential outcomes (Eq. 10 under perfect label prediction)
    ate_potential: float

    def to_dict(self) -> dict[str, Any]:
        return {"ate": self.ate, "ate_potential": self.ate_potential, "n_steps": int(self.ite.size)}


def _outcomes(q: np.ndarray, chosen: np.ndarray | None, name: str) -> np.ndarray:
    if q.ndim == 1:
        return q
    if q.ndim != 2:
        raise ConfigError(f"{name} must be (T,) Q-values or (T, A) per-action Q-values, got shape {q.shape}")
    if chosen is None:
        return q.max(axis=1)
    return q[np.arange(len(q)), chosen]


def _probabilities(p: ArrayLike | None, default: float, n: int, name: str) -> np.ndarray:
    if p is None:
        return np.full(n, default)
    arr = np.asarray(p, dtype=np.float64)
    if arr.shape != (n,):
        raise ConfigError(f"{name} must have shape ({n},), got {arr.shape}")
    if np.isnan(arr).any() or np.any((arr < 0) | (arr > 1)):
        raise ConfigError(f"{name} must be probabilities in [0, 1]")
    return arr


def treatment_effects(
    q_clean: ArrayLike,
    q_interfered: ArrayLike,
    p_clean: ArrayLike | None = None,
    p_interfered: ArrayLike | None = None,
    *,
    action: ActionChoice | ArrayLike = "clean_greedy",
) -> TreatmentEffects:
    """ITE (Eq. 9) and ATE (Eq. 10) of interference on the Q-values of one episode of ``T`` steps.

    Args:
        q_clean: ``Q_t(s_t)``, ``(T,)`` or per action ``(T, A)``.
        q_interfered: ``Q_t(I(s_t))``, same shape.
        p_clean: ``p_t(s_t)``, the agent's predicted interference probability
            on the clean state; default 0 (the true label).
        p_interfered: ``p_t(I(s_t))`` on the interfered state; default 1.
        action: for ``(T, A)`` inputs, which action's Q-value is the outcome:
            ``"clean_greedy"`` (``argmax_a Q_t(s_t, a)`` in both), ``"max"``
            (the maximum of each) or an integer array ``(T,)`` of actions.
    """
    qc = np.asarray(q_clean, dtype=np.float64)
    qi = np.asarray(q_interfered, dtype=np.float64)
    if qc.shape != qi.shape or qc.size == 0:
        raise ConfigError(f"q_clean and q_interfered must have the same non-empty shape, got {qc.shape} and {qi.shape}")
    chosen: np.ndarray | None = None
    if qc.ndim == 2:
        if isinstance(action, str):
            if action not in ("clean_greedy", "max"):
                raise ConfigError(f"action must be 'clean_greedy', 'max' or an array of actions, got {action!r}")
            chosen = qc.argmax(axis=1) if action == "clean_greedy" else None
        else:
            chosen = np.asarray(action)
            if chosen.shape != (len(qc),) or not np.issubdtype(chosen.dtype, np.integer):
                raise ConfigError(f"actions must be integers of shape ({len(qc)},)")
            if np.any((chosen < 0) | (chosen >= qc.shape[1])):
                raise ConfigError(f"actions must lie in [0, {qc.shape[1]})")
    y0 = _outcomes(qc, chosen, "q_clean")
    y1 = _outcomes(qi, chosen, "q_interfered")
    n = len(y0)
    pc = _probabilities(p_clean, 0.0, n, "p_clean")
    pi = _probabilities(p_interfered, 1.0, n, "p_interfered")
    ite = y1 - y0
    q_ite_clean = (1.0 - pc) * y0 + pc * y1
    q_ite_interfered = (1.0 - pi) * y0 + pi * y1
    return TreatmentEffects(
        ite=ite,
        q_ite_clean=q_ite_clean,
        q_ite_interfered=q_ite_interfered,
        ate=float(np.mean(q_ite_interfered - q_ite_clean)),
        ate_potential=float(np.mean(ite)),
    )


@dataclass(frozen=True)
class Refutation:
    """One DoWhy refuter's re-estimate of the effect."""

    name: str
    new_effect: float
    #: DoWhy's p-value that the refuted estimate differs from the original
    p_value: float | None


@dataclass(frozen=True)
class RefutationReport:
    """A DoWhy estimate of the effect of ``i_t`` on the outcome and its refutation tests (appendix C)."""

    ate: float
    method: str
    n: int
    refutations: dict[str, Refutation] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        return {
            "ate": self.ate,
            "method": self.method,
            "n": self.n,
            "refutations": {k: {"new_effect": r.new_effect, "p_value": r.p_value} for k, r in self.refutations.items()},
        }


#: the paper's three tests: T-c, T-p and T-s (T-r in the appendix)
REFUTERS = {
    "random_common_cause": "random_common_cause",
    "placebo_treatment": "placebo_treatment_refuter",
    "data_subset": "data_subset_refuter",
}


def refute_ate(
    treatment: ArrayLike,
    outcome: ArrayLike,
    common_causes: ArrayLike | Mapping[str, ArrayLike],
    *,
    method: str = "backdoor.linear_regression",
    num_simulations: int = 100,
    subset_fraction: float = 0.8,
    seed: int = 0,
) -> RefutationReport:
    """Estimate the effect of interference with DoWhy and run the paper's three refutation tests.

    Builds a DoWhy ``CausalModel`` on a DataFrame with ``treatment`` (the
    interference labels ``i_t``, binary), ``outcome`` (e.g. the Q-value of the
    taken action on the observed state, or the reward) and ``common_causes``
    (``(n, k)`` features such as the clean state ``s_t``, or ``{name: (n,)}``),
    estimates the effect by ``method`` through the back-door criterion, then
    refutes it with a random common cause (T-c), a placebo treatment of
    random values (T-p) and random subsets of ``subset_fraction`` of the data
    (T-s), each over ``num_simulations`` simulations seeded by ``seed``.
    A sound estimate keeps its value under T-c and T-s and drops to about 0
    under T-p. Needs ``pip install 'resilbench[causal]'``.

    DoWhy seeds numpy's global generator and warns a lot on small samples:
    numpy's global state is put back afterwards and its warnings are silenced,
    so a caller sees neither.
    """
    try:
        import pandas as pd
        from dowhy import CausalModel
    except ImportError as exc:
        raise MissingExtraError(
            f"refute_ate needs dowhy: install it with pip install 'resilbench[causal]' ({exc})"
        ) from exc

    t = np.asarray(treatment)
    y = np.asarray(outcome, dtype=np.float64)
    if t.ndim != 1 or y.shape != t.shape:
        raise ConfigError(f"treatment and outcome must be 1-D of the same length, got {t.shape} and {y.shape}")
    if not np.isin(t, [0, 1]).all():
        raise ConfigError("treatment must be binary interference labels (0 clean, 1 interfered)")
    if isinstance(common_causes, Mapping):
        causes = {str(k): np.asarray(v, dtype=np.float64) for k, v in common_causes.items()}
    else:
        w = np.asarray(common_causes, dtype=np.float64)
        w = w.reshape(len(w), -1) if w.ndim != 1 else w[:, None]
        causes = {f"w{j}": w[:, j] for j in range(w.shape[1])}
    if not causes or any(v.shape != t.shape for v in causes.values()):
        raise ConfigError(f"common_causes must hold one or more columns of length {len(t)}")
    if not 0.0 < subset_fraction < 1.0:
        raise ConfigError(f"subset_fraction must be in (0, 1), got {subset_fraction}")
    if num_simulations < 1:
        raise ConfigError(f"num_simulations must be >= 1, got {num_simulations}")

    frame = pd.DataFrame({"interfered": t.astype(bool), "outcome": y, **causes})
    state = np.random.get_state()
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            return _refute(CausalModel(data=frame, treatment="interfered", outcome="outcome",
                                       common_causes=list(causes)), len(t), method, num_simulations,
                           subset_fraction, seed)
    finally:
        np.random.set_state(state)


#: significant digits kept of DoWhy's numbers: DoWhy orders the common causes through Python's string hashing,
#: which changes from process to process (PYTHONHASHSEED), so its float64 results differ in their last digits
#: (measured: -0.0018041314813283804 and -0.0018041314813294074 for one seed). Rounded, most runs repeat exactly,
#: but not all: a value near a rounding boundary rounds either way (0.000201960973 and 0.0002019609731 for one
#: seed). Sorting the variables would fix that, and moved other numbers of the run (docs/results.md, "verify"),
#: so it waits for a protocol version
DOWHY_DIGITS = 10


def _stable(value: float) -> float:
    """``value`` rounded to :data:`DOWHY_DIGITS` significant digits (see there)."""
    return float(f"{value:.{DOWHY_DIGITS}g}")


def _refute(model: Any, n: int, method: str, num_simulations: int, subset_fraction: float, seed: int
            ) -> RefutationReport:
    """:func:`refute_ate` once its DoWhy model is built."""
    estimand = model.identify_effect(proceed_when_unidentifiable=True)
    estimate = model.estimate_effect(estimand, method_name=method)
    options: dict[str, dict[str, Any]] = {
        "random_common_cause": {},
        "placebo_treatment": {"placebo_type": "Random Data"},
        "data_subset": {"subset_fraction": subset_fraction},
    }
    refutations = {}
    for name, dowhy_name in REFUTERS.items():
        result = model.refute_estimate(
            estimand,
            estimate,
            method_name=dowhy_name,
            num_simulations=num_simulations,
            random_seed=seed,
            **options[name],
        )
        p_value = (result.refutation_result or {}).get("p_value")
        refutations[name] = Refutation(
            name=name,
            new_effect=_stable(float(np.asarray(result.new_effect).ravel()[0])),
            p_value=_stable(float(p_value)) if p_value is not None else None,
        )
    return RefutationReport(ate=_stable(float(estimate.value)), method=method, n=n, refutations=refutations)
