"""``run_sweep``: a grid's cells, the finished ones skipped, the rest on an executor, then the leaderboards.

Files under the output directory ``<out>``: the run directories (as
``resilbench run --out <out>`` writes them), ``leaderboards/`` (built at the
end from every run of the grid that has a result), and ``.sweep/``:

- ``sweep.lock``: held while a sweep works here (a second one stops with an error);
- ``events.jsonl``: one line per cell event (``skipped``, ``started``, ``finished``,
  ``failed``), appended by the sweep process only;
- ``costs.jsonl``: each finished cell's measured cost (:mod:`resilbench.sweep.costs`);
- ``cells/<key>/``: each cell's attempts, progress and log (:mod:`resilbench.sweep.worker`).

A killed sweep loses at most the cells that were running: everything written
is written atomically, finished cells are found and verified the next time,
and an interrupted cell starts again from the seeds it had finished.
"""

from __future__ import annotations

import contextlib
import json
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from resilbench.errors import ConfigError, ResilbenchError
from resilbench.sweep.costs import CostModel, Estimate, record, schedule
from resilbench.sweep.display import SweepDisplay, duration
from resilbench.sweep.grid import Grid, load_grid
from resilbench.sweep.local_pool import LocalPool, Task, default_workers
from resilbench.sweep.plan import Cell, check_finished, plan_cells
from resilbench.sweep.worker import attempts, read_progress

EXECUTORS = ("local", "ray")


@dataclass
class SweepPlan:
    """What a sweep would do: its cells (with their status on disk) and their estimated costs."""

    grid: Grid
    out: Path
    cells: list[Cell]
    estimates: dict[str, Estimate]
    workers: int

    @property
    def state_dir(self) -> Path:
        return self.out / ".sweep"

    @property
    def to_run(self) -> list[Cell]:
        """The cells that are not done, longest estimate first (unknown costs last)."""
        todo = [c for c in self.cells if c.status != "done"]
        return sorted(todo, key=lambda c: -(self.estimates[c.key].seconds or -1.0))

    def estimated_wall_s(self) -> float:
        return schedule([e for c in self.to_run if (e := self.estimates[c.key].seconds) is not None], self.workers)

    def estimate_text(self) -> str:
        """``"estimated 12m30s on 2 workers"``, with the cells that have no estimate."""
        unknown = sum(self.estimates[c.key].seconds is None for c in self.to_run)
        if unknown == len(self.to_run):
            return "no estimate: no cell like these was measured"
        more = f", and {unknown} cells without an estimate" if unknown else ""
        return f"estimated {duration(self.estimated_wall_s())} on {self.workers} workers{more}"

    def to_dict(self) -> dict[str, Any]:
        """The plan as JSON (``resilbench sweep --dry-run --json``)."""
        return {
            "grid": self.grid.name, "source": self.grid.source, "protocol": self.grid.protocol_id,
            "out": str(self.out), "workers": self.workers,
            "cells": [{"key": c.key, "label": c.label, "status": c.status, "runs": [str(r.run_dir) for r in c.runs],
                       "seed_runs": c.seed_runs, "seed_runs_done": c.seeds_done,
                       "estimate_s": self.estimates[c.key].seconds, "estimate_basis": self.estimates[c.key].basis}
                      for c in self.cells],
            "estimated_wall_s": self.estimated_wall_s(),
            "cells_without_estimate": sum(self.estimates[c.key].seconds is None for c in self.to_run),
        }


@dataclass
class CellOutcome:
    key: str
    label: str
    status: str  # "ok", "failed" or "skipped" (finished before, verified)
    reason: str | None = None
    attempts: int = 0
    wall_s: float | None = None


@dataclass
class SweepReport:
    plan: SweepPlan
    outcomes: dict[str, CellOutcome] = field(default_factory=dict)
    leaderboards: list[Path] = field(default_factory=list)
    wall_s: float = 0.0

    @property
    def failed(self) -> list[CellOutcome]:
        return [o for o in self.outcomes.values() if o.status == "failed"]


