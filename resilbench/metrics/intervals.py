"""Point estimates with confidence intervals, shared by every metric.

Each metric that averages over items (episodes, states, seeds) reports an
:class:`Estimate`: the point value, a two-sided confidence interval, how many
items it rests on and how the interval was made, so a result file says exactly
what its error bars mean.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
from numpy.typing import ArrayLike

from resilbench.errors import ConfigError

IntervalMethod = Literal["t", "bootstrap"]


def finite_or_none(value: float) -> float | None:
    """``value`` as a float, or ``None`` when it is NaN or infinite (strict JSON has neither)."""
    value = float(value)
    return value if math.isfinite(value) else None


@dataclass(frozen=True)
class Estimate:
    """A point estimate and its two-sided confidence interval ``[low, high]``.

    ``low`` and ``high`` are NaN when the interval is undefined (one item for a
    t-interval); :meth:`to_dict` writes them as ``None``.
    """

    value: float
    low: float
    high: float
    #: coverage of the interval, e.g. 0.95
    confidence: float
    #: number of items (episodes, states, runs) the estimate averages over
    n: int
    #: how the interval was made: "t", "bootstrap" (percentile) or "stratified-bootstrap"
    method: str

    def to_dict(self) -> dict[str, Any]:
        return {
            "value": finite_or_none(self.value),
            "low": finite_or_none(self.low),
            "high": finite_or_none(self.high),
            "confidence": self.confidence,
            "n": self.n,
            "method": self.method,
        }


def check_confidence(confidence: float) -> None:
    if not 0.0 < confidence < 1.0:
        raise ConfigError(f"confidence must be in (0, 1), got {confidence}")


def as_1d(values: ArrayLike, name: str) -> np.ndarray:
    """``values`` as a non-empty 1-D float array without NaNs, or a ConfigError."""
    arr = np.asarray(values, dtype=np.float64)
    if arr.ndim != 1:
        raise ConfigError(f"{name} must be 1-D, got shape {arr.shape}")
    if arr.size == 0:
        raise ConfigError(f"{name} is empty")
    if np.isnan(arr).any():
        raise ConfigError(f"{name} contains NaN")
    return arr


def percentile_interval(boot: np.ndarray, confidence: float) -> tuple[float, float]:
    """The percentile bootstrap interval: the (1-c)/2 and (1+c)/2 quantiles of the bootstrap values."""
    alpha = (1.0 - confidence) / 2.0
    low, high = np.quantile(boot, [alpha, 1.0 - alpha])
    return float(low), float(high)


#: elements per vectorised bootstrap chunk: a function of the input sizes only, so results do not depend on the machine
CHUNK_ELEMENTS = 2**22


def chunk_sizes(reps: int, per_rep: int) -> Iterator[int]:
    """Split ``reps`` replicates into chunks of about :data:`CHUNK_ELEMENTS` elements."""
    size = max(1, CHUNK_ELEMENTS // max(1, per_rep))
    for start in range(0, reps, size):
        yield min(size, reps - start)


def resample_columns(rng: np.random.Generator, values: np.ndarray, reps: int) -> np.ndarray:
    """``reps`` resamples ``(reps, n, k)`` of ``values (n, k)``: rows drawn with replacement within each column.

    With columns as tasks this is the stratified bootstrap of rliable; with one
    column it is the ordinary bootstrap.
    """
    n, k = values.shape
    idx = rng.integers(0, n, size=(reps, n, k))
    return values[idx, np.arange(k)]


def bootstrap(values: np.ndarray, statistic: Callable[[np.ndarray], np.ndarray], *, reps: int, seed: int) -> np.ndarray:
    """``reps`` bootstrap replicates of ``statistic``, resampling rows within each column of ``values (n, k)``.

    ``statistic`` maps a chunk of resamples ``(r, n, k)`` to ``(r,)``.
    Resamples come from ``numpy.random.default_rng(seed)``.
    """
    if reps < 1:
        raise ConfigError(f"reps must be >= 1, got {reps}")
    rng = np.random.default_rng(seed)
    return np.concatenate([statistic(resample_columns(rng, values, r)) for r in chunk_sizes(reps, values.size)])


def mean_interval(
    values: ArrayLike,
    *,
    confidence: float = 0.95,
    method: IntervalMethod = "t",
    reps: int = 10_000,
    seed: int = 0,
) -> Estimate:
    """Mean of ``values`` with a confidence interval.

    ``method="t"``: Student-t interval ``mean +- t_{(1+c)/2, n-1} * s / sqrt(n)``
    (``s`` the sample standard deviation); undefined (NaN bounds) for one value.
    ``method="bootstrap"``: percentile bootstrap of the mean with ``reps``
    resamples from ``numpy.random.default_rng(seed)``.
    """
    check_confidence(confidence)
    arr = as_1d(values, "values")
    n = arr.size
    mean = float(arr.mean())
    if method == "t":
        if n < 2:
            return Estimate(mean, math.nan, math.nan, confidence, n, "t")
        from scipy import stats

        half = float(stats.t.ppf((1.0 + confidence) / 2.0, n - 1) * arr.std(ddof=1) / math.sqrt(n))
        return Estimate(mean, mean - half, mean + half, confidence, n, "t")
    if method == "bootstrap":
        boot = bootstrap(arr[:, None], lambda x: x.mean(axis=(-2, -1)), reps=reps, seed=seed)
        low, high = percentile_interval(boot, confidence)
        return Estimate(mean, low, high, confidence, n, "bootstrap")
    raise ConfigError(f"unknown interval method {method!r}; use 't' or 'bootstrap'")
