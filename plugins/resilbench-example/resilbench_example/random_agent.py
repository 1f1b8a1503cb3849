"""Uniform random actions: an agent written against resilbench's public interface."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from resilbench.agents.base import ActOutput, Agent


class RandomAgent(Agent):
    @dataclass
    class Config:
        """The random agent has no options."""

    def __init__(self, observation_space: Any, action_space: Any, *, seeds: Sequence[int], frame_stack: int,
                 config: Any = None, num_interference_types: int = 1) -> None:
        self.config = config if isinstance(config, self.Config) else self.Config(**(config or {}))
        self.n_members = len(seeds)
        self.num_actions = int(action_space.n)
        self.rngs = [np.random.default_rng(seed) for seed in seeds]

    def act(self, states: np.ndarray, labels: np.ndarray | None, *, explore: bool) -> ActOutput:
        actions = np.array([rng.integers(self.num_actions) for rng in self.rngs], dtype=np.int64)
        return ActOutput(actions=actions, q_values=np.zeros((self.n_members, self.num_actions), dtype=np.float32))

    def observe(self, states, labels, actions, rewards, next_states, next_labels, terminated) -> Mapping[str, np.ndarray]:
        return {}

    def q_values(self, states: Any, labels: Any | None = None, *, members: Sequence[int] | None = None,
                 soft_switch: bool = False) -> torch.Tensor:
        states = torch.as_tensor(states, dtype=torch.float32)
        # All actions are worth the same; the product keeps the output attached to the input's graph.
        return torch.zeros(*states.shape[:2], self.num_actions) + 0.0 * states.flatten(2).sum(-1, keepdim=True)

    def state_dict(self) -> dict[str, Any]:
        return {}

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        pass
