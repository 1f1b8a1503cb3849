"""``leaderboard verify``: a committed entry's numbers come out of a real run of its recorded config.

The last test is the check CI runs on every commit: one committed entry, drawn
at random, re-runs its cheapest seed from the request its result file records,
and every number must match the recorded one.
"""

from __future__ import annotations

import copy
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from resilbench import leaderboard as lb
from resilbench.digests import record_digest
from resilbench.harness.run import RunRequest, run_benchmark
from resilbench.harness.verify import cheapest_seed, first_difference, verify
from resilbench.results import read_json, write_json_atomic

COMMITTED = Path(__file__).resolve().parents[1] / "leaderboards"

#: tolerances of the committed-entry check (docs/results.md, "verify"). Relative, for every number: of eight re-runs
#: of a committed seed, one differed in CLEVER-Q's adversarial radius by 9e-9, a float reduction's last bits; on
#: another CPU (an AVX-512 EPYC, ATen held to AVX2) a CLEVER-Q score of 5.5e-4 (ciq-t-v0, Gaussian, seed 6) moved by
#: 1.4e-6; a seed whose training or any greedy action differs moves its returns by whole steps, far beyond this.
#: Absolute, for the treatment effects: under gradient attacks they moved by 2.3e-4 to 5.6e-4 with the process's
#: earlier work.
RTOL, ATE_ATOL = 1e-5, 2e-3


@pytest.fixture(scope="module")
def board(tmp_path_factory):
    root = tmp_path_factory.mktemp("verify")
    run_benchmark(RunRequest(agent_id="dqn", protocol_id="smoke-v2", out_dir=str(root / "runs"), n_seeds=2),
                  progress=False)
    (path,) = lb.build([str(root / "runs")], root / "leaderboards")
    return root


def _runs(seeds_steps_status):
    return {"runs": [{"seed": s, "status": st, "train": {"env_steps": n} if st == "ok" else None}
                     for s, n, st in seeds_steps_status]}


def test_the_cheapest_seed_trained_fewest_steps_and_ties_go_to_the_lowest():
    assert cheapest_seed(_runs([(0, 900, "ok"), (1, 300, "ok"), (2, 300, "ok"), (3, 100, "failed")])) == 1
    assert cheapest_seed(_runs([(4, 100, "failed")])) is None


def test_the_effect_tolerance_covers_the_treatment_effects_only():
    old = {"eval": {"p=0.20": {"mean_return": 150.0, "ate": -0.2112, "treatment": {"ite_clean": -0.5641}}}}
    moved = copy.deepcopy(old)
    moved["eval"]["p=0.20"].update(ate=-0.2115, treatment={"ite_clean": -0.5636})
    assert first_difference(old, moved, 0.0) == "/eval/p=0.20/ate: -0.2112 recorded, -0.2115 now"
    assert first_difference(old, moved, 0.0, ate_atol=1e-3) is None
    moved["eval"]["p=0.20"]["mean_return"] = 150.1
    assert first_difference(old, moved, 1e-6, ate_atol=1e-3).startswith("/eval/p=0.20/mean_return")


def test_a_smoke_entry_reproduces_exactly(board):
    (check,) = verify([str(board / "leaderboards")], 1, cheapest=True)
    assert check.ok and check.outcome.startswith("reproduced exactly"), str(check)


def test_an_edited_number_with_its_digest_recomputed_does_not_reproduce(board, tmp_path):
    copied = tmp_path / "leaderboards"
    shutil.copytree(board / "leaderboards", copied)
    shutil.copytree(board / "runs", tmp_path / "runs")
    (board_file,) = copied.rglob("*.json")
    entry = read_json(board_file, schema="leaderboard")["entries"][0]
    result_file = board_file.parent / entry["provenance"]["result_file"]
    document = read_json(result_file, schema="results")
    edited = copy.deepcopy(document)
    seed = cheapest_seed(document)
    record = next(r for r in edited["runs"] if r["seed"] == seed)
    condition = next(iter(record["eval"]))
    record["eval"][condition]["episode_returns"][0] += 1.0
    record["digest"] = record_digest(edited["config_hash"], edited["provenance"]["code_fingerprint"]["sha256"],
                                     record)
    write_json_atomic(result_file, edited)
    (check,) = verify([str(copied)], 1, cheapest=True)
    assert not check.ok and f"/eval/{condition}/episode_returns[0]" in check.outcome, str(check)


def test_a_committed_entry_reproduces_from_its_recorded_config():
    """One committed entry, drawn at random on every run, re-runs its cheapest seed; its numbers match.

    The re-run is the CLI's, in a fresh process, as each committed grid cell ran first in a fresh worker; the
    treatment effects get an absolute tolerance (see :data:`ATE_ATOL`). The draw is printed on failure;
    ``RESILBENCH_VERIFY_DRAW=N`` repeats draw ``N``.
    """
    if not list(lb.leaderboard_files([str(COMMITTED)])):
        pytest.fail(f"no committed leaderboard under {COMMITTED}")
    draw = int(os.environ.get("RESILBENCH_VERIFY_DRAW", np.random.SeedSequence().entropy % 2**32))
    out = subprocess.run([sys.executable, "-m", "resilbench.cli", "leaderboard", "verify", str(COMMITTED), "--rerun",
                          "1", "--cheapest", "--seed", str(draw), "--rtol", str(RTOL), "--ate-atol", str(ATE_ATOL), "--quiet"],
                         capture_output=True, text=True, timeout=900)
    assert out.returncode == 0 and out.stdout.startswith("ok: "), f"draw {draw}: {out.stdout}{out.stderr}"
