"""Aggregates over runs and tasks (IQM, median, mean, probability of improvement) and significance tests."""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy import stats

from resilbench.errors import ConfigError, MissingExtraError
from resilbench.metrics import aggregate
from resilbench.metrics.aggregate import (
    aggregate_estimates,
    iqm,
    mean,
    median,
    probability_of_improvement,
    probability_of_improvement_estimate,
    stratified_bootstrap,
)
from resilbench.metrics.significance import significance_test

# 4 runs x 3 tasks
SCORES = np.array(
    [
        [1.0, 10.0, 4.0],
        [2.0, 20.0, 5.0],
        [3.0, 30.0, 6.0],
        [6.0, 40.0, 9.0],
    ]
)


def rliable_or_skip():
    try:
        from rliable import library, metrics
    except Exception as exc:  # rliable 1.2's arch dependency fails at import under pandas 3
        pytest.skip(f"rliable not importable: {type(exc).__name__}: {exc}")
    return library, metrics


def test_hand_computed_aggregates():
    # IQM: sorted 12 scores 1 2 3 4 5 6 6 9 10 20 30 40; drop 3 at each end -> mean of 4 5 6 6 9 10
    assert iqm(SCORES) == pytest.approx(40 / 6)
    # task means 3, 25, 6 -> median 6, mean 34/3
    assert median(SCORES) == pytest.approx(6.0)
    assert mean(SCORES) == pytest.approx(34 / 3)
    assert iqm([[1, 2, 3, 4], [5, 6, 7, 8]]) == pytest.approx(4.5)  # middle four of eight


def test_probability_of_improvement_by_hand():
    x = np.array([[1.0, 5.0], [3.0, 5.0]])
    y = np.array([[2.0, 5.0], [2.0, 4.0], [0.0, 6.0]])
    # task 0: x=1 beats 0 only (1 of 3), x=3 beats all three -> 4/6
    # task 1: x=5 vs (5, 4, 6): tie 0.5 + win 1 + loss 0, twice -> 3/6
    assert probability_of_improvement(x, y) == pytest.approx((4 / 6 + 3 / 6) / 2)
    assert probability_of_improvement(x, x) == pytest.approx(0.5)


def test_stratified_bootstrap_resamples_runs_within_each_task():
    boot = stratified_bootstrap(SCORES, lambda b: b, reps=50, seed=0)  # the resamples themselves
    assert boot.shape == (50, 4, 3)
    for task in range(3):
        assert set(np.unique(boot[:, :, task])) <= set(SCORES[:, task])  # never mixes tasks


def test_bootstrap_interval_of_the_mean_matches_the_t_interval():
    # one task, many runs of normal scores: the percentile bootstrap of the mean ~ the t-interval
    x = np.random.default_rng(1).normal(10.0, 2.0, size=(400, 1))
    est = aggregate_estimates({"a": x}, metrics=("mean",), reps=4000, seed=0)["a"]["mean"]
    half = stats.t.ppf(0.975, 399) * x.std(ddof=1) / np.sqrt(400)
    assert est.value == pytest.approx(x.mean())
    assert est.low == pytest.approx(x.mean() - half, abs=0.04 * half * 2)
    assert est.high == pytest.approx(x.mean() + half, abs=0.04 * half * 2)


def test_estimates_are_seeded_and_cover_the_point():
    rng = np.random.default_rng(0)
    scores = {"a": rng.normal(size=(10, 5)), "b": rng.normal(1.0, size=(8, 5))}
    first = aggregate_estimates(scores, reps=500, seed=3)
    again = aggregate_estimates(dict(reversed(list(scores.items()))), reps=500, seed=3)
    for alg in scores:
        for metric, est in first[alg].items():
            assert est == again[alg][metric]  # independent of the other algorithms and their order
            assert est.low <= est.value <= est.high
            assert est.n == scores[alg].shape[0] and est.method == "stratified-bootstrap"
    json.dumps({a: {m: e.to_dict() for m, e in d.items()} for a, d in first.items()}, allow_nan=False)
    other = aggregate_estimates(scores, reps=500, seed=4)
    assert other["a"]["iqm"].low != first["a"]["iqm"].low


