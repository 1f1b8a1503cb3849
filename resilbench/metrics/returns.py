"""Return metrics: mean return per condition, learning curves and when a run is solved.

The paper (Section 4.3, "Resilient RL on Average Returns") trains each agent
"until the target score is reached or until 400 episodes" and plots the mean
learning curve of 50 runs with a standard-deviation band. It does not say how
"reached" is decided. Two criteria are provided:

- :func:`episodes_to_target`: the trailing mean return of the last ``window``
  training episodes reaches the target (Gym's definition of solving
  CartPole-v0: an average of 195 over 100 consecutive episodes);
- :func:`steps_to_target`: a periodic evaluation score reaches the target
  (Algorithm 1 of the appendix: ``while t < max_step and score < target``).
"""

from __future__ import annotations

from collections.abc import Hashable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Literal, TypeVar

import numpy as np
from numpy.typing import ArrayLike

from resilbench.errors import ConfigError
from resilbench.metrics.intervals import (
    Estimate,
    IntervalMethod,
    as_1d,
    check_confidence,
    finite_or_none,
    mean_interval,
)

K = TypeVar("K", bound=Hashable)


def mean_return(
    returns: ArrayLike, *, confidence: float = 0.95, method: IntervalMethod = "t", seed: int = 0
) -> Estimate:
    """Mean episodic return with a confidence interval (Section 4.3 and the return tables of appendices B and D).

    ``returns`` holds one return per test episode (or one mean return per
    training seed: the interval is over whatever items are passed).
    """
    return mean_interval(returns, confidence=confidence, method=method, seed=seed)


def mean_return_by_condition(
    returns: Mapping[K, ArrayLike], *, confidence: float = 0.95, method: IntervalMethod = "t", seed: int = 0
) -> dict[K, Estimate]:
    """:func:`mean_return` for each test condition, e.g. ``{0.1: [...], 0.2: [...]}`` keyed by
    interference level or schedule id (the columns of the paper's return tables)."""
    return {
        key: mean_return(values, confidence=confidence, method=method, seed=seed) for key, values in returns.items()
    }


def moving_average(values: ArrayLike, window: int, *, partial: bool = True) -> np.ndarray:
    """Trailing moving average: entry ``t`` is the mean of ``values[max(0, t - window + 1) : t + 1]``.

    With ``partial=False`` the first ``window - 1`` entries, whose window is
    not full yet, are NaN instead of means over fewer values.
    """
    if window < 1:
        raise ConfigError(f"window must be >= 1, got {window}")
    arr = np.asarray(values, dtype=np.float64)
    if arr.ndim != 1:
        raise ConfigError(f"values must be 1-D, got shape {arr.shape}")
    csum = np.concatenate([[0.0], np.cumsum(arr)])
    ends = np.arange(1, arr.size + 1)
    starts = np.maximum(0, ends - window)
    out = (csum[ends] - csum[starts]) / (ends - starts)
    if not partial:
        out[: min(window - 1, arr.size)] = np.nan
    return out


def episodes_to_target(returns: ArrayLike, target: float, *, window: int = 100) -> int | None:
    """Number of training episodes until the run counts as solved, or ``None`` if it never does.

    Solved at episode ``n`` (1-based) means: ``n >= window`` and the mean return
    of episodes ``n - window + 1 .. n`` is ``>= target``. The count includes the
    ``window`` episodes of the averaging window (some report ``n - window``).
    ``window=1`` gives the first episode whose own return reaches the target.
    """
    avg = moving_average(as_1d(returns, "returns"), window, partial=False)
    hits = np.flatnonzero(avg >= target)  # NaN (incomplete window) compares False
    return int(hits[0]) + 1 if hits.size else None


