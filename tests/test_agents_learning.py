"""End-to-end training on clean CartPole-v0 through a tiny loop of this file's own.

- a member trained inside a batch equals the same seed trained alone (fast);
- the same seeds give the same actions and losses (fast);
- dqn, ddqn and ciq solve CartPole-v0 (slow: ``pytest -m slow``).

The loop mirrors the harness's contract: the agent gets whole stacked states
(padded with the episode's first frame), the true successor at episode ends,
``terminated`` without truncation, and ``begin_episode`` at every reset.
"""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium.vector import AutoresetMode, SyncVectorEnv

from resilbench.agents.factory import make_agent

M = 4  # CartPole's frame stack (appendix B)
FAST = {"learning_starts": 50, "eps_decay_steps": 200, "buffer_size": 1000}


def cartpole_envs(seeds):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # CartPole-v0 is "out of date": it is the paper's env
        envs = SyncVectorEnv([lambda: gym.make("CartPole-v0") for _ in seeds], autoreset_mode=AutoresetMode.SAME_STEP)
    return envs


class CartPoleLoop:
    """Steps ``S`` CartPole-v0 envs (env ``k`` seeded with member ``k``'s seed) for an agent."""

    def __init__(self, agent, seeds):
        self.agent, self.n = agent, len(seeds)
        self.envs = cartpole_envs(seeds)
        obs, _ = self.envs.reset(seed=list(seeds))
        self.states = np.repeat(obs[:, None], M, axis=1)
        self.labels = np.zeros((self.n, M), np.int64)  # clean env: every frame is uninterfered
        self.episodes = np.zeros(self.n, np.int64)
        agent.begin_episode(np.ones(self.n, bool))

    def step(self):
        out = self.agent.act(self.states, self.labels, explore=True)
        obs, reward, terminated, truncated, info = self.envs.step(out.actions)
        done = terminated | truncated
        frame = obs.copy()
        if done.any():
            frame[done] = np.stack(info["final_obs"][done])
        next_states = np.concatenate([self.states[:, 1:], frame[:, None]], axis=1)
        metrics = self.agent.observe(
            self.states, self.labels, out.actions, reward, next_states, self.labels, terminated
        )
        self.states = next_states
        if done.any():
            self.states[done] = obs[done][:, None]
            self.episodes += done
            self.agent.begin_episode(done)
        return out, metrics

    def run(self, steps):
        actions, losses = [], []
        for _ in range(steps):
            out, metrics = self.step()
            actions.append(out.actions)
            losses.append(metrics.get("losses/td", np.full(self.n, np.nan)))
        return np.stack(actions), np.stack(losses)


def cartpole_agent(agent_id, seeds, **options):
    return make_agent(agent_id, "cartpole-v0", seeds, options)


def member_weights(agent, k):
    return {name: t[k] for name, t in agent.model.state_dict().items()}


@pytest.mark.parametrize("agent_id", ["dqn-v0", "per-v0", "noisynet-v0", "ciq-v0"])
def test_a_member_trained_in_a_batch_equals_the_seed_trained_alone(agent_id):
    steps = 300
    alone = cartpole_agent(agent_id, [3], **FAST)
    actions_alone, losses_alone = CartPoleLoop(alone, [3]).run(steps)
    batch = cartpole_agent(agent_id, [0, 1, 2, 3], **FAST)
    actions_batch, losses_batch = CartPoleLoop(batch, [0, 1, 2, 3]).run(steps)
    np.testing.assert_array_equal(actions_batch[:, 3], actions_alone[:, 0])
    np.testing.assert_array_equal(losses_batch[:, 3], losses_alone[:, 0])
    for name, weight in member_weights(alone, 0).items():
        assert torch.equal(member_weights(batch, 3)[name], weight), name
    assert not np.array_equal(actions_batch[:, 2], actions_batch[:, 3])  # members do differ


@pytest.mark.parametrize("agent_id", ["ddqn-v0", "dqn-sa-v0", "ciq-v0"])
def test_same_seeds_give_the_same_run(agent_id):
    runs = [CartPoleLoop(cartpole_agent(agent_id, [5, 6], **FAST), [5, 6]).run(200) for _ in range(2)]
    np.testing.assert_array_equal(runs[0][0], runs[1][0])
    np.testing.assert_array_equal(runs[0][1], runs[1][1])
    other = CartPoleLoop(cartpole_agent(agent_id, [7, 6], **FAST), [7, 6]).run(200)
    np.testing.assert_array_equal(other[0][:, 1], runs[0][0][:, 1])  # member 1's run ignores member 0's seed


# ----------------------------------------------------------------------------- solving CartPole (slow)

TARGET, EVAL_EPISODES, MAX_EPISODES, EVAL_EVERY = 195.0, 100, 400, 250


def greedy_returns(agent, members, episodes=EVAL_EPISODES, seed=10_000):
    """Mean greedy (test-mode: predicted labels) return of each member over ``episodes`` fresh episodes."""
    s = len(members)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        env = gym.make_vec("CartPole-v0", num_envs=s * episodes, vectorization_mode="vector_entry_point")
    obs, _ = env.reset(seed=seed)
    states = np.repeat(obs[:, None], M, axis=1)
    total, alive = np.zeros(s * episodes), np.ones(s * episodes, bool)
    while alive.any():
        with torch.no_grad():
            q = agent.q_values(torch.from_numpy(states.reshape(s, episodes, M, -1)), None, members=members)
        obs, reward, terminated, truncated, _ = env.step(q.argmax(-1).reshape(-1).numpy())
        total += reward * alive
        alive &= ~(terminated | truncated)
        states = np.concatenate([states[:, 1:], obs[:, None]], axis=1)
    env.close()
    return total.reshape(s, episodes).mean(axis=1)


def episodes_to_solve(agent_id, seeds):
    """Training episodes after which each member's greedy policy first averages >= 195 (None: not within 400)."""
    agent = cartpole_agent(agent_id, seeds)
    loop = CartPoleLoop(agent, seeds)
    solved = [None] * len(seeds)
    step = 0
    while any(s is None for s in solved) and loop.episodes.min() < MAX_EPISODES:
        loop.step()
        step += 1
        if step % EVAL_EVERY == 0:
            todo = [k for k, s in enumerate(solved) if s is None and loop.episodes[k] <= MAX_EPISODES]
            for k, score in zip(todo, greedy_returns(agent, todo), strict=True):
                if score >= TARGET:
                    solved[k] = int(loop.episodes[k])
    return solved


@pytest.mark.slow
@pytest.mark.parametrize("agent_id", ["dqn-v0", "ddqn-v0", "ciq-v0"])
def test_agent_solves_clean_cartpole(agent_id):
    solved = episodes_to_solve(agent_id, [0, 1, 2, 3, 4])
    print(f"{agent_id}: episodes to solve per seed {solved}")
    assert sum(s is not None for s in solved) >= 4, solved