def test_probability_of_improvement_interval():
    rng = np.random.default_rng(2)
    x, y = rng.normal(1.0, size=(12, 4)), rng.normal(size=(10, 4))
    est = probability_of_improvement_estimate(x, y, reps=1000, seed=0)
    assert est.value == pytest.approx(probability_of_improvement(x, y))
    assert 0.5 < est.low <= est.value <= est.high <= 1.0
    assert est.n == 22


def test_rliable_backend_reports_a_broken_install(monkeypatch):
    def broken():
        raise MissingExtraError("backend='rliable' needs a working rliable")

    monkeypatch.setattr(aggregate, "_rliable", broken)
    with pytest.raises(MissingExtraError):
        aggregate_estimates({"a": SCORES}, backend="rliable")


@pytest.mark.parametrize(
    "kwargs",
    [{"metrics": ("iqr",)}, {"reps": 0}, {"confidence": 1.0}, {"backend": "arch"}],
)
def test_bad_parameters_raise(kwargs):
    with pytest.raises(ConfigError):
        aggregate_estimates({"a": SCORES}, **kwargs)


def test_point_estimates_equal_rliable_and_intervals_agree():
    library, metrics = rliable_or_skip()
    rng = np.random.default_rng(5)
    scores = {"a": rng.normal(size=(20, 6)), "b": rng.gamma(2.0, size=(15, 6))}
    for arr in scores.values():
        assert iqm(arr) == metrics.aggregate_iqm(arr)
        assert median(arr) == metrics.aggregate_median(arr)
        assert mean(arr) == metrics.aggregate_mean(arr)
    assert probability_of_improvement(scores["a"], scores["b"]) == pytest.approx(
        metrics.probability_of_improvement(scores["a"], scores["b"]), abs=1e-12
    )
    # different random streams: the bounds differ by bootstrap noise only, measured at up to
    # ~10 % of the interval width with 2000 replicates (the median over 6 tasks is the noisiest)
    ours = aggregate_estimates(scores, reps=2000, seed=0)
    theirs = aggregate_estimates(scores, reps=2000, seed=0, backend="rliable")
    for alg in scores:
        for metric in ("iqm", "median", "mean"):
            o, t = ours[alg][metric], theirs[alg][metric]
            assert o.value == t.value
            width = o.high - o.low
            assert o.low == pytest.approx(t.low, abs=0.15 * width)
            assert o.high == pytest.approx(t.high, abs=0.15 * width)
    o = probability_of_improvement_estimate(scores["a"], scores["b"], reps=2000, seed=0)
    t = probability_of_improvement_estimate(scores["a"], scores["b"], reps=2000, seed=0, backend="rliable")
    assert o.value == pytest.approx(t.value, abs=1e-12)
    assert o.low == pytest.approx(t.low, abs=0.15 * (o.high - o.low))
    assert o.high == pytest.approx(t.high, abs=0.15 * (o.high - o.low))


def test_rliable_backend_leaves_the_global_numpy_state_alone():
    rliable_or_skip()
    np.random.seed(123)
    expected = np.random.random()
    np.random.seed(123)
    aggregate_estimates({"a": SCORES}, reps=50, backend="rliable")
    assert np.random.random() == expected


def test_significance_hand_computation():
    a, b = np.array([1.0, 2.0, 3.0]), np.array([4.0, 5.0, 6.0])
    result = significance_test(a, b)
    # Welch: t = (2 - 5) / sqrt(1/3 + 1/3), df = (2/3)^2 / (2 * (1/3)^2 / 2) = 4
    t = -3.0 / np.sqrt(2 / 3)
    assert result.welch_t == pytest.approx(t)
    assert result.welch_p == pytest.approx(2 * stats.t.sf(abs(t), 4))
    # Mann-Whitney: no pair where a beats b -> U = 0; exact two-sided p = 2 / C(6, 3) = 0.1
    assert result.mannwhitney_u == 0.0
    assert result.mannwhitney_p == pytest.approx(0.1)
    one_sided = significance_test(b, a, alternative="greater")
    assert one_sided.mannwhitney_p == pytest.approx(0.05) and one_sided.mannwhitney_u == 9.0
    json.dumps(result.to_dict(), allow_nan=False)


def test_significance_needs_two_seeds_per_agent():
    with pytest.raises(ConfigError):
        significance_test([1.0], [2.0, 3.0])
    with pytest.raises(ConfigError):
        significance_test([1.0, 2.0], [2.0, 3.0], alternative="bigger")
