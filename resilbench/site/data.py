"""What the leaderboard site shows, gathered from leaderboard files and the result files they name.

A leaderboard entry holds the means and intervals per test condition,
CLEVER-Q and AC-Rate. Its result file, where it is there and unchanged since
the leaderboard was built (its SHA-256 is the entry's ``result_sha256``), adds
the per-seed scores (for probabilities of improvement), the IQM, the seed
outcomes, the detection metrics and the request that regenerates it. Nothing
here is required beyond the leaderboard schema: a field an older file lacks
(``parameters``, the v2 metrics, an eps) is shown as absent, never guessed.
"""

from __future__ import annotations

import hashlib
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from resilbench.errors import ResilbenchError
from resilbench.results import CorruptResultError, read_json


@dataclass
class Row:
    """One leaderboard entry as the site shows it."""

    entry: dict[str, Any]
    label: str
    anchor: str
    result: dict[str, Any] | None
    result_note: str | None
    result_path: Path | None
    #: the options behind the entry, as ``name=value`` text: interference (train, and test where they differ),
    #: and from the result file's request the agent's and the env's
    options: list[str] = field(default_factory=list)

    def score(self, condition: str) -> dict[str, Any]:
        return self.entry["scores"].get(condition) or {}

    def condition_summary(self, condition: str) -> dict[str, Any]:
        if self.result is None:
            return {}
        return self.result["summary"]["conditions"].get(condition) or {}

    def seed_scores(self, condition: str) -> dict[int, float] | None:
        """Each seed's score under ``condition`` by the protocol's rule, or ``None`` without the result file."""
        if self.result is None:
            return None
        from resilbench.harness.summary import seed_scores

        minimum = (self.result["config"]["env"]["spec"].get("return_range") or [None])[0]
        scores = seed_scores(self.result["runs"], condition, minimum)
        if any(s is None for s in scores):
            return None
        return {run["seed"]: float(s) for run, s in zip(self.result["runs"], scores, strict=True)}


@dataclass
class Section:
    """The entries of one page trained under one interference at one level and tested under one."""

    interference: str
    level: float
    test_interference: str
    rows: list[Row] = field(default_factory=list)
    #: the options every row shares (each row's label names only the others)
    shared_options: list[str] = field(default_factory=list)

    @property
    def title(self) -> str:
        tested = "" if self.test_interference == self.interference else f", tested under {self.test_interference}"
        return f"{self.interference} at p = {self.level:g}{tested}"

    @property
    def attack(self) -> str | None:
        """``"worst case"`` for a worst-case evaluation, ``"single attack"`` for one gradient attack, else None.

        A defence is scored against attacks by the worst case over the suite (``worst-case-v0``); one attack is
        a bound on the harm, never the adversarial score (docs/interference.md). The type's spec says whether
        it attacks through gradients; a type not installed here says nothing.
        """
        if self.test_interference.startswith("worst-case-"):
            return "worst case"
        from resilbench.plugins import get_plugins

        try:
            spec = get_plugins().interferences.get(self.test_interference)
        except ResilbenchError:
            return None
        return "single attack" if spec.needs_gradients else None

    @property
    def slug(self) -> str:
        return _slug(f"{self.interference}-{self.level:g}-{self.test_interference}")

    @property
    def conditions(self) -> list[str]:
        return sorted({c for r in self.rows for c in r.entry["scores"]}, key=condition_order)

    @property
    def headline(self) -> str:
        """The test condition at the training level (the paper's main number), else the first level."""
        conditions = self.conditions
        name = f"p={self.level:.2f}"
        if name in conditions:
            return name
        levels = [c for c in conditions if level_of(c) is not None]
        return (levels or conditions or [name])[0]


@dataclass
class Page:
    """One leaderboard file: one protocol, one env."""

    path: Path
    board: dict[str, Any]
    sections: list[Section]

    @property
    def slug(self) -> str:
        return f"{_slug(self.board['protocol_id'])}/{_slug(self.board['env_id'])}.html"


def condition_order(name: str) -> tuple[int, float, str]:
    level = level_of(name)
    return (0, level, name) if level is not None else (1, 0.0, name)


