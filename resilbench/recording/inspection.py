"""``resilbench inspect RUN_DIR|FILE.rrd``: open a recording in the rerun viewer, or summarise it.

With a display (``DISPLAY`` or ``WAYLAND_DISPLAY`` set, or macOS/Windows) and
the ``rerun`` viewer installed, the viewer is spawned on the file. Either way
a short summary is printed (episodes, steps, entities); without a display it
ends with the commands that open the file elsewhere.
"""

from __future__ import annotations

import json
import os
import shlex
import shutil
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

from resilbench.errors import ResilbenchError
from resilbench.recording.reader import RecordingSummary, summarize

#: the file ``--record`` writes in a run directory when it is given no path
DEFAULT_NAME = "rollouts.rrd"


def resolve_recording(target: str | Path) -> Path:
    """The ``.rrd`` file that ``target`` names: the file itself, or a run directory's recording.

    For a run directory that is the path in its ``results.json`` (``"recording":
    {"path": ...}``, as written, or next to results.json if the directory was
    moved), else ``<dir>/rollouts.rrd``.
    """
    path = Path(target)
    if path.is_dir():
        candidates = []
        results = path / "results.json"
        if results.is_file():
            try:
                recording = json.loads(results.read_text()).get("recording") or {}
            except (OSError, ValueError) as exc:
                raise ResilbenchError(f"cannot read {results}: {exc}") from None
            if recording.get("path"):
                recorded = Path(recording["path"])
                candidates += [recorded, path / recorded.name]
        candidates.append(path / DEFAULT_NAME)
        for candidate in candidates:
            if candidate.is_file():
                return candidate
        raise ResilbenchError(f"{str(path)!r} holds no recording: make one with 'resilbench run ... --record'")
    if not path.exists():
        raise ResilbenchError(f"no such file or directory: {str(path)!r}")
    if path.suffix != ".rrd":
        raise ResilbenchError(f"{str(path)!r} is not a rerun recording (expected a .rrd file or a run directory)")
    return path


def display_available() -> bool:
    """Whether a viewer window could open here."""
    if sys.platform in ("darwin", "win32"):
        return True
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def viewer_binary() -> str | None:
    """The ``rerun`` command of this Python environment (it is also the viewer), else the one on PATH."""
    name = "rerun.exe" if sys.platform == "win32" else "rerun"
    beside = Path(sys.executable).parent / name  # a venv's bin/ is not always on PATH
    if beside.is_file():
        return str(beside)
    return shutil.which("rerun")


def inspect_recording(target: str, *, echo: Callable[[str], None] = print) -> RecordingSummary:
    """Open ``target`` (a run directory or ``.rrd`` file) in the viewer if possible, and print its summary."""
    path = resolve_recording(target)
    summary = summarize(path)  # also rejects files that are not readable recordings
    binary = viewer_binary()
    if display_available() and binary is not None:
        process = subprocess.Popen(
            [binary, str(path)],
            stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
            start_new_session=True,  # the viewer outlives this command
        )
        echo(f"opened {path} in the rerun viewer (pid {process.pid})")
        echo(summary.format())
        return summary
    echo(summary.format())
    quoted = shlex.quote(str(path))
    reason = "no display (DISPLAY and WAYLAND_DISPLAY are unset)" if binary is not None else "no rerun viewer found"
    echo(f"{reason}; to view it, run on a machine with a display:\n  rerun {quoted}\n"
         f"or serve it to a browser:\n  rerun --web-viewer {quoted}")
    return summary
