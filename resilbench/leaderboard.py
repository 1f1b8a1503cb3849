"""Leaderboards, built only from real result files, and checked against them.

``build`` turns ``results.json`` files into ``<out>/<protocol>/<env>.json``,
one entry per result. Before a result may enter, it is checked whole
(:func:`result_problems`): every seed record's digest against its numbers,
its seeds against its records (unique, one to one), its summary recomputed
from its records, its config hash, its document digest, its protocol. An
entry carries the digests of the records it summarises and the path of its
result file relative to the leaderboard file.

``validate`` re-checks a leaderboard from any directory: the schema, then each
entry against its result file, which must be there (a missing one is a
problem, never a skip): the result is checked whole again, and the entry must
be exactly what ``build`` makes of it now. Digests detect errors and edits,
not forgery (see :mod:`resilbench.digests`); ``leaderboard verify --rerun``
(:mod:`resilbench.harness.verify`) re-runs seeds from their recorded config.
"""

from __future__ import annotations

import hashlib
import os
from collections import defaultdict
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

from resilbench.digests import document_digest, record_digest
from resilbench.errors import ResilbenchError
from resilbench.harness.protocol import get_protocol
from resilbench.results import (
    LEADERBOARD_SCHEMA_VERSION,
    CorruptResultError,
    config_hash,
    read_json,
    shorten,
    validate,
    write_json_atomic,
)
from resilbench.version import __version__

#: at most this many problems are listed per file: rejecting a bad file costs little however bad it is
MAX_PROBLEMS = 20


def _result_files(paths: list[str]) -> list[Path]:
    files: list[Path] = []
    for raw in paths:
        path = Path(raw)
        if path.is_dir():
            files.extend(sorted([*path.rglob("results.json"), *path.rglob("results.json.gz")]))
        elif path.exists():
            files.append(path)
        else:
            raise ResilbenchError(f"no such result file or directory: {shorten(str(path), 120)}")
    return files


def integrity_problems(document: dict[str, Any]) -> list[str]:
    """What in a (schema-valid) result does not add up: digests, seeds against records, summary, config hash."""
    from resilbench.harness.summary import summarize

    problems = []
    if config_hash(document["config"]) != document["config_hash"]:
        problems.append("config hash does not match the config")
    fingerprint = document["provenance"].get("code_fingerprint", {}).get("sha256", "")
    bad = [r["seed"] for r in document["runs"]
           if r.get("digest") != record_digest(document["config_hash"], fingerprint, r)]
    if bad:
        problems.append(f"the records of seeds {', '.join(map(str, bad[:8]))} do not match their digests "
                        "(edited or damaged)")
    seeds = document["seeds"]
    if len(set(seeds)) != len(seeds):
        problems.append("seeds are listed more than once")
    if seeds != [r["seed"] for r in document["runs"]]:
        problems.append("seeds do not match the seed records one to one")
    try:
        protocol = get_protocol(document["protocol"]["id"])
    except ResilbenchError as exc:
        return problems + [str(exc)]
    if summarize(document["runs"], protocol, document["config"]["env"]["spec"]) != document["summary"]:
        problems.append("the summary is not what the seed records give")
    if document.get("digest") != document_digest(document):
        problems.append("the document digest does not match its contents")
    return problems


def result_problems(document: dict[str, Any]) -> list[str]:
    """Why a result may not enter a leaderboard (empty: it may)."""
    problems = []
    if document["status"] != "ok":
        problems.append(f"run failed ({shorten(str(document['failure_reason']), 160)})")
    try:
        protocol = get_protocol(document["protocol"]["id"])
    except ResilbenchError as exc:
        return problems + [str(exc)]
    if protocol.to_dict() != document["protocol"]:
        problems.append(f"protocol {protocol.id} in the file differs from resilbench's definition")
    if len(set(document["seeds"])) < protocol.leaderboard_min_seeds:
        problems.append(f"{len(set(document['seeds']))} seeds, protocol {protocol.id} requires "
                        f"{protocol.leaderboard_min_seeds}")
    return problems + integrity_problems(document)


def _entry(document: dict[str, Any], path: Path, board_dir: Path) -> dict[str, Any]:
    summary = document["summary"]
    cfg = document["config"]
    conditions = summary["conditions"]
    return {
        "agent": cfg["agent"]["id"],
        "interference": cfg["interference"]["train"]["id"],
        "test_interference": cfg["interference"]["test"]["id"],
        "level": cfg["interference"]["train"]["level"],
        "protocol_id": document["protocol"]["id"],
        "status": document["status"],
        "seeds": document["seeds"],
        "records": [{"seed": r["seed"], "digest": r["digest"]} for r in document["runs"]],
        "result_digest": document["digest"],
        "parameters": document.get("agent_parameters"),
        "scores": {name: {"mean_return": c["mean_return"], "ci": c["ci"]} for name, c in conditions.items()},
        "clever_q": summary["clever_q"],
        "ac_rate": {name: c["ac_rate"] for name, c in conditions.items()},
        "label_accuracy": {name: c["label_accuracy"] for name, c in conditions.items()},
        "episodes_to_target": summary.get("episodes_to_target"),
        "config": cfg,
        "config_hash": document["config_hash"],
        "provenance": {
            "result_file": os.path.relpath(path.resolve(), board_dir.resolve()),
            "result_sha256": hashlib.sha256(path.read_bytes()).hexdigest(),
            "resilbench_version": document["provenance"]["resilbench_version"],
            "git_commit": document["provenance"]["git_commit"],
            "created": document["provenance"]["created"],
            "machine": document["provenance"]["machine"],
        },
    }


