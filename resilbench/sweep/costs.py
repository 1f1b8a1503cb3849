"""Estimated cell costs, from measured ones: what ``--dry-run`` and the ETA say.

A measurement is one cell's cost with its shape: protocol, env, agent,
runs, seeds, and how many cells ran beside it. The cost is the worker's CPU
time over the cell where it was recorded (a worker trains with one torch
thread, so that is the cell's wall time on a core of its own, and it holds on
a machine that other jobs share), else the cell's wall time (the
``benchmarks/`` grid measured wall time only, on a machine with a load of
about 1-2). An ETA on a busy machine is therefore optimistic. Two sources:

- ``resilbench/grids/costs.json``, shipped: cells measured on the 2-core
  development machine (each entry says how and when);
- ``<out>/.sweep/costs.jsonl``: every cell this output directory's sweeps
  finished, appended as it finishes, so estimates learn the machine they run on.

A cell's estimate is its seed runs still to do times a cost per seed run
(a measured cell's cost over its runs x seeds), taken from, in order:

- ``history``: the same protocol, env and agent measured in this output directory;
- ``measured``: the same, shipped;
- ``scaled from <protocol>``: the same env and agent under another protocol, times the
  ratio of the two protocols' costs: over calibration cells (the same cell measured under
  both, side by side) where there are some, else over the agents measured under both;
- ``as <protocol>, <basis>``: any of the three above under a protocol that differs from this one
  in its attack budgets only (``ciq-aaai22-v3`` and ``v2``: the same training, test and metric
  work; a gradient-attack cell's episodes, and so its cost, can differ somewhat);
- ``throughput vs <agent>``: the cost (by one of the bases above) of the agent whose
  training throughput (env steps per second of a batched model, from ``benchmarks/``,
  the shipped file's ``throughput`` table) is nearest, times the ratio of the two
  throughputs;
- ``other agents``: the mean over the other agents measured with this protocol and env.

With none of these the cell has no estimate and the total says so. Batching
makes the cost per seed run fall as a cell grows, so cells much smaller than
the measured ones are underestimated and much larger ones overestimated; the
throughput basis leaves out evaluation and CLEVER-Q, whose share of a cell
differs between agents.

The total is the cells' costs scheduled longest first onto the workers (the
order the sweep runs them in), so it is a wall time, not a sum.
"""

from __future__ import annotations

import heapq
import json
import math
from collections import defaultdict
from dataclasses import dataclass
from functools import cache
from pathlib import Path
from statistics import mean
from typing import Any

SHIPPED = Path(__file__).resolve().parent.parent / "grids" / "costs.json"


@dataclass(frozen=True)
class Estimate:
    seconds: float | None
    #: "history", "measured", "scaled from ciq-aaai22-v1", "as ciq-aaai22-v2, <one of those>",
    #: "throughput vs ciq-v0", "other agents", "no measurement"
    basis: str


class CostModel:
    """Costs per seed run by (protocol, env, agent), from measurements (see the module docstring)."""

    def __init__(self, measurements: list[dict[str, Any]], history: list[dict[str, Any]] = (),
                 throughput: list[dict[str, Any]] = ()) -> None:
        #: calibration cells (``"calibration": true``): one cell measured under two protocols side by side, for the
        #: ratio of their costs only (a small cell's cost per seed run is no estimate of a large cell's)
        self.calibration = [m for m in measurements if m.get("calibration")]
        self.measured = _rates([m for m in measurements if not m.get("calibration")])
        self.history = _rates(list(history))
        #: env steps per second of a batched model, by (env, agent)
        self.throughput = {(row["env"], row["agent"]): float(row["env_steps_per_s"]) for row in throughput}

    @classmethod
    def load(cls, state_dir: str | Path | None = None) -> CostModel:
        data = json.loads(SHIPPED.read_text(encoding="utf-8")) if SHIPPED.is_file() else {}
        shipped, throughput = data.get("cells", []), data.get("throughput", [])
        history: list[dict[str, Any]] = []
        path = Path(state_dir) / "costs.jsonl" if state_dir is not None else None
        if path is not None and path.is_file():
            for line in path.read_text(encoding="utf-8").splitlines():
                try:
                    history.append(json.loads(line))
                except ValueError:
                    continue
        return cls(shipped, history, throughput)

    def per_seed_run(self, protocol: str, env: str, agent: str) -> Estimate:
        direct = self._direct(protocol, env, agent)
        if direct is not None:
            return direct
        nearest = self._nearest_throughput(protocol, env, agent)
        if nearest is not None:
            return nearest
        both = {**self.measured, **self.history}
        peers = [rate for (p, e, _), rate in both.items() if p == protocol and e == env]
        if peers:
            return Estimate(mean(peers), "other agents")
        return Estimate(None, "no measurement")

    def _direct(self, protocol: str, env: str, agent: str) -> Estimate | None:
        """From this agent's own measurements: under this protocol or one with the same budgets, or scaled."""
        own = self._own(protocol, env, agent)
        if own is not None:
            return own
        for twin in _twins(protocol):
            found = self._own(twin, env, agent)
            if found is not None:
                return Estimate(found.seconds, f"as {twin}, {found.basis}")
        return None

    def _own(self, protocol: str, env: str, agent: str) -> Estimate | None:
        """From this agent's own measurements: under this protocol, or under another one, scaled."""
        for table, basis in ((self.history, "history"), (self.measured, "measured")):
            if (protocol, env, agent) in table:
                return Estimate(table[protocol, env, agent], basis)
        both = {**self.measured, **self.history}
        for (other, e, a), rate in sorted(both.items()):
            if e == env and a == agent and other != protocol:
                ratio = _calibrated_ratio(self.calibration, protocol, other, env)
                ratio = ratio if ratio is not None else _protocol_ratio(both, protocol, other, env)
                if ratio is not None:
                    return Estimate(rate * ratio, f"scaled from {other}")
        return None

    def _nearest_throughput(self, protocol: str, env: str, agent: str) -> Estimate | None:
        """The cost of the agent with an own estimate whose throughput is nearest ``agent``'s, scaled by the two."""
        mine = self.throughput.get((env, agent))
        if not mine:
            return None
        known = []
        for (e, other), speed in sorted(self.throughput.items()):
            if e == env and other != agent and (own := self._direct(protocol, env, other)) is not None:
                known.append((abs(math.log(speed / mine)), other, own.seconds))
        if not known:
            return None
        _, reference, rate = min(known)
        return Estimate(rate * self.throughput[env, reference] / mine, f"throughput vs {reference}")

    def cell(self, protocol: str, env: str, agent: str, seed_runs: int) -> Estimate:
        rate = self.per_seed_run(protocol, env, agent)
        return Estimate(None if rate.seconds is None else rate.seconds * seed_runs, rate.basis)


