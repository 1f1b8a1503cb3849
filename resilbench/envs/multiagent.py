"""Cooperative multi-agent tasks from PettingZoo, as ``ParallelEnv``s with discrete actions.

- ``simple_spread_v3`` (MPE, moved to the ``mpe2`` package in PettingZoo 1.27):
  N agents cover N landmarks and avoid collisions; each observes an 18-d vector
  (N = 3) and picks one of 5 moves; 25 steps per episode.
- ``pursuit_v5`` (SISL): 8 pursuers surround 30 random evaders on a 16x16 grid;
  each observes its 7x7 neighbourhood as a ``(7, 7, 3)`` float32 grid (walls,
  allies, evaders: counts, not pixels, so kept in PettingZoo's layout) and picks
  one of 5 moves; 500 steps per episode.

Per-agent interference and the multi-agent harness live elsewhere; these
factories only fix the options that make the tasks fit resilbench (discrete
actions) and pass everything else through.
"""

from __future__ import annotations

from typing import Any

from pettingzoo import ParallelEnv


def make_simple_spread(**options: Any) -> ParallelEnv:
    """MPE ``simple_spread_v3`` with discrete actions; ``options`` go to ``parallel_env`` (``N``, ``max_cycles``, ...)."""
    from mpe2 import simple_spread_v3

    return simple_spread_v3.parallel_env(continuous_actions=False, **options)


def make_pursuit(**options: Any) -> ParallelEnv:
    """SISL ``pursuit-v5``; ``options`` go to its constructor (``n_pursuers``, ``max_cycles``, ...)."""
    import pettingzoo

    # PettingZoo 1.27's registry; importing pettingzoo.sisl.pursuit_v5 is deprecated.
    return pettingzoo.make("parallel", "sisl/pursuit-v5", **options)
