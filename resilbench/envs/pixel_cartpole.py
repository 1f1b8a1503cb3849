"""Pixel CartPole, the paper's Env4: CartPole seen only through its rendered frames.

Appendix B: the 400x600 RGB frame is converted to one grey channel (OpenCV's
RGB2GRAY) and resized to 100x150; the agent stacks 4 such frames. Here the
resize is an exact 4x4 block mean (what OpenCV's area interpolation computes
for an integer factor), and each observation is one ``(100, 150)`` uint8
frame; stacking is the harness's job. Dynamics, actions, rewards and the
200-step limit are those of ``CartPole-v0``, as the paper's main text says
("identical to the Cartpole-v0 of the vector version"; its appendix names v1).
pygame draws the frames off screen: no display is needed.
"""

from __future__ import annotations

import gymnasium as gym

from resilbench.envs.classic import make as make_gymnasium
from resilbench.envs.pixels import RenderObservation

#: CartPole's renderer draws (400, 600) frames; 4x4 blocks give the paper's 100x150
RENDER_SIZE = (400, 600)
SHRINK = 4


def make(gym_id: str = "CartPole-v0") -> gym.Env:
    """Pixel CartPole: observations are ``(100, 150)`` uint8 grey frames of ``gym_id``."""
    env = make_gymnasium(gym_id, render_mode="rgb_array")
    return RenderObservation(env, RENDER_SIZE, grey=True, shrink=SHRINK)
