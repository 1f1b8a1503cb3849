"""Treatment effects (appendix C, Eqs. 9-10) by hand, and the DoWhy refutation tests when dowhy is installed."""

from __future__ import annotations

import json

import numpy as np
import pytest

from resilbench.errors import ConfigError, MissingExtraError
from resilbench.metrics.treatment import refute_ate, treatment_effects


def test_ate_matches_a_hand_computation():
    q_clean = [1.0, 2.0, 3.0]
    q_interfered = [0.0, 2.0, 5.0]
    p_clean = [0.1, 0.0, 0.2]
    p_interfered = [0.9, 0.5, 1.0]
    result = treatment_effects(q_clean, q_interfered, p_clean, p_interfered)
    # ITE_t = Q(I(s)) - Q(s)
    np.testing.assert_allclose(result.ite, [-1.0, 0.0, 2.0])
    # Eq. 9 on the clean input: 0.9*1 + 0.1*0, 1*2 + 0*2, 0.8*3 + 0.2*5
    np.testing.assert_allclose(result.q_ite_clean, [0.9, 2.0, 3.4])
    # Eq. 9 on the interfered input: 0.1*1 + 0.9*0, 0.5*2 + 0.5*2, 0*3 + 1*5
    np.testing.assert_allclose(result.q_ite_interfered, [0.1, 2.0, 5.0])
    # Eq. 10: ((0.1 - 0.9) + (2 - 2) + (5 - 3.4)) / 3
    assert result.ate == pytest.approx(0.8 / 3)
    assert result.ate_potential == pytest.approx(1 / 3)
    json.dumps(result.to_dict(), allow_nan=False)


def test_perfect_label_prediction_gives_the_potential_outcome_ate():
    rng = np.random.default_rng(0)
    q_clean, q_interfered = rng.normal(size=20), rng.normal(size=20)
    default = treatment_effects(q_clean, q_interfered)  # p(s) = 0, p(I(s)) = 1: the true labels
    assert default.ate == pytest.approx(np.mean(q_interfered - q_clean))
    assert default.ate == pytest.approx(default.ate_potential)
    blind = treatment_effects(q_clean, q_interfered, np.full(20, 0.3), np.full(20, 0.3))
    assert blind.ate == pytest.approx(0.0)  # an agent that cannot tell inputs apart sees no effect


def test_per_action_q_values_are_reduced_by_the_chosen_action():
    q_clean = np.array([[1.0, 3.0], [4.0, 0.0]])
    q_interfered = np.array([[2.0, 1.0], [0.5, 1.5]])
    # clean-greedy actions 1 and 0: outcomes (3 -> 1) and (4 -> 0.5)
    assert treatment_effects(q_clean, q_interfered).ate == pytest.approx(((1 - 3) + (0.5 - 4)) / 2)
    # max of each: (3 -> 2) and (4 -> 1.5)
    assert treatment_effects(q_clean, q_interfered, action="max").ate == pytest.approx(((2 - 3) + (1.5 - 4)) / 2)
    # given actions 0 and 1: (1 -> 2) and (0 -> 1.5)
    assert treatment_effects(q_clean, q_interfered, action=np.array([0, 1])).ate == pytest.approx((1 + 1.5) / 2)


@pytest.mark.parametrize(
    "kwargs",
    [
        {"q_interfered": [1.0, 2.0]},
        {"p_clean": [0.1, 1.2, 0.0]},
        {"p_interfered": [0.5, 0.5]},
    ],
)
def test_bad_inputs_raise(kwargs):
    args = {"q_clean": [1.0, 2.0, 3.0], "q_interfered": [1.0, 2.0, 3.0], **kwargs}
    with pytest.raises(ConfigError):
        treatment_effects(**args)


def test_bad_actions_raise():
    q = np.zeros((3, 2))
    with pytest.raises(ConfigError):
        treatment_effects(q, q, action=np.array([0, 2, 1]))
    with pytest.raises(ConfigError):
        treatment_effects(q, q, action="mean")


def _synthetic(n: int = 400, effect: float = -2.0, seed: int = 0):
    """Outcome = effect * i + 1.5 * w + noise, with the interference more likely where w is large."""
    rng = np.random.default_rng(seed)
    w = rng.normal(size=(n, 2))
    i = (rng.random(n) < 1 / (1 + np.exp(-w[:, 0]))).astype(int)
    y = effect * i + 1.5 * w[:, 0] - 0.5 * w[:, 1] + 0.1 * rng.normal(size=n)
    return i, y, w


def test_refute_ate_with_dowhy():
    pytest.importorskip("dowhy")
    i, y, w = _synthetic()
    report = refute_ate(i, y, w, num_simulations=10, seed=0)
    assert report.ate == pytest.approx(-2.0, abs=0.05)
    assert report.refutations["random_common_cause"].new_effect == pytest.approx(report.ate, abs=0.05)
    assert report.refutations["data_subset"].new_effect == pytest.approx(report.ate, abs=0.1)
    assert abs(report.refutations["placebo_treatment"].new_effect) < 0.2  # a random treatment has no effect
    json.dumps(report.to_dict(), allow_nan=False)


def test_refute_ate_without_dowhy_says_how_to_install(monkeypatch):
    import builtins

    real_import = builtins.__import__

    def no_dowhy(name, *args, **kwargs):
        if name == "dowhy" or name.startswith("dowhy."):
            raise ImportError("No module named 'dowhy'")
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_dowhy)
    with pytest.raises(MissingExtraError, match="resilbench\\[causal\\]"):
        refute_ate(*_synthetic(n=10))
