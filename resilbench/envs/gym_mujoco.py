"""Gymnasium's MuJoCo tasks (``InvertedPendulum-v5``, ``HalfCheetah-v5``, ...), from states or from pixels.

Pixel variants render each observation with the task's own default camera
(HalfCheetah's tracks the body) as an ``(84, 84, 3)`` uint8 frame, after
turning off MuJoCo's costly multisampling and shadows
(:func:`resilbench.envs.mujoco_render.apply_fast_render_settings`).
The agent stacks ``M = 3`` frames, as for the dm-control pixel tasks. Actions
are discretised for DQN-family agents (:mod:`resilbench.envs.discretize`) and
optionally repeated (:class:`resilbench.envs.action_repeat.ActionRepeat`).
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np

from resilbench.envs.action_repeat import ActionRepeat
from resilbench.envs.classic import make as make_gymnasium
from resilbench.envs.discretize import discretize as discretize_actions
from resilbench.envs.mujoco_render import apply_fast_render_settings
from resilbench.envs.pixels import RenderObservation


def make(
    gym_id: str,
    *,
    pixels: bool = False,
    action_repeat: int = 1,
    discretize: str | None = "bins3",
    size: int = 84,
) -> gym.Env:
    """A Gymnasium MuJoCo task: ``(size, size, 3)`` uint8 frames if ``pixels`` else its float32 state vector."""
    if pixels:
        env = make_gymnasium(gym_id, render_mode="rgb_array", width=size, height=size)
        apply_fast_render_settings(env.unwrapped.model)
    else:
        env = _float32_observations(make_gymnasium(gym_id))
    env = discretize_actions(env, discretize)
    if action_repeat != 1:
        env = ActionRepeat(env, action_repeat)
    if pixels:
        env = RenderObservation(env, (size, size))
    return env


def _float32_observations(env: gym.Env) -> gym.Env:
    """Gymnasium's MuJoCo tasks observe float64; resilbench's vector envs are float32."""
    space = gym.spaces.Box(-np.inf, np.inf, shape=env.observation_space.shape, dtype=np.float32)
    return gym.wrappers.TransformObservation(env, lambda obs: obs.astype(np.float32), space)
