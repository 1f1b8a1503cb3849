"""Training throughput of the real harness loop: aggregate env-steps/s, learning included.

The workload is the paper's CartPole-v0 protocol (Env1) with its training
interference, 20% i.i.d. black-out, cut to a fixed number of env steps:
:func:`resilbench.harness.train.train` (Algorithm 1) runs ``S`` members (seeds)
in one batched model over a vector env of ``S`` sub-envs (as ``make_vector_env`` builds it), with
``learning_starts`` small so that nearly every step includes one gradient step
per member (``train_freq = 1``). Periodic evaluation and the early stop are off,
so every configuration does the same work per member-step. Agent hyperparameters
are the env's appendix-B defaults (MLP 2x32 on 4 stacked 4-d frames, batch 32,
buffer 1e5).

Only the training loop is timed: building the agent and the vector env is
setup, as building the model is for stable-baselines3 (``sb3_baseline``).
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable
from typing import Any

import numpy as np

#: the paper's Env1 and its training interference (protocol ciq-aaai22-v1)
ENV_ID = "cartpole-v0"
INTERFERENCE = "blackout"
LEVEL = 0.2
#: env steps per member before the first gradient step: small, so the timing is of learning
LEARNING_STARTS = 100
#: steps left out of the steady-state rate (see :func:`harness_throughput`)
WARMUP_STEPS = 300


def fixed_steps_protocol(steps: int) -> Any:
    """ciq-aaai22-v1 with training cut to exactly ``steps`` env steps per member and no evaluation."""
    from resilbench.harness.protocol import get_protocol

    return dataclasses.replace(
        get_protocol("ciq-aaai22-v1"),
        id="bench-fixed-steps",
        max_train_episodes=10**9,
        max_train_steps=steps,
        eval_every_steps=10**9,
    )


@dataclasses.dataclass
class Workload:
    """A built agent, its training env and what ``train`` needs: everything but the timed loop."""

    agent: Any
    env: Any
    seeds: list[int]
    uses_labels: bool
    frame_stack: int
    protocol: Any

    def train(self, on_step: Callable[[int], None] | None = None) -> list[Any]:
        """``train`` as ``resilbench run --quiet`` calls it: no target, a progress callback that draws nothing."""
        from resilbench.harness.progress import Progress
        from resilbench.harness.train import train

        n = len(self.seeds)
        with Progress(False, total=0, label="train", unit="episodes") as bar:

            def progress(step: int, stats: dict[str, Any]) -> None:
                bar.update(step, stats)
                if on_step is not None:
                    on_step(step)

            return train(self.agent, self.uses_labels, self.env, self.seeds, self.protocol, None, self.frame_stack,
                         lambda agent, rows: np.zeros(len(rows)), on_step=progress)


def build_workload(agent_id: str, n_seeds: int, steps: int, *, interference: str | None = INTERFERENCE,
                   level: float = LEVEL, learning_starts: int = LEARNING_STARTS, env_id: str = ENV_ID,
                   options: dict[str, Any] | None = None, env_options: dict[str, Any] | None = None,
                   frame_stack: int | None = None) -> Workload:
    """Agent ``agent_id`` with ``n_seeds`` members on ``env_id`` (CartPole-v0), as ``resilbench run`` builds them.

    ``options`` are further agent options (``-o``), beside ``learning_starts``; ``env_options`` the env's
    (``-e``); ``frame_stack`` replaces the env's number of stacked frames (``M``).
    """
    import gymnasium as gym
    import torch

    from resilbench import plugins
    from resilbench.agents.factory import make_agent
    from resilbench.make import make_vector_env

    torch.set_num_threads(1)  # what the harness sets: one thread is fastest for these small models
    spec = plugins.agents().get(agent_id)
    env_spec = plugins.envs().get(env_id)
    if frame_stack is not None:
        env_spec = dataclasses.replace(env_spec, frame_stack=frame_stack)
    seeds = list(range(n_seeds))
    agent = make_agent(spec, env_spec, seeds, {"learning_starts": learning_starts, **(options or {})},
                       env_options=env_options)
    env = make_vector_env(env_id, n_seeds, interference=interference, level=level, seeds=seeds,
                          autoreset=gym.vector.AutoresetMode.SAME_STEP, env_options=env_options)
    return Workload(agent, env, seeds, spec.uses_labels, env_spec.frame_stack, fixed_steps_protocol(steps))


class StepClock:
    """The time at which env step ``warmup`` ended, read from a per-step callback."""

    def __init__(self, warmup: int) -> None:
        self.warmup, self.at = warmup, None

    def __call__(self, step: int) -> None:
        if step == self.warmup:
            self.at = time.perf_counter()


def rates(started: float, clock: StepClock, ended: float, steps: int, n_seeds: int) -> dict[str, float]:
    """Whole-run and steady-state (after ``clock.warmup`` steps) aggregate env-steps/s."""
    out = {"seconds": ended - started, "env_steps_per_s_whole_run": n_seeds * steps / (ended - started)}
    steady = steps - clock.warmup
    out["env_steps_per_s"] = n_seeds * steady / (ended - clock.at) if clock.at is not None and steady > 0 else out["env_steps_per_s_whole_run"]
    out["warmup_steps"] = clock.warmup if clock.at is not None else 0
    return out


def harness_throughput(agent_id: str, n_seeds: int, steps: int, *, learning_starts: int = LEARNING_STARTS,
                       warmup: int = WARMUP_STEPS, **workload: Any) -> dict[str, Any]:
    """Time ``steps`` lockstep env steps of training; return aggregate env-steps/s (all members).

    ``env_steps_per_s`` leaves out the first ``warmup`` steps: they pay one-time costs
    (the first touch of the replay's memory, torch's first calls) that a real run of
    tens of thousands of steps amortises; the whole-run rate is reported beside it.
    ``workload`` goes to :func:`build_workload` (``env_id``, ``env_options``, ``frame_stack``, ...).
    """
    work = build_workload(agent_id, n_seeds, steps, learning_starts=learning_starts, **workload)
    return {"agent": agent_id, **timed_training(work, steps, warmup)}


def timed_training(work: Workload, steps: int, warmup: int) -> dict[str, Any]:
    """Train ``work`` for its ``steps`` env steps per member, timed; close its env; the rates and the network."""
    n_seeds = len(work.seeds)
    clock = StepClock(warmup)
    started = time.perf_counter()
    logs = work.train(on_step=clock)
    ended = time.perf_counter()
    work.env.close()
    env_steps = sum(log.env_steps for log in logs)
    assert env_steps == n_seeds * steps, (env_steps, n_seeds, steps)  # every member ran the whole budget
    return {
        "seeds": n_seeds,
        "steps_per_seed": steps,
        "gradient_steps_per_seed": int(work.agent.updates),
        **rates(started, clock, ended, steps, n_seeds),
        "network": network_description(work.agent),
    }


def network_description(agent: Any) -> dict[str, Any]:
    """Trained parameters per member and the config fields that set the workload's size."""
    cfg = agent.config
    per_member = int(sum(p[0].numel() for p in agent.model.parameters() if p.requires_grad))
    return {
        "parameters_per_member": per_member,
        "hidden": list(cfg.hidden),
        "batch_size": cfg.batch_size,
        "buffer_size": cfg.buffer_size,
        "train_freq": cfg.train_freq,
        "learning_starts": cfg.learning_starts,
    }