def level_of(condition: str) -> float | None:
    """The interference probability of an i.i.d. test condition ``p=0.20``; ``None`` for a schedule."""
    if not condition.startswith("p="):
        return None
    try:
        return float(condition[2:])
    except ValueError:
        return None


def is_agent(agent_id: str, name: str) -> bool:
    """Whether ``name`` names the agent ``agent_id``, with or without its version (``ciq`` or ``ciq-v0``)."""
    return name in (agent_id, agent_id.rsplit("-v", 1)[0])


def _slug(text: str) -> str:
    return "".join(ch if ch.isalnum() or ch in "-_." else "_" for ch in text.replace("/", "__"))


def _options_text(options: dict[str, Any] | None) -> list[str]:
    return [f"{k}={v:g}" if isinstance(v, float) else f"{k}={v}" for k, v in sorted((options or {}).items())
            if v is not None]


def numeric_options(entry: dict[str, Any]) -> dict[str, float]:
    """The training interference's options that are numbers (an eps budget, a sigma), as the config records them."""
    options = entry["config"].get("interference", {}).get("train", {}).get("options") or {}
    return {k: float(v) for k, v in options.items() if isinstance(v, int | float) and not isinstance(v, bool)}


def _result(board_path: Path, entry: dict[str, Any]) -> tuple[dict[str, Any] | None, str | None, Path | None]:
    """The entry's result file, if it is there and is the file the entry was built from (its SHA-256).

    ``leaderboard build`` checked that file whole, schema included, so it is
    not schema-checked again (that would cost most of the render: seconds per
    full result file); the parts the site reads are checked for their shape.
    """
    source = board_path.parent / entry["provenance"]["result_file"]
    if not source.is_file():
        return None, "its result file is not here: per-seed numbers, IQM and detection are not shown", None
    if hashlib.sha256(source.read_bytes()).hexdigest() != entry["provenance"]["result_sha256"]:
        return None, ("its result file changed since the leaderboard was built (resilbench leaderboard validate "
                      "says how): its numbers are not used"), source
    try:
        document = read_json(source)
    except CorruptResultError as exc:
        return None, f"its result file cannot be read ({exc})", source
    problem = shape_problem(document)
    if problem:
        return None, f"its result file is not a result the site can read ({problem})", source
    return document, None, source


def _number_or_none(value: Any) -> bool:
    return value is None or (isinstance(value, int | float) and not isinstance(value, bool))


def _interval_or_none(value: Any) -> bool:
    return value is None or (isinstance(value, list) and len(value) == 2 and all(map(_number_or_none, value)))


def shape_problem(document: Any) -> str | None:
    """What in a result document the site would misread (``None``: nothing): the parts it reads, and their types."""
    if not isinstance(document, dict):
        return "not an object"
    summary, runs, config = document.get("summary"), document.get("runs"), document.get("config")
    if not isinstance(summary, dict) or not isinstance(summary.get("conditions"), dict):
        return "no summary.conditions"
    for name, condition in summary["conditions"].items():
        if not isinstance(condition, dict):
            return f"summary.conditions.{name} is not an object"
        numbers = ("iqm", "label_recall", "label_false_positive_rate")
        if not all(_number_or_none(condition.get(k)) for k in numbers) or not _interval_or_none(condition.get("iqm_ci")):
            return f"summary.conditions.{name} holds a value that is not a number"
    curves = summary.get("budget", {})
    if not isinstance(curves, dict) or not all(
            isinstance(points, list) and all(isinstance(p, dict) and isinstance(p.get("eps"), int | float)
                                             and _number_or_none(p.get("mean_return")) and _interval_or_none(p.get("ci"))
                                             and _number_or_none(p.get("ac_rate")) for p in points)
            for points in curves.values()):
        return "summary.budget is not a list of points per setting"
    if not isinstance(summary.get("outcomes", {}), dict) or not _number_or_none(summary.get("outcomes", {}).get("solved")):
        return "summary.outcomes is not a count"
    if not isinstance(runs, list) or not all(isinstance(r, dict) and isinstance(r.get("seed"), int)
                                             and isinstance(r.get("status"), str) and isinstance(r.get("eval"), dict)
                                             and isinstance(r.get("train"), dict)
                                             and _number_or_none(r["train"].get("episodes_to_target", "")) for r in runs):
        return "runs are not seed records"
    for run in runs:
        if not all(isinstance(c, dict) and _number_or_none(c.get("mean_return")) for c in run["eval"].values()):
            return f"seed {run['seed']}'s evaluation holds a return that is not a number"
    if not isinstance(config, dict) or not isinstance(config.get("env", {}).get("spec"), dict):
        return "no config.env.spec"
    if not isinstance(document.get("request", {}), dict):
        return "request is not an object"
    return None


