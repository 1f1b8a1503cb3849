"""The speed suite runs with tiny sizes and measures what it says (benchmarks/, issue #8).

Numbers from these sizes mean nothing; the checks are that each part runs the
real code, counts the work it claims and classifies time consistently.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest

# benchmarks/ is not an installed package: import it from the checkout, whichever way pytest was started
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks import ceiling, manual_backward, protocol_runs, run, sb3_baseline, throughput  # noqa: E402
from benchmarks.attack_cost import attack_cost  # noqa: E402
from benchmarks.phases import run_cli  # noqa: E402
from benchmarks.profile_harness import PARTS, profile_training  # noqa: E402


def test_harness_throughput_counts_learning_steps():
    result = throughput.harness_throughput("dqn", 2, 40, learning_starts=10)
    assert result["seeds"] == 2 and result["steps_per_seed"] == 40
    assert result["gradient_steps_per_seed"] == 31  # steps 10..40 learn, train_freq = 1
    assert result["network"]["hidden"] == [32, 32] and result["network"]["batch_size"] == 32
    assert result["env_steps_per_s"] == pytest.approx(80 / result["seconds"])


@pytest.mark.parametrize("seeds", [1, 3])
def test_the_hand_written_backward_pass_is_bitwise_autograds(seeds):
    point = manual_backward.measure(seeds, rounds=2, updates=30)  # raises where any bit differs
    assert point["bitwise_equal"] and len(point["us_per_update"]["manual"]) == 2


def test_the_hand_written_backward_pass_refuses_what_it_does_not_cover():
    import dataclasses

    agent, _ = manual_backward.build(1, warm_transitions=40)
    agent.config = dataclasses.replace(agent.config, double=True)  # DDQN's target
    with pytest.raises(ValueError, match="dqn-v0's update only"):
        manual_backward.manual_update(agent, agent.replay.sample(agent.streams["replay"].uniform((32,))))


def test_minimal_loop_cartpole_matches_gymnasium():
    import gymnasium as gym

    env = gym.make("CartPole-v0").unwrapped
    env.reset(seed=0)
    batched = ceiling.BatchedCartPole(1, np.random.default_rng(0))
    batched.state = np.array(env.state, dtype=np.float64)[None].copy()
    for action in [1, 0, 0, 1, 1, 1, 0]:
        expected, _, terminated, _, _ = env.step(action)
        final, done_terminated, _, _ = batched.step(np.array([action]))
        np.testing.assert_allclose(final[0], expected, rtol=1e-6, atol=1e-6)
        assert bool(done_terminated[0]) == terminated
    assert ceiling.minimal_throughput(2, 30, learning_starts=5)["env_steps_per_s"] > 0


@pytest.mark.skipif(not sb3_baseline.available(), reason="stable-baselines3 not installed (the bench extra)")
def test_sb3_baseline_matches_the_workload():
    env = sb3_baseline.make_env()
    assert env.observation_space.shape == (16,)  # 4 stacked CartPole frames, as our MLP encoder sees them
    result = sb3_baseline.sb3_throughput(40, learning_starts=10)
    assert result["network"]["parameters_per_member"] == 16 * 32 + 32 + 32 * 32 + 32 + 32 * 2 + 2
    assert result["gradient_steps_per_seed"] >= 29


def test_profile_parts_add_up_to_the_loop():
    result = profile_training("dqn", 2, 40, learning_starts=10)
    shares = [part["share"] for part in result["parts"].values()]
    assert set(result["parts"]) == set(PARTS)
    assert sum(shares) == pytest.approx(1.0)
    assert min(shares) >= -1e-3  # exclusive times: a negative one would mean a part is counted twice
    assert result["parts"]["backward"]["seconds"] > 0 and result["parts"]["env"]["seconds"] > 0


def test_attack_cost_runs_every_frame_attacked():
    result = attack_cost("fgsm", "dqn", 2, 4)
    assert result["envs"] == 2 and result["steps"] == 4
    assert result["step_us_attacked"] > 0 and result["attack_us_per_frame"] >= 0


def test_run_measured_reports_child_peak_memory(tmp_path):
    code = "import numpy as np; a = np.ones(200 * 2**20 // 8); print(a.sum())"
    result = protocol_runs.run_measured([sys.executable, "-c", code], tmp_path / "child.log")
    assert result["returncode"] == 0
    assert result["peak_rss_mb"] > 200
    held = np.ones(300 * 2**20 // 8)  # the measuring process's own memory must not count as the child's
    small = protocol_runs.run_measured([sys.executable, "-c", "pass"], tmp_path / "small.log")
    assert held.sum() > 0 and small["peak_rss_mb"] < 100
    failed = protocol_runs.run_measured([sys.executable, "-c", "raise SystemExit(3)"], tmp_path / "fail.log")
    assert failed["returncode"] == 3


def test_phase_timers_run_the_cli(tmp_path):
    result = run_cli(["run", "--protocol", "smoke-v1", "--seeds", "1", "--out", str(tmp_path), "--quiet"])
    assert result["status"] == 0 and result["error"] is None
    phases = result["phases_s"]
    assert {"train", "test_conditions", "clever_q", "total_in_process"} <= set(phases)
    assert 0 < phases["train"] < phases["total_in_process"]
    from resilbench.harness import vector
    from resilbench.harness.train import train

    assert vector.train is train  # the timers are removed afterwards


def test_extrapolation_uses_same_family_per_type():
    cells = [
        {"agent": "dqn", "interference": "blackout", "wall_s": 10.0},
        {"agent": "ciq", "interference": "blackout", "wall_s": 30.0},
        {"agent": "dqn", "interference": "fgsm", "wall_s": 20.0},
    ]
    e = protocol_runs.extrapolate(cells, agents=["dqn", "ddqn", "ciq", "ciq-b1", "dqn-cf"], types=["blackout", "fgsm"])
    per = e["per_cell_s"]
    assert per["ddqn/blackout"] == 10.0 and per["ciq-b1/blackout"] == 30.0
    assert per["dqn-cf/blackout"] == 20.0  # no classifier agent measured: mean of all blackout cells
    assert per["ciq/fgsm"] == 20.0  # no ciq fgsm cell: mean of the fgsm cells
    assert e["estimated_wall_s"] == pytest.approx(10 + 10 + 30 + 30 + 20 + 20 * 5)
    assert protocol_runs.extrapolate(cells, agents=["dqn"], types=["frozen"])["missing_types"] == ["frozen"]


def test_targets_are_checked_with_margins():
    rows = [{"agent": "sb3-dqn", "seeds": 1, "env_steps_per_s": 700.0},
            {"agent": "dqn", "seeds": 1, "env_steps_per_s": 1050.0},
            {"agent": "dqn", "seeds": 64, "env_steps_per_s": 28_000.0}]
    checks = {c["target"]: c for c in run.check_targets({"throughput": {"rows": rows}})}
    one = checks["dqn, 1 seed vs stable-baselines3 DQN"]
    assert one["value"] == pytest.approx(1.5) and not one["met"] and one["ratio_to_threshold"] == pytest.approx(1.5 / 2.5)
    assert checks["dqn, 64 seeds batched vs one stable-baselines3 DQN seed"]["met"]  # 40x >= 40x
    # with per-round samples the ratio is the median of the rounds' ratios, not the ratio of medians
    rows[0]["samples"], rows[1]["samples"] = [700.0, 350.0, 700.0], [1400.0, 1050.0, 700.0]
    assert run.vs_sb3({"rows": rows}, rows[1]) == pytest.approx(2.0)  # rounds: 2.0, 3.0, 1.0


def test_suite_writes_json_and_table(tmp_path, capsys):
    out = tmp_path / "bench.json"
    results = run.main(["--quick", "--parts", "throughput", "--out", str(out), "--work-dir", str(tmp_path / "work")])
    saved = json.loads(out.read_text())
    assert saved["context"]["cpu_count"] >= 1 and len(saved["context"]["load_before"]) == 3
    agents = {(r["agent"], r["seeds"]) for r in saved["throughput"]["rows"]}
    assert {("dqn", 1), ("dqn", 2), ("minimal-dqn", 2)} <= agents
    assert results["throughput"]["rows"][0]["env_steps_per_s"] > 0
    assert "Training throughput" in capsys.readouterr().out


def test_scaling_part_measures_each_axis_and_draws_it(tmp_path):
    plot = tmp_path / "scaling.svg"
    results = run.main(["--quick", "--parts", "scaling", "--scaling-plot", str(plot), "--out", str(tmp_path / "s.json"),
                        "--work-dir", str(tmp_path / "work")])
    axes = results["scaling"]["axes"]
    assert [(p["agent"], p["seeds"]) for p in axes["seeds"]] == [("dqn", 1), ("dqn", 2)]
    one, two = axes["frame-stack"]
    # the MLP's input is M frames of CartPole's 4 numbers: 4 more inputs x 32 hidden weights per extra frame
    assert two["network"]["parameters_per_member"] - one["network"]["parameters_per_member"] == 4 * 32
    assert all(p["peak_rss_mb"] >= p["rss_built_mb"] > 0 and p["replay_mb"] > 0 for p in axes["seeds"])
    train, env = axes["image-size"]
    assert train["size"] == env["size"] == 32 and train["env_options"] == {"size": 32} and env["frames_per_s"] > 0
    assert "error" not in train and plot.read_text().startswith("<?xml")
