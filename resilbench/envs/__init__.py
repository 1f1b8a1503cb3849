"""Environment factories: the paper's four envs and the Gymnasium, dm-control, MuJoCo and PettingZoo tasks.

Each registered env (see ``resilbench/builtin/envs.py``) points at a factory
here that returns single frames; the harness stacks them. Modules:

- ``classic``: CartPole (Env1) and LunarLander (Env3) from Gymnasium;
- ``pixel_cartpole``: CartPole from 100x150 grey frames (Env4);
- ``banana``: a MuJoCo substitute for Unity's Banana Collector (Env2);
- ``dmc``: dm-control suite tasks from states or 84x84 pixels;
- ``gym_mujoco``: Gymnasium's MuJoCo tasks from states or 84x84 pixels;
- ``multiagent``: PettingZoo ParallelEnvs;
- ``discretize``, ``action_repeat``, ``pixels``, ``mujoco_render``: the shared
  wrappers and frame helpers.

Importing this package picks headless rendering defaults, before any submodule
imports a simulator (a package's ``__init__`` runs before its modules): on Linux,
MuJoCo and dm-control use EGL unless ``MUJOCO_GL`` is set (without a choice they
try GLFW, which needs a display and crashes without one), and, when there is no
display at all, pygame gets its dummy video driver (pygame draws CartPole off
screen but still probes for a display, and complains without one). Explicit
settings always win; macOS and Windows keep the libraries' own defaults.
"""

from __future__ import annotations

import os
import sys

if sys.platform.startswith("linux"):
    os.environ.setdefault("MUJOCO_GL", "egl")
    if not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
