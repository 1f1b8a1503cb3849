"""Aggregate scores over runs and tasks with stratified bootstrap intervals (Agarwal et al., 2021, "rliable").

The data contract is rliable's: ``{algorithm: array (runs x tasks)}``, where
a run is one training seed and a task one test condition (an environment, or
an environment at one interference type and level). Scores should be
normalised with constants fixed in advance, or adding an algorithm changes the
conclusions.

- IQM: the 25 % trimmed mean of all ``runs x tasks`` scores;
- median and mean: of the per-task means over runs;
- probability of improvement ``P(X > Y)``: per task, the probability that a
  random run of X beats a random run of Y (ties count one half), averaged
  over tasks.

Intervals are percentile intervals of a *stratified* bootstrap: each
replicate resamples the runs of every task independently, with replacement.

Two backends compute them. ``"numpy"`` (default) is our own implementation:
seeded, vectorised, and always available. ``"rliable"`` calls the rliable
library, when it is installed and importable, for cross-checking. The point
estimates of both are identical; the intervals agree up to bootstrap noise.
The default is ours so that a result does not depend on which optional
package happens to be installed.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Iterator, Mapping, Sequence
from typing import Any, Literal

import numpy as np
from numpy.typing import ArrayLike

from resilbench.errors import ConfigError, MissingExtraError
from resilbench.metrics.intervals import (
    Estimate,
    bootstrap,
    check_confidence,
    chunk_sizes,
    percentile_interval,
    resample_columns,
)

Backend = Literal["numpy", "rliable"]


def _trim_mean(x: np.ndarray) -> np.ndarray:
    from scipy import stats

    return stats.trim_mean(x.reshape(*x.shape[:-2], -1), proportiontocut=0.25, axis=-1)


def _median(x: np.ndarray) -> np.ndarray:
    return np.median(np.mean(x, axis=-2), axis=-1)


def _mean(x: np.ndarray) -> np.ndarray:
    return np.mean(np.mean(x, axis=-2), axis=-1)


#: aggregate functions over the last two axes ``(runs, tasks)``; leading axes are bootstrap replicates
AGGREGATES: dict[str, Callable[[np.ndarray], np.ndarray]] = {"iqm": _trim_mean, "median": _median, "mean": _mean}


def as_scores(scores: ArrayLike, name: str = "scores") -> np.ndarray:
    """``scores`` as a float array ``(runs, tasks)``; a 1-D array is one task."""
    arr = np.asarray(scores, dtype=np.float64)
    if arr.ndim == 1:
        arr = arr[:, None]
    if arr.ndim != 2 or arr.size == 0:
        raise ConfigError(f"{name} must be a non-empty (runs x tasks) array, got shape {arr.shape}")
    if np.isnan(arr).any():
        raise ConfigError(f"{name} contains NaN")
    return arr


def iqm(scores: ArrayLike) -> float:
    """Interquartile mean: the mean of the middle 50 % of all ``runs x tasks`` scores."""
    return float(_trim_mean(as_scores(scores)))


def median(scores: ArrayLike) -> float:
    """Median over tasks of the per-task mean over runs."""
    return float(_median(as_scores(scores)))


def mean(scores: ArrayLike) -> float:
    """Mean over tasks of the per-task mean over runs."""
    return float(_mean(as_scores(scores)))


def _improvement(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """P(X > Y) + P(X = Y) / 2 per task, averaged over tasks; x ``(..., n, T)``, y ``(..., m, T)``."""
    xs, ys = x[..., :, None, :], y[..., None, :, :]
    wins = (xs > ys).astype(np.float64) + 0.5 * (xs == ys)
    return np.mean(np.mean(wins, axis=(-3, -2)), axis=-1)


def probability_of_improvement(scores_x: ArrayLike, scores_y: ArrayLike) -> float:
    """Average probability of improvement of X over Y: mean over tasks of P(X_task > Y_task).

    Per task this is the Mann-Whitney U statistic of X divided by ``n_x * n_y``.
    """
    x, y = as_scores(scores_x, "scores_x"), as_scores(scores_y, "scores_y")
    if x.shape[1] != y.shape[1]:
        raise ConfigError(f"scores_x and scores_y must cover the same tasks, got {x.shape[1]} and {y.shape[1]}")
    return float(_improvement(x, y))


def stratified_bootstrap(
    scores: ArrayLike, statistic: Callable[[np.ndarray], np.ndarray], *, reps: int = 10_000, seed: int = 0
) -> np.ndarray:
    """``reps`` values of ``statistic`` on stratified resamples of ``scores`` (runs x tasks).

    Each resample draws the runs of every task with replacement, independently
    per task. ``statistic`` maps ``(k, runs, tasks)`` to ``(k,)`` (see
    :data:`AGGREGATES`). Resamples come from ``numpy.random.default_rng(seed)``.
    """
    return bootstrap(as_scores(scores), statistic, reps=reps, seed=seed)


@contextlib.contextmanager
def _global_numpy_seed(seed: int) -> Iterator[None]:
    # rliable 1.2 draws its bootstrap indices from numpy's global RNG (np.random.choice) and
    # ignores its random_state argument; seed that, and leave the caller's global state as it was.
    state = np.random.get_state()
    np.random.seed(seed)
    try:
        yield
    finally:
        np.random.set_state(state)


def _rliable() -> tuple[Any, Any]:
    try:
        from rliable import library, metrics
    except Exception as exc:  # rliable 1.2 + arch 7 fail at import with pandas 3 (TypeError), not only ImportError
        raise MissingExtraError(
            f"backend='rliable' needs a working rliable (pip install 'resilbench[stats]'); importing it failed: "
            f"{type(exc).__name__}: {exc}"
        ) from exc
    return library, metrics


def _check(reps: int, confidence: float, backend: str) -> None:
    if reps < 1:
        raise ConfigError(f"reps must be >= 1, got {reps}")
    check_confidence(confidence)
    if backend not in ("numpy", "rliable"):
        raise ConfigError(f"backend must be 'numpy' or 'rliable', got {backend!r}")


def aggregate_estimates(
    score_dict: Mapping[str, ArrayLike],
    *,
    metrics: Sequence[str] = ("iqm", "median", "mean"),
    reps: int = 10_000,
    confidence: float = 0.95,
    seed: int = 0,
    backend: Backend = "numpy",
) -> dict[str, dict[str, Estimate]]:
    """Point estimates and stratified-bootstrap percentile intervals of aggregate metrics.

    ``score_dict`` is ``{algorithm: (runs x tasks)}``; returns
    ``{algorithm: {metric: Estimate}}`` for ``metrics`` among ``"iqm"``,
    ``"median"``, ``"mean"``. Every algorithm is resampled from ``seed`` (its
    interval does not depend on the other algorithms or on their order) and
    all its metrics share the same resamples.
    """
    _check(reps, confidence, backend)
    unknown = [m for m in metrics if m not in AGGREGATES]
    if unknown or not metrics:
        raise ConfigError(f"unknown metrics {unknown}; choose from {sorted(AGGREGATES)}")
    arrays = {alg: as_scores(s, f"scores of {alg!r}") for alg, s in score_dict.items()}

    def stat(x: np.ndarray) -> np.ndarray:
        return np.stack([AGGREGATES[m](x) for m in metrics], axis=-1)

    out: dict[str, dict[str, Estimate]] = {}
    for alg, arr in arrays.items():
        if backend == "numpy":
            points = stat(arr)
            boot = stratified_bootstrap(arr, stat, reps=reps, seed=seed)
            bounds = [percentile_interval(boot[:, j], confidence) for j in range(len(metrics))]
            method = "stratified-bootstrap"
        else:
            library, _ = _rliable()
            with _global_numpy_seed(seed):
                point_d, interval_d = library.get_interval_estimates(
                    {alg: arr}, stat, reps=reps, confidence_interval_size=confidence
                )
            points = np.asarray(point_d[alg])
            bounds = [(float(interval_d[alg][0, j]), float(interval_d[alg][1, j])) for j in range(len(metrics))]
            method = "stratified-bootstrap (rliable)"
        out[alg] = {
            m: Estimate(float(points[j]), bounds[j][0], bounds[j][1], confidence, arr.shape[0], method)
            for j, m in enumerate(metrics)
        }
    return out


def probability_of_improvement_estimate(
    scores_x: ArrayLike,
    scores_y: ArrayLike,
    *,
    reps: int = 10_000,
    confidence: float = 0.95,
    seed: int = 0,
    backend: Backend = "numpy",
) -> Estimate:
    """:func:`probability_of_improvement` with a stratified-bootstrap interval.

    Each replicate resamples the runs of X and of Y independently within every
    task. The estimate's ``n`` counts the runs of both.
    """
    _check(reps, confidence, backend)
    x, y = as_scores(scores_x, "scores_x"), as_scores(scores_y, "scores_y")
    if x.shape[1] != y.shape[1]:
        raise ConfigError(f"scores_x and scores_y must cover the same tasks, got {x.shape[1]} and {y.shape[1]}")
    point = float(_improvement(x, y))
    n = x.shape[0] + y.shape[0]
    if backend == "rliable":
        library, metrics = _rliable()
        with _global_numpy_seed(seed):
            _, interval_d = library.get_interval_estimates(
                {"x,y": [x, y]},
                lambda a, b: np.array([metrics.probability_of_improvement(a, b)]),
                reps=reps,
                confidence_interval_size=confidence,
            )
        low, high = float(interval_d["x,y"][0, 0]), float(interval_d["x,y"][1, 0])
        return Estimate(point, low, high, confidence, n, "stratified-bootstrap (rliable)")
    rng = np.random.default_rng(seed)
    per_rep = x.shape[0] * y.shape[0] * x.shape[1]  # the pairwise comparison dominates memory
    boot = np.concatenate(
        [_improvement(resample_columns(rng, x, r), resample_columns(rng, y, r)) for r in chunk_sizes(reps, per_rep)]
    )
    low, high = percentile_interval(boot, confidence)
    return Estimate(point, low, high, confidence, n, "stratified-bootstrap")
