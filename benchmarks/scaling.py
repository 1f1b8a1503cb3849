"""How training cost grows (issue #18): throughput and memory against seeds, frame-stack length and image size.

    python -m benchmarks.run --parts scaling                    # about 20 minutes on 2 cores
    python -m benchmarks.run --parts scaling --scaling-seeds 1,16,256 --scaling-axes seeds

Three axes, each point the real training loop of :mod:`benchmarks.throughput`
(20% black-out, one gradient step per env step after ``learning_starts``) in a
fresh process:

- **seeds** (members of one batched model): dqn and ciq on CartPole-v0 with
  1 to 256 seeds;
- **frame stack** ``M``: dqn and ciq on CartPole-v0 with ``M`` from 1 to 16, at
  1 seed and at 64 (the env's ``frame_stack`` replaced; the agents' networks
  grow with it as they do for any env);
- **image size**: dqn on a dm-control pixel task, ``-e size=S`` square RGB
  frames (the encoder's flattened width follows ``S``), a few seeds, and the
  vector env's own frames/s with random actions beside it.

Each point records aggregate env-steps/s after the warm-up, the process's
resident memory once the workload is built and its peak during training
(``ru_maxrss``), so the growth that training adds (replay, activations) is the
difference. :func:`plot` draws the three axes.
"""

from __future__ import annotations

import argparse
import os
import resource
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

SEEDS = (1, 4, 16, 64, 256)
FRAME_STACKS = (1, 2, 4, 8, 16)
FRAME_STACK_SEEDS = (1, 64)
IMAGE_SIZES = (32, 48, 64, 84, 128)
PIXEL_ENV = "dmc/cartpole-swingup-pixels-v0"
PIXEL_SEEDS = 4
AXES = ("seeds", "frame-stack", "image-size")


def _rss_mb() -> float:
    with open("/proc/self/statm", encoding="ascii") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20


def _peak_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # KiB on Linux


def _array_mb(obj: Any) -> float:
    """The numpy arrays an object holds, in MB (a replay's arrays grow as they are written)."""
    import numpy as np

    return sum(v.nbytes for v in vars(obj).values() if isinstance(v, np.ndarray)) / 2**20


def training_point(agent_id: str, n_seeds: int, steps: int, warmup: int, *, learning_starts: int = 100,
                   **workload: Any) -> dict[str, Any]:
    """One point: ``steps`` lockstep training steps of ``n_seeds`` members; rates and memory."""
    from benchmarks.throughput import build_workload, timed_training

    work = build_workload(agent_id, n_seeds, steps, learning_starts=learning_starts, **workload)
    built_mb = _rss_mb()
    return {"agent": agent_id, **timed_training(work, steps, warmup), "rss_built_mb": built_mb,
            "peak_rss_mb": _peak_rss_mb(), "replay_mb": _array_mb(work.agent.replay),
            **{k: v for k, v in workload.items() if k in ("frame_stack", "env_id", "env_options")}}


def env_rate(env_id: str, n_envs: int, steps: int, env_options: dict[str, Any]) -> dict[str, Any]:
    """Frames/s of the vector env alone (random actions, same-step autoreset, no interference)."""
    import gymnasium as gym
    import numpy as np

    from resilbench.make import make_vector_env

    env = make_vector_env(env_id, n_envs, seeds=list(range(n_envs)), autoreset=gym.vector.AutoresetMode.SAME_STEP,
                          env_options=env_options)
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    actions = [rng.integers(env.single_action_space.n, size=n_envs) for _ in range(steps + 5)]
    for a in actions[:5]:
        env.step(a)
    started = time.perf_counter()
    for a in actions[5:]:
        env.step(a)
    seconds = time.perf_counter() - started
    env.close()
    return {"envs": n_envs, "frames_per_s": n_envs * steps / seconds}


