"""Schedules: how the label ``i_t`` of Eq. 1 is drawn over an episode.

The paper draws ``i_t`` i.i.d. Bernoulli with probability ``p`` (Section 3.1)
and, in the appendix, from a two-state Markov chain ("Markovian Noise",
which the main text calls appendix E) and from a cosine-wave level
("Background and Training Setting"). A fixed schedule replays a recorded
sequence so that two agents can be scored against the very same
interference (paired evaluation).

A :class:`Schedule` is an immutable description. Its rule
:meth:`Schedule.labels` turns one uniform draw per frame, taken in order from
the frame's episode's own seeded generator, into the label ``i_t``, for the
frames of many envs at once; ``t`` below counts frames from the episode's reset
frame (``t = 0``). The engine draws those uniforms a block at a time (see
:mod:`resilbench.interference.process`); :meth:`Schedule.start` gives the
same labels one frame at a time.
"""

from __future__ import annotations

import abc
import difflib
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np

from resilbench.errors import ConfigError
from resilbench.interference.base import check_probability

#: the interference probability used when neither the user nor the env gives one (the paper's p = 20%)
DEFAULT_LEVEL = 0.2


class Schedule(abc.ABC):
    """An immutable description of how ``i_t`` is drawn."""

    #: the value of the ``schedule=`` option that selects this class
    name: ClassVar[str]
    #: options this schedule accepts (``level`` is handled separately)
    option_names: ClassVar[tuple[str, ...]]
    #: whether ``level`` means something for this schedule
    uses_level: ClassVar[bool] = True
    #: whether each frame's label reads a uniform draw (a fixed sequence draws none)
    draws: ClassVar[bool] = True

    @classmethod
    @abc.abstractmethod
    def from_options(cls, level: float | None, options: Mapping[str, Any], defaults: Mapping[str, Any]) -> Schedule:
        """Build from the user's explicit ``level`` and options, filling gaps from ``defaults``.

        ``defaults`` (the env's ``interference_defaults``) never conflict with
        explicit options: an explicit choice replaces every default it would
        contradict.
        """

    @abc.abstractmethod
    def labels(self, u: np.ndarray, t: np.ndarray, previous: np.ndarray, episode: np.ndarray) -> np.ndarray:
        """The labels ``i_t`` (bool) of ``k`` frames, each from its own env's episode.

        For frame ``i``: ``u[i]`` is its uniform draw in [0, 1), the next
        ``random()`` of its episode's schedule generator (unused when
        :attr:`draws` is false); ``t[i]`` its index in the episode; ``previous[i]``
        the label drawn for the frame before it (1 or 0; -1 at ``t = 0``); and
        ``episode[i]`` the episode's number (0-based since the last seeding).
        """

    def start(self, rng: np.random.Generator, episode: int) -> ScheduleRun:
        """Begin episode number ``episode`` with its own generator, to draw its labels one frame at a time."""
        return ScheduleRun(self, rng, episode)

    @property
    @abc.abstractmethod
    def mean_level(self) -> float:
        """The long-run fraction of interfered frames."""

    @abc.abstractmethod
    def to_dict(self) -> dict[str, Any]:
        """Options that rebuild this schedule exactly (``schedule=`` included)."""


class ScheduleRun:
    """The labels of one episode, one frame at a time: :meth:`Schedule.labels` for a single frame."""

    __slots__ = ("episode", "previous", "rng", "schedule", "t")

    def __init__(self, schedule: Schedule, rng: np.random.Generator, episode: int) -> None:
        self.schedule, self.rng, self.episode = schedule, rng, episode
        self.t, self.previous = 0, -1

    def next(self) -> bool:
        """The label ``i_t`` of the next frame."""
        u = self.rng.random() if self.schedule.draws else 0.0
        label = bool(
            self.schedule.labels(
                np.array([u]), np.array([self.t]), np.array([self.previous]), np.array([self.episode])
            )[0]
        )
        self.t, self.previous = self.t + 1, int(label)
        return label


def _check_level(level: Any) -> float:
    return check_probability("level", level)


# --- i.i.d. Bernoulli -------------------------------------------------------------------------


@dataclass(frozen=True)
class Bernoulli(Schedule):
    """``i_t ~ Bernoulli(p)`` independently per frame (Section 3.1); ``p`` is the ``level``."""

    p: float
    name: ClassVar[str] = "iid"
    option_names: ClassVar[tuple[str, ...]] = ()

    def __post_init__(self) -> None:
        object.__setattr__(self, "p", _check_level(self.p))

    @classmethod
    def from_options(cls, level: float | None, options: Mapping[str, Any], defaults: Mapping[str, Any]) -> Bernoulli:
        return cls(p=level if level is not None else defaults.get("level", DEFAULT_LEVEL))

    def labels(self, u: np.ndarray, t: np.ndarray, previous: np.ndarray, episode: np.ndarray) -> np.ndarray:
        # u is in [0, 1): p = 0 never interferes and p = 1 always does.
        return u < self.p

    @property
    def mean_level(self) -> float:
        return self.p

    def to_dict(self) -> dict[str, Any]:
        return {"schedule": self.name, "level": self.p}


