"""Built-in agents, registered through the public `register_agents` hook.

Importing this module imports neither torch nor the agent code: entry points
are lazy ``"module:attr"`` strings. Docs: ``docs/agents/``.

Each agent's flags (``AgentSpec.FLAGS``: ``uses_labels``, ``predicts_labels``,
``multi_interference``, ``batched``, ``discrete_actions``) are declared here, on
its spec, and only here; a flag left out takes the default documented on
:class:`~resilbench.registry.AgentSpec`. The classes read them from the spec,
and tests check the docs table and the classes' behaviour against them.

``switch`` (CLEVER-Q's validity, see ``AgentSpec.switch``) is declared here
too: ``"relaxed"`` for every agent whose Q-values switch on its predicted
label (a label input, two heads, a treatment), ``"hard"`` for DQN-SA, whose
action rule holds the last clean action on a predicted label and has no soft
form; ``tests/test_agents_registered.py`` checks each declaration against the class.
"""

from __future__ import annotations

from typing import Any

from resilbench.hookspecs import hookimpl
from resilbench.registry import AgentSpec

_DQN = "resilbench.agents.dqn"
_CF = "resilbench.agents.classifier"
_CIQ = "resilbench.agents.ciq"
_VAE = "resilbench.agents.vae"
_DVRL = "resilbench.agents.dvrl"


def _agent(agent_id: str, entry_point: str, description: str, **flags: Any) -> AgentSpec:
    return AgentSpec(agent_id, entry_point, description, requires=("torch",), **flags)


#: the true labels in training (``uses_labels``) and a label predictor (``predicts_labels``) whose label the
#: Q-values switch on, with its soft relaxation (``switch``)
_LABELLED = {"uses_labels": True, "predicts_labels": True, "switch": "relaxed"}

AGENTS = (
    _agent("dqn-v0", f"{_DQN}:DQNAgent", "DQN with soft target updates (Mnih et al. 2015; appendix B)"),
    _agent("ddqn-v0", f"{_DQN}:DDQNAgent", "Double DQN (van Hasselt et al. 2016)"),
    _agent("dueling-v0", f"{_DQN}:DuelingAgent", "Double DQN with a dueling head (Wang et al. 2016)"),
    _agent("dqn-matched-v0", "resilbench.agents.matched:MatchedDQNAgent",
           "DQN with two hidden layers as wide as it takes to have CIQ's parameter count (within 5%)"),
    _agent("per-v0", f"{_DQN}:PERAgent", "Double DQN with prioritized replay, alpha 0.6, beta 0.4 (Schaul et al. 2016)"),
    _agent("per-v1", "resilbench.agents.prioritized:AnnealedPERAgent",
           "Double DQN with prioritized replay, beta annealed from 0.4 to 1 (Schaul et al. 2016)"),
    _agent(
        "noisynet-v0",
        f"{_CF}:NoisyNetAgent",
        "NoisyNet DQN fed the label of a joint interference classifier (appendix D)",
        **_LABELLED,
    ),
    _agent(
        "dqn-cf-v0",
        f"{_CF}:DQNCFAgent",
        "DQN on the state and its interference label, from a joint classifier at test",
        **_LABELLED,
    ),
    _agent(
        "dqn-cf2h-v0",
        f"{_CF}:DQNCF2HAgent",
        "DQN-CF with two Q heads switched by the interference label (appendix D)",
        **_LABELLED,
    ),
    _agent(
        "dqn-sa-v0",
        f"{_CF}:DQNSAAgent",
        "DQN with safe actions: holds the last clean action while interfered",
        **_LABELLED | {"switch": "hard"},
    ),
    _agent("ciq-v0", f"{_CIQ}:CIQAgent", "Causal inference Q-network (Yang et al. 2022, Eq. 3)", **_LABELLED),
    _agent(
        "ciq-b1-v0",
        f"{_CIQ}:CIQB1Agent",
        "CIQ ablation B1: no labels concatenated in the causal inference state",
        **_LABELLED,
    ),
    _agent(
        "ciq-b1-v1",
        f"{_CIQ}:CIQB1NoSwitchAgent",
        "CIQ ablation B1 as appendix D defines it: the label head shapes z, decisions use no label and no switch",
        uses_labels=True,
        predicts_labels=True,
    ),
    _agent("ciq-b2-v0", f"{_CIQ}:CIQB2Agent", "CIQ ablation B2: no theta_3 network (one Q head)", **_LABELLED),
    _agent(
        "ciq-b3-v0",
        f"{_CIQ}:CIQB3Agent",
        "CIQ ablation B3: no ground-truth labels in training",
        uses_labels=False,
        predicts_labels=True,
        switch="relaxed",
    ),
    _agent(
        "ciq-mi-v0",
        "resilbench.agents.ciq_mi:CIQMIAgent",
        "CIQ with multi-interference: a clean/interfered head, a decoder per type, a Q head per type (appendix E)",
        multi_interference=True,
        **_LABELLED,
    ),
    _agent(
        "ciq-t-v0",
        "resilbench.agents.ciq_t:CIQTAgent",
        "CIQ whose label predictor sees consecutive latents, so it can flag frozen frames (beyond the paper)",
        **_LABELLED,
    ),
    _agent(
        "vciq-v0",
        "resilbench.agents.vciq:VCIQAgent",
        "Variational CIQ: CEVAE latents (label as treatment) in CIQ's switched Q-network (appendix B)",
        **_LABELLED,
    ),
    _agent("dqn-vae-v0", f"{_VAE}:DQNVAEAgent", "DQN on the latent means of a VAE of every interfered frame (App. D)"),
    _agent("cevae-q-v0", f"{_VAE}:CEVAEQAgent", "Q-network on CEVAE latents, the label as treatment (appendix D)",
           **_LABELLED),
    _agent("dvrlq-v0", f"{_DVRL}:DVRLQAgent",
           "Deep variational RL (Igl et al. 2018): a particle-filter belief, trained by the DQN loss (Sec. 4.2)"),
    _agent("dvrlq-cf-v0", f"{_DVRL}:DVRLQCFAgent", "DVRLQ with an interference classifier on its belief (Sec. 4.2)",
           **_LABELLED),
    _agent("dvrlq-cf-v1", f"{_DVRL}:DVRLQCFV1Agent",
           "DVRLQ-CF that shows the evasion attack its classifier's logit (trained exactly as v0)", **_LABELLED),
)


@hookimpl
def register_agents(register) -> None:
    for spec in AGENTS:
        register(spec)
