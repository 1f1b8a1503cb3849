"""The leaderboard a sweep builds at its end: it adds to a board that other runs in its folder made."""

from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace

import pytest

from resilbench import leaderboard as lb
from resilbench.harness.run import RunRequest, run_benchmark
from resilbench.results import read_json
from resilbench.sweep.run import _leaderboards


def _run(out: Path, agent: str) -> Path:
    request = RunRequest(agent_id=agent, protocol_id="smoke-v2", out_dir=str(out), n_seeds=2)
    return run_benchmark(request, progress=False).run_dir


def _plan(out: Path, *run_dirs: Path) -> SimpleNamespace:
    """What ``_leaderboards`` reads of a plan: its folder and its cells' run directories."""
    return SimpleNamespace(out=out, cells=[SimpleNamespace(runs=[SimpleNamespace(run_dir=d) for d in run_dirs])])


def _agents(board: Path) -> list[str]:
    return sorted(e["agent"] for e in read_json(board, schema="leaderboard")["entries"])


def test_a_second_grid_in_the_same_folder_adds_to_the_first_ones_board(tmp_path):
    out, first, second = tmp_path, _run(tmp_path, "dqn"), _run(tmp_path, "ddqn")
    (board,) = lb.build([str(first)], out / "leaderboards", report=lambda _: None)  # the first grid's sweep
    with pytest.raises(lb.ResilbenchError, match="would drop"):  # what a plain build of the second grid says
        lb.build([str(second)], out / "leaderboards", report=lambda _: None)
    messages: list[str] = []
    assert _leaderboards(_plan(out, second), messages.append) == [board]
    assert _agents(board) == ["ddqn-v0", "dqn-v0"] and not messages
    assert lb.validate_paths([str(out / "leaderboards")]) == []


def test_a_kept_entry_whose_result_file_is_gone_stops_the_build_and_leaves_the_board(tmp_path):
    first, second = _run(tmp_path, "dqn"), _run(tmp_path, "ddqn")
    (board,) = lb.build([str(first)], tmp_path / "leaderboards", report=lambda _: None)
    before = board.read_bytes()
    (first / "results.json").unlink()
    messages: list[str] = []
    assert _leaderboards(_plan(tmp_path, second), messages.append) == []
    assert len(messages) == 1 and "no leaderboard built" in messages[0] and "missing" in messages[0], messages
    assert board.read_bytes() == before
