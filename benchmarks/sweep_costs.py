"""Build ``resilbench/grids/costs.json``: the measured cell costs that ``resilbench sweep --dry-run`` estimates from.

    python -m benchmarks.sweep_costs \\
        --benchmark-grid benchmarks/results/2026-12-13_183728.json \\
        --calibration cal/out-ciq-aaai22-v1 --calibration-note "..." \\
        --calibration cal/out-ciq-aaai22-v2 --calibration-note "..." \\
        --throughput benchmarks/results/2026-12-17_172107_agents-ii.json \\
        -o resilbench/grids/costs.json

Four kinds of input, each entry keeping where it came from:

- ``--benchmark-grid``: a ``python -m benchmarks.run --grid`` result; each of its commands
  (one agent, several types, 10 seeds) is one measured cell;
- ``--sweep``: a sweep's output directory; every cell in its ``.sweep/costs.jsonl`` (what
  that sweep measured as it ran) is one measured cell, with ``--sweep-note`` (one per
  ``--sweep``, in order) saying which code and command;
- ``--calibration``: like ``--sweep``, for sweeps of one small cell under two protocols side
  by side: their cells are marked ``calibration`` and set only the ratio of the two
  protocols' costs (resilbench/sweep/costs.py);
- ``--throughput``: a ``python -m benchmarks.run --parts throughput`` result; each agent's
  env steps per second at its largest batched seed count.

``--base FILE`` starts from the cells and rows of an existing ``costs.json`` (whose inputs
may be gone) and adds the inputs' to them.

The benchmark results name agents bare (``dqn``). A bare name is written as the ``-v0``
id where one is registered: the benchmark results here predate every ``-v1`` agent (the
first were registered on 2026-12-17, in 87d6e4b), so ``per`` then meant ``per-v0``, not
the ``per-v1`` it resolves to now. Nothing here is typed in by hand: run it again when
the inputs change.
"""

from __future__ import annotations

import argparse
import json
import shlex
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from resilbench.errors import UnknownIdError
from resilbench.sweep.grid import canonical

ROOT = Path(__file__).resolve().parent.parent


def _agent_then(name: str, where: str) -> str:
    """The id a benchmark result's bare agent name meant when it was measured (see the module docstring)."""
    from resilbench.plugins import get_plugins

    if "-v" not in name and f"{name}-v0" in get_plugins().agents.ids():
        return f"{name}-v0"
    return canonical("agent", name, where)


def _relative(path: Path) -> str:
    try:
        return str(path.resolve().relative_to(ROOT))
    except ValueError:
        return path.name


def benchmark_grid_cells(path: Path) -> list[dict[str, Any]]:
    data = json.loads(path.read_text())
    grid, context = data["grid"], data["context"]
    cells = []
    for command in grid["cells"]:
        if command.get("returncode") != 0:
            continue
        words = shlex.split(command["command"])
        env = words[words.index("--env") + 1] if "--env" in words else "cartpole-v0"
        seeds = int(grid["seeds"])
        cells.append({"protocol": grid["protocol"], "env": canonical("env", env, str(path)),
                      "agent": _agent_then(command["agent"], str(path)), "runs": int(command["cells"]),
                      "seeds": seeds, "seed_runs": int(command["cells"]) * seeds, "wall_s": command["wall_s"],
                      "workers": int(grid["jobs"]), "executor": "benchmarks.run --grid",
                      "measured": context["created"], "commit": context.get("git_commit"),
                      "source": f"{_relative(path)}: {command['command']}"})
    return cells


def sweep_cells(folder: Path, note: str, calibration: bool = False) -> list[dict[str, Any]]:
    cells = []
    for line in (folder / ".sweep" / "costs.jsonl").read_text().splitlines():
        if not line.strip():
            continue
        cell = json.loads(line)
        cells.append({key: cell.get(key) for key in ("protocol", "env", "agent", "runs", "seeds", "seed_runs",
                                                       "wall_s", "cpu_s", "workers", "executor")}
                     | {"measured": datetime.fromtimestamp(cell["time"], UTC).isoformat(timespec="seconds"),
                        "source": note} | ({"calibration": True} if calibration else {}))
    return cells


def throughput_rows(path: Path) -> list[dict[str, Any]]:
    data = json.loads(path.read_text())
    widest: dict[str, dict[str, Any]] = {}
    for row in data["throughput"]["rows"]:
        try:
            agent = _agent_then(row["agent"], str(path))
        except UnknownIdError:  # a row that is no registered agent (sb3-dqn, minimal-dqn)
            continue
        if agent not in widest or row["seeds"] > widest[agent]["seeds"]:
            widest[agent] = {"env": "cartpole-v0", "agent": agent, "seeds": row["seeds"],
                             "env_steps_per_s": row["env_steps_per_s"], "measured": data["context"]["created"],
                             "source": _relative(path)}
    return list(widest.values())


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--benchmark-grid", type=Path, action="append", default=[])
    parser.add_argument("--sweep", type=Path, action="append", default=[])
    parser.add_argument("--sweep-note", action="append", default=[])
    parser.add_argument("--calibration", type=Path, action="append", default=[])
    parser.add_argument("--calibration-note", action="append", default=[])
    parser.add_argument("--throughput", type=Path, action="append", default=[])
    parser.add_argument("--base", type=Path, default=None,
                        help="keep this costs.json's cells and rows, and add the inputs' (an input whose folder is "
                             "gone stays measured)")
    parser.add_argument("-o", "--out", type=Path, default=ROOT / "resilbench" / "grids" / "costs.json")
    args = parser.parse_args(argv)
    if len(args.sweep_note) != len(args.sweep) or len(args.calibration_note) != len(args.calibration):
        parser.error("give one --sweep-note per --sweep and one --calibration-note per --calibration")
    base = json.loads(args.base.read_text()) if args.base is not None else {}
    cells = list(base.get("cells", []))
    cells += [c for path in args.benchmark_grid for c in benchmark_grid_cells(path)]
    cells += [c for folder, note in zip(args.sweep, args.sweep_note, strict=True) for c in sweep_cells(folder, note)]
    cells += [c for folder, note in zip(args.calibration, args.calibration_note, strict=True)
              for c in sweep_cells(folder, note, calibration=True)]
    rows = list(base.get("throughput", [])) + [r for path in args.throughput for r in throughput_rows(path)]
    document = {
        "about": "Measured cell costs for resilbench sweep's estimates (resilbench/sweep/costs.py), "
                 "made by python -m benchmarks.sweep_costs; every entry says where it was measured.",
        "cells": cells,
        "throughput": rows,
    }
    args.out.write_text(json.dumps(document, indent=1) + "\n")
    print(f"wrote {args.out}: {len(cells)} cells, {len(rows)} throughput rows")


if __name__ == "__main__":
    main()
