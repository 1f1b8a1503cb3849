"""Action repeat: one agent step applies the same action ``k`` times and sums the rewards.

This is the usual protocol for learning continuous control from pixels
(PlaNet, DrQ: cartpole 8, finger and walker 2, the other dm-control tasks 4):
it shortens episodes and makes consecutive frames differ. Put pixel rendering
*outside* this wrapper, so that only the last of the ``k`` physics steps is rendered.
"""

from __future__ import annotations

from typing import Any, SupportsFloat

import gymnasium as gym

from resilbench.errors import ConfigError


class ActionRepeat(gym.Wrapper, gym.utils.RecordConstructorArgs):
    """Repeat each action ``repeat`` times; stop early when the episode ends."""

    def __init__(self, env: gym.Env, repeat: int) -> None:
        if not isinstance(repeat, int) or isinstance(repeat, bool) or repeat < 1:
            raise ConfigError(f"action_repeat must be an integer >= 1, got {repeat!r}")
        gym.utils.RecordConstructorArgs.__init__(self, repeat=repeat)
        gym.Wrapper.__init__(self, env)
        self.repeat = repeat

    def step(self, action: Any) -> tuple[Any, SupportsFloat, bool, bool, dict[str, Any]]:
        total = 0.0
        for _ in range(self.repeat):
            obs, reward, terminated, truncated, info = self.env.step(action)
            total += float(reward)
            if terminated or truncated:
                break
        return obs, total, terminated, truncated, info
