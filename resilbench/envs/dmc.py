"""DeepMind Control Suite tasks as Gymnasium envs, from states or from pixels.

:class:`DMCEnv` wraps a ``dm_control.suite`` task: the observation dict is
flattened into one float32 vector, its keys in sorted order (so the layout
never depends on dict order); ``reset(seed=s)`` reseeds the task's own
``RandomState``, so the same seed gives the same initial state. An episode is
the suite's 1000 control steps; its end is a truncation unless the task
returns a zero discount (a true terminal state).

:func:`make` composes the registered variants, following the common protocol
for pixel-based continuous control (PlaNet, DrQ): ``(84, 84, 3)`` uint8 RGB
frames from camera 0, the action repeated ``k`` times (cartpole 8, finger and
walker 2, the others 4), so an episode lasts ``1000 / k`` agent steps; the
agent stacks ``M = 3`` frames. State variants act every
control step. Continuous actions are discretised for DQN-family agents (see
:mod:`resilbench.envs.discretize`).
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from dm_control import suite
from dm_control.mujoco import Camera

from resilbench.envs.action_repeat import ActionRepeat
from resilbench.envs.discretize import discretize as discretize_actions
from resilbench.envs.mujoco_render import apply_fast_render_settings
from resilbench.envs.pixels import RenderObservation
from resilbench.errors import ConfigError


class DMCEnv(gym.Env):
    """One dm-control suite task with a flat float32 state observation and a Box action space."""

    def __init__(
        self,
        domain: str,
        task: str,
        *,
        render_mode: str | None = None,
        render_size: tuple[int, int] = (84, 84),
        camera_id: int = 0,
    ) -> None:
        if (domain, task) not in suite.ALL_TASKS:
            raise ConfigError(f"dm-control suite has no task {domain}-{task}")
        if render_mode not in (None, "rgb_array"):
            raise ConfigError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        self.domain, self.task = domain, task
        self.render_mode = render_mode
        self.render_size = tuple(render_size)
        self.camera_id = camera_id
        self._camera: Camera | None = None
        self._closed = False
        # The task keeps this RandomState and draws every initial state from it;
        # reset(seed=...) reseeds it in place.
        self._task_random = np.random.RandomState()
        self._env = suite.load(domain, task, task_kwargs={"random": self._task_random})
        apply_fast_render_settings(self._env.physics.model)
        self._keys = sorted(self._env.observation_spec())
        shapes = {k: spec.shape for k, spec in self._env.observation_spec().items()}
        #: names of the observation dimensions, in order (``height``, ``orientations_0``, ...)
        self.obs_names = tuple(
            k if shapes[k] == () else f"{k}_{i}" for k in self._keys for i in range(int(np.prod(shapes[k])))
        )
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, shape=(len(self.obs_names),), dtype=np.float32)
        spec = self._env.action_spec()
        self.action_space = gym.spaces.Box(
            spec.minimum.astype(np.float32), spec.maximum.astype(np.float32), shape=spec.shape, dtype=np.float32
        )
        self.metadata = {"render_modes": ["rgb_array"], "render_fps": round(1.0 / self._env.control_timestep())}

    def _flatten(self, observation: dict[str, np.ndarray]) -> np.ndarray:
        return np.concatenate([np.asarray(observation[k], dtype=np.float32).ravel() for k in self._keys])

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        if seed is not None:
            self._task_random.seed(int(self.np_random.integers(2**31)))
        time_step = self._env.reset()
        return self._flatten(time_step.observation), {}

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        time_step = self._env.step(np.asarray(action, dtype=np.float64))
        terminated = bool(time_step.last() and time_step.discount == 0.0)
        truncated = bool(time_step.last() and not terminated)
        return self._flatten(time_step.observation), float(time_step.reward or 0.0), terminated, truncated, {}

    def render(self) -> np.ndarray | None:
        """An ``(H, W, 3)`` uint8 RGB frame of ``render_size`` from ``camera_id``."""
        if self.render_mode != "rgb_array":
            return None
        if self._camera is None:
            # One camera for the env's life: Physics.render() builds (and frees) a new
            # scene for every frame, which halves the frame rate at 84x84.
            height, width = self.render_size
            self._camera = Camera(self._env.physics, height=height, width=width, camera_id=self.camera_id)
        return self._camera.render().copy()  # the camera reads every frame into one buffer

    def close(self) -> None:
        if self._camera is not None:
            self._camera.scene.free()
            self._camera = None
        if not self._closed:  # closing twice is allowed, freeing twice is not
            self._env.physics.free()
            self._closed = True


def make(
    domain: str,
    task: str,
    *,
    pixels: bool = False,
    action_repeat: int = 1,
    discretize: str | None = "bins3",
    size: int = 84,
    camera_id: int = 0,
) -> gym.Env:
    """A dm-control task: ``(size, size, 3)`` uint8 frames if ``pixels`` else the flat state vector.

    The registered pixel variants set ``action_repeat`` per domain (see
    ``resilbench/builtin/envs.py``); ``discretize=None`` keeps the continuous actions.
    """
    env: gym.Env = DMCEnv(
        domain, task, render_mode="rgb_array" if pixels else None, render_size=(size, size), camera_id=camera_id
    )
    env = discretize_actions(env, discretize)
    if action_repeat != 1:
        env = ActionRepeat(env, action_repeat)
    if pixels:
        env = RenderObservation(env, (size, size))
    return env
