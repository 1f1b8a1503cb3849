"""A minimal batched DQN loop on CartPole-v0: how fast the workload can go on this machine.

Not resilbench: no interference, no frame histories kept per episode, no
per-member random streams, no checks. It does the same arithmetic as the
harness's DQN workload (:mod:`benchmarks.throughput`) for ``S`` seeds at once:
CartPole-v0 physics vectorised over members in numpy, the last 4 frames
stacked into a 16-d state, epsilon-greedy acting, a uniform replay per member,
an MLP 16-32-32-2 per member as stacked weights (``torch.baddbmm``), Huber TD
loss, fused Adam with weight decay 1e-4, Polyak ``tau = 5e-3`` after every
gradient step, batch 32, one gradient step per env step. The gap between it and
the harness is what the harness's generality costs.
"""

from __future__ import annotations

import math
import time
from typing import Any

import numpy as np

from benchmarks.throughput import LEARNING_STARTS, WARMUP_STEPS, StepClock, rates

# CartPole-v0 (gymnasium classic_control/cartpole.py, Euler integration, 200-step limit)
GRAVITY, CART_MASS, POLE_MASS, HALF_LENGTH, FORCE, DT = 9.8, 1.0, 0.1, 0.5, 10.0, 0.02
X_LIMIT, THETA_LIMIT, MAX_STEPS = 2.4, 12 * 2 * math.pi / 360, 200
FRAMES, HIDDEN, BATCH, GAMMA, TAU, LR, WEIGHT_DECAY = 4, 32, 32, 0.99, 5e-3, 5e-4, 1e-4


class BatchedCartPole:
    """``n`` CartPole-v0 envs stepped as arrays; an ended env resets in the same step."""

    def __init__(self, n: int, rng: np.random.Generator) -> None:
        self.n, self.rng = n, rng
        self.state = rng.uniform(-0.05, 0.05, (n, 4))
        self.t = np.zeros(n, dtype=np.int64)

    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Returns (final frames, terminated, done, next frames after resets)."""
        x, x_dot, theta, theta_dot = self.state.T
        force = np.where(actions == 1, FORCE, -FORCE)
        cos, sin = np.cos(theta), np.sin(theta)
        total = CART_MASS + POLE_MASS
        temp = (force + POLE_MASS * HALF_LENGTH * theta_dot**2 * sin) / total
        theta_acc = (GRAVITY * sin - cos * temp) / (HALF_LENGTH * (4.0 / 3.0 - POLE_MASS * cos**2 / total))
        x_acc = temp - POLE_MASS * HALF_LENGTH * theta_acc * cos / total
        self.state = np.stack([x + DT * x_dot, x_dot + DT * x_acc, theta + DT * theta_dot, theta_dot + DT * theta_acc], 1)
        self.t += 1
        final = self.state.copy()
        terminated = (np.abs(self.state[:, 0]) > X_LIMIT) | (np.abs(self.state[:, 2]) > THETA_LIMIT)
        done = terminated | (self.t >= MAX_STEPS)
        if done.any():
            self.state[done] = self.rng.uniform(-0.05, 0.05, (int(done.sum()), 4))
            self.t[done] = 0
        return final, terminated, done, self.state


def minimal_throughput(n_seeds: int, steps: int, *, learning_starts: int = LEARNING_STARTS, buffer_size: int = 100_000,
                       warmup: int = WARMUP_STEPS) -> dict[str, Any]:
    """Time ``steps`` lockstep steps of the minimal loop; return aggregate env-steps/s (steady state as ours)."""
    import torch
    from torch.nn import functional as F

    torch.set_num_threads(1)
    s = n_seeds
    rng = np.random.default_rng(0)
    gen = torch.Generator().manual_seed(0)
    sizes = [FRAMES * 4, HIDDEN, HIDDEN, 2]
    params = []
    for a, b in zip(sizes[:-1], sizes[1:]):
        bound = 1 / math.sqrt(a)
        params += [torch.empty(s, a, b).uniform_(-bound, bound, generator=gen).requires_grad_(),
                   torch.empty(s, 1, b).uniform_(-bound, bound, generator=gen).requires_grad_()]
    target = [p.detach().clone() for p in params]
    optimizer = torch.optim.Adam(params, lr=LR, weight_decay=WEIGHT_DECAY, fused=True)

    def q(weights: list[torch.Tensor], x: torch.Tensor) -> torch.Tensor:
        for i in range(0, len(weights), 2):
            x = torch.baddbmm(weights[i + 1], x, weights[i])
            if i + 2 < len(weights):
                x = torch.relu(x)
        return x

    # steps <= capacity never overwrite, so a ring of min(steps, capacity) samples the same way
    cap = min(buffer_size, steps)
    states = np.zeros((s, cap, FRAMES * 4), dtype=np.float32)
    next_states = np.zeros_like(states)
    actions_buf = np.zeros((s, cap), dtype=np.int64)
    rewards_buf = np.ones((s, cap), dtype=np.float32)
    terminated_buf = np.zeros((s, cap), dtype=np.float32)
    members = np.arange(s)[:, None]

    env = BatchedCartPole(s, rng)
    stack = np.repeat(env.state[:, None].astype(np.float32), FRAMES, axis=1)  # (S, M, 4)
    clock = StepClock(warmup)
    started = time.perf_counter()
    for t in range(steps):
        state = stack.reshape(s, -1)
        with torch.inference_mode():
            greedy = q(params, torch.from_numpy(state)[:, None])[:, 0].argmax(-1).numpy()
        eps = max(0.01, 1.0 - t / 10_000)
        actions = np.where(rng.random(s) < eps, rng.integers(0, 2, s), greedy)
        final, terminated, done, frames = env.step(actions)
        successor = np.concatenate([stack[:, 1:], final[:, None].astype(np.float32)], axis=1)
        slot = t % cap
        states[:, slot], next_states[:, slot] = state, successor.reshape(s, -1)
        actions_buf[:, slot], terminated_buf[:, slot] = actions, terminated
        stack = successor
        if done.any():
            stack[done] = frames[done, None].astype(np.float32)
        if t + 1 >= learning_starts:
            idx = rng.integers(0, min(t + 1, cap), (s, BATCH))
            x, x_next = torch.from_numpy(states[members, idx]), torch.from_numpy(next_states[members, idx])
            a = torch.from_numpy(actions_buf[members, idx])
            r, term = torch.from_numpy(rewards_buf[members, idx]), torch.from_numpy(terminated_buf[members, idx])
            with torch.no_grad():
                y = r + GAMMA * (1 - term) * q(target, x_next).max(-1).values
            q_taken = q(params, x).gather(-1, a[..., None])[..., 0]
            loss = F.huber_loss(q_taken, y, reduction="none").mean(1).sum()
            optimizer.zero_grad(set_to_none=False)
            loss.backward()
            optimizer.step()
            with torch.no_grad():
                for kept, trained in zip(target, params):
                    kept.lerp_(trained, TAU)
        clock(t + 1)
    ended = time.perf_counter()
    return {"agent": "minimal-dqn", "seeds": s, "steps_per_seed": steps, **rates(started, clock, ended, steps, s)}
