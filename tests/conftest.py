import os

# Headless rendering everywhere, before any test imports a simulator.
os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
os.environ.setdefault("RERUN_ANALYTICS", "0")
