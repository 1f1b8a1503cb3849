"""Protocol v2's rules: every seed counts, bootstrap intervals in the achievable range, fresh periodic episodes."""

from __future__ import annotations

import numpy as np
import pytest

from resilbench.harness.evaluate import episode_seed, periodic_condition
from resilbench.harness.protocol import CIQ_AAAI22_V1, CIQ_AAAI22_V2, SMOKE_V2, get_protocol
from resilbench.harness.run import RunRequest, run_benchmark
from resilbench.harness.summary import summarize

CARTPOLE = {"return_range": [0.0, 200.0]}


def _run(seed, returns, status="ok", solved=True, evaluated=True):
    """A hand-made seed record: one value per test condition of SMOKE_V2."""
    names = [c.name for c in SMOKE_V2.test_conditions]
    return {
        "seed": seed, "status": status, "failure_reason": None if status == "ok" else "diverged: non-finite Q-values",
        "train": {"episodes_to_target": 50 if solved else None},
        "eval": {n: {"mean_return": r, "ac_rate": 1.0, "label_accuracy": None, "ate": 0.0}
                 for n, r in zip(names, returns)} if evaluated else {},
        "clever_q": {"2": {"mean": 0.1}, "inf": {"mean": 0.05}} if evaluated else {},
    }


def test_a_failed_seed_counts_in_the_summary():
    runs = [_run(0, [200, 190, 180, 170]), _run(1, [200, 180, 160, 150]),
            _run(2, [10, 10, 10, 10], status="failed", solved=False)]
    summary = summarize(runs, SMOKE_V2, CARTPOLE)
    assert summary["outcomes"] == {"solved": 2, "unsolved": 0, "diverged": 1, "no evaluation": 0}
    # the diverged seed is scored with the env's minimum return (0), not left out
    assert summary["conditions"]["p=0.00"]["mean_return"] == pytest.approx((200 + 200 + 0) / 3)
    assert summary["conditions"]["p=0.00"]["n_seeds"] == 3 and summary["complete"]
    # v1 leaves it out: the survivor bias the review found
    assert summarize(runs, CIQ_AAAI22_V1)["conditions"]["p=0.00"]["mean_return"] == 200.0
    # without a known minimum the diverged seed is scored with what its frozen weights do
    assert summarize(runs, SMOKE_V2, {})["conditions"]["p=0.00"]["mean_return"] == pytest.approx(410 / 3)


def test_a_seed_without_evaluation_makes_the_run_incomplete_unless_the_env_has_a_minimum():
    runs = [_run(0, [200, 190, 180, 170]), _run(1, [0, 0, 0, 0], status="failed", evaluated=False)]
    assert summarize(runs, SMOKE_V2, CARTPOLE)["complete"]
    incomplete = summarize(runs, SMOKE_V2, {})
    assert not incomplete["complete"] and incomplete["conditions"]["p=0.00"]["mean_return"] is None
    assert incomplete["outcomes"]["no evaluation"] == 1


def test_bootstrap_intervals_stay_inside_the_achievable_range():
    # Three seeds near the ceiling: a Student-t interval leaves [0, 200], a percentile bootstrap cannot.
    runs = [_run(0, [200] * 4), _run(1, [200] * 4), _run(2, [20] * 4, solved=False)]
    low, high = summarize(runs, SMOKE_V2, CARTPOLE)["conditions"]["p=0.00"]["ci"]
    assert 20 <= low <= high <= 200
    t_low, t_high = summarize(runs, CIQ_AAAI22_V1)["conditions"]["p=0.00"]["ci"]
    assert t_high > 200 and t_low < 0  # what v1 printed: "140.0 [-118.2, 398.2]"


def test_the_iqm_beside_the_mean_by_hand():
    runs = [_run(s, [float(10 * s)] * 4) for s in range(8)]  # 0, 10, ..., 70
    condition = summarize(runs, SMOKE_V2, CARTPOLE)["conditions"]["p=0.00"]
    assert condition["iqm"] == pytest.approx(35.0)  # the middle half: 20, 30, 40, 50
    assert condition["mean_return"] == pytest.approx(35.0) and condition["median"] == pytest.approx(35.0)
    low, high = condition["iqm_ci"]
    assert 0.0 <= low < 35.0 < high <= 70.0


def test_the_bootstrap_is_seeded_and_summaries_repeat():
    runs = [_run(s, [float(100 + 10 * s)] * 4) for s in range(10)]
    assert summarize(runs, SMOKE_V2, CARTPOLE) == summarize(runs, SMOKE_V2, CARTPOLE)


