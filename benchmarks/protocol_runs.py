"""Whole protocol runs as child processes: the main job and the CartPole-v0 grid.

Each run is ``resilbench run ...`` in a fresh process (:mod:`benchmarks.phases`
adds phase timers), so its wall time includes imports and its peak memory is
its own: the maximum resident set size that ``os.wait4`` reports for that
child, started from a small launcher process (see :data:`_LAUNCHER`). The
grid is one ``resilbench run --interference gaussian,fgsm,blackout,frozen
--seeds 10`` per agent (its 4 x 10 runs in one batched model), ``jobs`` at a
time; ``per_cell`` runs one command per (agent, type) cell instead.

When the full grid would take too long, run a subset (``agents=...``) and
:func:`extrapolate`: an agent that was not run is estimated, command by
command, by the mean of the measured agents from the same module (same
network family: ``dqn``, ``classifier``, ``ciq``), else of all measured agents.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parent.parent

#: the issue's grid: every Agents-I agent of the paper x the four interference types, 10 seeds
GRID_AGENTS = ("dqn", "ddqn", "dueling", "per", "noisynet", "dqn-cf", "dqn-cf2h", "dqn-sa",
               "ciq", "ciq-b1", "ciq-b2", "ciq-b3")
GRID_TYPES = ("gaussian", "fgsm", "blackout", "frozen")
GRID_SEEDS = 10


#: Runs argv[2:] and writes its exit status and peak RSS to argv[1]. A child's peak RSS
#: (ru_maxrss) starts from its parent's RSS at fork time, even across exec, so the measured
#: command is started from this small process rather than from the benchmark (which may hold
#: a gigabyte of replay buffers by then).
_LAUNCHER = """
import json, os, subprocess, sys
child = subprocess.Popen(sys.argv[2:])
_, status, usage = os.wait4(child.pid, 0)
child.returncode = os.waitstatus_to_exitcode(status)
with open(sys.argv[1], "w") as f:
    json.dump({"returncode": child.returncode, "maxrss_kib": usage.ru_maxrss}, f)
"""


def run_measured(cmd: Sequence[str], log_path: Path) -> dict[str, Any]:
    """Run ``cmd`` (output to ``log_path``); return exit status, wall seconds and the command's peak RSS."""
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(filter(None, [str(REPO), os.environ.get("PYTHONPATH")])))
    usage_path = log_path.with_suffix(".usage.json")
    with open(log_path, "wb") as log:
        started = time.perf_counter()
        launcher = subprocess.run([sys.executable, "-c", _LAUNCHER, str(usage_path), *cmd],
                                  stdout=log, stderr=subprocess.STDOUT, cwd=REPO, env=env, check=False)
        wall = time.perf_counter() - started
    if not usage_path.exists():
        return {"returncode": launcher.returncode, "wall_s": wall, "peak_rss_mb": float("nan")}
    usage = json.loads(usage_path.read_text(encoding="utf-8"))
    return {"returncode": usage["returncode"], "wall_s": wall, "peak_rss_mb": usage["maxrss_kib"] / 1024}  # Linux: KiB


def resilbench_run(args: Sequence[str], work_dir: Path, name: str) -> dict[str, Any]:
    """``resilbench run ARGS --quiet`` in a child process, with phase times; results go under ``work_dir``."""
    phases_path = work_dir / f"{name}.phases.json"
    cmd = [sys.executable, "-m", "benchmarks.phases", "--phases-out", str(phases_path), "--",
           "run", *args, "--out", str(work_dir / "runs"), "--quiet"]
    measured = run_measured(cmd, work_dir / f"{name}.log")
    measured["command"] = "resilbench run " + " ".join(args)
    if phases_path.exists():
        measured |= json.loads(phases_path.read_text(encoding="utf-8"))
    measured["log"] = f"{name}.log"  # in the work dir (printed by the suite; local paths stay out of results)
    return measured


def main_job(work_dir: Path, *, protocol: str = "ciq-aaai22-v1", seeds: int | None = None) -> dict[str, Any]:
    """The README's main job: ``resilbench run`` with its defaults (dqn, cartpole-v0, blackout, 3 seeds)."""
    args = [] if protocol == "ciq-aaai22-v1" and seeds is None else ["--protocol", protocol]
    if seeds is not None:
        args += ["--seeds", str(seeds)]
    return resilbench_run(args, work_dir, "main-job")


