"""Result files: provenance, atomic writes and schema validation.

Every ``results.json`` is validated against ``leaderboards/schema/results.schema.json``
(shipped inside the package as ``resilbench/schema/``) before it is written,
and written atomically: a run killed midway leaves either the old file or the
new one, never half of one.
"""

from __future__ import annotations

import hashlib
import json
import os
import platform
import secrets
import subprocess
from datetime import datetime, timezone
from functools import cache
from importlib import resources
from pathlib import Path
from typing import Any

from resilbench.version import __version__
from resilbench.digests import finite
from resilbench.errors import ResilbenchError

RESULTS_SCHEMA_VERSION = "1.1"
LEADERBOARD_SCHEMA_VERSION = "1.1"


class CorruptResultError(ResilbenchError):
    """A result or leaderboard file that does not parse or does not match its schema."""


@cache
def load_schema(name: str) -> dict[str, Any]:
    """``name`` is ``"results"`` or ``"leaderboard"``."""
    text = resources.files("resilbench").joinpath("schema", f"{name}.schema.json").read_text()
    return json.loads(text)


@cache
def _validator(name: str, definition: str | None = None) -> Any:
    import jsonschema

    schema = load_schema(name)
    if definition is not None:  # one of the schema's $defs, e.g. a seed record
        schema = {"$defs": schema["$defs"], "$ref": f"#/$defs/{definition}"}
    return jsonschema.Draft202012Validator(schema)


def validate(document: Any, name: str, where: str = "document", definition: str | None = None) -> None:
    """Raise :class:`CorruptResultError` (one line) unless ``document`` matches schema ``name`` (or its ``definition``).

    Fails at the first error found: the cost of rejecting a file does not grow
    with the number of things wrong in it.
    """
    error = next(iter(_validator(name, definition).iter_errors(document)), None)
    if error is not None:
        path = "/".join(str(p) for p in error.absolute_path) or "(root)"
        what = f"{name} schema" if definition is None else f"{name} schema's {definition}"
        raise CorruptResultError(f"{where} does not match the {what} at {path}: {shorten(error.message)}")


def write_json_atomic(path: str | Path, document: Any) -> Path:
    """Write JSON to ``path`` through a temporary file in the same folder and ``os.replace``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    text = json.dumps(finite(document), indent=2, sort_keys=False, allow_nan=False) + "\n"
    tmp = path.parent / f".{path.name}.{os.getpid()}.{secrets.token_hex(4)}.tmp"
    # 0o666 less the umask, like any file a program writes (mkstemp would make it 0600)
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
    try:
        with os.fdopen(fd, "w") as handle:
            handle.write(text)
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


#: the largest result or leaderboard file read (bytes): a bigger one is not ours, and is refused before parsing
MAX_JSON_BYTES = 64 * 2**20


def read_json(path: str | Path, schema: str | None = None) -> dict[str, Any]:
    """Read a JSON object from a file; one too big or too deep, or that does not parse (or validate), is a one-line error.

    A name ending in ``.gz`` is read through gzip (how committed leaderboards keep their result files small),
    and the bound applies to what it inflates to.
    """
    import gzip
    import zlib

    path = Path(path)
    too_big = f"is larger than any result file ({MAX_JSON_BYTES // 2**20} MiB at most)"
    try:
        size = path.stat().st_size
        if size > MAX_JSON_BYTES:
            raise CorruptResultError(f"{path}: {size / 2**20:.0f} MiB {too_big}")
        if path.name.endswith(".gz"):
            with gzip.open(path, "rb") as handle:
                data = handle.read(MAX_JSON_BYTES + 1)  # never more than the bound, however well it compresses
            if len(data) > MAX_JSON_BYTES:
                raise CorruptResultError(f"{path}: inflated, it {too_big}")
            text = data.decode()
        else:
            text = path.read_text()
        document = json.loads(text)  # too deep a nesting raises RecursionError, caught here
    except (OSError, EOFError, zlib.error, UnicodeDecodeError, json.JSONDecodeError, RecursionError) as exc:
        raise CorruptResultError(f"{path}: cannot read JSON ({shorten(str(exc))})") from None
    if not isinstance(document, dict):
        raise CorruptResultError(f"{path}: not a JSON object")
    if schema is not None:
        validate(document, schema, where=str(path))
    return document


def shorten(text: str, limit: int = 200) -> str:
    """``text`` on one line, cut to ``limit`` characters: error messages never echo a huge value."""
    text = " ".join(str(text).split())
    return text if len(text) <= limit else text[: limit - 1] + "…"


def config_hash(config: dict[str, Any]) -> str:
    """A stable hash of a run's configuration (everything but the seeds)."""
    canonical = json.dumps(config, sort_keys=True, separators=(",", ":"), default=str)
    return hashlib.sha256(canonical.encode()).hexdigest()[:16]


@cache
def git_commit() -> str | None:
    """The commit of the resilbench checkout in use, with ``+dirty`` if it has changes; None outside git."""
    root = Path(__file__).resolve().parent.parent
    try:
        commit = subprocess.run(
            ["git", "-C", str(root), "rev-parse", "HEAD"], capture_output=True, text=True, timeout=5, check=True
        ).stdout.strip()
        dirty = subprocess.run(
            ["git", "-C", str(root), "status", "--porcelain", "--untracked-files=no"],
            capture_output=True, text=True, timeout=5, check=True,
        ).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return None
    return commit + ("+dirty" if dirty else "") if commit else None


def machine() -> dict[str, Any]:
    """What ran a result: the CPU model and the instruction set torch's kernels use decide its last bits."""
    import numpy
    import torch

    return {
        "hostname_hash": hashlib.sha256(platform.node().encode()).hexdigest()[:12],
        "platform": platform.platform(),
        "processor": platform.machine(),
        "cpu": cpu_model(),
        "cpu_capability": torch.backends.cpu.get_cpu_capability(),
        "cpu_count": os.cpu_count(),
        "python": platform.python_version(),
        "numpy": numpy.__version__,
        "torch": torch.__version__,
        "torch_threads": torch.get_num_threads(),
    }


def cpu_model() -> str:
    """The CPU's model name (Linux: ``/proc/cpuinfo``; elsewhere what :mod:`platform` says)."""
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


#: distributions whose versions shape numbers (simulators, numerics, the statistics)
RESULT_SHAPING_PACKAGES = ("torch", "numpy", "scipy", "gymnasium", "box2d", "pygame-ce", "mujoco", "dm-control",
                           "pettingzoo", "mpe2", "safetensors", "rliable", "dowhy")


def package_versions() -> dict[str, str]:
    """``{distribution: version}`` of the installed :data:`RESULT_SHAPING_PACKAGES`."""
    from importlib import metadata

    versions = {}
    for name in RESULT_SHAPING_PACKAGES:
        try:
            versions[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            continue
    return versions


def provenance(distributions: dict[str, str]) -> dict[str, Any]:
    return {
        "resilbench_version": __version__,
        "git_commit": git_commit(),
        "plugins": [{"distribution": d, "version": v} for d, v in sorted(distributions.items())],
        "packages": package_versions(),
        "machine": machine(),
        "created": datetime.now(timezone.utc).isoformat(timespec="seconds"),
    }
