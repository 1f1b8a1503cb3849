"""Leaderboards: built only from real results, and validate refuses every bad case."""

import copy
import json
import os
import subprocess
import sys

import pytest
from click.testing import CliRunner

from resilbench import leaderboard as lb
from resilbench.cli import cli
from resilbench.harness.run import RunRequest, run_benchmark
from resilbench.results import read_json, write_json_atomic


@pytest.fixture(scope="module")
def board(tmp_path_factory):
    root = tmp_path_factory.mktemp("lb")
    for agent in ("dqn", "ciq"):
        run_benchmark(RunRequest(agent_id=agent, protocol_id="smoke-v1", out_dir=str(root / "runs"), n_seeds=2),
                      progress=False)
    # too few seeds for the protocol: must be skipped by build
    run_benchmark(RunRequest(agent_id="ddqn", protocol_id="smoke-v1", out_dir=str(root / "runs"), n_seeds=1),
                  progress=False)
    skipped = []
    (path,) = lb.build([str(root / "runs")], root / "leaderboards", report=skipped.append)
    return root, path, skipped


def test_build_writes_a_valid_leaderboard_with_provenance(board):
    root, path, skipped = board
    assert path == root / "leaderboards" / "smoke-v1" / "cartpole-v0.json"
    document = read_json(path, schema="leaderboard")
    assert sorted(e["agent"] for e in document["entries"]) == ["ciq-v0", "dqn-v0"]
    entry = document["entries"][0]
    assert entry["provenance"]["result_file"].endswith("results.json")
    assert len(entry["provenance"]["result_sha256"]) == 64
    assert set(entry["scores"]) == {"p=0.00", "p=0.20", "cosine", "markov"}
    assert lb.validate_paths([str(path)]) == []
    assert len(skipped) == 1 and "1 seeds, protocol smoke-v1 requires 2" in skipped[0]


def _tampered(board, tmp_path, change):
    _, path, _ = board
    document = copy.deepcopy(read_json(path))
    change(document["entries"][0])
    out = path.parent / f"tampered-{tmp_path.name}.json"  # beside the original: its result paths still resolve
    write_json_atomic(out, document)
    try:
        return lb.validate_paths([str(out)])
    finally:
        out.unlink()


@pytest.mark.parametrize("change, message", [
    (lambda e: e.update(seeds=e["seeds"][:1]), "differs from its result file in seeds"),
    (lambda e: e.update(protocol_id="ciq-aaai22-v1"), "mixed into"),
    (lambda e: e.update(status="failed"), "differs from its result file in status"),
    (lambda e: e["config"]["agent"]["config"].update(lr=123.0), "differs from its result file in config"),
])
def test_validate_refuses(board, tmp_path, change, message):
    problems = _tampered(board, tmp_path, change)
    assert any(message in p for p in problems), problems


def test_validate_notices_a_changed_result_file(board, tmp_path):
    _, path, _ = board
    document = read_json(path)
    source = tmp_path / "results.json"
    source.write_bytes((path.parent / document["entries"][0]["provenance"]["result_file"]).read_bytes() + b"\n")
    document["entries"][0]["provenance"]["result_file"] = str(source)
    write_json_atomic(tmp_path / "board.json", document)
    problems = lb.validate_paths([str(tmp_path / "board.json")])
    assert any("differs from its result file in" in p and "provenance.result_sha256" in p for p in problems), problems


def test_build_refuses_failed_runs(board, tmp_path):
    root, _, _ = board
    (results,) = [p for p in (root / "runs").glob("cartpole-v0__dqn-v0__*/results.json")]
    document = json.loads(results.read_text())
    document["status"] = "failed"
    document["failure_reason"] = "seed 0: diverged: non-finite losses/td"
    broken = tmp_path / "run" / "results.json"
    write_json_atomic(broken, document)
    skipped = []
    with pytest.raises(Exception, match="no result could enter"):
        lb.build([str(broken)], tmp_path / "out", report=skipped.append)
    assert "run failed" in skipped[0]


def test_a_build_that_would_drop_entries_stops_and_merge_keeps_them(board, tmp_path):
    import shutil

    root, path, _ = board
    out = tmp_path / "leaderboards"
    shutil.copytree(root / "runs", tmp_path / "runs")
    lb.build([str(tmp_path / "runs")], out)  # both runs: a board of two entries
    target = out / "smoke-v1" / "cartpole-v0.json"
    before = target.read_bytes()
    (dqn,) = (tmp_path / "runs").glob("cartpole-v0__dqn-v0__*/results.json")
    result = CliRunner().invoke(cli, ["leaderboard", "build", str(dqn), "--out", str(out)])
    assert result.exit_code != 0 and "holds 1 entry this build would drop; --merge keeps them" in result.output
    assert "Traceback" not in result.output and target.read_bytes() == before  # nothing written
    lb.build([str(tmp_path / "runs")], out)  # the same results again: every entry comes again, so it may replace
    result = CliRunner().invoke(cli, ["leaderboard", "build", str(dqn), "--out", str(out), "--merge"])
    assert result.exit_code == 0, result.output
    merged = read_json(target, schema="leaderboard")
    assert sorted(e["agent"] for e in merged["entries"]) == ["ciq-v0", "dqn-v0"]
    assert lb.validate_paths([str(target)]) == []


def test_show_and_cli(board):
    _, path, _ = board
    result = CliRunner().invoke(cli, ["leaderboard", "show", str(path)], catch_exceptions=False)
    assert result.exit_code == 0 and "ciq-v0" in result.output
    result = CliRunner().invoke(cli, ["leaderboard", "validate", str(path)], catch_exceptions=False)
    assert result.exit_code == 0 and "ok" in result.output


def test_corrupt_files_are_one_line_errors(tmp_path):
    bad = tmp_path / "board.json"
    bad.write_text("{ truncated")
    for args in (["leaderboard", "show", str(bad)], ["leaderboard", "build", str(bad)]):
        out = subprocess.run([sys.executable, "-m", "resilbench.cli", *args], capture_output=True, text=True, timeout=120)
        assert out.returncode != 0
        assert "Traceback" not in out.stderr and len(out.stderr.strip().splitlines()) == 1, out.stderr
        assert "cannot read JSON" in out.stderr


def test_atomic_write_leaves_old_file_on_failure(tmp_path, monkeypatch):
    target = tmp_path / "results.json"
    write_json_atomic(target, {"a": 1})

    def boom(*args, **kwargs):
        raise OSError("disk full")

    monkeypatch.setattr(os, "replace", boom)
    with pytest.raises(OSError):
        write_json_atomic(target, {"a": 2})
    assert json.loads(target.read_text()) == {"a": 1}
    assert [p.name for p in tmp_path.iterdir()] == ["results.json"]  # no temporary file left behind
