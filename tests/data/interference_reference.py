"""Reference traces of the interference wrappers, to pin their output bit for bit.

Each trace runs ``InterferenceWrapper`` or ``VectorInterferenceWrapper`` over
CartPole for a few hundred steps with one interference type, schedule and
autoreset mode, and keeps every observation, termination, info key (final
frames and masks included), the recorded labels and the calls an attack made
to its target. ``tests/test_interference_reference.py`` recomputes the traces
and compares them exactly with ``interference_reference.npz``, which this
script wrote with the engine as it was when the reference was taken.

Results already produced must reproduce, so rewrite the reference
(``python tests/data/interference_reference.py``) only for a change that is
meant to alter the numbers, and say so.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Iterator
from functools import partial
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from gymnasium.vector import AutoresetMode, SyncVectorEnv

from resilbench.interference.calibration import Calibration
from resilbench.interference.wrappers import InterferenceWrapper, VectorInterferenceWrapper

PATH = Path(__file__).with_suffix(".npz")

#: type key -> (type id, type options)
TYPES: dict[str, tuple[str | None, dict[str, Any]]] = {
    "none": (None, {}),
    "gaussian": ("gaussian-v0", {}),
    "blackout": ("blackout-v0", {}),
    "whiteout": ("whiteout-v0", {}),
    "frozen": ("frozen-v0", {}),
    "mixture": ("mixture-v0", {"components": ["gaussian-v0", "frozen-v0"], "weights": [0.4, 0.6]}),
    "fgsm": ("fgsm-v0", {"eps": 0.3}),
}
#: schedule key -> schedule options; cosine with a short wave, so that short episodes see many levels
SCHEDULES: dict[str, dict[str, Any]] = {
    "iid": {"schedule": "iid", "level": 0.3},
    "markov": {"schedule": "markov", "level": 0.3},
    "cosine": {"schedule": "cosine", "low": 0.1, "high": 0.7, "every": 3, "period": 24},
    "fixed": {"schedule": "fixed", "sequence": [[0, 1, 1, 0, 1, 1, 1], [1, 0, 0], [0, 0, 0, 0, 1]]},
}
MODES = {"same": AutoresetMode.SAME_STEP, "next": AutoresetMode.NEXT_STEP, "disabled": AutoresetMode.DISABLED}

#: a fixed calibration, so that the traces do not depend on a calibration rollout or its cache
CALIBRATION = Calibration(
    mean=np.zeros(4),
    std=np.array([0.5, 0.8, 0.1, 0.9]),
    min=np.array([-2.0, -2.5, -0.2, -3.0]),
    max=np.array([2.0, 2.5, 0.2, 3.0]),
    frames=1,
    pixels=False,
)


class Target:
    """A small Q-network in the full target form that logs what every call received."""

    def __init__(self) -> None:
        generator = torch.Generator().manual_seed(0)
        self.w1 = torch.randn(4, 16, generator=generator)
        self.w2 = torch.randn(16, 2, generator=generator)
        self.calls: list[tuple[np.ndarray, np.ndarray]] = []

    def __call__(self, obs: torch.Tensor, env_index: np.ndarray, first: np.ndarray) -> torch.Tensor:
        self.calls.append((np.array(env_index), np.array(first)))
        return torch.tanh(obs @ self.w1) @ self.w2


def encode(value: Any) -> np.ndarray:
    """One info value as a plain (non-object) array: None is ``"<None>"``, a missing final frame NaNs."""
    if value is None:
        return np.array("<None>")
    if isinstance(value, np.ndarray) and value.dtype == object:
        items = list(value)
        if all(v is None or isinstance(v, str) for v in items):
            return np.array(["<None>" if v is None else v for v in items])
        shape = next(np.shape(v) for v in items if v is not None)
        return np.stack([np.full(shape, np.nan, np.float32) if v is None else np.asarray(v) for v in items])
    return np.asarray(value)


def flatten(prefix: str, value: Any) -> Iterator[tuple[str, np.ndarray]]:
    """``(path, array)`` for every leaf of a (nested) info dict."""
    if isinstance(value, dict):
        for key in sorted(value):
            yield from flatten(f"{prefix}.{key}", value[key])
    else:
        yield prefix, encode(value)


class Trace:
    """The arrays of one run, by path: each value with the event (reset, step, ...) it came from."""

    def __init__(self) -> None:
        self.values: dict[str, list[np.ndarray]] = {}
        self.events: dict[str, list[int]] = {}
        self.event = 0

    def add(self, kind: str, **parts: Any) -> None:
        for name, value in parts.items():
            for path, array in flatten(f"{kind}.{name}", value):
                self.values.setdefault(path, []).append(array)
                self.events.setdefault(path, []).append(self.event)
        self.event += 1

    def arrays(self, name: str) -> dict[str, np.ndarray]:
        """The trace as a few arrays: ``name|layout`` and one ``name|group`` per dtype and row shape.

        Each path's values are joined along their first axis into the group of their dtype and row
        shape. The layout (JSON) maps every path to ``[group, offset, rows, origin]``, where ``origin``
        indexes ``origins``: the events the path appeared in and the number of rows each gave.
        """
        groups: dict[str, list[np.ndarray]] = {}
        sizes: dict[str, int] = {}
        paths: dict[str, list[Any]] = {}
        origins: list[list[list[int]]] = []
        for path, values in self.values.items():
            rows = [np.atleast_1d(v) for v in values]
            joined = np.concatenate(rows)
            group = f"{joined.dtype.kind}{joined.dtype.itemsize}{list(joined.shape[1:])}"
            origin = [self.events[path], [len(r) for r in rows]]
            if origin not in origins:
                origins.append(origin)
            offset = sizes.get(group, 0)
            paths[path] = [group, offset, len(joined), origins.index(origin)]
            groups.setdefault(group, []).append(joined)
            sizes[group] = offset + len(joined)
        out = {f"{name}|{group}": np.concatenate(parts) for group, parts in groups.items()}
        out[f"{name}|layout"] = np.array(json.dumps({"paths": paths, "origins": origins}, sort_keys=True))
        return out


def _options(type_key: str, schedule_key: str) -> tuple[str | None, dict[str, Any]]:
    type_id, options = TYPES[type_key]
    if type_id is None:
        return None, {}
    return type_id, {**SCHEDULES[schedule_key], **options}


def _recorded(trace: Trace, labels: list[np.ndarray]) -> None:
    trace.add(
        "recorded",
        labels=np.concatenate(labels),
        lengths=np.array([len(a) for a in labels], dtype=np.int64),
    )


def vector_trace(type_key: str, schedule_key: str, mode_key: str, *, n: int = 3, steps: int = 150) -> Trace:
    """Sub-envs of CartPole-v0 under random actions, with a reseed, a full reset and (disabled) partial resets."""
    type_id, options = _options(type_key, schedule_key)
    env = SyncVectorEnv([lambda: gym.make("CartPole-v0")] * n, autoreset_mode=MODES[mode_key])
    vec = VectorInterferenceWrapper(env, type_id, seeds=11, calibration=CALIBRATION, record=True, **options)
    target = Target()
    if type_key == "fgsm":
        vec.attach(target)
    trace = Trace()
    obs, info = vec.reset()
    trace.add("reset", obs=obs, info=info)
    rng = np.random.default_rng(5)
    for step in range(steps):
        if step == 60:
            vec.reseed([1234], [1])
        if step == 100:
            obs, info = vec.reset()
            trace.add("reset", obs=obs, info=info)
        obs, _, terminated, truncated, info = vec.step(rng.integers(0, 2, n))
        trace.add("step", obs=obs, terminated=terminated, truncated=truncated, info=info)
        done = terminated | truncated
        if mode_key == "disabled" and done.any():
            obs, info = vec.reset(options={"reset_mask": done})
            trace.add("reset", obs=obs, info=info)
    for j in range(n):
        _recorded(trace, vec.recorded_labels(j))
    for env_index, first in target.calls:
        trace.add("call", env_index=env_index, first=first)
    return trace


def single_trace(
    type_key: str,
    schedule_key: str,
    *,
    env_id: str = "CartPole-v0",
    steps: int = 150,
    policy: Callable[[np.ndarray, np.random.Generator], int] | None = None,
) -> Trace:
    """One CartPole env; episodes restart with seeded and unseeded resets, and a reseed halfway."""
    type_id, options = _options(type_key, schedule_key)
    env = InterferenceWrapper(gym.make(env_id), type_id, seed=3, calibration=CALIBRATION, record=True, **options)
    target = Target()
    if type_key == "fgsm":
        env.attach(target)
    trace = Trace()
    obs, info = env.reset()
    trace.add("reset", obs=obs, info=info)
    rng = np.random.default_rng(7)
    episode = 0
    for step in range(steps):
        if step == 70:
            env.reseed(99)
        action = int(rng.integers(0, 2)) if policy is None else policy(info["clean_obs"], rng)
        obs, _, terminated, truncated, info = env.step(action)
        trace.add("step", obs=obs, terminated=terminated, truncated=truncated, info=info)
        if terminated or truncated:
            episode += 1
            obs, info = env.reset(seed=500 + episode if episode % 3 == 0 else None)
            trace.add("reset", obs=obs, info=info)
    _recorded(trace, env.recorded_labels())
    for env_index, first in target.calls:
        trace.add("call", env_index=env_index, first=first)
    return trace


def balance(clean: np.ndarray, rng: np.random.Generator) -> int:
    """A policy that keeps CartPole-v1 up for its 500 frames (longer than one block of schedule draws)."""
    return int(clean[2] + 0.5 * clean[3] + 0.01 * clean[0] + 0.1 * clean[1] > 0)


def traces() -> dict[str, Callable[[], Trace]]:
    """Every reference trace, by name, as a function that runs it."""
    out: dict[str, Callable[[], Trace]] = {}
    for type_key in TYPES:
        for schedule_key in SCHEDULES:
            if type_key == "none" and schedule_key != "iid":
                continue
            out[f"vector/{type_key}/{schedule_key}/same"] = partial(vector_trace, type_key, schedule_key, "same")
            out[f"single/{type_key}/{schedule_key}"] = partial(single_trace, type_key, schedule_key)
    for type_key, schedule_key in [("blackout", "iid"), ("frozen", "markov"), ("mixture", "cosine"), ("fgsm", "fixed")]:
        for mode_key in ("next", "disabled"):
            out[f"vector/{type_key}/{schedule_key}/{mode_key}"] = partial(
                vector_trace, type_key, schedule_key, mode_key
            )
    for type_key, schedule_key in [("blackout", "iid"), ("mixture", "markov")]:
        out[f"long/{type_key}/{schedule_key}"] = partial(
            single_trace, type_key, schedule_key, env_id="CartPole-v1", steps=800, policy=balance
        )
    return out


def reference() -> dict[str, np.ndarray]:
    """All traces as one flat mapping of arrays (the layout of the ``.npz`` file)."""
    out: dict[str, np.ndarray] = {}
    for name, run in traces().items():
        out.update(run().arrays(name))
    return out


if __name__ == "__main__":
    torch.set_num_threads(1)
    np.savez_compressed(PATH, **reference())
    print(f"wrote {PATH.name}")
