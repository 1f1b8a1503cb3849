"""Small environments and networks shared by the interference tests (this module holds no tests).

Their frames are simple enough to work every expected value out by hand.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import torch

from resilbench.interference.base import FrameSpace
from resilbench.interference.calibration import Calibration
from resilbench.interference.process import InterferenceProcess
from resilbench.interference.schedules import Bernoulli


class CountingEnv(gym.Env):
    """Frame ``t`` of an episode is ``[t, 100 + t]``; episodes end after ``length`` steps.

    ``reset(seed=s)`` makes the episode's offset ``s % 7`` (added to both
    values), so seeded resets are visible in the frames.
    """

    metadata = {"render_modes": []}

    def __init__(self, length: int = 5, high: float = 1000.0) -> None:
        self.length = length
        self.observation_space = gym.spaces.Box(-high, high, shape=(2,), dtype=np.float32)
        self.action_space = gym.spaces.Discrete(2)
        self.offset = 0
        self.t = 0

    def _obs(self) -> np.ndarray:
        return np.array([self.t + self.offset, 100 + self.t + self.offset], dtype=np.float32)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        if seed is not None:
            self.offset = seed % 7
        self.t = 0
        return self._obs(), {}

    def step(self, action):
        self.t += 1
        return self._obs(), 1.0, self.t >= self.length, False, {}


class PixelEnv(gym.Env):
    """Random uint8 grey frames of shape (6, 8) from the env's seeded generator."""

    metadata = {"render_modes": []}

    def __init__(self) -> None:
        self.observation_space = gym.spaces.Box(0, 255, shape=(6, 8), dtype=np.uint8)
        self.action_space = gym.spaces.Discrete(2)

    def _obs(self) -> np.ndarray:
        return self.np_random.integers(0, 256, size=(6, 8), dtype=np.uint8)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        return self._obs(), {}

    def step(self, action):
        return self._obs(), 0.0, False, False, {}


def unit_calibration(dims: int = 4, std: float | np.ndarray = 1.0, maximum: float = 3.0) -> Calibration:
    std = np.broadcast_to(np.asarray(std, dtype=np.float64), (dims,))
    return Calibration(
        mean=np.zeros(dims), std=std, min=-np.full(dims, maximum), max=np.full(dims, maximum), frames=1, pixels=False
    )


def vector_space(dims: int = 4, bound: float = np.inf) -> FrameSpace:
    return FrameSpace.from_space(gym.spaces.Box(-bound, bound, shape=(dims,), dtype=np.float32))


def always(
    interference, space: FrameSpace, k: int, calibration=None, target=None, seed: int = 0
) -> InterferenceProcess:
    """An engine over ``k`` envs that interferes with every frame (``p = 1``)."""
    process = InterferenceProcess(
        interference, Bernoulli(1.0), space, k, seeds=[seed + j for j in range(k)], calibration=calibration
    )
    if target is not None:
        process.attach(target)
    return process


def attack(process: InterferenceProcess, states: np.ndarray) -> np.ndarray:
    """Corrupt one first frame per env."""
    k = len(states)
    return process.corrupt(states.astype(np.float32), np.arange(k), np.ones(k, dtype=bool)).obs


def linear_q(seed: int = 0, dims: int = 4, actions: int = 2) -> torch.nn.Linear:
    torch.manual_seed(seed)
    net = torch.nn.Linear(dims, actions)
    net.requires_grad_(False)  # attacks need gradients with respect to the frame only
    return net


def mlp_q(seed: int = 0, dims: int = 4, actions: int = 2) -> torch.nn.Module:
    torch.manual_seed(seed)
    net = torch.nn.Sequential(torch.nn.Linear(dims, 32), torch.nn.Tanh(), torch.nn.Linear(32, actions))
    net.requires_grad_(False)
    return net


def greedy(net, states: np.ndarray) -> np.ndarray:
    with torch.no_grad():
        return net(torch.as_tensor(np.asarray(states, dtype=np.float32))).argmax(dim=1).numpy()
