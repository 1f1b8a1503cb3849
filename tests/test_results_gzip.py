"""Result files kept gzip-compressed (how committed leaderboards stay small) read, build and validate as plain ones."""

from __future__ import annotations

import gzip
import json
import shutil

import pytest

from resilbench import leaderboard as lb
from resilbench.harness.run import RunRequest, run_benchmark
from resilbench.results import MAX_JSON_BYTES, CorruptResultError, read_json


@pytest.fixture(scope="module")
def packed(tmp_path_factory):
    """One smoke run, its results.json replaced by a gzip copy (``gzip -9n``: no name, no time, same bytes)."""
    root = tmp_path_factory.mktemp("gzip")
    outcome = run_benchmark(RunRequest(agent_id="dqn", protocol_id="smoke-v2", out_dir=str(root / "runs"), n_seeds=2),
                            progress=False)
    plain = outcome.run_dir / "results.json"
    packed = plain.with_name("results.json.gz")
    packed.write_bytes(gzip.compress(plain.read_bytes(), compresslevel=9, mtime=0))
    document = read_json(plain)
    plain.unlink()
    shutil.rmtree(outcome.run_dir / "seeds", ignore_errors=True)
    return root, packed, document


def test_a_gzip_result_reads_as_the_plain_one(packed):
    _, path, document = packed
    assert read_json(path, schema="results") == document


def test_a_leaderboard_builds_from_gzip_results_and_validates(packed, tmp_path):
    root, path, document = packed
    (board_path,) = lb.build([str(root / "runs")], tmp_path / "boards", report=lambda line: None)
    board = read_json(board_path, schema="leaderboard")
    (entry,) = board["entries"]
    assert entry["provenance"]["result_file"].endswith("results.json.gz")
    assert entry["result_digest"] == document["digest"]
    assert lb.validate_paths([str(tmp_path / "boards")]) == [], "the relative path leads to the gzip file"


def test_a_changed_gzip_result_fails_validation(packed, tmp_path):
    root, path, document = packed
    (board_path,) = lb.build([str(root / "runs")], tmp_path / "boards", report=lambda line: None)
    original = path.read_bytes()
    try:
        edited = dict(document, seeds=document["seeds"][:1])
        path.write_bytes(gzip.compress(json.dumps(edited).encode(), mtime=0))
        problems = lb.validate_paths([str(tmp_path / "boards")])
        assert problems and all("\n" not in p for p in problems)
    finally:
        path.write_bytes(original)


@pytest.mark.parametrize("damage", ["truncated", "not gzip", "bomb"])
def test_a_broken_gzip_result_is_one_line(tmp_path, damage):
    path = tmp_path / "results.json.gz"
    if damage == "truncated":
        path.write_bytes(gzip.compress(b'{"a": 1}' * 1000)[:40])
    elif damage == "not gzip":
        path.write_bytes(b'{"a": 1}')
    else:  # small on disk, larger than any result file once inflated
        with gzip.open(path, "wb") as handle:
            chunk = b" " * 2**20
            for _ in range(MAX_JSON_BYTES // len(chunk) + 2):
                handle.write(chunk)
    with pytest.raises(CorruptResultError) as info:
        read_json(path)
    assert "\n" not in str(info.value) and str(path) in str(info.value)
