"""What recording costs per evaluation step, beside what an evaluation step costs.

A synthetic evaluation loop hands step data to the recorder's observer exactly
as ``harness/evaluate.py`` does (``wants`` then ``step``), for 200-step
episodes of several members, and the file is closed at the end (so the time
includes writing). Pixel frames are real pixel-CartPole frames, or random
noise as the worst case for compression. The loop without an observer is the baseline. For scale it
also times the work of one real evaluation step: a CartPole step with two
batch-1 MLP forward passes (vector), and one pixel-CartPole step (render,
grey, 4x shrink) with two small conv-net forward passes (pixels). Optionally,
the saliency map of one 100x150 state through that conv net.

    python benchmarks/recording_overhead.py [--steps 2000] [--saliency]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

from resilbench.recording.recorder import Recorder, RecordingOptions

EPISODE = 200


def cartpole_frames(n: int) -> list[np.ndarray]:
    """``n`` real pixel-CartPole frames ``(1, 100, 150)`` from a random-action rollout."""
    from resilbench.envs.pixel_cartpole import make

    env = make("CartPole-v0")
    frame, _ = env.reset(seed=0)
    frames = [frame]
    while len(frames) < n:
        frame, _, terminated, truncated, _ = env.step(env.action_space.sample())
        frames.append(frame)
        if terminated or truncated:
            frames.append(env.reset()[0])
    env.close()
    return frames[:n]


def step_data(rng: np.random.Generator, shape: tuple[int, ...] | str, n: int) -> list[dict]:
    """``n`` distinct steps of synthetic data (made before timing, as the harness has them already).

    ``shape`` is a frame shape (random frames: the worst case for file size) or ``"cartpole"``.
    """
    out = []
    real = cartpole_frames(n) if shape == "cartpole" else None
    for t in range(n):
        if real is not None:
            clean = real[t]
        elif len(shape) > 1:
            clean = rng.integers(0, 256, shape, dtype=np.uint8)
        else:
            clean = rng.normal(size=shape).astype(np.float32)
        label = int(rng.uniform() < 0.2)
        out.append({
            "obs": np.zeros_like(clean) if label else clean, "clean_obs": clean, "label": label,
            "label_prob": float(rng.uniform()), "q_values": rng.normal(size=2).astype(np.float32),
            "action": int(rng.integers(2)), "clean_action": int(rng.integers(2)), "reward": 1.0,
            "return": float(t % EPISODE + 1), "interference_type": "blackout" if label else None,
        })
    return out


def recording_cost(shape: tuple[int, ...] | str, steps: int, members: int, jpeg: int | None, directory: Path) -> tuple[float, float]:
    """Microseconds and bytes per recorded member-step."""
    observation = "pixels" if shape == "cartpole" or len(shape) > 1 else "vector"
    data = step_data(np.random.default_rng(0), shape, 64)
    path = directory / f"{observation}-{len(list(directory.iterdir()))}.rrd"
    episodes = steps // EPISODE
    started = time.perf_counter()
    recorder = Recorder(path, observation=observation, seeds=list(range(members)), options=RecordingOptions(episodes=episodes, jpeg_quality=jpeg))
    observer = recorder.for_condition("p=0.20")
    for i in range(steps):
        episode, t = divmod(i, EPISODE)
        for k in range(members):
            if observer.wants(k, episode):
                observer.step(k, episode, t, data[(i + k) % len(data)])
    recorder.close()
    elapsed = time.perf_counter() - started

    started = time.perf_counter()  # the same loop with no observer: what evaluate() does without --record
    for i in range(steps):
        for k in range(members):
            data[(i + k) % len(data)]
    baseline = time.perf_counter() - started
    return (elapsed - baseline) / (steps * members) * 1e6, path.stat().st_size / (steps * members)


def reference_vector_step(n: int) -> float:
    import gymnasium as gym
    import torch

    torch.set_num_threads(1)
    env = gym.make("CartPole-v1")
    env.reset(seed=0)
    net = torch.nn.Sequential(torch.nn.Linear(4, 64), torch.nn.ReLU(), torch.nn.Linear(64, 64), torch.nn.ReLU(), torch.nn.Linear(64, 2))
    x = torch.zeros(1, 4)
    started = time.perf_counter()
    with torch.no_grad():
        for _ in range(n):
            net(x), net(x)  # acting on the corrupted state, and the clean counterfactual
            _, _, terminated, truncated, _ = env.step(env.action_space.sample())
            if terminated or truncated:
                env.reset()
    return (time.perf_counter() - started) / n * 1e6


def conv_net():
    import torch

    # The paper's pixel model in spirit (appendix B: a max-pooling and a convolution layer), 4 stacked frames.
    return torch.nn.Sequential(
        torch.nn.MaxPool2d(2), torch.nn.Conv2d(4, 16, 5, stride=2), torch.nn.ReLU(), torch.nn.Flatten(),
        torch.nn.LazyLinear(64), torch.nn.ReLU(), torch.nn.Linear(64, 2),
    )


def reference_pixel_step(n: int) -> float:
    import torch

    from resilbench.envs.pixel_cartpole import make

    torch.set_num_threads(1)
    env = make("CartPole-v0")
    env.reset(seed=0)
    net = conv_net()
    x = torch.zeros(1, 4, 100, 150)
    started = time.perf_counter()
    with torch.no_grad():
        for _ in range(n):
            net(x), net(x)
            _, _, terminated, truncated, _ = env.step(env.action_space.sample())
            if terminated or truncated:
                env.reset()
    env.close()
    return (time.perf_counter() - started) / n * 1e6


def saliency_cost(repeats: int) -> float:
    import torch

    from resilbench.recording.saliency import saliency_map

    torch.set_num_threads(1)
    net = conv_net()

    def q_fn(states: np.ndarray) -> np.ndarray:
        with torch.no_grad():
            return net(torch.as_tensor(states).flatten(1, 2)).numpy()

    state = np.random.default_rng(0).integers(0, 256, (4, 1, 100, 150)).astype(np.uint8)
    q_fn(state[None].astype(np.float32))  # materialise the lazy layer
    started = time.perf_counter()
    for _ in range(repeats):
        saliency_map(q_fn, state)
    return (time.perf_counter() - started) / repeats * 1e3


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=2000, help="steps per member (a multiple of 200)")
    parser.add_argument("--members", type=int, default=3)
    parser.add_argument("--saliency", action="store_true", help="also time one saliency map")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        started = time.perf_counter()
        recording_cost((4,), EPISODE, 1, None, Path(tmp))  # imports rerun and pyarrow, writes a first file
        print(f"one-time cost per run (imports, first file): {time.perf_counter() - started:.2f} s")
        print(f"recording cost per recorded member-step ({args.members} members, {args.steps} steps each)")
        for label, shape, jpeg in (
            ("vector (4 dims)", (4,), None),
            ("pixel CartPole, lossless", "cartpole", None),
            ("pixel CartPole, JPEG 90", "cartpole", 90),
            ("noise 1x100x150, lossless", (1, 100, 150), None),
            ("noise 3x84x84, lossless", (3, 84, 84), None),
        ):
            us, size = recording_cost(shape, args.steps, args.members, jpeg, Path(tmp))
            print(f"  {label:<30} {us:8.1f} us/step  {size / 1024:7.2f} KiB/step in the file")
    print("one evaluation step of the harness, for scale (per batch of members)")
    print(f"  {'CartPole + 2 MLP forwards':<30} {reference_vector_step(2000):8.1f} us")
    try:
        print(f"  {'pixel CartPole + 2 conv fwds':<30} {reference_pixel_step(300):8.1f} us")
    except ImportError as exc:
        print(f"  pixel CartPole unavailable: {exc}")
    if args.saliency:
        print(f"saliency map of one 4x1x100x150 state (stride 5: 600 perturbed states): {saliency_cost(3):.0f} ms")


if __name__ == "__main__":
    main()
