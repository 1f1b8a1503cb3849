"""The attack target the harness attaches to gradient-based interference.

FGSM, PGD and the adaptive attack perturb the *current frame* ``x_t``; the
agent's Q-values depend on the whole state ``s'_t``. This target completes each
attacked frame with the env's frame history (kept by the harness) and evaluates
the attacked agent's own Q-network in test mode (predicted labels, as an
attacker without access to the labels would face it), member by member.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from resilbench.agents.base import Agent
from resilbench.harness.history import History


class AgentAttackTarget:
    """``target(obs, env_index, first, soft_switch=False) -> Q`` for env ``k`` = member ``k``."""

    def __init__(self, agent: Agent, history: History) -> None:
        self.agent = agent
        self.history = history

    def __call__(self, obs: Any, env_index: np.ndarray, first: np.ndarray, soft_switch: bool = False) -> Any:
        states = self.history.peek(obs, np.asarray(env_index), np.asarray(first))
        # one state per member: (S', 1, M, *frame) -> (S', A)
        q = self.agent.q_values(states[:, None], None, members=list(np.asarray(env_index)), soft_switch=soft_switch)
        return q[:, 0]
