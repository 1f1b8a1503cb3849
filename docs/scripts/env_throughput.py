"""Measure each registered env's speed: random actions, one process, one env.

Prints the markdown table of docs/envs.md (id, family, observation, actions,
target, M, steps/s), headed by the date, the machine, its load and the library
versions. An agent step counts once however many physics steps or agents it
covers (a pixel task with action repeat 8 does 8 physics steps and one render
per step). Each env runs ``--repeats`` windows of ``--seconds`` and reports the
best, the usual way to time on a machine that other jobs share.

    python docs/scripts/env_throughput.py [--seconds 1] [--repeats 3] [--only dmc/]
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


def steps_per_second(spec, seconds: float, repeats: int) -> float:
    """The best of ``repeats`` windows of random steps, each at least ``seconds`` long."""
    env = spec.load()(**spec.kwargs)
    multi = spec.observation == "multi-agent"
    rng = np.random.default_rng(0)
    env.reset(seed=0)
    if not multi:
        env.action_space.seed(0)
    best = 0.0
    for _ in range(repeats):
        steps, started = 0, time.perf_counter()
        while (elapsed := time.perf_counter() - started) < seconds or steps < 20:
            if multi:
                env.step({a: int(rng.integers(env.action_space(a).n)) for a in env.agents})
                if not env.agents:
                    env.reset()
            else:
                _, _, terminated, truncated, _ = env.step(env.action_space.sample())
                if terminated or truncated:
                    env.reset()
            steps += 1
        best = max(best, steps / elapsed)
    env.close()
    return best


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=1.0, help="length of one timing window (default 1)")
    parser.add_argument("--repeats", type=int, default=3, help="timing windows per env, best reported (default 3)")
    parser.add_argument("--only", default="", help="measure only ids containing this text")
    args = parser.parse_args()
    warnings.simplefilter("ignore")

    versions = ", ".join(
        f"{name} {importlib.metadata.version(name)}"
        for name in ("gymnasium", "mujoco", "dm_control", "pettingzoo", "mpe2", "numpy")
    )
    print(
        f"Measured {datetime.date.today().isoformat()} on {platform.machine()}, {os.cpu_count()} CPUs "
        f"(load average {os.getloadavg()[0]:.1f} at the start), Python {platform.python_version()}, {versions}; "
        f"random actions, one env, one process, best of {args.repeats} x {args.seconds:g} s per env.\n"
    )
    print("| id | family | observation | actions | target | M | steps/s |")
    print("|---|---|---|---|---|---|---:|")
    for spec in get_plugins().envs:
        if args.only not in spec.id:
            continue
        if spec.available:
            rate = f"{steps_per_second(spec, args.seconds, args.repeats):,.0f}"
        else:
            rate = f"needs extra {spec.extra}"
        actions = spec.action_space + (f" ({spec.kwargs['discretize']})" if spec.kwargs.get("discretize") else "")
        target = "" if spec.target is None else f"{spec.target:g}"
        row = [f"`{spec.id}`", spec.family, spec.observation, actions, target, str(spec.frame_stack), rate]
        print("| " + " | ".join(row) + " |", flush=True)


if __name__ == "__main__":
    main()
