"""The same training workload in stable-baselines3 DQN, for the side-by-side ratio.

Matched to :mod:`benchmarks.throughput`: CartPole-v0 behind resilbench's own
:class:`~resilbench.interference.wrappers.InterferenceWrapper` (20% i.i.d.
black-out, so both pay for the interference), the 4 last frames stacked with
reset padding and flattened to a 16-d state (what our MLP encoder sees), an MLP
16-32-32-2, Adam lr 5e-4 with weight decay 1e-4, Huber loss, batch 32, buffer
1e5, one gradient step per env step (``train_freq=1``, ``gradient_steps=1``),
Polyak ``tau = 5e-3`` every step, and the same ``learning_starts``. One env,
one seed: stable-baselines3 trains one model per process.

Install with ``pip install -e '.[bench]'`` (``stable-baselines3==2.9.2``).
"""

from __future__ import annotations

import time
from typing import Any

from benchmarks.throughput import ENV_ID, INTERFERENCE, LEARNING_STARTS, LEVEL, WARMUP_STEPS, StepClock, rates

SB3_VERSION = "2.9.2"


def available() -> bool:
    try:
        import stable_baselines3  # noqa: F401
    except ImportError:
        return False
    return True


def make_env(seed: int = 0) -> Any:
    from gymnasium.wrappers import FlattenObservation, FrameStackObservation

    from resilbench.make import make_env as make_interfered

    env = make_interfered(ENV_ID, INTERFERENCE, LEVEL, seed=seed)
    return FlattenObservation(FrameStackObservation(env, 4, padding_type="reset"))


def _clock_callback(clock: StepClock) -> Any:
    from stable_baselines3.common.callbacks import BaseCallback

    class Clock(BaseCallback):
        def _on_step(self) -> bool:
            clock(self.num_timesteps)
            return True

    return Clock()


def sb3_throughput(steps: int, *, learning_starts: int = LEARNING_STARTS, seed: int = 0,
                   warmup: int = WARMUP_STEPS) -> dict[str, Any]:
    """Time ``model.learn(steps)`` of stable-baselines3 DQN on the matched workload (steady state as ours)."""
    import torch
    from stable_baselines3 import DQN

    torch.set_num_threads(1)  # as for resilbench: faster for this size on CPU, and the same for both
    model = DQN(
        "MlpPolicy",
        make_env(seed),
        learning_rate=5e-4,
        buffer_size=100_000,
        learning_starts=learning_starts,
        batch_size=32,
        tau=5e-3,
        gamma=0.99,
        train_freq=1,
        gradient_steps=1,
        target_update_interval=1,
        exploration_initial_eps=1.0,
        exploration_final_eps=0.01,
        exploration_fraction=min(1.0, 10_000 / steps),  # eps reaches 0.01 after 10k steps, as ours does
        policy_kwargs={"net_arch": [32, 32], "optimizer_kwargs": {"weight_decay": 1e-4}},
        seed=seed,
        device="cpu",
        verbose=0,
    )
    parameters = sum(p.numel() for p in model.q_net.parameters())
    clock = StepClock(warmup)
    started = time.perf_counter()
    model.learn(total_timesteps=steps, callback=_clock_callback(clock))
    ended = time.perf_counter()
    return {
        "agent": "sb3-dqn",
        "seeds": 1,
        "steps_per_seed": steps,
        "gradient_steps_per_seed": int(model._n_updates),
        **rates(started, clock, ended, steps, 1),
        "network": {"parameters_per_member": parameters, "hidden": [32, 32], "batch_size": 32,
                    "buffer_size": 100_000, "train_freq": 1, "learning_starts": learning_starts},
    }