# --- two-state Markov chain -------------------------------------------------------------------


#: appendix E's chain: P(1|1) = 0.55, P(1|0) = 0.05, stationary rate 0.1
MARKOV_DEFAULTS: dict[str, float] = {"p11": 0.55, "p10": 0.05}


@dataclass(frozen=True)
class Markov(Schedule):
    """A two-state Markov chain: ``P(i_t = 1 | i_{t-1} = 1) = p11``, ``P(i_t = 1 | i_{t-1} = 0) = p10``.

    Its stationary rate is ``level = p10 / (1 - p11 + p10)`` and an
    interference lasts ``1 / (1 - p11)`` frames on average. Any two of
    ``level``, ``p11`` ("persistence") and ``p10`` determine the third:
    ``p10 = level * (1 - p11) / (1 - level)`` and
    ``p11 = 1 - p10 * (1 - level) / level``. ``matrix=[[P00, P01], [P10, P11]]``
    (rows: previous label, columns: next label) is accepted too. The defaults
    are appendix E's chain, ``p11 = 0.55``, ``p10 = 0.05`` (level 0.1); a
    ``level`` alone keeps ``p11 = 0.55``.
    """

    p11: float
    p10: float
    name: ClassVar[str] = "markov"
    option_names: ClassVar[tuple[str, ...]] = ("p11", "p10", "matrix")

    def __post_init__(self) -> None:
        object.__setattr__(self, "p11", check_probability("p11", self.p11))
        object.__setattr__(self, "p10", check_probability("p10", self.p10))
        if self.p11 == 1.0 and self.p10 == 0.0:
            raise ConfigError(
                "a Markov schedule with p11 = 1 and p10 = 0 never changes state: it has no unique stationary rate"
            )

    @classmethod
    def from_options(cls, level: float | None, options: Mapping[str, Any], defaults: Mapping[str, Any]) -> Markov:
        known: dict[str, float] = {k: check_probability(k, options[k]) for k in ("p11", "p10") if k in options}
        if level is not None:
            known["level"] = _check_level(level)
        if "matrix" in options:
            if known:
                raise ConfigError("give the Markov schedule either matrix= or two of level, p11, p10, not both")
            p11, p10 = _from_matrix(options["matrix"])
            return cls(p11=p11, p10=p10)
        if len(known) == 3:
            raise ConfigError("level, p11 and p10 over-determine the Markov schedule: give any two of them")
        for name in ("level", "p11", "p10"):
            if len(known) >= 2:
                break
            if name in known:
                continue
            if name == "level":
                if "level" in defaults:
                    known["level"] = _check_level(defaults["level"])
            else:
                known[name] = check_probability(name, defaults.get(name, MARKOV_DEFAULTS[name]))
        return cls._solve(known)

    @classmethod
    def _solve(cls, known: Mapping[str, float]) -> Markov:
        if "p11" in known and "p10" in known:
            return cls(p11=known["p11"], p10=known["p10"])
        level = known["level"]
        if "p11" in known:
            p11 = known["p11"]
            if level == 1.0:
                if p11 < 1.0:
                    raise ConfigError("a Markov stationary level of 1 needs p11 = 1")
                return cls(p11=1.0, p10=1.0)
            p10 = level * (1.0 - p11) / (1.0 - level)
            if p10 > 1.0:
                raise ConfigError(
                    f"level {level:g} with p11 = {p11:g} needs p10 = {p10:.3g} > 1: raise p11 (the persistence)"
                )
            return cls(p11=p11, p10=p10)
        p10 = known["p10"]
        if level == 0.0:
            if p10 > 0.0:
                raise ConfigError("a Markov stationary level of 0 needs p10 = 0")
            return cls(p11=0.0, p10=0.0)
        p11 = 1.0 - p10 * (1.0 - level) / level
        if p11 < 0.0:
            raise ConfigError(f"level {level:g} with p10 = {p10:g} needs p11 = {p11:.3g} < 0: lower p10 or raise level")
        return cls(p11=p11, p10=p10)

    def labels(self, u: np.ndarray, t: np.ndarray, previous: np.ndarray, episode: np.ndarray) -> np.ndarray:
        p = np.where(previous > 0, self.p11, self.p10)
        # The first frame is drawn from the stationary distribution, so the chain is
        # stationary from t = 0 and every frame is interfered with probability `mean_level`.
        p[previous < 0] = self.mean_level
        return u < p

    @property
    def mean_level(self) -> float:
        return self.p10 / (1.0 - self.p11 + self.p10)

    @property
    def mean_duration(self) -> float:
        """Mean length of a run of interfered frames, ``1 / (1 - p11)``."""
        return math.inf if self.p11 == 1.0 else 1.0 / (1.0 - self.p11)

    def to_dict(self) -> dict[str, Any]:
        return {"schedule": self.name, "p11": self.p11, "p10": self.p10}