def _options(entry: dict[str, Any], result: dict[str, Any] | None) -> list[str]:
    interference = entry["config"].get("interference", {})
    parts = _options_text(interference.get("train", {}).get("options"))
    test_options = _options_text(interference.get("test", {}).get("options"))
    if test_options != parts:
        parts += [f"test {o}" for o in test_options]
    if result is not None:
        request = result.get("request") or {}
        parts += _options_text(request.get("agent_options")) + [f"env {o}" for o in
                                                                 _options_text(request.get("env_options"))]
    return parts


def _label_rows(section: Section) -> None:
    """Each row's label: its agent and the options it does not share with every other row of its section."""
    shared = set.intersection(*(set(r.options) for r in section.rows))
    section.shared_options = [o for o in section.rows[0].options if o in shared]
    for row in section.rows:
        own = [o for o in row.options if o not in shared]
        row.label = row.entry["agent"] + (f" ({', '.join(own)})" if own else "")
    _unique_labels(section.rows)


def load_pages(files: list[Path]) -> list[Page]:
    """Every leaderboard file as a page, its entries grouped into sections (a bad file is a one-line error)."""
    pages = []
    for path in files:
        board = read_json(path, schema="leaderboard")
        sections: dict[tuple[str, float, str], Section] = {}
        for entry in board["entries"]:
            key = (entry["interference"], float(entry["level"]), entry["test_interference"])
            section = sections.setdefault(key, Section(*key))
            result, note, source = _result(path, entry)
            section.rows.append(Row(entry, entry["agent"], "e-" + entry["result_digest"][:16], result, note, source,
                                    _options(entry, result)))
        for section in sections.values():
            _label_rows(section)
            section.rows.sort(key=lambda r: (-(r.score(section.headline).get("mean_return") or float("-inf")),
                                             r.label))
        ordered = sorted(sections, key=lambda k: (sections[k].attack != "worst case", k))  # the adversarial score first
        pages.append(Page(path, board, [sections[k] for k in ordered]))
    slugs = [p.slug for p in pages]
    if len(set(slugs)) != len(slugs):
        twice = sorted({s for s in slugs if slugs.count(s) > 1})
        raise ResilbenchError(f"two leaderboard files for the same protocol and env ({', '.join(twice)}): "
                              "render one of them")
    return pages


def _unique_labels(rows: list[Row]) -> None:
    seen: dict[str, list[Row]] = defaultdict(list)
    for row in rows:
        seen[row.label].append(row)
    for same in seen.values():
        if len(same) > 1:
            hashes = [row.entry["config_hash"][:6] for row in same]
            for k, row in enumerate(same):
                row.label += f" [{hashes[k]}]" if hashes.count(hashes[k]) == 1 else f" [{hashes[k]} #{k + 1}]"


def option_curves(section: Section) -> dict[str, dict[str, list[Row]]]:
    """``{option: {series label: rows}}`` for each numeric interference option that varies within a series.

    A series is the rows that differ only in that option (same agent, same
    other options); rows whose option is unset (the calibrated default) have no
    place on the axis and are left out.
    """
    curves: dict[str, dict[str, list[Row]]] = {}
    names = sorted({k for r in section.rows for k in numeric_options(r.entry)})
    for name in names:
        series: dict[str, list[Row]] = defaultdict(list)
        for row in section.rows:
            options = numeric_options(row.entry)
            if name not in options:
                continue
            rest = [o for o in row.options if o not in section.shared_options and not o.startswith(f"{name}=")]
            key = row.entry["agent"] + (f" ({', '.join(rest)})" if rest else "")
            series[key].append(row)
        varying = {k: v for k, v in series.items() if len({numeric_options(r.entry)[name] for r in v}) >= 2}
        if varying:
            curves[name] = varying
    return curves
