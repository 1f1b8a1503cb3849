"""Return metrics, solved criteria, learning curves and the shared confidence intervals."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
from scipy import stats

from resilbench.errors import ConfigError
from resilbench.metrics.intervals import mean_interval
from resilbench.metrics.returns import (
    episodes_to_target,
    learning_curve,
    mean_return,
    mean_return_by_condition,
    moving_average,
    steps_to_target,
)


def test_t_interval_by_hand():
    est = mean_return([1.0, 2.0, 3.0])
    half = 4.302652729911275 / np.sqrt(3)  # t_{0.975, 2} * s / sqrt(n), s = 1
    assert (est.value, est.n, est.method) == (2.0, 3, "t")
    assert est.low == pytest.approx(2.0 - half) and est.high == pytest.approx(2.0 + half)


def test_single_value_has_no_t_interval_and_serialises_as_none():
    est = mean_interval([5.0])
    assert est.value == 5.0 and np.isnan(est.low)
    d = est.to_dict()
    json.dumps(d, allow_nan=False)
    assert d["low"] is None and d["high"] is None


def test_bootstrap_interval_is_seeded():
    x = np.random.default_rng(0).normal(size=50)
    a = mean_interval(x, method="bootstrap", reps=2000, seed=1)
    assert a == mean_interval(x, method="bootstrap", reps=2000, seed=1)
    assert a.low < x.mean() < a.high
    t = mean_interval(x)
    assert a.low == pytest.approx(t.low, abs=0.05) and a.high == pytest.approx(t.high, abs=0.05)


def test_mean_return_by_condition():
    out = mean_return_by_condition({0.1: [100.0, 200.0], 0.2: [50.0, 50.0, 80.0]})
    assert out[0.1].value == 150.0 and out[0.2].value == 60.0


def test_moving_average_by_hand():
    x = [1.0, 2.0, 3.0, 4.0, 5.0]
    np.testing.assert_allclose(moving_average(x, 3), [1.0, 1.5, 2.0, 3.0, 4.0])
    full = moving_average(x, 3, partial=False)
    assert np.isnan(full[:2]).all()
    np.testing.assert_allclose(full[2:], [2.0, 3.0, 4.0])
    np.testing.assert_allclose(moving_average(x, 1), x)


def test_episodes_to_target():
    returns = [10.0, 20.0, 30.0, 40.0, 10.0]
    # windows of 2 ending at episodes 2..5: 15, 25, 35, 25 -> first >= 25 at episode 3
    assert episodes_to_target(returns, 25.0, window=2) == 3
    assert episodes_to_target(returns, 40.0, window=1) == 4
    assert episodes_to_target(returns, 36.0, window=2) is None
    # an incomplete window never counts, however high its mean
    assert episodes_to_target([500.0] * 99, 195.0) is None
    assert episodes_to_target([500.0] * 100, 195.0) == 100


def test_steps_to_target():
    assert steps_to_target([1000, 2000, 3000], [150.0, 196.0, 199.0], 195.0) == 2000
    assert steps_to_target([1000, 2000], [150.0, 160.0], 195.0) is None
    with pytest.raises(ConfigError):
        steps_to_target([2000, 1000], [1.0, 2.0], 1.0)


def test_learning_curve_padding():
    curves = [[1.0, 2.0, 3.0], [5.0]]  # the second run reached its target after one episode
    last = learning_curve(curves, pad="last")
    np.testing.assert_allclose(last.mean, [3.0, 3.5, 4.0])
    assert last.n.tolist() == [2, 2, 2]
    np.testing.assert_allclose(last.std[0], np.std([1.0, 5.0], ddof=1))
    half = stats.t.ppf(0.975, 1) * last.std[0] / np.sqrt(2)
    assert last.high[0] == pytest.approx(3.0 + half)
    dropped = learning_curve(curves, pad="nan")
    np.testing.assert_allclose(dropped.mean, [3.0, 2.0, 3.0])
    assert dropped.n.tolist() == [2, 1, 1] and np.isnan(dropped.std[1])
    json.dumps(dropped.to_dict(), allow_nan=False)


def test_learning_curve_smoothing_and_length():
    curve = learning_curve([[0.0, 2.0, 4.0, 6.0]], window=2, length=2)
    np.testing.assert_allclose(curve.mean, [0.0, 1.0])
    assert curve.episodes.tolist() == [1, 2]


@pytest.mark.parametrize("bad", [{"window": 0}, {"pad": "zero"}, {"confidence": 0.0}])
def test_learning_curve_rejects_bad_options(bad):
    with pytest.raises(ConfigError):
        learning_curve([[1.0, 2.0]], **bad)


def _loaded_after(code: str) -> list[str]:
    probe = code + "; import sys; print(*[m for m in ('torch', 'scipy') if m in sys.modules])"
    return subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, check=True).stdout.split()


def test_importing_metrics_is_light():
    assert _loaded_after("import resilbench.metrics") == []
    # the array metrics need scipy, never torch; torch comes only with clever_q
    assert _loaded_after("import resilbench.metrics as m; m.iqm([[1.0]]); m.ac_rate([0], [0])") == ["scipy"]