def _from_matrix(matrix: Any) -> tuple[float, float]:
    try:
        m = np.asarray(matrix, dtype=np.float64)
    except (TypeError, ValueError):
        raise ConfigError(f"matrix must be a 2x2 list of numbers, got {matrix!r}") from None
    if m.shape != (2, 2):
        raise ConfigError(f"matrix must be 2x2 ([[P00, P01], [P10, P11]]), got shape {m.shape}")
    if np.any(m < 0) or np.any(m > 1) or not np.allclose(m.sum(axis=1), 1.0, atol=1e-9):
        raise ConfigError(f"matrix must be stochastic: entries in [0, 1] and each row summing to 1, got {m.tolist()}")
    return float(m[1, 1]), float(m[0, 1])


# --- cosine-wave level ------------------------------------------------------------------------


@dataclass(frozen=True)
class CosineWave(Schedule):
    """``i_t ~ Bernoulli(level(t))``, a cosine-wave level held for ``every`` frames.

    The paper (appendix, "Background and Training Setting") samples the level
    "from a cosine-wave in a range of [0%, 30%] for every ten steps" and gives
    no period or phase. We use

    ``level(t) = low + (high - low) * (1 - cos(2 pi * b * every / period)) / 2``

    with block ``b = floor(t / every)``: the level starts at ``low`` on the
    reset frame, peaks at ``high`` after half a period and changes only every
    ``every`` frames; ``period = 200`` frames is one wave per full
    CartPole-v0 episode. A ``level`` alone means ``low = 0, high = 2 * level``.
    """

    low: float
    high: float
    every: int = 10
    period: int = 200
    #: level_at() of each block so far (see _block_levels)
    _levels: np.ndarray = field(init=False, repr=False, compare=False)
    name: ClassVar[str] = "cosine"
    option_names: ClassVar[tuple[str, ...]] = ("low", "high", "every", "period")

    def __post_init__(self) -> None:
        low, high = check_probability("low", self.low), check_probability("high", self.high)
        if low > high:
            raise ConfigError(f"cosine schedule needs low <= high, got low={low:g}, high={high:g}")
        object.__setattr__(self, "low", low)
        object.__setattr__(self, "high", high)
        for name in ("every", "period"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
                raise ConfigError(f"{name} must be an integer >= 1 (frames), got {value!r}")
            object.__setattr__(self, name, int(value))
        object.__setattr__(self, "_levels", np.empty(0))

    @classmethod
    def from_options(cls, level: float | None, options: Mapping[str, Any], defaults: Mapping[str, Any]) -> CosineWave:
        timing = {
            k: options[k] if k in options else defaults[k] for k in ("every", "period") if k in options or k in defaults
        }
        if "low" in options or "high" in options:
            if level is not None:
                raise ConfigError("give the cosine schedule either level (its mean) or low/high, not both")
            low = options.get("low", 0.0)
            high = options.get("high", max(check_probability("low", low), 0.3))
            return cls(low=low, high=high, **timing)
        if level is None and ("low" in defaults or "high" in defaults):
            return cls(low=defaults.get("low", 0.0), high=defaults.get("high", 0.3), **timing)
        if level is None:
            level = defaults.get("level")
        if level is None:
            return cls(low=0.0, high=0.3, **timing)
        level = _check_level(level)
        if level > 0.5:
            raise ConfigError(f"a cosine level of {level:g} needs high = {2 * level:g} > 1: give low and high instead")
        return cls(low=0.0, high=2.0 * level, **timing)

    def level_at(self, t: int) -> float:
        block_start = (t // self.every) * self.every
        return self.low + (self.high - self.low) * (1.0 - math.cos(2.0 * math.pi * block_start / self.period)) / 2.0

    def labels(self, u: np.ndarray, t: np.ndarray, previous: np.ndarray, episode: np.ndarray) -> np.ndarray:
        block = t // self.every
        return u < self._block_levels(int(block.max(initial=0)) + 1)[block]

    def _block_levels(self, blocks: int) -> np.ndarray:
        """``level_at`` of the first ``blocks`` blocks, computed once by ``level_at`` itself.

        Scalar ``math.cos`` keeps every level exactly ``level_at``'s (numpy's
        vectorised ``cos`` may round differently); the table grows as episodes do.
        """
        if blocks > len(self._levels):
            more = range(len(self._levels), max(blocks, 2 * len(self._levels), 64))
            levels = [self.level_at(b * self.every) for b in more]
            object.__setattr__(self, "_levels", np.concatenate([self._levels, levels]))
        return self._levels

    @property
    def mean_level(self) -> float:
        # Average over a whole number of blocks and periods.
        horizon = math.lcm(self.every, self.period)
        return float(np.mean([self.level_at(t) for t in range(horizon)]))

    def to_dict(self) -> dict[str, Any]:
        return {"schedule": self.name, "low": self.low, "high": self.high, "every": self.every, "period": self.period}


# --- fixed, recorded sequence -----------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class Fixed(Schedule):
    """Replay a given sequence of labels: ``i_t = sequence[e][t]`` in episode ``e``.

    ``sequence`` is one list of labels (used for every episode) or a list of
    lists, one per episode (episode ``e`` uses row ``e mod len(rows)``). A
    nonzero value means interfered, so a recorded ``interference_label``
    sequence (see ``recorded_labels()`` on the wrappers) can be passed as is;
    a mixture still draws the type from its own seeded generator. An episode
    longer than its row continues from the row's start (cyclically), so an
    agent that survives longer than the recorded one still sees interference
    at the recorded rate.
    """

    sequence: tuple[np.ndarray, ...] = field(repr=False)
    #: the rows side by side, padded to the longest, and their lengths, for labels() to index many frames at once
    _table: np.ndarray = field(init=False, repr=False)
    _lengths: np.ndarray = field(init=False, repr=False)
    name: ClassVar[str] = "fixed"
    option_names: ClassVar[tuple[str, ...]] = ("sequence",)
    uses_level: ClassVar[bool] = False
    draws: ClassVar[bool] = False

    def __post_init__(self) -> None:
        rows = _rows(self.sequence)
        object.__setattr__(self, "sequence", rows)
        table = np.zeros((len(rows), max(len(row) for row in rows)), dtype=bool)
        for r, row in enumerate(rows):
            table[r, : len(row)] = row
        object.__setattr__(self, "_table", table)
        object.__setattr__(self, "_lengths", np.array([len(row) for row in rows], dtype=np.int64))

    @classmethod
    def from_options(cls, level: float | None, options: Mapping[str, Any], defaults: Mapping[str, Any]) -> Fixed:
        if level is not None:
            raise ConfigError("level does not apply to the fixed schedule: the sequence sets every label")
        if "sequence" not in options:
            raise ConfigError("the fixed schedule needs sequence=[0, 1, ...] (or one list per episode)")
        return cls(sequence=options["sequence"])

    def labels(self, u: np.ndarray, t: np.ndarray, previous: np.ndarray, episode: np.ndarray) -> np.ndarray:
        row = episode % len(self.sequence)
        return self._table[row, t % self._lengths[row]]

    @property
    def mean_level(self) -> float:
        return float(np.mean(np.concatenate(self.sequence)))

    def to_dict(self) -> dict[str, Any]:
        return {"schedule": self.name, "sequence": [row.astype(int).tolist() for row in self.sequence]}


def _rows(sequence: Any) -> tuple[np.ndarray, ...]:
    if isinstance(sequence, np.ndarray):
        sequence = sequence.tolist()
    if not isinstance(sequence, Sequence) or isinstance(sequence, str) or len(sequence) == 0:
        raise ConfigError("sequence must be a non-empty list of labels or a list of such lists")
    nested = isinstance(sequence[0], (Sequence, np.ndarray)) and not isinstance(sequence[0], str)
    raw_rows = list(sequence) if nested else [sequence]
    rows = []
    for row in raw_rows:
        try:
            arr = np.asarray(row)
        except (TypeError, ValueError):
            raise ConfigError("sequence rows must be lists of integer labels") from None
        if arr.ndim != 1 or arr.size == 0 or not (np.issubdtype(arr.dtype, np.integer) or arr.dtype == bool):
            raise ConfigError("sequence rows must be non-empty lists of integer labels (0 = clean, >0 = interfered)")
        if np.any(arr < 0):
            raise ConfigError("sequence labels must be >= 0")
        rows.append(arr > 0)
    return tuple(rows)


SCHEDULES: dict[str, type[Schedule]] = {cls.name: cls for cls in (Bernoulli, Markov, CosineWave, Fixed)}


def schedule_class(name: str) -> type[Schedule]:
    """The schedule class selected by ``schedule=name``; unknown names get a suggestion."""
    try:
        return SCHEDULES[name]
    except (KeyError, TypeError):
        close = difflib.get_close_matches(str(name), list(SCHEDULES), n=1, cutoff=0.5)
        hint = f"; did you mean {close[0]!r}?" if close else ""
        raise ConfigError(f"unknown schedule {name!r}{hint} (valid: {', '.join(SCHEDULES)})") from None
