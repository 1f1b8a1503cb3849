"""AC-Rate (Section 4.4) and interference-label accuracy (appendix D) on hand-counted cases."""

from __future__ import annotations

import json

import numpy as np
import pytest

from resilbench.errors import ConfigError
from resilbench.metrics.ac_rate import ac_rate, greedy_actions
from resilbench.metrics.label_accuracy import label_accuracy

# One recorded CartPole-style episode of 12 steps: the action taken on the interfered
# observation, the action on the clean observation and whether step t was interfered.
TAKEN = np.array([1, 0, 0, 1, 1, 0, 1, 0, 0, 1, 1, 0])
CLEAN = np.array([1, 0, 1, 1, 0, 0, 1, 0, 1, 1, 1, 1])
INTERFERED = np.array([0, 0, 1, 0, 1, 0, 0, 1, 1, 0, 0, 1], dtype=bool)
# hand count: steps 2, 4, 8 and 11 differ -> 8 of 12 match; of the 5 interfered
# steps (2, 4, 7, 8, 11) only step 7 matches -> 1 of 5


def test_hand_count_on_a_recorded_episode():
    result = ac_rate(TAKEN, CLEAN, interfered=INTERFERED)
    assert result.per_episode.tolist() == [8 / 12]
    assert result.pooled == pytest.approx(8 / 12)
    assert result.mean.value == pytest.approx(8 / 12)
    assert result.interfered_only == pytest.approx(1 / 5)
    assert (result.n_steps, result.n_interfered) == (12, 5)


def test_zero_interference_gives_one():
    # without interference the interfered observation is the clean one, so the agent acts the same
    rng = np.random.default_rng(0)
    episodes = [rng.integers(0, 4, size=n) for n in (5, 17, 30)]
    result = ac_rate(episodes, [e.copy() for e in episodes], interfered=[np.zeros(e.size, bool) for e in episodes])
    assert result.pooled == 1.0 and result.mean.value == 1.0
    np.testing.assert_array_equal(result.per_episode, 1.0)
    assert result.n_interfered == 0 and np.isnan(result.interfered_only)
    assert result.to_dict()["ac_rate_interfered"] is None


def test_episode_mean_and_pooled_rate_differ_for_unequal_lengths():
    taken = [np.array([0, 0]), np.array([1, 1, 1, 1, 1, 1])]
    clean = [np.array([0, 1]), np.array([1, 1, 1, 1, 1, 1])]
    result = ac_rate(taken, clean)
    assert result.per_episode.tolist() == [0.5, 1.0]
    assert result.mean.value == pytest.approx(0.75)  # each episode weighs the same
    assert result.pooled == pytest.approx(7 / 8)  # each step weighs the same
    assert result.mean.n == 2


def test_two_dimensional_input_is_one_episode_per_row_and_serialises():
    result = ac_rate(np.array([[0, 1, 1], [2, 2, 0]]), np.array([[0, 1, 0], [2, 2, 0]]))
    assert result.per_episode.tolist() == pytest.approx([2 / 3, 1.0])
    d = result.to_dict()
    json.dumps(d, allow_nan=False)
    assert "ac_rate" in d and "acr" not in d
    assert d["ac_rate"]["value"] == pytest.approx(5 / 6)


def test_greedy_actions_break_ties_to_the_lowest_index():
    q = np.array([[0.1, 0.5, 0.5], [2.0, -1.0, 0.0]])
    assert greedy_actions(q).tolist() == [1, 0]


def test_mismatched_episodes_raise():
    with pytest.raises(ConfigError):
        ac_rate([np.array([0, 1])], [np.array([0, 1, 1])])
    with pytest.raises(ConfigError):
        ac_rate(TAKEN, CLEAN, interfered=INTERFERED[:-1])
    with pytest.raises(ConfigError):
        ac_rate(np.array([], dtype=int), np.array([], dtype=int))


def test_label_accuracy_hand_count():
    true = np.array([0, 0, 1, 0, 1, 1, 0, 0, 0, 1])
    prob = np.array([0.1, 0.6, 0.9, 0.2, 0.4, 0.8, 0.5, 0.0, 0.3, 0.7])
    # predicted (p > 0.5): 0 1 1 0 0 1 0 0 0 1 -> errors at steps 1 (false alarm) and 4 (miss)
    result = label_accuracy(prob, true)
    assert result.accuracy == pytest.approx(0.8)
    assert result.precision == pytest.approx(3 / 4)
    assert result.recall == pytest.approx(3 / 4)
    assert (result.n, result.n_interfered, result.n_predicted_interfered) == (10, 4, 4)
    json.dumps(result.to_dict(), allow_nan=False)


def test_label_accuracy_of_multi_interference_type_labels():
    true = np.array([0, 1, 2, 2, 0, 1])
    pred = np.array([0, 2, 2, 0, 1, 1])
    result = label_accuracy(pred, true)
    assert result.accuracy == pytest.approx(3 / 6)  # the right type counts
    assert result.precision == pytest.approx(3 / 4)  # "interfered" = any non-zero label
    assert result.recall == pytest.approx(3 / 4)


def test_label_accuracy_always_clean_predictor():
    result = label_accuracy(np.zeros(10), np.array([0] * 8 + [1] * 2))
    assert result.accuracy == pytest.approx(0.8)
    assert result.recall == 0.0 and np.isnan(result.precision)
    assert result.to_dict()["label_precision"] is None


def test_label_accuracy_rejects_bad_input():
    with pytest.raises(ConfigError):
        label_accuracy(np.array([1.5, 0.2]), np.array([0, 1]))
    with pytest.raises(ConfigError):
        label_accuracy(np.array([0, 1]), np.array([0, 1, 1]))
