"""What a white-box attack adds to an env step: FGSM and PGD over 1 and 64 envs.

Every frame is attacked (level 1.0) on CartPole-v0 with the agent's own
Q-network as the attack target, completed with each env's frame history, as
the harness attaches it (:class:`resilbench.harness.attack.AgentAttackTarget`).
The cost is the time of ``env.step`` with the attack minus without any
interference (same wrapper, same random actions), per step of all envs and per
attacked frame. PGD uses its defaults (10 steps, random start). FGSM is one
forward and one backward pass of the attacked network; PGD 10 steps is about
a dozen of each, plus scoring passes, so it costs roughly ten times more.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from benchmarks.throughput import ENV_ID


def _step_seconds(agent: Any, n_envs: int, interference: str | None, steps: int) -> float:
    """Seconds spent in ``env.step`` over ``steps`` steps of random actions."""
    import gymnasium as gym

    from resilbench.harness.attack import AgentAttackTarget
    from resilbench.harness.history import History
    from resilbench.make import make_vector_env

    seeds = list(range(n_envs))
    env = make_vector_env(ENV_ID, n_envs, interference=interference, level=None if interference is None else 1.0,
                          seeds=seeds, autoreset=gym.vector.AutoresetMode.SAME_STEP)
    space = env.single_observation_space
    history = History(n_envs, agent.frame_stack, space.shape, space.dtype)
    env.attach(AgentAttackTarget(agent, history))  # before reset: a reset frame is attacked too
    obs, info = env.reset(seed=seeds)
    everyone = np.arange(n_envs)
    history.start(everyone, obs, np.asarray(info["interference_label"]))
    rng = np.random.default_rng(0)
    spent = 0.0
    for _ in range(steps):
        actions = rng.integers(0, env.single_action_space.n, n_envs)
        started = time.perf_counter()
        obs, _, terminated, truncated, info = env.step(actions)
        spent += time.perf_counter() - started
        labels = np.asarray(info["interference_label"])
        done = np.logical_or(terminated, truncated)
        history.push(everyone, obs, labels)
        if done.any():
            history.start(np.flatnonzero(done), obs[done], labels[done])
    env.close()
    return spent


def attack_cost(attack: str, agent_id: str, n_envs: int, steps: int) -> dict[str, Any]:
    """Microseconds that ``attack`` adds per vector-env step and per attacked frame."""
    import torch

    from resilbench.agents.factory import make_agent

    torch.set_num_threads(1)
    agent = make_agent(agent_id, ENV_ID, list(range(n_envs)))
    baseline = _step_seconds(agent, n_envs, None, steps)
    attacked = _step_seconds(agent, n_envs, attack, steps)
    extra = max(attacked - baseline, 0.0)
    return {
        "attack": attack,
        "agent": agent_id,
        "envs": n_envs,
        "steps": steps,
        "step_us_clean": 1e6 * baseline / steps,
        "step_us_attacked": 1e6 * attacked / steps,
        "attack_us_per_step": 1e6 * extra / steps,
        "attack_us_per_frame": 1e6 * extra / (steps * n_envs),
    }
