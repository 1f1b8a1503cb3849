import os

import pytest

# Headless rendering everywhere, before any test imports a simulator.
os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
os.environ.setdefault("RERUN_ANALYTICS", "0")


@pytest.fixture
def one_torch_thread():
    """torch on one thread for the test: tiny networks run fastest so, and the test machine is shared."""
    import torch

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)