def plan_sweep(grid: Grid | str | Path, out: str | Path | None = None, workers: int | None = None) -> SweepPlan:
    """Resolve the grid into cells, check which are finished on disk, and estimate the rest (nothing runs)."""
    grid = grid if isinstance(grid, Grid) else load_grid(grid)
    out_dir = Path(out if out is not None else grid.out)
    cells = [check_finished(c) for c in plan_cells(grid, str(out_dir))]
    model = CostModel.load(out_dir / ".sweep")
    estimates = {c.key: model.cell(c.first.protocol.id, c.first.env.id, c.first.agent.id, c.seed_runs - c.seeds_done)
                 for c in cells}
    return SweepPlan(grid, out_dir, cells, estimates, workers or default_workers())


def run_sweep(grid: Grid | str | Path, *, out: str | Path | None = None, executor: str = "local",
              workers: int | None = None, address: str | None = None, retries: int = 2, progress: bool = True,
              notify: Callable[[str], None] = print) -> SweepReport:
    """Run every cell of ``grid`` that is not finished, then build the leaderboards of the grid's results.

    ``executor`` is ``"local"`` (a pool of ``workers`` processes, default one
    per core) or ``"ray"`` (Ray tasks on the cluster at ``address``, or on a
    Ray started here with ``workers`` CPUs). A cell whose worker dies runs
    again, at most ``retries`` more times. A failed cell never stops the
    others; the report lists each with its reason.
    """
    if executor not in EXECUTORS:
        raise ConfigError(f"unknown executor {executor!r} (known: {', '.join(EXECUTORS)})")
    if address and executor != "ray":
        raise ConfigError("--address is the address of a Ray cluster: use it with --executor ray")
    if retries < 0:
        raise ConfigError(f"retries must be >= 0, got {retries}")
    started = time.perf_counter()
    grid = grid if isinstance(grid, Grid) else load_grid(grid)
    out_dir = Path(out if out is not None else grid.out)
    with _sweep_lock(out_dir / ".sweep"):
        plan = plan_sweep(grid, out_dir, workers)
        report = SweepReport(plan)
        events = _Events(plan.state_dir / "events.jsonl")
        for cell in plan.cells:
            if cell.status == "done":
                report.outcomes[cell.key] = CellOutcome(cell.key, cell.label, "skipped")
                events.write("skipped", cell)
        todo = plan.to_run
        if progress:
            notify(f"sweep {grid.name}: {len(plan.cells)} cells, {len(plan.cells) - len(todo)} finished before, "
                   f"{len(todo)} to run on {executor} ({plan.estimate_text()})")
        _execute(plan, todo, report, events, executor, address, retries, progress, notify)
        report.leaderboards = _leaderboards(plan, notify)
    report.wall_s = time.perf_counter() - started
    if progress:
        _summary(report, notify)
    return report


def _execute(plan: SweepPlan, todo: list[Cell], report: SweepReport, events: _Events, executor: str,
             address: str | None, retries: int, progress: bool, notify: Callable[[str], None]) -> None:
    if not todo:
        return
    since = time.time()
    cells = {c.key: c for c in todo}
    reused = {c.key: c.seeds_done for c in todo}  # seed runs finished before this sweep: not part of its cost
    tasks = [Task(c.key, c.payload(str(plan.out.resolve()), str(plan.state_dir.resolve()))) for c in todo]
    display = SweepDisplay(progress, {c.key: c.label for c in todo}, {c.key: plan.estimates[c.key].seconds
                                                                       for c in todo}, plan.workers, notify)

    def on_start(task: Task) -> None:
        events.write("started", cells[task.key], attempt=task.attempts)
        display.cell_started(task.key, task.attempts)

    def on_done(task: Task, outcome: dict[str, Any]) -> None:
        cell = check_finished(cells[task.key])
        tries = max(task.attempts, len([a for a in attempts(plan.state_dir, task.key) if a["started"] >= since]))
        ok = outcome["status"] == "ok" and cell.status == "done"
        reason = outcome.get("reason") or (None if ok else "; ".join(cell.why) or "not finished")
        result = CellOutcome(task.key, cell.label, "ok" if ok else "failed", None if ok else reason, tries,
                             outcome.get("wall_s"))
        report.outcomes[task.key] = result
        events.write("finished" if ok else "failed", cell, attempt=tries, wall_s=result.wall_s, reason=result.reason)
        if ok and result.wall_s and cell.seed_runs > reused[task.key]:
            shape = _shape(cell, cell.seed_runs - reused[task.key], plan.estimates[task.key], executor, plan.workers)
            record(shape, result.wall_s, plan.state_dir, cpu_s=outcome.get("cpu_s"))
        retried = f", {tries} attempts" if tries > 1 else ""
        display.cell_done(task.key, ok, f"{duration(result.wall_s)}{retried}" if ok else str(reason))

    def on_tick() -> None:
        for key in display.started:
            if key not in display.done:
                display.cell_progress(key, read_progress(plan.state_dir, key))
        display.tick()

    display.start()
    try:
        if executor == "ray":
            from resilbench.sweep.ray_tasks import run_on_ray

            run_on_ray(tasks, on_start, on_done, on_tick, address=address, workers=plan.workers, retries=retries)
        else:
            LocalPool(plan.workers, retries, log_dir=plan.state_dir / "workers").run(tasks, on_start, on_done, on_tick)
    finally:
        display.stop()


