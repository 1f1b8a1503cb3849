"""AC-Rate, the action correction rate of Section 4.4 (Table 1).

Over an episode of length ``T``,

    R_Act = (1/T) * sum_{t=0}^{T-1} 1{a_t == a*_t}

where ``a_t`` is the action the agent took on the interfered observations and
``a*_t`` the action it would have taken on the clean ones. Results call it
"AC-Rate" (key ``ac_rate``), never "ACR", which in the certified-robustness
literature means average certified radius.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from resilbench.errors import ConfigError
from resilbench.metrics.intervals import Estimate, IntervalMethod, finite_or_none, mean_interval


@dataclass(frozen=True)
class ACRate:
    """AC-Rate per episode, their mean, and the rate pooled over all steps."""

    #: (n_episodes,) R_Act of each episode
    per_episode: np.ndarray
    #: mean of the per-episode rates (each episode weighs the same, as in the paper's per-episode definition)
    mean: Estimate
    #: matches / steps over all episodes (long episodes weigh more)
    pooled: float
    #: matches / steps over the interfered steps only; None if ``interfered`` was not given
    interfered_only: float | None
    n_steps: int
    n_interfered: int | None

    def to_dict(self) -> dict[str, Any]:
        return {
            "ac_rate": self.mean.to_dict(),
            "ac_rate_pooled": self.pooled,
            "ac_rate_interfered": finite_or_none(self.interfered_only) if self.interfered_only is not None else None,
            "per_episode": self.per_episode.tolist(),
            "n_episodes": int(self.per_episode.size),
            "n_steps": self.n_steps,
            "n_interfered": self.n_interfered,
        }


def _episodes(values: ArrayLike | Sequence[ArrayLike], name: str) -> list[np.ndarray]:
    """One 1-D array (one episode), a 2-D array (one episode per row) or a sequence of 1-D arrays."""
    if isinstance(values, Sequence) and len(values) > 0 and np.ndim(values[0]) > 0:
        episodes = [np.asarray(v) for v in values]  # ragged episodes
    else:
        arr = np.asarray(values)
        if arr.ndim not in (1, 2):
            raise ConfigError(f"{name} must be one episode (1-D) or a list of episodes, got shape {arr.shape}")
        episodes = [arr] if arr.ndim == 1 else list(arr)
    for ep in episodes:
        if ep.ndim != 1:
            raise ConfigError(f"each episode of {name} must be 1-D, got shape {ep.shape}")
    if not episodes:
        raise ConfigError(f"{name} has no episodes")
    return episodes


def greedy_actions(q_values: ArrayLike) -> np.ndarray:
    """``argmax_a Q`` per row of ``(T, A)`` Q-values (ties: the lowest index, like ``torch.argmax``)."""
    q = np.asarray(q_values)
    if q.ndim != 2:
        raise ConfigError(f"q_values must be (T, A), got shape {q.shape}")
    return q.argmax(axis=1)


def ac_rate(
    actions: ArrayLike | Sequence[ArrayLike],
    clean_actions: ArrayLike | Sequence[ArrayLike],
    *,
    interfered: ArrayLike | Sequence[ArrayLike] | None = None,
    confidence: float = 0.95,
    interval: IntervalMethod = "t",
) -> ACRate:
    """AC-Rate (Section 4.4): how often the action on interfered input equals the action on clean input.

    ``actions[e][t]`` is ``a_t`` (taken on the interfered state ``s'_t``) and
    ``clean_actions[e][t]`` is ``a*_t`` (the same agent, same step, fed the
    clean state ``s_t``), for episodes ``e``; pass one 1-D array for a single
    episode. ``interfered`` (same layout, bool) additionally gives the rate on
    interfered steps only: at low interference levels most steps are clean
    and match trivially, which inflates the paper's all-steps rate.
    The interval is over episodes.
    """
    taken = _episodes(actions, "actions")
    clean = _episodes(clean_actions, "clean_actions")
    if len(taken) != len(clean) or any(a.shape != c.shape for a, c in zip(taken, clean, strict=False)):
        raise ConfigError("actions and clean_actions must have the same episodes and lengths")
    if any(a.size == 0 for a in taken):
        raise ConfigError("an episode has no steps")
    matches = [np.asarray(a == c) for a, c in zip(taken, clean, strict=True)]
    per_episode = np.array([m.mean() for m in matches])
    n_steps = sum(m.size for m in matches)
    pooled = float(sum(m.sum() for m in matches) / n_steps)

    interfered_only: float | None = None
    n_interfered: int | None = None
    if interfered is not None:
        flags = [f.astype(bool) for f in _episodes(interfered, "interfered")]
        if len(flags) != len(matches) or any(f.shape != m.shape for f, m in zip(flags, matches, strict=False)):
            raise ConfigError("interfered must have the same episodes and lengths as actions")
        n_interfered = int(sum(f.sum() for f in flags))
        hits = sum(int(m[f].sum()) for m, f in zip(matches, flags, strict=True))
        interfered_only = hits / n_interfered if n_interfered else float("nan")

    return ACRate(
        per_episode=per_episode,
        mean=mean_interval(per_episode, confidence=confidence, method=interval),
        pooled=pooled,
        interfered_only=interfered_only,
        n_steps=n_steps,
        n_interfered=n_interfered,
    )
