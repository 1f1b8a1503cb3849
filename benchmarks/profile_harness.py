"""Where a training step's time goes: env, interference, model, replay, harness bookkeeping.

Runs the workload of :mod:`benchmarks.throughput` (recording off) with timers
wrapped around the few calls that separate the parts, each timed on its own
object, so nothing else changes and the timers cost well under 1% (about 0.3
us per call, a dozen calls per step of ~1 ms):

- **env stepping**: the vector env's ``step`` (CartPole physics and autoreset: the numpy
  vector env for several seeds, ``SyncVectorEnv`` for one, see ``resilbench.make``);
- **interference wrapper**: ``VectorInterferenceWrapper.step`` minus the env step
  (Eq. 1: schedule draws, ``I(x)``, the info keys);
- **agent**: ``act`` (forward pass and exploration) and ``observe``, split into
  replay ``add`` and ``sample``, the model's ``backward``, the optimizer step,
  and the rest of ``update`` (forward passes, targets, losses, tensor
  conversions); what ``observe`` and ``learn`` do around those is agent
  bookkeeping (random streams, metric dicts);
- **harness bookkeeping**: everything in ``train`` outside ``env.step``,
  ``act`` and ``observe`` (frame histories, final frames, divergence checks,
  episode logs).

The first ``warmup`` steps are left out, as in the throughput part. With
``cprofile`` a cProfile of the same steps is written as well, for drilling
down (``python -m pstats FILE``); cProfile's own cost makes its totals larger.
"""

from __future__ import annotations

import cProfile
import io
import pstats
import time
from collections import defaultdict
from collections.abc import Callable
from contextlib import contextmanager
from typing import Any

from benchmarks.throughput import LEARNING_STARTS, WARMUP_STEPS, build_workload

#: category of each timed call, and the category its time is taken out of
PARTS = {
    "env": ("env stepping", "interference_wrapper"),
    "interference_wrapper": ("interference wrapper", "train"),
    "act": ("agent act (forward, exploration)", "train"),
    "observe": ("agent observe: bookkeeping", "train"),
    "replay_add": ("agent replay add", "observe"),
    "replay_sample": ("agent replay sample", "observe"),
    "update": ("agent update: forward, targets, loss", "observe"),
    "backward": ("agent backward", "update"),
    "optimizer": ("agent optimizer step", "update"),
    "train": ("harness bookkeeping", None),
}
#: what the 10% target counts as "outside env stepping and the model's passes"
OUTSIDE = ("interference_wrapper", "observe", "train", "replay_add", "replay_sample")


class Timers:
    def __init__(self) -> None:
        self.total: dict[str, float] = defaultdict(float)
        self.calls: dict[str, int] = defaultdict(int)

    def wrap(self, name: str, fn: Callable[..., Any]) -> Callable[..., Any]:
        def timed(*args: Any, **kwargs: Any) -> Any:
            started = time.perf_counter()
            try:
                return fn(*args, **kwargs)
            finally:
                self.total[name] += time.perf_counter() - started
                self.calls[name] += 1

        return timed


@contextmanager
def _patched_backward(timers: Timers):
    """Time ``torch.autograd.backward``, which ``Tensor.backward`` calls through the module attribute."""
    import torch.autograd

    original = torch.autograd.backward
    torch.autograd.backward = timers.wrap("backward", original)
    try:
        yield
    finally:
        torch.autograd.backward = original


def exclusive(timers: Timers) -> dict[str, float]:
    """Each part's own seconds: its inclusive time minus the parts timed inside it."""
    own = {name: timers.total.get(name, 0.0) for name in PARTS}
    for name, (_, parent) in PARTS.items():
        if parent is not None:
            own[parent] -= timers.total.get(name, 0.0)
    return own


def profile_training(agent_id: str, n_seeds: int, steps: int, *, cprofile: str | None = None,
                     learning_starts: int = LEARNING_STARTS, warmup: int = WARMUP_STEPS) -> dict[str, Any]:
    """Classify the training loop's time after ``warmup`` steps; return seconds and shares per part."""
    work = build_workload(agent_id, n_seeds, steps, learning_starts=learning_starts)
    timers = Timers()
    agent, env = work.agent, work.env
    inner = env.env  # the vector env under the interference wrapper
    inner.step = timers.wrap("env", inner.step)
    env.step = timers.wrap("interference_wrapper", env.step)
    agent.act = timers.wrap("act", agent.act)
    agent.observe = timers.wrap("observe", agent.observe)
    agent.replay.add = timers.wrap("replay_add", agent.replay.add)
    agent.replay.sample = timers.wrap("replay_sample", agent.replay.sample)
    agent.update = timers.wrap("update", agent.update)
    agent.optimizer.step = timers.wrap("optimizer", agent.optimizer.step)
    profiler = cProfile.Profile() if cprofile else None
    measured = {"started": 0.0, "steps": steps}

    def restart(step: int) -> None:
        # steady state, as the throughput part: forget the warm-up steps (warm == 0: keep them)
        if step == warm:
            timers.total.clear()
            timers.calls.clear()
            measured["started"], measured["steps"] = time.perf_counter(), steps - warm
            if profiler is not None:
                profiler.enable()

    warm = warmup if warmup < steps else 0
    with _patched_backward(timers):
        measured["started"] = time.perf_counter()
        if profiler is not None and not warm:
            profiler.enable()
        work.train(on_step=restart)
        if profiler is not None:
            profiler.disable()
        timers.total["train"] = time.perf_counter() - measured["started"]
    env.close()
    own = exclusive(timers)
    total = timers.total["train"]
    result: dict[str, Any] = {
        "agent": agent_id,
        "seeds": n_seeds,
        "steps_per_seed": measured["steps"],
        "warmup_steps": warm,
        "seconds": total,
        "env_steps_per_s": n_seeds * measured["steps"] / total,
        "parts": {name: {"label": PARTS[name][0], "seconds": own[name], "share": own[name] / total} for name in PARTS},
        "outside_share": sum(own[name] for name in OUTSIDE) / total,
        "bookkeeping_share": own["train"] / total,
    }
    if profiler is not None:
        profiler.dump_stats(cprofile)
        text = io.StringIO()
        pstats.Stats(profiler, stream=text).sort_stats("tottime").print_stats(15)
        result["cprofile"] = {"path": cprofile, "top_tottime": text.getvalue()}
    return result
