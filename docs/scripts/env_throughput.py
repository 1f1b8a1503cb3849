"""Measure each registered env's speed: random actions, one process, one env.

Prints the markdown table of docs/envs.md (id, family, observation, actions,
target, M, steps/s), headed by the date, the machine and the library versions.
An agent step counts once however many physics steps or agents it covers (a
pixel task with action repeat 8 does 8 physics steps and one render per step).

    python docs/scripts/env_throughput.py [--seconds 2] [--only dmc/]
"""

from __future__ import annotations

import argparse
import datetime
import importlib.metadata
import os
import platform
import time
import warnings

import numpy as np

from resilbench.plugins import get_plugins


def steps_per_second(spec, seconds: float) -> float:
    env = spec.load()(**spec.kwargs)
    multi = spec.observation == "multi-agent"
    rng = np.random.default_rng(0)
    env.reset(seed=0)
    if not multi:
        env.action_space.seed(0)
    steps, started = 0, time.perf_counter()
    while (elapsed := time.perf_counter() - started) < seconds or steps < 50:
        if multi:
            actions = {a: int(rng.integers(env.action_space(a).n)) for a in env.agents}
            env.step(actions)
            if not env.agents:
                env.reset()
        else:
            _, _, terminated, truncated, _ = env.step(env.action_space.sample())
            if terminated or truncated:
                env.reset()
        steps += 1
    env.close()
    return steps / elapsed


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=2.0, help="time per env (default 2)")
    parser.add_argument("--only", default="", help="measure only ids containing this text")
    args = parser.parse_args()
    warnings.simplefilter("ignore")

    versions = ", ".join(
        f"{name} {importlib.metadata.version(name)}"
        for name in ("gymnasium", "mujoco", "dm_control", "pettingzoo", "mpe2", "numpy")
    )
    print(f"Measured {datetime.date.today().isoformat()} on {platform.machine()}, {os.cpu_count()} CPUs, "
          f"Python {platform.python_version()}, {versions}; random actions, one env, one process, "
          f"{args.seconds:g} s per env.\n")
    print("| id | family | observation | actions | target | M | steps/s |")
    print("|---|---|---|---|---|---|---:|")
    for spec in get_plugins().envs:
        if args.only not in spec.id:
            continue
        if not spec.available:
            rate = f"needs extra {spec.extra}"
        else:
            rate = f"{steps_per_second(spec, args.seconds):,.0f}"
        actions = spec.action_space + (f" ({spec.kwargs['discretize']})" if spec.kwargs.get("discretize") else "")
        target = "" if spec.target is None else f"{spec.target:g}"
        print(f"| `{spec.id}` | {spec.family} | {spec.observation} | {actions} | {target} | {spec.frame_stack} | {rate} |",
              flush=True)


if __name__ == "__main__":
    main()
