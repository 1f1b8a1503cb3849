"""Schedules of i_t: i.i.d., Markov, cosine, fixed; their options, seeding and statistics."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.stats import binomtest

from resilbench.errors import ConfigError
from resilbench.interference.options import configure
from resilbench.interference.process import EpisodeStreams
from resilbench.interference.schedules import Bernoulli, CosineWave, Fixed, Markov, schedule_class


def draw(schedule, n: int, seed: int = 0, episode: int = 0) -> np.ndarray:
    run = schedule.start(EpisodeStreams(seed, episode).schedule, episode)
    return np.array([run.next() for _ in range(n)])


@pytest.mark.parametrize(("p", "seed"), [(0.1, 0), (0.2, 1), (0.5, 2)])
def test_iid_fraction_matches_p(p, seed):
    labels = draw(Bernoulli(p), 5000, seed)
    assert binomtest(int(labels.sum()), labels.size, p).pvalue > 1e-3


def test_iid_extremes_are_exact():
    assert not draw(Bernoulli(0.0), 500).any()
    assert draw(Bernoulli(1.0), 500).all()


def test_markov_stationary_rate_and_persistence():
    chain = Markov(p11=0.55, p10=0.05)
    assert chain.mean_level == pytest.approx(0.1)
    assert chain.mean_duration == pytest.approx(1 / 0.45)
    labels = draw(chain, 40000, seed=3)
    prev, nxt = labels[:-1], labels[1:]
    assert binomtest(int(nxt[prev].sum()), int(prev.sum()), 0.55).pvalue > 1e-3
    assert binomtest(int(nxt[~prev].sum()), int((~prev).sum()), 0.05).pvalue > 1e-3
    # the mean of a chain with lag-1 correlation rho = p11 - p10 has variance pi (1 - pi) / n * (1 + rho) / (1 - rho)
    sd = math.sqrt(0.1 * 0.9 / labels.size * 1.5 / 0.5)
    assert abs(labels.mean() - 0.1) < 4 * sd


def test_markov_first_frame_is_stationary():
    firsts = np.array([draw(Markov(p11=0.55, p10=0.05), 1, seed=0, episode=e)[0] for e in range(4000)])
    assert binomtest(int(firsts.sum()), firsts.size, 0.1).pvalue > 1e-3


def test_markov_conversions():
    # appendix E: stationary 0.1 with P(1|1) = 0.55 gives P(1|0) = 0.05
    chain = Markov.from_options(0.1, {"p11": 0.55}, {})
    assert (chain.p11, chain.p10) == pytest.approx((0.55, 0.05))
    chain = Markov.from_options(0.1, {"p10": 0.05}, {})
    assert chain.p11 == pytest.approx(0.55)
    assert Markov.from_options(None, {}, {}) == Markov(p11=0.55, p10=0.05)
    # a level alone keeps the default persistence
    chain = Markov.from_options(0.2, {}, {})
    assert chain.p11 == 0.55 and chain.mean_level == pytest.approx(0.2)
    chain = Markov.from_options(None, {"matrix": [[0.9, 0.1], [0.3, 0.7]]}, {})
    assert (chain.p11, chain.p10) == (0.7, 0.1)
    # an env default level yields to explicit p11 and p10
    assert Markov.from_options(None, {"p11": 0.6, "p10": 0.1}, {"level": 0.5}) == Markov(p11=0.6, p10=0.1)


@pytest.mark.parametrize(
    ("level", "options", "message"),
    [
        (None, {"matrix": [[0.9, 0.2], [0.3, 0.7]]}, "stochastic"),
        (None, {"matrix": [[1.0, 0.0]]}, "2x2"),
        (0.1, {"p11": 0.5, "p10": 0.1}, "over-determine"),
        (0.9, {"p11": 0.0}, "raise p11"),
        (None, {"p11": 1.0, "p10": 0.0}, "stationary"),
        (None, {"p11": 1.5}, "p11 must be <= 1"),
        (0.1, {"matrix": [[0.9, 0.1], [0.3, 0.7]]}, "either matrix"),
    ],
)
def test_markov_rejects_bad_chains(level, options, message):
    with pytest.raises(ConfigError, match=message):
        Markov.from_options(level, options, {})


def test_cosine_level_by_hand():
    wave = CosineWave(low=0.0, high=0.3, every=10, period=200)
    assert [wave.level_at(t) for t in (0, 9)] == [0.0, 0.0]
    step1 = 0.3 * (1 - math.cos(2 * math.pi * 10 / 200)) / 2
    assert wave.level_at(10) == pytest.approx(step1)
    assert wave.level_at(19) == pytest.approx(step1)
    assert wave.level_at(100) == pytest.approx(0.3)
    assert wave.level_at(200) == pytest.approx(0.0)
    assert wave.mean_level == pytest.approx(0.15)
    # the drawn labels follow the level: a peak block at 0.3, a trough block never
    runs = [draw(wave, 200, seed=s) for s in range(400)]
    trough = np.array([r[:10] for r in runs])
    peak = np.array([r[100:110] for r in runs])
    assert not trough.any()
    assert binomtest(int(peak.sum()), peak.size, 0.3).pvalue > 1e-3


def test_cosine_options():
    assert CosineWave.from_options(None, {}, {}) == CosineWave(low=0.0, high=0.3)
    assert CosineWave.from_options(0.1, {}, {}) == CosineWave(low=0.0, high=0.2)
    assert CosineWave.from_options(None, {"high": 0.2, "every": 5}, {"level": 0.4}) == CosineWave(
        low=0.0, high=0.2, every=5
    )
    with pytest.raises(ConfigError, match="either level"):
        CosineWave.from_options(0.1, {"high": 0.2}, {})
    with pytest.raises(ConfigError, match="low <= high"):
        CosineWave(low=0.3, high=0.1)
    with pytest.raises(ConfigError, match="every must be an integer"):
        CosineWave(low=0.0, high=0.1, every=0)


def test_fixed_replays_rows_cyclically():
    fixed = Fixed(sequence=[[0, 1, 1], [1, 0]])
    assert draw(fixed, 7, episode=0).astype(int).tolist() == [0, 1, 1, 0, 1, 1, 0]
    assert draw(fixed, 3, episode=1).astype(int).tolist() == [1, 0, 1]
    assert draw(fixed, 3, episode=2).astype(int).tolist() == [0, 1, 1]
    # recorded mixture labels (0 clean, k > 0 a type) replay as interfered / clean
    assert draw(Fixed(sequence=[0, 2, 1]), 3).astype(int).tolist() == [0, 1, 1]
    assert Fixed(sequence=[0, 1, 1, 0]).mean_level == 0.5
    with pytest.raises(ConfigError, match="non-negative|>= 0"):
        Fixed(sequence=[0, -1])
    with pytest.raises(ConfigError, match="does not apply"):
        Fixed.from_options(0.2, {"sequence": [1]}, {})


def test_same_seed_same_sequence_and_different_seeds_differ():
    for schedule in (Bernoulli(0.3), Markov(p11=0.55, p10=0.05), CosineWave(low=0.0, high=0.5)):
        a, b = draw(schedule, 300, seed=11), draw(schedule, 300, seed=11)
        assert np.array_equal(a, b)
        assert not np.array_equal(a, draw(schedule, 300, seed=12))
        assert not np.array_equal(a, draw(schedule, 300, seed=11, episode=1))


def test_level_and_option_validation():
    with pytest.raises(ConfigError, match="level must be <= 1"):
        configure("blackout-v0", level=1.5)
    with pytest.raises(ConfigError, match="level must be >= 0"):
        configure("blackout-v0", level=-0.1)
    with pytest.raises(ConfigError, match="did you mean 'markov'"):
        schedule_class("markow")
    with pytest.raises(ConfigError, match="belongs to schedule 'markov'"):
        configure("blackout-v0", level=0.2, options={"p11": 0.5})
    _, schedule = configure("blackout-v0", level=0.3, options={"schedule": "markov", "p11": 0.7})
    assert schedule.mean_level == pytest.approx(0.3) and schedule.p11 == 0.7
    _, schedule = configure("blackout-v0", defaults={"level": 0.35, "schedule": "cosine"})
    assert schedule == CosineWave(low=0.0, high=0.7)