def plan(args: argparse.Namespace) -> list[tuple[str, dict[str, Any], Callable[..., dict[str, Any]], tuple, dict]]:
    """Every point of the chosen axes: (axis, its coordinates, function, args, kwargs)."""
    steps, warmup = args.scaling_steps, args.scaling_warmup
    points = []
    if "seeds" in args.scaling_axes:
        for agent in args.agents:
            for n in args.scaling_seeds:
                points.append(("seeds", {"agent": agent, "seeds": n}, training_point, (agent, n, steps, warmup), {}))
    if "frame-stack" in args.scaling_axes:
        for agent in args.agents:
            for n in FRAME_STACK_SEEDS if not args.quick else (1,):
                for m in args.scaling_frame_stacks:
                    points.append(("frame-stack", {"agent": agent, "seeds": n, "frame_stack": m}, training_point,
                                   (agent, n, steps, warmup), {"frame_stack": m}))
    if "image-size" in args.scaling_axes:
        pixel_steps, pixel_warmup = args.scaling_pixel_steps, args.scaling_pixel_steps // 2
        for size in args.scaling_image_sizes:
            options = {"size": size}
            points.append(("image-size", {"agent": "dqn", "seeds": args.scaling_pixel_seeds, "size": size},
                           training_point, ("dqn", args.scaling_pixel_seeds, pixel_steps, pixel_warmup),
                           {"env_id": PIXEL_ENV, "env_options": options, "learning_starts": pixel_warmup // 2}))
            points.append(("image-size", {"env": PIXEL_ENV, "envs": args.scaling_pixel_seeds, "size": size},
                           env_rate, (PIXEL_ENV, args.scaling_pixel_seeds, pixel_steps, options), {}))
    return points


def part(args: argparse.Namespace) -> dict[str, Any]:
    """Run every point once, each in a fresh process; a point that fails is recorded with its error."""
    from benchmarks.run import _isolated, say

    out: dict[str, list[dict[str, Any]]] = {axis: [] for axis in args.scaling_axes}
    for axis, where, fn, fn_args, kwargs in plan(args):
        started = time.perf_counter()
        try:
            result = _isolated(_call, fn, fn_args, kwargs)
        except Exception as exc:  # a point that runs out of memory or fails must not lose the others
            result = {"error": f"{type(exc).__name__}: {exc}"}
        result = {**where, **result, "wall_s": time.perf_counter() - started}
        out[axis].append(result)
        rate = result.get("env_steps_per_s", result.get("frames_per_s"))
        say(f"  {axis} {where}: " + (result["error"] if "error" in result else
                                    f"{rate:,.0f}/s, peak {result.get('peak_rss_mb', float('nan')):,.0f} MB"))
    return {"steps_per_seed": args.scaling_steps, "pixel_steps": args.scaling_pixel_steps, "axes": out}


def _call(fn: Callable[..., dict[str, Any]], fn_args: tuple, kwargs: dict[str, Any]) -> dict[str, Any]:
    return fn(*fn_args, **kwargs)


def report(result: dict[str, Any], table: Callable[..., str]) -> list[str]:
    out = []
    axes = result["axes"]
    if axes.get("seeds"):
        rows = [[p["agent"], p["seeds"], *_rate_and_memory(p)] for p in axes["seeds"]]
        out += ["", f"Scaling with seeds ({result['steps_per_seed']} env steps per seed)",
                table(["agent", "seeds", "env-steps/s", "per seed", "RSS built MB", "peak RSS MB", "replay MB"], rows)]
    if axes.get("frame-stack"):
        rows = [[p["agent"], p["seeds"], p["frame_stack"], *_rate_and_memory(p)] for p in axes["frame-stack"]]
        out += ["", "Scaling with frame-stack length M",
                table(["agent", "seeds", "M", "env-steps/s", "per seed", "RSS built MB", "peak RSS MB", "replay MB"], rows)]
    if axes.get("image-size"):
        train = {p["size"]: p for p in axes["image-size"] if "agent" in p}
        env = {p["size"]: p for p in axes["image-size"] if "env" in p}
        rows = [[size, *_rate_and_memory(train.get(size, {})),
                 f"{env[size]['frames_per_s']:,.0f}" if "frames_per_s" in env.get(size, {}) else "-"]
                for size in sorted(set(train) | set(env))]
        out += ["", f"Scaling with image size ({PIXEL_ENV}, dqn, {result['pixel_steps']} steps)",
                table(["size", "env-steps/s", "per seed", "RSS built MB", "peak RSS MB", "replay MB", "env alone frames/s"], rows)]
    return out


def _rate_and_memory(p: dict[str, Any]) -> list[str]:
    if "env_steps_per_s" not in p:
        return [p.get("error", "-"), "", "", "", ""]
    return [f"{p['env_steps_per_s']:,.0f}", f"{p['env_steps_per_s'] / p['seeds']:,.0f}", f"{p['rss_built_mb']:,.0f}",
            f"{p['peak_rss_mb']:,.0f}", f"{p['replay_mb']:,.1f}"]


def plot(result: dict[str, Any], path: Path) -> Path:
    """Throughput (top) and peak memory (bottom) against each axis, one line per agent and batch size."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    axes = result["axes"]
    fig, grid = plt.subplots(2, 3, figsize=(13, 7), sharex="col")
    series: list[tuple[int, str, list[tuple[float, float, float]]]] = []
    for agent in sorted({p["agent"] for p in axes.get("seeds", []) if "env_steps_per_s" in p}):
        series.append((0, agent, [(p["seeds"], p["env_steps_per_s"], p["peak_rss_mb"]) for p in axes["seeds"]
                                  if p["agent"] == agent and "env_steps_per_s" in p]))
    for agent, n in sorted({(p["agent"], p["seeds"]) for p in axes.get("frame-stack", []) if "env_steps_per_s" in p}):
        series.append((1, f"{agent}, {n} seed{'s' if n > 1 else ''}",
                       [(p["frame_stack"], p["env_steps_per_s"], p["peak_rss_mb"]) for p in axes["frame-stack"]
                        if p["agent"] == agent and p["seeds"] == n and "env_steps_per_s" in p]))
    pixel = [p for p in axes.get("image-size", []) if "env_steps_per_s" in p]
    if pixel:
        series.append((2, f"dqn training, {pixel[0]['seeds']} seeds",
                       [(p["size"], p["env_steps_per_s"], p["peak_rss_mb"]) for p in pixel]))
    env_only = [p for p in axes.get("image-size", []) if "frames_per_s" in p]
    if env_only:
        grid[0][2].plot([p["size"] for p in env_only], [p["frames_per_s"] for p in env_only], "s--", color="grey",
                        label="env alone (frames/s)")
    for col, label, points in series:
        x, rate, rss = zip(*points)
        grid[0][col].plot(x, rate, "o-", label=label)
        grid[1][col].plot(x, rss, "o-", label=label)
    titles = ("seeds in one batched model (CartPole-v0)", "frame-stack length M (CartPole-v0)",
              f"image size S, S x S RGB ({PIXEL_ENV})")
    for col, title in enumerate(titles):
        top, bottom = grid[0][col], grid[1][col]
        top.set_title(title, fontsize=9)
        top.set_yscale("log")
        top.set_ylabel("env-steps/s, all members")
        bottom.set_ylabel("peak resident memory, MB")
        bottom.set_ylim(bottom=0)
        bottom.set_xlabel(("seeds", "M", "S")[col])
        for ax in (top, bottom):
            ax.set_xscale("log", base=2)
            ax.grid(True, which="both", alpha=0.3)
            if ax.get_legend_handles_labels()[0]:
                ax.legend(fontsize=8)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, format=path.suffix.lstrip(".") or "svg", metadata={"Date": None} if path.suffix == ".svg" else None)
    plt.close(fig)
    return path
