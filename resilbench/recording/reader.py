"""Reading a resilbench recording back: one entity's series, or a summary of the whole file.

Reads ``.rrd`` files with rerun's chunk reader (``rerun.chunk.RrdReader``),
which needs no server and no viewer. Used by ``resilbench inspect`` and by
tests that check what a run recorded.
"""

from __future__ import annotations

import io
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from resilbench.errors import ResilbenchError
from resilbench.recording import entities as E
from resilbench.recording import require_rerun

_DTYPES = {"U8": np.uint8, "I8": np.int8, "U16": np.uint16, "I16": np.int16, "U32": np.uint32, "I32": np.int32,
           "U64": np.uint64, "I64": np.int64, "F16": np.float16, "F32": np.float32, "F64": np.float64}
_CHANNELS = {"L": 1, "RGB": 3, "RGBA": 4, "BGR": 3, "BGRA": 4}
# Run properties (see recorder.open_recorder) shown by RecordingSummary.format, in this order.
_DESCRIBED = [("env", "env"), ("agent", "agent"), ("train_interference", "trained on"), ("train_level", "at level"),
              ("test_interference", "tested on"), ("protocol", "protocol")]


@dataclass
class Series:
    """One entity's rows along one timeline, sorted by time."""

    entity: str
    timeline: str | None
    index: np.ndarray  # timeline values
    #: one value per row: a float (one scalar), a float array (several), an image array or a string
    values: list[Any]

    def __len__(self) -> int:
        return len(self.values)

    def at(self, time: int) -> Any:
        """The value logged at timeline value ``time``."""
        hits = np.flatnonzero(self.index == time)
        if not len(hits):
            raise KeyError(f"{self.entity} has no row at {self.timeline}={time}")
        return self.values[int(hits[-1])]


@dataclass
class RolloutSummary:
    seed: int
    condition: str  # the path part (p_0.20)
    episode: int
    steps: int
    total_return: float
    interfered_steps: int
    action_mismatches: int


@dataclass
class RecordingSummary:
    """What a recording holds."""

    path: Path
    recording_id: str
    name: str | None
    properties: dict[str, Any]
    rollouts: list[RolloutSummary]
    #: every entity path (no leading slash) with its number of timed rows (0: static data only)
    entities: dict[str, int]
    train_metrics: dict[str, int] = field(default_factory=dict)

    @property
    def steps(self) -> int:
        return sum(r.steps for r in self.rollouts)

    def rollout_leaves(self) -> list[str]:
        """Entity paths below a rollout's root (``obs/corrupted``, ``q_values``, ...), as in the docs."""
        leaves: set[str] = set()
        for path in self.entities:
            parts = path.split("/")
            if len(parts) > 3 and parts[0].startswith("seed_") and parts[2].startswith("episode_"):
                leaves.add("/".join(parts[3:]))
        return sorted(leaves)

    def format(self) -> str:
        """A short, printable summary."""
        p = self.properties
        lines = [f"{self.path}: recording {self.name or self.recording_id}"]
        described = [f"{label} {p[key]}" for key, label in _DESCRIBED if p.get(key) is not None]
        if described:
            lines.append("  " + ", ".join(described))
        seeds = sorted({r.seed for r in self.rollouts})
        conditions = list(dict.fromkeys(r.condition for r in self.rollouts))
        lines.append(
            f"  {_count(len(self.rollouts), 'episode')} ({_count(len(seeds), 'seed')} x {_count(len(conditions), 'condition')}), "
            f"{_count(self.steps, 'step')}, {_count(len(self.entities), 'entity', 'entities')}"
        )
        if self.train_metrics:
            names = sorted({path.split("/", 2)[2] for path in self.train_metrics})
            lines.append(f"  training scalars ({sum(self.train_metrics.values()):,} points): {', '.join(names)}")
        if self.rollouts:
            lines.append(f"  {'seed':>4}  {'condition':<12} {'episode':>7} {'steps':>6} {'return':>8} {'interfered':>10} {'mismatches':>10}")
            for r in self.rollouts:
                lines.append(
                    f"  {r.seed:>4}  {r.condition:<12} {r.episode:>7} {r.steps:>6} {r.total_return:>8.1f} "
                    f"{r.interfered_steps:>10} {r.action_mismatches:>10}"
                )
            lines.append(f"  per episode: {', '.join(self.rollout_leaves())}")
        return "\n".join(lines)


def _count(n: int, singular: str, plural: str | None = None) -> str:
    return f"{n:,} {singular if n == 1 else plural or singular + 's'}"


def _reader(path: str | Path) -> Any:
    rr = require_rerun()
    path = Path(path)
    if not path.is_file():
        raise ResilbenchError(f"no recording at {str(path)!r}")
    if path.suffix != ".rrd":
        raise ResilbenchError(f"{str(path)!r} is not a rerun recording (expected a .rrd file)")
    try:
        reader = rr.chunk.RrdReader(path)
        if not reader.recordings():
            raise ValueError("it holds no recording")
    except (ValueError, OSError, RuntimeError) as exc:
        raise ResilbenchError(f"cannot read {str(path)!r} as a rerun recording: {str(exc).splitlines()[0]}") from None
    return reader


def _chunks(reader: Any, path: str | Path) -> Any:
    stream = reader.stream()
    try:
        yield from stream
    except (ValueError, OSError, RuntimeError) as exc:
        raise ResilbenchError(f"{str(path)!r} is corrupt: {str(exc).splitlines()[0]}") from None


def _timeline(batch: Any) -> str | None:
    for name in (E.STEP, E.TRAIN_STEP, E.EPISODE):
        if name in batch.schema.names:
            return name
    return None


