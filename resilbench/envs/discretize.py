"""Discrete action sets for continuous-control tasks, so that DQN-family agents can run them.

A continuous task registered for DQN agents carries its discretisation in its
spec kwargs (``kwargs={"discretize": "bins3"}``), so a result names the action
set it was obtained with; ``discretize=None`` gives back the raw continuous env.
Two schemes, for a ``Box`` action space with finite bounds ``[low, high]`` of
``d`` dimensions:

``binsK``
    ``K >= 2`` evenly spaced values per dimension from ``low`` to ``high``, all
    combinations: ``K**d`` actions (``bins3``: ``{low, mid, high}`` per
    dimension). Good for small ``d``; capped at :data:`MAX_ACTIONS`.
``axes``
    The centre of the box, and each single dimension pushed to its ``low`` or
    ``high`` end with the others at the centre: ``2d + 1`` actions (zero and
    +-1 per dimension on a ``[-1, 1]`` box). Grows linearly, for large ``d``.

Action ``0`` is always the all-low corner for ``binsK`` and the centre for ``axes``.
"""

from __future__ import annotations

import itertools
import re
from collections.abc import Mapping
from typing import TYPE_CHECKING, Any

import gymnasium as gym
import numpy as np

from resilbench.errors import ConfigError

if TYPE_CHECKING:
    from resilbench.registry import EnvSpec

#: the most actions a ``binsK`` scheme may make (a Q-head this wide learns slowly)
MAX_ACTIONS = 1024

_BINS = re.compile(r"^bins(\d+)$")
_SCHEMES_HELP = (
    "'binsK' (K >= 2 values per action dimension, e.g. 'bins3'), 'axes' (centre and +-1 on each axis) or None"
)


def action_table(scheme: str, space: gym.spaces.Box) -> np.ndarray:
    """The continuous actions ``(n, d)`` float32 that discrete actions ``0..n-1`` stand for."""
    if not isinstance(space, gym.spaces.Box) or len(space.shape) != 1:
        raise ConfigError(f"discretize={scheme!r} needs a one-dimensional Box action space, got {space}")
    low, high = space.low.astype(np.float64), space.high.astype(np.float64)
    if not (np.all(np.isfinite(low)) and np.all(np.isfinite(high))):
        raise ConfigError(f"discretize={scheme!r} needs finite action bounds, got low={low} high={high}")
    d = space.shape[0]
    match = _BINS.match(scheme)
    if match:
        k = int(match.group(1))
        if k < 2:
            raise ConfigError(f"discretize={scheme!r}: need at least 2 values per dimension")
        if k**d > MAX_ACTIONS:
            raise ConfigError(
                f"discretize={scheme!r} makes {k}**{d} = {k**d} actions (more than {MAX_ACTIONS}); "
                f"use -e discretize=axes ({2 * d + 1} actions) or fewer bins"
            )
        values = [np.linspace(low[i], high[i], k) for i in range(d)]
        table = np.array(list(itertools.product(*values)))
    elif scheme == "axes":
        centre = (low + high) / 2
        rows = [centre]
        for i in range(d):
            for end in (low[i], high[i]):
                row = centre.copy()
                row[i] = end
                rows.append(row)
        table = np.array(rows)
    else:
        raise ConfigError(f"unknown discretize={scheme!r}: use {_SCHEMES_HELP}")
    return table.astype(space.dtype)


class DiscretizeAction(gym.ActionWrapper, gym.utils.RecordConstructorArgs):
    """Expose a continuous-action env through a ``Discrete`` action space (see the module docstring)."""

    def __init__(self, env: gym.Env, scheme: str) -> None:
        gym.utils.RecordConstructorArgs.__init__(self, scheme=scheme)
        gym.ActionWrapper.__init__(self, env)
        self.scheme = scheme
        self.table = action_table(scheme, env.action_space)
        self.table.flags.writeable = False
        self.action_space = gym.spaces.Discrete(len(self.table))

    def action(self, action: Any) -> np.ndarray:
        # A copy: envs may keep or modify the action array they are given.
        return self.table[int(action)].copy()


def discretize(env: gym.Env, scheme: str | None) -> gym.Env:
    """Wrap ``env`` with :class:`DiscretizeAction`, or return it unchanged for ``None`` / ``"none"``."""
    if scheme is None or (isinstance(scheme, str) and scheme.lower() == "none"):
        return env
    if not isinstance(scheme, str):
        raise ConfigError(f"discretize must be a string or None, got {scheme!r}: use {_SCHEMES_HELP}")
    return DiscretizeAction(env, scheme)


def require_discrete(spec: EnvSpec, env_options: Mapping[str, Any] | None = None) -> None:
    """Raise :class:`ConfigError` unless ``spec`` (made with ``env_options`` overriding its kwargs) has discrete actions.

    For agents that need a ``Discrete`` action space: the message names the
    ``discretize`` option that fixes it.
    """
    options = {**spec.kwargs, **(env_options or {})}
    scheme = options.get("discretize")
    raw = scheme is None or (isinstance(scheme, str) and scheme.lower() == "none")
    if "discretize" in spec.kwargs and raw:
        raise ConfigError(
            f"{spec.id} has continuous actions without discretize and this agent needs discrete ones: "
            f"pass -e discretize=bins3 (3 values per action dimension) or -e discretize=axes (centre and +-1 per axis)"
        )
    if spec.action_space != "discrete" and "discretize" not in spec.kwargs:
        raise ConfigError(
            f"{spec.id} has continuous actions and this agent needs discrete ones; it has no discretize option: "
            "wrap the env with resilbench.envs.discretize.DiscretizeAction"
        )
