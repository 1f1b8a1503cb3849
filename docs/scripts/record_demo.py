"""Make a demo recording: pixel CartPole under 20% i.i.d. black-out, played by a hand-written pixel agent.

This stands in for ``resilbench run --env pixel-cartpole --interference blackout --record``
until the harness can run pixel CartPole end to end; the screenshot in
``docs/recording.md`` was made from its output and should be remade from a
real run's recording. The "agent" reads the pole's lean off its last two
frames (pushing the cart towards the lean), and calls a frame interfered when
it is all black; black-out is applied by hand, every frame with probability 0.2.

    python docs/scripts/record_demo.py OUT.rrd [--steps 200] [--saliency]
"""

from __future__ import annotations

import argparse

import numpy as np

from resilbench.envs.pixel_cartpole import make
from resilbench.recording.recorder import Recorder, RecordingOptions

POLE_GREY = (140, 180)  # CartPole's pole in grey levels, after the paper's RGB2GRAY
CART_ROWS = 71  # the cart and track start at this row of a 100x150 frame


def lean(frames: np.ndarray) -> np.ndarray:
    """Column of the pole's upper half minus the cart's column, per frame ``(..., H, W)``; 0 with no pole."""
    grey = frames.astype(np.float32)
    pole = (grey[..., :CART_ROWS - 14, :] > POLE_GREY[0]) & (grey[..., :CART_ROWS - 14, :] < POLE_GREY[1])
    cart = grey[..., CART_ROWS:CART_ROWS + 6, :] < 30
    cols = np.arange(grey.shape[-1], dtype=np.float32)
    pole_n, cart_n = pole.sum(axis=(-2, -1)), cart.sum(axis=(-2, -1))
    pole_c = (pole * cols).sum(axis=(-2, -1)) / np.maximum(pole_n, 1)
    cart_c = (cart * cols).sum(axis=(-2, -1)) / np.maximum(cart_n, 1)
    return np.where((pole_n > 0) & (cart_n > 0), pole_c - cart_c, 0.0)


def q_fn(states: np.ndarray) -> np.ndarray:
    """Q-values ``(B, 2)`` (left, right) of stacked states ``(B, 2, H, W)``: push towards the lean and its trend."""
    now, before = lean(states[:, -1]), lean(states[:, -2])
    push = now + 3.0 * (now - before)
    return np.stack([20.0 - push, 20.0 + push], axis=1)


class DemoAgent:
    """Just enough of resilbench's Agent interface for the recorder's saliency maps."""

    def q_values(self, states, labels=None, *, members=None, soft_switch=False):
        import torch

        return torch.as_tensor(q_fn(states[0].numpy()))[None]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("out")
    parser.add_argument("--steps", type=int, default=200)
    parser.add_argument("--saliency", action="store_true")
    args = parser.parse_args()

    rng = np.random.default_rng(0)
    env = make("CartPole-v0")
    frame, _ = env.reset(seed=0)
    frame = frame.reshape(frame.shape[-2:])
    clean_state = np.stack([frame, frame])
    state = clean_state.copy()
    options = RecordingOptions(saliency=args.saliency)
    properties = {"env": "pixel-cartpole (demo)", "agent": "hand-written pixel heuristic", "train_interference": "blackout",
                  "train_level": 0.2, "test_interference": "blackout"}
    with Recorder(args.out, observation="pixels", seeds=[0], options=options, name="demo: pixel CartPole, 20% black-out",
                  properties=properties) as recorder:
        recorder.attach_agent(DemoAgent())
        observer = recorder.for_condition("p=0.20")
        label, total = 0, 0.0
        for t in range(args.steps):
            q = q_fn(state[None])[0]
            action, clean_action = int(q.argmax()), int(q_fn(clean_state[None])[0].argmax())
            next_frame, reward, terminated, truncated, _ = env.step(action)
            total += float(reward)
            if observer.wants(0, 0):
                observer.step(0, 0, t, {
                    "obs": state[-1], "clean_obs": clean_state[-1], "label": label,
                    "label_prob": 0.97 if state[-1].max() < 10 else 0.02, "q_values": q,
                    "action": action, "clean_action": clean_action, "reward": float(reward), "return": total,
                    "interference_type": "blackout" if label else None, "state": state,
                })
            if terminated or truncated:
                break
            next_frame = next_frame.reshape(next_frame.shape[-2:])
            label = int(rng.uniform() < 0.2)
            clean_state = np.stack([clean_state[-1], next_frame])
            state = np.stack([state[-1], np.zeros_like(next_frame) if label else next_frame])
    env.close()
    print(f"wrote {args.out}: {t + 1} steps, return {total:g}")


if __name__ == "__main__":
    main()
