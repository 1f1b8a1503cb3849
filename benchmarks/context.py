"""What a measurement ran on: machine, load, versions, commit.

Speed numbers from a shared machine mean little without the load they were
measured under, so the suite records ``os.getloadavg()`` before and after.
"""

from __future__ import annotations

import os
import platform
from datetime import datetime, timezone
from importlib import metadata
from typing import Any

from resilbench.results import cpu_model

#: distributions whose versions change the numbers
VERSIONED = ("resilbench", "torch", "numpy", "gymnasium", "stable-baselines3")


def memory_gib() -> float | None:
    try:
        return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES") / 2**30
    except (ValueError, OSError, AttributeError):
        return None


def load() -> list[float]:
    """1-, 5- and 15-minute load averages (what ``uptime`` prints)."""
    return [round(x, 2) for x in os.getloadavg()]


def versions() -> dict[str, str | None]:
    found: dict[str, str | None] = {"python": platform.python_version()}
    for name in VERSIONED:
        try:
            found[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            found[name] = None
    return found


def machine_context() -> dict[str, Any]:
    from resilbench.results import git_commit

    return {
        "created": datetime.now(timezone.utc).isoformat(timespec="seconds"),
        "cpu": cpu_model(),
        "cpu_count": os.cpu_count(),
        "memory_gib": None if (mem := memory_gib()) is None else round(mem, 1),
        "platform": platform.platform(),
        "versions": versions(),
        "git_commit": git_commit(),
        "load_before": load(),
    }