def leaderboard_path(out_dir: str | Path, protocol_id: str, env_id: str) -> Path:
    return Path(out_dir) / protocol_id / f"{env_id.replace('/', '__')}.json"


def build(paths: list[str], out_dir: str | Path, report: Any = print, merge: bool = False) -> list[Path]:
    """Aggregate result files into leaderboards; results that may not enter are reported and skipped.

    A leaderboard file that exists already is replaced only when every entry it holds comes again from
    ``paths``; otherwise the build stops with an error, before writing anything, so a committed board is
    never lost to a build from a few runs. With ``merge`` its other entries are kept: it must validate,
    and a new entry of the same agent, interference types, level and config replaces the old one.
    """
    groups: dict[tuple[str, str], list[tuple[dict[str, Any], Path]]] = defaultdict(list)
    named = {Path(p) for p in paths if not Path(p).is_dir()}
    for path in _result_files(paths):
        try:
            document = read_json(path, schema="results")
        except CorruptResultError as exc:
            if path in named:  # a file asked for by name must be a result; one found in a folder may be skipped
                raise
            report(f"skipped {path}: {exc}")
            continue
        problems = result_problems(document)
        if problems:
            report(f"skipped {path}: {'; '.join(problems)}")
            continue
        groups[(document["protocol"]["id"], document["config"]["env"]["id"])].append((document, path))
    boards = []
    for (protocol_id, env_id), results in sorted(groups.items()):
        target = leaderboard_path(out_dir, protocol_id, env_id)
        entries = [_entry(document, path, target.parent) for document, path in results]
        boards.append((target, protocol_id, env_id, entries + _kept_entries(target, entries, merge)))
    written = []
    for target, protocol_id, env_id, entries in boards:
        board = {
            "schema_version": LEADERBOARD_SCHEMA_VERSION,
            "kind": "resilbench-leaderboard",
            "protocol_id": protocol_id,
            "env_id": env_id,
            "built": datetime.now(timezone.utc).isoformat(timespec="seconds"),
            "resilbench_version": __version__,
            "entries": sorted(entries, key=lambda e: (e["interference"], e["agent"], e["level"])),
        }
        validate(board, "leaderboard", where=f"leaderboard {protocol_id}/{env_id}")
        written.append(write_json_atomic(target, board))
    if not written:
        raise ResilbenchError("no result could enter a leaderboard (see the lines above)")
    return written


def _entry_key(entry: dict[str, Any]) -> tuple[Any, ...]:
    return entry["agent"], entry["interference"], entry["test_interference"], entry["level"], entry["config_hash"]


def _kept_entries(target: Path, new: list[dict[str, Any]], merge: bool) -> list[dict[str, Any]]:
    """The entries of the existing board at ``target`` that a build of ``new`` keeps (see :func:`build`)."""
    if not target.exists():
        return []
    old = read_json(target, schema="leaderboard")
    digests, keys = {e["result_digest"] for e in new}, {_entry_key(e) for e in new}
    dropped = [e for e in old["entries"] if e["result_digest"] not in digests and _entry_key(e) not in keys]
    if dropped and not merge:
        raise ResilbenchError(f"{target} holds {len(dropped)} entr{'y' if len(dropped) == 1 else 'ies'} this build "
                              "would drop; --merge keeps them, or --out writes the new leaderboard elsewhere")
    if dropped:
        problems = validate_board(old, target)
        if problems:
            raise ResilbenchError(f"cannot merge into {target}: {problems[0]}")
    return dropped


def validate_board(board: dict[str, Any], path: str | Path) -> list[str]:
    """Every reason the leaderboard ``board`` (read from ``path``) is not acceptable, at most :data:`MAX_PROBLEMS`."""
    where = str(path)
    try:
        validate(board, "leaderboard", where=where)
    except CorruptResultError as exc:
        return [str(exc)]
    problems: list[str] = []
    seen: dict[str, int] = {}
    board_dir = Path(path).parent
    for i, entry in enumerate(board["entries"]):
        if len(problems) >= MAX_PROBLEMS:
            problems.append(f"{where}: more problems not listed")
            break
        name = f"{where}: entry {i} ({entry['agent']}, {entry['interference']})"
        if entry["protocol_id"] != board["protocol_id"]:
            problems.append(f"{name}: protocol {entry['protocol_id']} mixed into a {board['protocol_id']} leaderboard")
        if entry["config"].get("env", {}).get("id") != board["env_id"]:
            problems.append(f"{name}: env {entry['config'].get('env', {}).get('id')} in a {board['env_id']} leaderboard")
        if entry["result_digest"] in seen:
            problems.append(f"{name}: the same result as entry {seen[entry['result_digest']]}")
        seen.setdefault(entry["result_digest"], i)
        problems.extend(f"{name}: {p}" for p in _entry_problems(entry, board_dir))
    return problems


