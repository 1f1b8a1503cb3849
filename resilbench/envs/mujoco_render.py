"""Headless, fast MuJoCo rendering: the OpenGL backend choice and the cheap visual settings.

Importing this module picks the EGL backend on Linux unless ``MUJOCO_GL`` is
already set, so it must be imported before ``mujoco`` or ``dm_control``: both
read the variable when their rendering modules load. EGL renders without a
display, on a GPU or through Mesa's software rasteriser; without a choice,
MuJoCo tries GLFW, which needs a display and crashes on a headless machine.
macOS and Windows keep MuJoCo's own default (they have no EGL).
"""

from __future__ import annotations

import os
import sys
from typing import Any

if sys.platform.startswith("linux"):
    os.environ.setdefault("MUJOCO_GL", "egl")


def apply_fast_render_settings(model: Any) -> None:
    """Turn off multisampling and shadows of a ``mujoco.MjModel`` before its first render.

    Software rendering with MuJoCo's default quality settings (4x multisampling,
    4096-pixel shadow maps) is about 25x slower; small agent frames (84x84) lose
    nothing visible without them. The settings are read when a rendering context
    is created, so call this before the first ``render()``.
    """
    model.vis.quality.offsamples = 0
    model.vis.quality.shadowsize = 0