def _shape(cell: Cell, trained: int, estimate: Estimate, executor: str, workers: int) -> dict[str, Any]:
    """A finished cell's shape, as :mod:`resilbench.sweep.costs` keys its measured cost."""
    r = cell.first
    return {"protocol": r.protocol.id, "env": r.env.id, "agent": r.agent.id, "runs": len(cell.runs),
            "seeds": len(r.seeds), "seed_runs": trained, "executor": executor, "workers": workers,
            "estimate_s": estimate.seconds, "time": time.time()}


def _leaderboards(plan: SweepPlan, notify: Callable[[str], None]) -> list[Path]:
    """The leaderboards of every run of the grid that has a result (``resilbench leaderboard build`` on them).

    The build merges: a board in ``<out>/leaderboards`` that holds entries of other runs (another grid swept
    into the same folder) keeps them, each checked against its result file first, so a second grid adds to
    the first one's board instead of refusing to replace it.
    """
    from resilbench import leaderboard

    runs = [str(r.run_dir) for c in plan.cells for r in c.runs if (r.run_dir / "results.json").is_file()]
    if not runs:
        return []
    try:
        return leaderboard.build(runs, plan.out / "leaderboards", report=notify, merge=True)
    except ResilbenchError as exc:
        notify(f"no leaderboard built: {exc}")
        return []


def _summary(report: SweepReport, notify: Callable[[str], None]) -> None:
    counts = {s: sum(o.status == s for o in report.outcomes.values()) for s in ("ok", "skipped", "failed")}
    notify(f"sweep {report.plan.grid.name}: {counts['ok']} cells ran, {counts['skipped']} were finished before, "
           f"{counts['failed']} failed, in {duration(report.wall_s)}; results in {report.plan.out}")
    for path in report.leaderboards:
        notify(f"leaderboard {path}")
    for failure in report.failed:
        notify(f"FAILED {failure.label} (cell {failure.key}, {failure.attempts} attempts): {failure.reason}")


class _Events:
    """``events.jsonl``: one line per cell event, written by the sweep process only (it holds the sweep lock)."""

    def __init__(self, path: Path) -> None:
        self.path = path
        path.parent.mkdir(parents=True, exist_ok=True)

    def write(self, event: str, cell: Cell, **fields: Any) -> None:
        line = {"time": time.time(), "event": event, "cell": cell.key, "label": cell.label} | fields
        with open(self.path, "ab+") as handle:
            cut = handle.seek(0, 2) > 0 and handle.seek(-1, 2) >= 0 and handle.read(1) != b"\n"
            handle.write((("\n" if cut else "") + json.dumps(line) + "\n").encode())  # a line cut by a kill ends
            handle.flush()


@contextlib.contextmanager
def _sweep_lock(state_dir: Path) -> Iterator[None]:
    """One sweep at a time in an output directory (the lock goes with the process, however it ends)."""
    import fcntl

    state_dir.mkdir(parents=True, exist_ok=True)
    with open(state_dir / "sweep.lock", "a", encoding="utf-8") as handle:
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise ConfigError(f"another sweep is working in {state_dir.parent}; wait for it, or use another --out") \
                from None
        yield


def read_events(out: str | Path) -> list[dict[str, Any]]:
    """Every event of every sweep in ``out`` (``.sweep/events.jsonl``), oldest first."""
    path = Path(out) / ".sweep" / "events.jsonl"
    if not path.is_file():
        return []
    events = []
    for line in path.read_text(encoding="utf-8").splitlines():
        try:
            events.append(json.loads(line))
        except ValueError:  # empty, or cut by a kill
            continue
    return events