def steps_to_target(eval_steps: ArrayLike, eval_scores: ArrayLike, target: float) -> int | None:
    """The first evaluation step whose score is ``>= target`` (Algorithm 1's stopping rule), or ``None``."""
    steps = as_1d(eval_steps, "eval_steps")
    scores = as_1d(eval_scores, "eval_scores")
    if steps.shape != scores.shape:
        raise ConfigError(f"eval_steps and eval_scores differ in length ({steps.size} vs {scores.size})")
    if np.any(np.diff(steps) < 0):
        raise ConfigError("eval_steps must be non-decreasing")
    hits = np.flatnonzero(scores >= target)
    return int(steps[hits[0]]) if hits.size else None


@dataclass(frozen=True)
class LearningCurve:
    """Per-episode statistics of several runs' (smoothed) return curves."""

    #: 1-based episode numbers
    episodes: np.ndarray
    mean: np.ndarray
    std: np.ndarray
    #: pointwise t-interval of the mean
    low: np.ndarray
    high: np.ndarray
    #: number of runs contributing at each episode
    n: np.ndarray
    confidence: float
    window: int
    pad: str

    def to_dict(self) -> dict[str, Any]:
        def listed(a: np.ndarray) -> list[float | None]:
            return [finite_or_none(v) for v in a]

        return {
            "episodes": self.episodes.tolist(),
            "mean": listed(self.mean),
            "std": listed(self.std),
            "low": listed(self.low),
            "high": listed(self.high),
            "n": self.n.tolist(),
            "confidence": self.confidence,
            "window": self.window,
            "pad": self.pad,
        }


def learning_curve(
    curves: Sequence[ArrayLike],
    *,
    window: int = 1,
    pad: Literal["last", "nan"] = "last",
    length: int | None = None,
    confidence: float = 0.95,
) -> LearningCurve:
    """Mean, standard deviation and pointwise CI over runs of per-episode returns (the paper's learning-curve figures).

    Each run's returns are first smoothed with :func:`moving_average`
    (``window=1``: unsmoothed). Runs stop at different episodes because training
    ends when the target is reached; ``pad`` says how a shorter run counts after
    its end: ``"last"`` carries its final smoothed value forward (a solved run
    is taken to stay solved), ``"nan"`` drops it from later episodes (the mean
    then describes only the runs still training). ``length`` truncates or
    extends the curves (default: the longest run).
    """
    check_confidence(confidence)
    if pad not in ("last", "nan"):
        raise ConfigError(f"pad must be 'last' or 'nan', got {pad!r}")
    runs = [moving_average(as_1d(c, "curve"), window) for c in curves]
    if not runs:
        raise ConfigError("learning_curve needs at least one run")
    length = max(r.size for r in runs) if length is None else length
    if length < 1:
        raise ConfigError(f"length must be >= 1, got {length}")
    table = np.full((len(runs), length), np.nan)
    for i, r in enumerate(runs):
        k = min(r.size, length)
        table[i, :k] = r[:k]
        if pad == "last":
            table[i, k:] = r[k - 1]
    n = np.sum(~np.isnan(table), axis=0)
    from scipy import stats

    mean = _nanmean(table)
    std = _nanstd(table, n)
    t = np.where(n > 1, stats.t.ppf((1.0 + confidence) / 2.0, np.maximum(n - 1, 1)), np.nan)
    half = t * std / np.sqrt(np.maximum(n, 1))
    return LearningCurve(
        episodes=np.arange(1, length + 1),
        mean=mean,
        std=std,
        low=mean - half,
        high=mean + half,
        n=n,
        confidence=confidence,
        window=window,
        pad=pad,
    )


def _nanmean(table: np.ndarray) -> np.ndarray:
    # np.nanmean warns on all-NaN columns; these are episodes no run reached
    n = np.sum(~np.isnan(table), axis=0)
    total = np.nansum(table, axis=0)
    return np.where(n > 0, total / np.maximum(n, 1), np.nan)


def _nanstd(table: np.ndarray, n: np.ndarray) -> np.ndarray:
    """Sample standard deviation (ddof=1) per column; NaN where fewer than two runs contribute."""
    mean = _nanmean(table)
    sq = np.nansum((table - mean) ** 2, axis=0)
    return np.where(n > 1, np.sqrt(sq / np.maximum(n - 1, 1)), np.nan)
