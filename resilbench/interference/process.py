"""The corruption engine: Eq. 1 applied to batches of frames from ``n`` envs.

Every wrapper (single env, vector env, multi-agent) is a thin layer over one
:class:`InterferenceProcess`. Per env it keeps the schedule's run, the seeded
generators and the last observed frame; per call it draws ``i_t`` for each
frame, groups the interfered frames by type and corrupts each group with one
batched call, so a gradient attack on 64 sub-envs is one call per step.

Seeding and episodes
--------------------
Each env has a base seed. Episode ``e`` since the last seeding gets its own
three generators (schedule, mixture type, noise) from
``SeedSequence(base, spawn_key=(STREAM_KEY, e))``. So the interference of an
episode depends only on the base seed and the episode's number, never on how
long earlier episodes lasted: two agents evaluated from the same seeds see
the same labels and noise in every episode (paired evaluation), with no
coordination by the harness. ``STREAM_KEY`` keeps these streams independent
of the env's own generator even when both are seeded with the same integer.
Schedules restart with each episode (a Markov chain from its stationary
distribution, the cosine wave from its phase 0).

Seeding an env (``reset(seed=s)`` or :meth:`InterferenceProcess.reseed`)
sets its base seed to ``s`` and its episode count to 0 at its next episode
start. Without a seed the episode count goes up by one.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from resilbench.errors import ConfigError, ResilbenchError
from resilbench.interference.base import Batch, BoundTarget, FrameSpace, Interference, as_attack_target
from resilbench.interference.calibration import Calibration
from resilbench.interference.mixture import Mixture
from resilbench.interference.schedules import Schedule

#: spawn-key prefix of the interference streams (see module docs)
STREAM_KEY = 0x1E7F

SeedLike = int | Sequence[int]


def check_seed(seed: Any) -> int | tuple[int, ...]:
    """A seed as SeedSequence entropy: a non-negative int or a sequence of them."""
    if isinstance(seed, (bool, np.bool_)):
        raise ConfigError(f"seed must be a non-negative integer, got {seed!r}")
    if isinstance(seed, (int, np.integer)):
        if seed < 0:
            raise ConfigError(f"seed must be a non-negative integer, got {seed}")
        return int(seed)
    if isinstance(seed, Sequence) and seed and not isinstance(seed, str):
        return tuple(check_seed(s) for s in seed)  # type: ignore[misc]
    raise ConfigError(f"seed must be a non-negative integer, got {seed!r}")


def fresh_seed() -> int:
    """Fresh OS entropy as a seed (recorded, so an unseeded run can still be replayed)."""
    return int(np.random.SeedSequence().entropy)  # type: ignore[arg-type]


class EpisodeStreams:
    """The three generators of one episode (schedule, mixture type, noise; see module docs).

    Generators are made on first use: most episodes of most types never
    touch the type or noise stream, and making one costs ~10 us.
    """

    __slots__ = ("_rngs", "_seqs")

    def __init__(self, base: int | tuple[int, ...], episode: int) -> None:
        entropy = list(base) if isinstance(base, tuple) else base
        self._seqs = np.random.SeedSequence(entropy, spawn_key=(STREAM_KEY, episode)).spawn(3)
        self._rngs: list[np.random.Generator | None] = [None, None, None]

    def _get(self, i: int) -> np.random.Generator:
        rng = self._rngs[i]
        if rng is None:
            rng = self._rngs[i] = np.random.Generator(np.random.PCG64(self._seqs[i]))
        return rng

    @property
    def schedule(self) -> np.random.Generator:
        return self._get(0)

    @property
    def type(self) -> np.random.Generator:
        return self._get(1)

    @property
    def noise(self) -> np.random.Generator:
        return self._get(2)


@dataclass
class Corruption:
    """The result of corrupting ``k`` frames."""

    obs: np.ndarray  # (k, *frame) what the agent observes, in the observation dtype
    clean: np.ndarray  # (k, *frame) the uncorrupted frames
    labels: np.ndarray  # (k,) int64: 0 clean, else the 1-based component index
    types: np.ndarray  # (k,) object: the component's type id, or None

    @property
    def interfered(self) -> np.ndarray:
        return self.labels > 0

    def info(self, i: int) -> dict[str, Any]:
        """The info keys of frame ``i`` (plain Python scalars, so vector envs batch them as arrays)."""
        return {
            "interfered": bool(self.labels[i] > 0),
            "interference_type": self.types[i],
            "interference_label": int(self.labels[i]),
            "clean_obs": self.clean[i].copy(),
        }


class InterferenceProcess:
    """Eq. 1 over ``n_envs`` envs; see the module docs for seeding.

    ``interference=None`` leaves every frame clean but still reports the info
    keys, so code that reads them works on clean runs too.
    """

    def __init__(
        self,
        interference: Interference | None,
        schedule: Schedule | None,
        space: FrameSpace,
        n_envs: int,
        *,
        seeds: Sequence[SeedLike | None] | None = None,
        calibration: Calibration | None = None,
        record: bool = False,
    ) -> None:
        if interference is not None and schedule is None:
            raise ConfigError("an interference type needs a schedule")
        self.interference = interference
        self.schedule = schedule
        self.space = space
        self.n_envs = n_envs
        if isinstance(interference, Mixture):
            self.components: list[Interference] = list(interference.components)
            self.mixture: Mixture | None = interference if len(self.components) > 1 else None
        else:
            self.components = [interference] if interference is not None else []
            self.mixture = None
        if calibration is None and any(c.needs_calibration(space) for c in self.components):
            raise ConfigError(f"{interference.type_id} needs a calibration of the env's clean states")  # type: ignore[union-attr]
        self.calibration = calibration
        if seeds is None:
            seeds = [None] * n_envs
        if len(seeds) != n_envs:
            raise ConfigError(f"got {len(seeds)} seeds for {n_envs} envs")
        self._base = [fresh_seed() if s is None else check_seed(s) for s in seeds]
        self._episode = np.full(n_envs, -1, dtype=np.int64)
        self._pending: list[int | tuple[int, ...] | None] = [None] * n_envs
        self._runs: list[Any] = [None] * n_envs
        self._streams: list[EpisodeStreams | None] = [None] * n_envs
        self._prev = np.zeros((n_envs, *space.shape), dtype=np.float64)
        self._has_prev = np.zeros(n_envs, dtype=bool)
        self._started = np.zeros(n_envs, dtype=bool)
        self._target: BoundTarget | None = None
        self._device: Any = None
        self._records: list[list[list[int]]] | None = [[] for _ in range(n_envs)] if record else None

    # --- configuration -------------------------------------------------------------------

    @property
    def seeds(self) -> list[int | tuple[int, ...]]:
        """Each env's current base seed (fresh entropy where none was given)."""
        return list(self._base)

    def reseed(self, seeds: Sequence[SeedLike], env_index: Sequence[int] | None = None) -> None:
        """Seed the listed envs (default: all) from their next episode on (see module docs)."""
        index = range(self.n_envs) if env_index is None else [int(j) for j in env_index]
        seeds = list(seeds)
        if len(seeds) != len(index):
            raise ConfigError(f"got {len(seeds)} seeds for {len(index)} envs")
        for j, s in zip(index, seeds, strict=True):
            if not 0 <= j < self.n_envs:
                raise ConfigError(f"env index {j} out of range for {self.n_envs} envs")
            self._pending[j] = check_seed(s)

    def attach(self, target: Any, device: Any = None) -> None:
        """Attach the attacked agent's Q function (see :class:`~resilbench.interference.base.AttackTarget`).

        ``device`` is where the attacked frames are put (default: CPU).
        """
        self._target = None if target is None else as_attack_target(target)
        self._device = device

    # --- the engine ----------------------------------------------------------------------

    def _start_episode(self, j: int) -> None:
        pending = self._pending[j]
        if pending is not None:
            self._base[j], self._episode[j], self._pending[j] = pending, 0, None
        else:
            self._episode[j] += 1
        streams = self._streams[j] = EpisodeStreams(self._base[j], int(self._episode[j]))
        self._runs[j] = self.schedule.start(streams.schedule, int(self._episode[j])) if self.schedule else None
        self._has_prev[j] = False
        self._started[j] = True
        if self._records is not None:
            self._records[j].append([])

    def corrupt(self, frames: Any, env_index: Any, first: Any) -> Corruption:
        """Apply Eq. 1 to ``k`` frames; ``env_index[i]`` is frame ``i``'s env, ``first[i]`` marks a reset frame.

        An env may appear twice, in order: the last frame of its ending episode
        (``first=False``) and the reset frame of its next one (``first=True``).
        """
        frames = np.asarray(frames)
        env_index = np.asarray(env_index, dtype=np.int64)
        first = np.asarray(first, dtype=bool).copy()
        k = len(env_index)
        if frames.shape != (k, *self.space.shape):
            raise ResilbenchError(f"expected frames of shape {(k, *self.space.shape)}, got {frames.shape}")

        # A frame has a previous frame unless it starts an episode; an env's final frame
        # (listed before its reset frame) still sees its own episode's last frame.
        first |= ~self._started[env_index]
        previous = self._prev[env_index]
        has_previous = self._has_prev[env_index] & ~first

        chosen = np.full(k, -1, dtype=np.int64)  # component index per frame, -1 = clean
        streams: list[EpisodeStreams] = []
        episode_records: list[list[int]] = []  # where each frame's label is recorded
        for i, (j, starts) in enumerate(zip(env_index.tolist(), first.tolist(), strict=True)):
            if starts:
                self._start_episode(j)
            streams.append(self._streams[j])  # type: ignore[arg-type]
            if self._records is not None:
                episode_records.append(self._records[j][-1])
            if not self.components:
                continue
            interfered = self._runs[j].next()
            # The type is drawn on every frame, so type draws stay aligned with time steps.
            component = self.mixture.draw(self._streams[j].type) if self.mixture is not None else 0  # type: ignore[union-attr]
            if interfered:
                chosen[i] = component

        obs = frames.copy()
        labels = np.zeros(k, dtype=np.int64)
        types = np.full(k, None, dtype=object)
        x = frames.astype(np.float64)
        for c, component in enumerate(self.components):
            idx = np.flatnonzero(chosen == c)
            if idx.size == 0:
                continue
            batch = self._batch(idx, x, env_index, first, previous, has_previous, streams)
            ok = component.applicable(batch)
            if not ok.all():
                idx = idx[ok]
                if idx.size == 0:
                    continue
                batch = self._batch(idx, x, env_index, first, previous, has_previous, streams)
            obs[idx] = self.space.finish(component.corrupt(batch))
            labels[idx] = c + 1
            types[idx] = component.type_id

        # Each env's last frame in the call (its reset frame, if it has two) is what it shows next.
        reversed_first = np.unique(env_index[::-1], return_index=True)[1]
        last = k - 1 - reversed_first
        self._prev[env_index[last]] = obs[last]
        self._has_prev[env_index[last]] = True
        for record, label in zip(episode_records, labels.tolist(), strict=False):
            record.append(label)
        return Corruption(obs=obs, clean=frames.copy(), labels=labels, types=types)

    def _batch(
        self,
        idx: np.ndarray,
        x: np.ndarray,
        env_index: np.ndarray,
        first: np.ndarray,
        previous: np.ndarray,
        has_previous: np.ndarray,
        streams: list[EpisodeStreams],
    ) -> Batch:
        return Batch(
            frames=x[idx],
            env_index=env_index[idx],
            first=first[idx],
            previous=previous[idx],
            has_previous=has_previous[idx],
            rngs=[streams[i].noise for i in idx],
            space=self.space,
            calibration=self.calibration,
            target=self._target,
            device=self._device,
        )

    def recorded_labels(self, env: int = 0) -> list[np.ndarray]:
        """The ``interference_label`` of every frame, one array per episode of env ``env``.

        Pass the result as ``sequence=`` of the fixed schedule to replay it.
        Needs ``record=True``.
        """
        if self._records is None:
            raise ResilbenchError("labels were not recorded: create the wrapper with record=True")
        return [np.asarray(ep, dtype=np.int64) for ep in self._records[env]]
