"""Batched DQN-family agents and CIQ (Yang et al., AAAI 2022); docs in ``docs/agents/``.

- :mod:`~resilbench.agents.base`: the :class:`~resilbench.agents.base.Agent` interface;
- :mod:`~resilbench.agents.dqn`: DQN, DDQN, dueling, prioritized replay, and the shared update rule;
- :mod:`~resilbench.agents.classifier`: DQN-CF, DQN-CF2H, DQN-SA, NoisyNet;
- :mod:`~resilbench.agents.ciq`: CIQ and its ablations B1-B3;
- :mod:`~resilbench.agents.nn`, :mod:`~resilbench.agents.replay`, :mod:`~resilbench.agents.rng`:
  batched layers, replay buffers and per-member random streams;
- :mod:`~resilbench.agents.config`, :mod:`~resilbench.agents.factory`,
  :mod:`~resilbench.agents.checkpoint`: options, ``make_agent``, safetensors checkpoints.

Importing this package imports nothing heavy; the modules above load torch.
"""
