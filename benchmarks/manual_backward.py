"""What autograd costs in a DQN gradient step: the step by hand, with the kernels autograd calls, side by side.

    python -m benchmarks.manual_backward                    # 1 and 64 seeds, 5 interleaved rounds
    python -m benchmarks.manual_backward --seeds 1 --rounds 3 --updates 200 --out FILE.json

Issue #18 asks for a last factor on CartPole (dqn at 1 seed at least 2.5x
stable-baselines3, at 64 seeds 40x) with every number bit-identical. A faster
kernel would change the summation order, so this measures the one saving that
keeps every bit: the autograd engine itself. :func:`manual_update` is
``DQNAgent.update`` for the plain MLP Q-network (``dqn-v0``: no dueling, noise,
label inputs or priorities) with the backward pass written out, calling the same
ATen kernels in the same order as autograd's formulas for ``baddbmm``, ``relu``,
``gather``, ``huber_loss`` and ``mean`` (and ``+=`` into the flat gradient, as
autograd's gradient accumulation does). Two agents with the same seeds are
updated on the same batches, one each way: their parameters, Adam moments,
target networks and reported losses must stay bitwise equal (checked after
every round; a mismatch stops the benchmark), and the time of each is taken in
interleaved rounds in one process, so both see the same load.

This is a measurement, not a code path of the agents: ``docs/performance.md``
records what it found and why the agents do not use it.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

from benchmarks import context
from resilbench.agents.losses import bootstrap_target, td_loss

HUBER = 0  # at::Reduction::None


def build(n_seeds: int, warm_transitions: int = 200) -> tuple[Any, Any]:
    """Two ``dqn`` agents with the same seeds and the same replay contents (random CartPole-shaped transitions)."""
    from resilbench.agents.factory import make_agent

    agents = [make_agent("dqn", "cartpole-v0", list(range(n_seeds))) for _ in range(2)]
    rng = np.random.default_rng(0)
    m = agents[0].frame_stack
    for _ in range(warm_transitions):
        states = rng.normal(size=(n_seeds, m, 4)).astype(np.float32)
        next_states = np.concatenate([states[:, 1:], rng.normal(size=(n_seeds, 1, 4)).astype(np.float32)], axis=1)
        labels = (rng.random((n_seeds, m)) < 0.2).astype(np.int64)
        step = (states, labels, rng.integers(0, 2, n_seeds), np.ones(n_seeds, np.float32), next_states,
                np.roll(labels, -1, axis=1), rng.random(n_seeds) < 0.05)
        for agent in agents:
            agent.replay.add(*step)
    return agents[0], agents[1]


def manual_update(agent: Any, batch: Any) -> dict[str, np.ndarray]:
    """``agent.update(batch)`` for a plain MLP Q-network, the backward pass written out (bitwise the same)."""
    cfg = agent.config
    if cfg.loss != "huber" or cfg.double or batch.weights is not None or agent._noise_size:
        raise ValueError("manual_update covers dqn-v0's update only (Huber loss, no double Q, priorities or noise)")
    model = agent.model
    layers = [*model.body._modules["layers"]._modules.values(), model.head]
    with torch.no_grad():
        states, actions = agent._tensor(batch.states), agent._tensor(batch.actions)
        x = states.reshape(states.shape[0], states.shape[1], -1)
        inputs = [x]  # each layer's input: the state, then the ReLU outputs
        for layer in layers[:-1]:
            inputs.append(torch.relu(torch.baddbmm(layer.bias, inputs[-1], layer.weight)))
        q = torch.baddbmm(layers[-1].bias, inputs[-1], layers[-1].weight)
        index = actions[..., None]
        q_taken = q.gather(-1, index).squeeze(-1)
        q_next = agent.target_model.q(agent._tensor(batch.next_states))
        target = bootstrap_target(agent._tensor(batch.rewards), agent._tensor(batch.terminated), q_next, cfg.gamma)
        per_sample = td_loss(q_taken, target, cfg.loss)
        loss_td = per_sample.mean(dim=1)

        # backward of loss_td.sum(): SumBackward, MeanBackward, HuberLossBackward, GatherBackward, then per layer
        # BaddbmmBackward (bias: the sum over the broadcast axis; weight: input^T @ grad; input: grad @ weight^T)
        # and ReluBackward (threshold_backward on the layer's output)
        grad = torch.ones_like(loss_td)[:, None].expand(per_sample.shape) / per_sample.shape[1]
        grad = torch.ops.aten.huber_loss_backward(grad, q_taken, target, HUBER, 1.0)
        grad = torch.zeros_like(q).scatter_add_(-1, index, grad[..., None])
        agent._flat.grad.zero_()
        for i in range(len(layers) - 1, -1, -1):
            layer = layers[i]
            layer.bias.grad += grad.sum(1, keepdim=True)
            layer.weight.grad += torch.bmm(inputs[i].transpose(1, 2), grad)
            if i:
                grad = torch.ops.aten.threshold_backward(torch.bmm(grad, layer.weight.transpose(1, 2)), inputs[i], 0)
        agent.optimizer.step()
        agent._target_flat.lerp_(agent._flat, cfg.tau)
    agent.updates += 1
    return {"losses/td": loss_td.numpy(), "charts/q_taken": q_taken.mean(dim=1).numpy()}


def _same(a: Any, b: Any) -> bool:
    mine, theirs = a.optimizer.state, b.optimizer.state
    return (torch.equal(a._flat, b._flat) and torch.equal(a._target_flat, b._target_flat)
            and all(torch.equal(mine[k], theirs[k]) for k in mine))


def measure(n_seeds: int, rounds: int, updates: int) -> dict[str, Any]:
    """Time ``rounds`` interleaved rounds of ``updates`` gradient steps each way; check bitwise equality after each."""
    torch.set_num_threads(1)
    auto, manual = build(n_seeds)
    batches = [auto.replay.sample(auto.streams["replay"].uniform((auto.config.batch_size,))) for _ in range(updates)]
    for batch in batches[: min(50, updates)]:  # warm-up, and the first check of the reported numbers
        reported, mine = auto.update(batch), manual_update(manual, batch)
        if not all(np.array_equal(reported[k], mine[k]) for k in mine):
            raise AssertionError(f"{n_seeds} seeds: the hand-written step reports other losses than autograd's")
    times: dict[str, list[float]] = {"autograd": [], "manual": []}
    ways = {"autograd": auto.update, "manual": lambda batch: manual_update(manual, batch)}
    for r in range(rounds):
        for name, step in ways.items():
            started = time.perf_counter()
            for batch in batches:
                step(batch)
            times[name].append((time.perf_counter() - started) / len(batches) * 1e6)
        if not _same(auto, manual):
            raise AssertionError(f"{n_seeds} seeds: parameters differ from autograd's after round {r + 1}")
    ratios = [a / m for a, m in zip(times["autograd"], times["manual"], strict=True)]
    return {"seeds": n_seeds, "updates_per_round": updates, "us_per_update": times,
            "median_us": {k: statistics.median(v) for k, v in times.items()},
            "autograd_over_manual": statistics.median(ratios), "bitwise_equal": True}


def main(argv: list[str] | None = None) -> dict[str, Any]:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seeds", default="1,64", help="comma-separated batch sizes")
    p.add_argument("--rounds", type=int, default=5)
    p.add_argument("--updates", type=int, default=400, help="gradient steps per round and way")
    p.add_argument("--out", type=Path, default=None, help="JSON file to write")
    args = p.parse_args(argv)
    found = {"context": context.machine_context(), "points": []}
    for n in (int(s) for s in args.seeds.split(",")):
        point = measure(n, args.rounds, args.updates)
        found["points"].append(point)
        med = point["median_us"]
        print(f"dqn, {n} seeds: autograd {med['autograd']:.0f} us, by hand {med['manual']:.0f} us per update "
              f"({point['autograd_over_manual']:.2f}x), bitwise equal", flush=True)
    found["context"]["load_after"] = context.load()
    if args.out:
        args.out.write_text(json.dumps(found, indent=1) + "\n")
    return found


if __name__ == "__main__":
    main()