def grid(
    work_dir: Path,
    *,
    agents: Sequence[str] = GRID_AGENTS,
    types: Sequence[str] = GRID_TYPES,
    seeds: int = GRID_SEEDS,
    protocol: str = "ciq-aaai22-v1",
    jobs: int = 1,
    per_cell: bool = False,
    on_cell: Callable[[dict[str, Any]], None] | None = None,
) -> dict[str, Any]:
    """The grid as ``resilbench run`` commands, ``jobs`` at a time.

    By default one command per agent trains all ``types`` in one batched model
    (``--interference gaussian,fgsm,...``: each type's run gets exactly its own
    numbers, see ``resilbench.harness.concat``); ``per_cell`` runs one command per
    (agent, type) cell instead.
    """
    # CIQ's units take 2-3x the others': started first, they leave the short ones to fill both cores at the end
    ordered = sorted(agents, key=lambda a: agent_family(a) != "ciq") if jobs > 1 else list(agents)
    units = [(a, [t]) for a in ordered for t in types] if per_cell else [(a, list(types)) for a in ordered]

    def one(unit: tuple[str, list[str]]) -> dict[str, Any]:
        agent, kinds = unit
        kind = ",".join(kinds)
        args = ["--agent", agent, "--interference", kind, "--seeds", str(seeds), "--protocol", protocol]
        result = {"agent": agent, "interference": kind, "cells": len(kinds),
                  **resilbench_run(args, work_dir, f"{agent}__{'_'.join(kinds)}")}
        if on_cell is not None:
            on_cell(result)
        return result

    started = time.perf_counter()
    with ThreadPoolExecutor(max_workers=jobs) as pool:  # threads only wait on child processes
        results = list(pool.map(one, units))
    return {
        "agents": list(agents), "types": list(types), "seeds": seeds, "protocol": protocol, "jobs": jobs,
        "per_cell": per_cell,
        "wall_s": time.perf_counter() - started,
        "peak_rss_mb": max(r["peak_rss_mb"] for r in results) * (jobs if jobs > 1 else 1),
        "peak_rss_note": "largest command" if jobs == 1 else f"largest command x {jobs} at a time (upper bound)",
        "failed_cells": [f"{r['agent']}/{r['interference']}" for r in results if r["returncode"] != 0],
        "cells": results,
    }


def agent_family(agent_id: str) -> str:
    """The module an agent's code lives in (``dqn``, ``classifier``, ``ciq``): agents there share a network."""
    from resilbench import plugins

    return plugins.agents().get(agent_id).entry_point.split(":")[0].rsplit(".", 1)[-1]


def extrapolate(cells: Sequence[dict[str, Any]], agents: Sequence[str] = GRID_AGENTS,
                types: Sequence[str] = GRID_TYPES, jobs: int = 1) -> dict[str, Any]:
    """Estimate the grid's wall time over ``agents`` x ``types`` from measured cells (see the module docstring).

    A type with no measured cell cannot be estimated: it is listed in ``missing_types``
    and left out of the total.
    """
    measured = {(c["agent"], c["interference"]): c["wall_s"] for c in cells}
    families = {a: agent_family(a) for a in {*agents, *(a for a, _ in measured)}}
    estimate: dict[str, float] = {}
    missing = [t for t in types if not any(kind == t for _, kind in measured)]
    for agent in agents:
        for kind in types:
            if kind in missing:
                continue
            if (agent, kind) in measured:
                estimate[f"{agent}/{kind}"] = measured[agent, kind]
                continue
            same = [w for (a, t), w in measured.items() if t == kind and families[a] == families[agent]]
            pool = same or [w for (_, t), w in measured.items() if t == kind]
            estimate[f"{agent}/{kind}"] = sum(pool) / len(pool)
    basis = "measured subset, same-family mean per type" + ("" if jobs == 1 else f", divided by {jobs} jobs")
    return {"estimated_wall_s": sum(estimate.values()) / jobs, "measured_cells": len(measured), "cells": len(estimate),
            "types": [t for t in types if t not in missing], "missing_types": missing,
            "per_cell_s": estimate, "basis": basis}


def new_work_dir(parent: Path | None = None) -> Path:
    if parent is not None:
        parent.mkdir(parents=True, exist_ok=True)
    return Path(tempfile.mkdtemp(prefix="resilbench-bench-", dir=parent))
