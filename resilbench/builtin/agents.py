"""Built-in agents, registered through the public `register_agents` hook.

Importing this module imports neither torch nor the agent code: entry points
are lazy ``"module:attr"`` strings. Docs: ``docs/agents/``.
"""

from __future__ import annotations

from resilbench import hookimpl
from resilbench.registry import AgentSpec

_DQN = "resilbench.agents.dqn"
_CF = "resilbench.agents.classifier"
_CIQ = "resilbench.agents.ciq"

#: (id, entry point, description, uses_labels, predicts_labels)
_AGENTS = [
    ("dqn-v0", f"{_DQN}:DQNAgent", "DQN with soft target updates (Mnih et al. 2015; appendix B)", False, False),
    ("ddqn-v0", f"{_DQN}:DDQNAgent", "Double DQN (van Hasselt et al. 2016)", False, False),
    ("dueling-v0", f"{_DQN}:DuelingAgent", "Double DQN with a dueling head (Wang et al. 2016)", False, False),
    (
        "per-v0",
        f"{_DQN}:PERAgent",
        "Double DQN with prioritized replay, alpha 0.6, beta 0.4 (Schaul et al. 2016)",
        False,
        False,
    ),
    (
        "noisynet-v0",
        f"{_CF}:NoisyNetAgent",
        "NoisyNet DQN fed the label of a joint interference classifier (appendix D)",
        True,
        True,
    ),
    (
        "dqn-cf-v0",
        f"{_CF}:DQNCFAgent",
        "DQN on the state and its interference label, from a joint classifier at test",
        True,
        True,
    ),
    (
        "dqn-cf2h-v0",
        f"{_CF}:DQNCF2HAgent",
        "DQN-CF with two Q heads switched by the interference label (appendix D)",
        True,
        True,
    ),
    (
        "dqn-sa-v0",
        f"{_CF}:DQNSAAgent",
        "DQN with safe actions: holds the last clean action while interfered",
        True,
        True,
    ),
    ("ciq-v0", f"{_CIQ}:CIQAgent", "Causal inference Q-network (Yang et al. 2022, Eq. 3)", True, True),
    (
        "ciq-b1-v0",
        f"{_CIQ}:CIQB1Agent",
        "CIQ ablation B1: no labels concatenated in the causal inference state",
        True,
        True,
    ),
    ("ciq-b2-v0", f"{_CIQ}:CIQB2Agent", "CIQ ablation B2: no theta_3 network (one Q head)", True, True),
    ("ciq-b3-v0", f"{_CIQ}:CIQB3Agent", "CIQ ablation B3: no ground-truth labels in training", False, True),
]


@hookimpl
def register_agents(register) -> None:
    for agent_id, entry_point, description, uses_labels, predicts_labels in _AGENTS:
        register(
            AgentSpec(
                agent_id,
                entry_point,
                description,
                uses_labels=uses_labels,
                predicts_labels=predicts_labels,
                multi_interference=False,
                batched=True,
                discrete_actions=True,
                requires=("torch",),
            )
        )