def _entry_problems(entry: dict[str, Any], board_dir: Path) -> list[str]:
    """An entry against its result file: the file must be there, hold, and give exactly this entry."""
    source = board_dir / entry["provenance"]["result_file"]
    if not source.is_file():
        return [f"its result file {entry['provenance']['result_file']} is missing (an entry is checked against "
                "its records, never taken on trust)"]
    try:
        document = read_json(source, schema="results")
    except CorruptResultError as exc:
        return [str(exc)]
    problems = result_problems(document)
    if problems:
        return problems
    expected = _entry(document, source, board_dir)
    differ = [key for key in expected if key != "provenance" and entry.get(key) != expected[key]]
    differ += [f"provenance.{key}" for key in expected["provenance"]
               if entry["provenance"].get(key) != expected["provenance"][key]]
    if differ:
        return [f"differs from its result file in {', '.join(differ[:6])}"]
    return []


def leaderboard_files(paths: list[str]) -> list[Path]:
    """The leaderboard files named by ``paths`` (files, or folders searched for ``*.json`` outside ``schema/``)."""
    files: list[Path] = []
    for raw in paths:
        path = Path(raw)
        if not path.exists():
            raise ResilbenchError(f"no such leaderboard file or directory: {shorten(raw, 120)}")
        files.extend(f for f in (sorted(path.rglob("*.json")) if path.is_dir() else [path]) if "schema" not in f.parts)
    return files


def validate_paths(paths: list[str]) -> list[str]:
    problems: list[str] = []
    files = leaderboard_files(paths)
    if not files:
        return [f"no leaderboard files under {', '.join(paths)}"]
    for file in files:
        try:
            board = read_json(file)
        except CorruptResultError as exc:
            problems.append(str(exc))
            continue
        problems.extend(validate_board(board, file))
    return problems


def show(path: str | Path, width: int | None = None) -> None:
    """Print a leaderboard as tables that fit ``width`` columns (default: the terminal's).

    Each entry's identifying columns (agent, training interference, test,
    seeds) come first; the score columns follow in as many tables as it takes
    to fit, each repeating the agent column, so that no cell is ever cut.
    """
    from rich.console import Console

    board = read_json(path, schema="leaderboard")
    console = Console(width=width) if width else Console()
    conditions = sorted({c for e in board["entries"] for c in e["scores"]}, key=_condition_order)
    keys = [[e["agent"], f"{e['interference']} @ {e['level']:g}", e["test_interference"], str(len(e["seeds"])),
             "-" if e.get("parameters") is None else f"{e['parameters']:,}"] for e in board["entries"]]
    values: dict[str, list[str]] = {c: [_fmt(e["scores"].get(c, {}).get("mean_return")) for e in board["entries"]]
                                    for c in conditions}
    values["CLEVER-Q l2"] = [_fmt(e["clever_q"].get("2", {}).get("mean"), 3) for e in board["entries"]]
    values["AC-Rate p=0.20"] = ["-" if (ac := e["ac_rate"].get("p=0.20")) is None else f"{100 * ac:.1f}%"
                                for e in board["entries"]]
    console.print(f"{board['env_id']}, protocol {board['protocol_id']}: {len(board['entries'])} entries",
                  soft_wrap=True)
    _print_fitted(console, ["agent", "trained under", "tested under", "seeds", "params"], keys, values)


def _print_fitted(console: Any, key_headers: list[str], keys: list[list[str]], values: dict[str, list[str]]) -> None:
    """The key columns, then the value columns in groups that fit the console (each group after the agent column)."""
    from rich import box
    from rich.table import Table

    def width_of(header: str, cells: list[str]) -> int:
        return max(len(header), *(len(c) for c in cells)) + 3  # padding and a border

    def table(headers: list[str], columns: list[list[str]]) -> None:
        grid = Table(box=box.SIMPLE_HEAD, pad_edge=False)
        for header in headers:
            grid.add_column(header, justify="left" if header in key_headers else "right", no_wrap=True)
        for row in zip(*columns, strict=True):
            grid.add_row(*row)
        console.print(grid)

    columns = list(zip(*keys, strict=True)) if keys else [[] for _ in key_headers]
    table(key_headers, [list(c) for c in columns])
    agent_width = width_of(key_headers[0], list(columns[0]))
    group: list[str] = []
    used = agent_width
    for header, cells in values.items():
        if group and used + width_of(header, cells) > console.width:
            table([key_headers[0], *group], [list(columns[0]), *(values[h] for h in group)])
            group, used = [], agent_width
        group.append(header)
        used += width_of(header, cells)
    if group:
        table([key_headers[0], *group], [list(columns[0]), *(values[h] for h in group)])


def _fmt(value: float | None, digits: int = 1) -> str:
    return "-" if value is None else f"{value:.{digits}f}"


def _condition_order(name: str) -> tuple[int, str]:
    return (0, name) if name.startswith("p=") else (1, name)