def test_periodic_episodes_are_fresh_and_disjoint_from_the_test_episodes():
    protocol = CIQ_AAAI22_V2
    tests = {episode_seed(s, c.name, e, protocol.eval_seed_base)
             for s in range(10) for c in protocol.test_conditions for e in range(protocol.test_episodes)}
    periodic = [{episode_seed(s, periodic_condition("fresh", k), e, protocol.eval_seed_base)
                 for s in range(10) for e in range(protocol.eval_episodes_during_training)} for k in range(50)]
    assert all(not (block & tests) for block in periodic)
    assert all(not (a & b) for i, a in enumerate(periodic) for b in periodic[i + 1:])  # fresh each time
    # v1 replayed one block every time
    assert periodic_condition("repeated", 0) == periodic_condition("repeated", 7) == "train-eval"


def test_a_fixed_budget_protocol_trains_past_the_target(tmp_path):
    from resilbench.harness.protocol import CIQ_FIXED_BUDGET_V1

    assert not CIQ_FIXED_BUDGET_V1.stop_at_target and get_protocol("ciq-fixed-budget-v1") is CIQ_FIXED_BUDGET_V1
    from resilbench.harness.train import MemberLog, record_evaluation

    logs, stopped = [MemberLog()], []
    logs[0].episode_returns = [1.0] * 7
    record_evaluation(logs, np.array([True]), np.array([100]), np.array([200.0]), 195.0, stopped.append, False)
    assert stopped == [] and logs[0].episodes_to_target == 7
    record_evaluation(logs, np.array([True]), np.array([200]), np.array([200.0]), 195.0, stopped.append, True)
    assert stopped == [0] and logs[0].episodes_to_target == 7  # the first time it reached the target


def test_a_v2_run_end_to_end(tmp_path):
    outcome = run_benchmark(RunRequest(protocol_id="smoke-v2", out_dir=str(tmp_path), n_seeds=3), progress=False)
    summary = outcome.document["summary"]
    assert summary["rule"] == "all-bootstrap" and sum(summary["outcomes"].values()) == 3
    for condition in summary["conditions"].values():
        low, high = condition["ci"]
        assert 0.0 <= low <= condition["mean_return"] <= high <= 200.0
        assert condition["iqm"] is not None
    curve = [p["env_step"] for p in outcome.document["runs"][0]["train"]["learning_curve"]]
    assert curve == sorted(curve)


def test_the_default_protocol_is_v3():
    from resilbench.harness.protocol import DEFAULT_PROTOCOL

    assert DEFAULT_PROTOCOL == "ciq-aaai22-v3" and RunRequest().protocol_id == DEFAULT_PROTOCOL
    assert get_protocol(DEFAULT_PROTOCOL).default_seeds >= 10 and get_protocol(DEFAULT_PROTOCOL).leaderboard_min_seeds >= 10


def test_compare_gives_paired_differences_by_hand(tmp_path):
    from resilbench.compare import compare

    def document(values):
        runs = [_run(s, [v] * 4) for s, v in enumerate(values)]
        return {"protocol": {"id": "smoke-v2"}, "seeds": list(range(len(values))), "runs": runs,
                "config": {"env": {"id": "cartpole-v0", "spec": CARTPOLE}, "agent": {"id": "x"},
                           "interference": {"train": {"id": "blackout-v0"}}}}

    a, b = document([100, 120, 140, 160]), document([90, 125, 130, 150])
    result = compare(a, b, reps=500)["conditions"]["p=0.00"]
    assert result["difference"] == pytest.approx(np.mean([10, -5, 10, 10]))
    assert result["wins"] == pytest.approx(0.75)
    # Mann-Whitney over the 16 pairs: A beats B in 10, ties none
    assert result["probability_of_improvement"] == pytest.approx(
        np.mean([[x > y for y in (90, 125, 130, 150)] for x in (100, 120, 140, 160)]))
    low, high = result["difference_ci"]
    assert -5 <= low <= result["difference"] <= high <= 10


def test_the_compare_command(tmp_path):
    from click.testing import CliRunner

    from resilbench.cli import cli

    a = run_benchmark(RunRequest(protocol_id="smoke-v2", out_dir=str(tmp_path), n_seeds=2), progress=False)
    b = run_benchmark(RunRequest(protocol_id="smoke-v2", out_dir=str(tmp_path), n_seeds=2, agent_id="ddqn"),
                      progress=False)
    result = CliRunner(env={"COLUMNS": "100"}).invoke(cli, ["compare", str(a.run_dir), str(b.run_dir)])
    assert result.exit_code == 0, result.output
    assert "P(A > B)" in result.output and "2 shared seeds" in result.output
