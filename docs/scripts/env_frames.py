"""Save one observation frame of every pixel env, and a top-down view of the banana arena, as PNGs.

Each frame is what an agent sees (before stacking): the observation after
reset(seed=0) and 10 seeded random steps. Files go to docs/img/envs/, named
after the env id with "/" replaced by "_".

    python docs/scripts/env_frames.py [--out docs/img/envs]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
from PIL import Image

from resilbench.plugins import get_plugins

STEPS = 10


def frame_of(spec) -> np.ndarray:
    env = spec.load()(**spec.kwargs)
    obs, _ = env.reset(seed=0)
    env.action_space.seed(0)
    for _ in range(STEPS):
        obs, _, terminated, truncated, _ = env.step(env.action_space.sample())
        if terminated or truncated:
            obs, _ = env.reset(seed=1)
    env.close()
    return obs


def banana_view() -> np.ndarray:
    from resilbench.envs import banana

    env = banana.make(render_mode="rgb_array")
    env.reset(seed=0)
    frame = env.render()
    env.close()
    return frame


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path(__file__).resolve().parents[1] / "img" / "envs")
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    envs = get_plugins().envs
    for spec in envs:
        if spec.observation != "pixels" or not spec.available:
            continue
        frame = frame_of(spec)
        path = args.out / f"{spec.id.replace('/', '_')}.png"
        Image.fromarray(frame).save(path)  # (H, W) grey or (H, W, 3) RGB
        print(f"{path.name}: {frame.shape} {frame.dtype}")
    if envs.get("banana-v0").available:
        path = args.out / "banana-v0.png"
        Image.fromarray(banana_view()).save(path)
        print(f"{path.name}: top-down view")


if __name__ == "__main__":
    main()