@cache
def _twins(protocol: str) -> tuple[str, ...]:
    """The known protocols that differ from ``protocol`` in their attack budgets only (asked once per cell and
    agent by the throughput basis, so computed once)."""
    from resilbench.harness.protocol import PROTOCOLS, same_budgets

    mine = PROTOCOLS.get(protocol)
    return () if mine is None else tuple(p for p, other in PROTOCOLS.items()
                                         if p != protocol and same_budgets(mine, other))


def record(cell_shape: dict[str, Any], wall_s: float, state_dir: str | Path, cpu_s: float | None = None) -> None:
    """Append a finished cell's measured cost (wall time, and its worker's CPU time) to ``<state>/costs.jsonl``."""
    path = Path(state_dir) / "costs.jsonl"
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "a", encoding="utf-8") as handle:
        handle.write(json.dumps(cell_shape | {"wall_s": wall_s, "cpu_s": cpu_s}) + "\n")


def cost_s(measurement: dict[str, Any]) -> float | None:
    """A measured cell's cost: its worker's CPU time where recorded, else its wall time (see the module docstring)."""
    return measurement.get("cpu_s") or measurement.get("wall_s")


def schedule(seconds: list[float], workers: int) -> float:
    """The wall time of running jobs of these lengths, longest first, each on the first free worker of ``workers``."""
    loads = [0.0] * max(1, workers)
    for length in sorted(seconds, reverse=True):
        heapq.heapreplace(loads, loads[0] + length)
    return max(loads)


def _rates(measurements: list[dict[str, Any]]) -> dict[tuple[str, str, str], float]:
    """Mean seconds per seed run by (protocol, env, agent)."""
    per: dict[tuple[str, str, str], list[float]] = defaultdict(list)
    for m in measurements:
        seed_runs = m.get("seed_runs", m["runs"] * m["seeds"])
        if cost_s(m) and seed_runs > 0:
            per[m["protocol"], m["env"], m["agent"]].append(cost_s(m) / seed_runs)
    return {key: mean(values) for key, values in per.items()}


def _calibrated_ratio(cells: list[dict[str, Any]], protocol: str, other: str, env: str) -> float | None:
    """Mean over calibration cells measured under both protocols, with the same shape, of cost(protocol) / cost(other)."""
    def shape(m: dict[str, Any]) -> tuple[Any, ...]:
        return m["env"], m["agent"], m["runs"], m["seeds"]

    mine = {shape(m): cost_s(m) for m in cells if m["protocol"] == protocol and m["env"] == env and cost_s(m)}
    ratios = [mine[shape(m)] / cost_s(m) for m in cells
              if m["protocol"] == other and m["env"] == env and cost_s(m) and shape(m) in mine]
    return mean(ratios) if ratios else None


def _protocol_ratio(rates: dict[tuple[str, str, str], float], protocol: str, other: str, env: str) -> float | None:
    """Mean over the agents measured on ``env`` under both protocols of cost(protocol) / cost(other)."""
    ratios = [rates[protocol, env, a] / rate for (p, e, a), rate in rates.items()
              if p == other and e == env and (protocol, env, a) in rates]
    return mean(ratios) if ratios else None
