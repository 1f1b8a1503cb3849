"""resilbench: a benchmark of RL agents under observational interference.

``import resilbench`` is cheap: it loads no plugins and imports neither torch
nor MuJoCo. Heavy pieces load on first use.
"""

from __future__ import annotations

import os
from typing import Any

from resilbench.hookspecs import hookimpl
from resilbench.registry import AgentSpec, EnvSpec, InterferenceSpec

from resilbench.version import __version__

# ATen's kernels for AVX-512 CPUs break "a member in a batch computes exactly as alone": with them, 11 agents'
# parameters after a few gradient steps differ between a seed in a batch and the seed alone
# (tests/test_conformance.py), and every committed result was made with the AVX2 kernels. So resilbench runs
# ATen's AVX2 kernels on any CPU that has them, unless ATEN_CPU_CAPABILITY says otherwise. torch reads the
# variable at its first operation, so this holds wherever resilbench is imported before torch computes anything.
os.environ.setdefault("ATEN_CPU_CAPABILITY", "avx2")

__all__ = ["AgentSpec", "EnvSpec", "InterferenceSpec", "__version__", "hookimpl", "make_agent", "make_env",
           "make_vector_env"]


#: the library functions ``import resilbench`` offers, imported on first use (they pull in gymnasium and torch)
_LAZY = {"make_env": "resilbench.make", "make_vector_env": "resilbench.make", "make_agent": "resilbench.agents.factory"}


def __getattr__(name: str) -> Any:
    """``resilbench.make_env`` is :func:`resilbench.make.make_env` (one function, not a wrapper), loaded lazily."""
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'resilbench' has no attribute {name!r}")