def _scalar_rows(column: Any) -> list[Any]:
    out = []
    for row in column.to_pylist():
        values = row or []
        out.append(float(values[0]) if len(values) == 1 else np.asarray(values, dtype=np.float64))
    return out


def _image_rows(column: Any, fmt: dict[str, Any]) -> list[np.ndarray]:
    rr = require_rerun()
    dtype = np.dtype(_DTYPES[rr.encodings.ChannelDatatype(fmt["channel_datatype"]).name])
    channels = _CHANNELS[rr.encodings.ColorModel(fmt["color_model"]).name]
    shape = (fmt["height"], fmt["width"]) + ((channels,) if channels > 1 else ())
    out = []
    for row in column.flatten():  # one blob per row
        raw = np.asarray(row.values, dtype=np.uint8).tobytes()
        out.append(np.frombuffer(raw, dtype=dtype).reshape(shape).copy())
    return out


def _encoded_rows(column: Any) -> list[np.ndarray]:
    from PIL import Image

    return [np.asarray(Image.open(io.BytesIO(np.asarray(row.values, dtype=np.uint8).tobytes()))) for row in column.flatten()]


def read_entity(path: str | Path, entity: str) -> Series:
    """All timed rows of ``entity`` (a path as :func:`resilbench.recording.entities.entity` builds it)."""
    target = "/" + entity.strip("/")
    timed: list[Any] = []
    fmt: dict[str, Any] | None = None
    for chunk in _chunks(_reader(path), path):
        if chunk.entity_path != target:
            continue
        batch = chunk.to_record_batch()
        if chunk.is_static:
            if "Image:format" in batch.schema.names:
                fmt = batch.column("Image:format").to_pylist()[0][0]
        else:
            timed.append(batch)
    if not timed:
        raise ResilbenchError(f"{str(path)!r} has no timed data at {entity!r}")
    timeline = _timeline(timed[0])
    index: list[np.ndarray] = []
    values: list[Any] = []
    for batch in timed:
        names = batch.schema.names
        index.append(np.asarray(batch.column(timeline)) if timeline else np.arange(batch.num_rows))
        if "Scalars:scalars" in names:
            values += _scalar_rows(batch.column("Scalars:scalars"))
        elif "Image:buffer" in names:
            row_fmt = fmt
            if "Image:format" in names:
                row_fmt = batch.column("Image:format").to_pylist()[0][0]
            if row_fmt is None:
                raise ResilbenchError(f"{entity!r} has image data but no image format")
            values += _image_rows(batch.column("Image:buffer"), row_fmt)
        elif "EncodedImage:blob" in names:
            values += _encoded_rows(batch.column("EncodedImage:blob"))
        elif "TextLog:text" in names:
            values += [row[0] for row in batch.column("TextLog:text").to_pylist()]
        else:
            raise ResilbenchError(f"{entity!r} holds components resilbench does not read: {', '.join(names)}")
    order = np.argsort(np.concatenate(index), kind="stable")
    return Series(entity.strip("/"), timeline, np.concatenate(index)[order], [values[i] for i in order])


def summarize(path: str | Path) -> RecordingSummary:
    """Read a recording's properties, entities and per-episode totals (image data is skipped)."""
    reader_path = Path(path)
    rows: dict[str, int] = defaultdict(int)
    sums: dict[str, float] = defaultdict(float)
    properties: dict[str, Any] = {}
    name: str | None = None
    reader = _reader(reader_path)
    recording_id = reader.recordings()[0].recording_id
    reward = E.pattern_regex(E.REWARD)
    active = E.pattern_regex(E.INTERFERENCE_ACTIVE)
    for chunk in _chunks(reader, reader_path):  # image payloads stay undecoded: only row counts are read
        path_str = chunk.entity_path.lstrip("/")
        if path_str.startswith("__properties"):
            batch = chunk.to_record_batch()
            for column in batch.schema.names:
                if column == "RecordingInfo:name":
                    name = batch.column(column).to_pylist()[0][0]
                elif path_str == "__properties/resilbench" and not column.startswith("rerun."):
                    value = batch.column(column).to_pylist()[0]
                    properties[column] = value[0] if isinstance(value, list) and len(value) == 1 else value
            continue
        rows[path_str] += 0 if chunk.is_static else chunk.num_rows
        if not chunk.is_static and (reward.match(path_str) or active.match(path_str)):
            column = chunk.to_record_batch().column("Scalars:scalars")
            sums[path_str] += float(sum(v[0] for v in column.to_pylist()))

    rollouts = []
    for path_str, steps in rows.items():
        match = reward.match(path_str)
        if match is None:
            continue
        fields = {"seed": int(match["seed"]), "condition": match["condition"], "episode": int(match["episode"])}
        rollouts.append(RolloutSummary(
            **fields,
            steps=steps,
            total_return=sums[path_str],
            interfered_steps=round(sums.get(E.entity(E.INTERFERENCE_ACTIVE, **fields), 0.0)),
            action_mismatches=rows.get(E.entity(E.ACTION_MISMATCH, **fields), 0),
        ))
    order = {c: i for i, c in enumerate(dict.fromkeys(p.split("/")[1] for p in rows if p.startswith("seed_")))}
    rollouts.sort(key=lambda r: (order.get(r.condition, 0), r.seed, r.episode))
    train = E.pattern_regex(E.TRAIN_METRIC)
    train_metrics = {p: n for p, n in rows.items() if train.match(p)}
    return RecordingSummary(reader_path, recording_id, name, properties, rollouts, dict(rows), train_metrics)
