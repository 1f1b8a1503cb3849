"""The numpy CartPole vector env is bitwise equal to SyncVectorEnv over gym.make("CartPole-v0") envs."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode, SyncVectorEnv

from resilbench.envs import classic
from resilbench.envs.cartpole_vector import MAX_EPISODE_STEPS, NumpyCartPoleVectorEnv, make_vector
from resilbench.errors import ConfigError
from resilbench.interference.wrappers import VectorInterferenceWrapper
from resilbench.make import make_vector_env


def sync(n: int, mode: AutoresetMode, gym_id: str = "CartPole-v0") -> SyncVectorEnv:
    return SyncVectorEnv([lambda: classic.make(gym_id)] * n, autoreset_mode=mode)


def assert_same(a: Any, b: Any, where: str = "") -> None:
    """Equal values, types, dtypes, shapes and bytes, through tuples, dicts and object arrays."""
    assert type(a) is type(b), f"{where}: {type(a)} != {type(b)}"
    if isinstance(a, (tuple, list)):
        assert len(a) == len(b), where
        for i, (x, y) in enumerate(zip(a, b)):
            assert_same(x, y, f"{where}[{i}]")
    elif isinstance(a, dict):
        assert list(a) == list(b), f"{where}: keys {list(a)} != {list(b)}"
        for key in a:
            assert_same(a[key], b[key], f"{where}[{key!r}]")
    elif isinstance(a, np.ndarray):
        assert (a.dtype, a.shape) == (b.dtype, b.shape), f"{where}: {a.dtype} {a.shape} != {b.dtype} {b.shape}"
        if a.dtype == object:
            for i, (x, y) in enumerate(zip(a, b)):
                assert_same(x, y, f"{where}[{i}]")
        else:
            assert a.tobytes() == b.tobytes(), f"{where}: {a} != {b}"
    else:
        assert a == b, f"{where}: {a!r} != {b!r}"


def balance(obs: np.ndarray) -> np.ndarray:
    """A controller that keeps the pole up to the time limit (theta + theta_dot / 2 > 0: push right)."""
    return (obs[:, 2] + 0.5 * obs[:, 3] > 0).astype(np.int64)


@pytest.mark.parametrize("mode", list(AutoresetMode), ids=lambda m: m.name)
@pytest.mark.parametrize("n", [1, 3, 16])
def test_bitwise_equal_to_sync_vector_env(mode, n):
    """Random and balancing episodes alternate per sub-env, so episodes end by termination and by truncation."""
    ref, env = sync(n, mode), make_vector(n, mode)
    rng = np.random.default_rng(n)
    assert_same(ref.reset(seed=100 * n), env.reset(seed=100 * n), "reset")
    obs = env.reset(seed=100 * n)[0]
    ref.reset(seed=100 * n)
    balancing = np.arange(n) % 2 == 0
    terminations = truncations = 0
    for t in range({1: 2000, 3: 2000, 16: 1000}[n]):
        if t == 700:  # a partially seeded full reset
            seeds = [None if j % 2 else 7 + j for j in range(n)]
            obs, info = env.reset(seed=seeds)
            assert_same(ref.reset(seed=seeds), (obs, info), "partial reset")
        actions = np.where(balancing, balance(obs), rng.integers(0, 2, n))
        step = env.step(actions)
        assert_same(ref.step(actions), step, f"step {t}")
        obs, _, terminated, truncated, _ = step
        done = terminated | truncated
        terminations += int(terminated.sum())
        truncations += int(truncated.sum())
        balancing ^= done
        if mode == AutoresetMode.DISABLED and done.any():
            seeds = [int(rng.integers(1000)) if j % 3 == 0 else None for j in range(n)]
            obs, info = env.reset(seed=seeds, options={"reset_mask": done.copy()})
            assert_same(ref.reset(seed=seeds, options={"reset_mask": done.copy()}), (obs, info), f"masked reset {t}")
    assert terminations > 0 and truncations > 0


def test_cartpole_v1_truncates_at_500_like_gymnasium():
    ref, env = sync(2, AutoresetMode.SAME_STEP, "CartPole-v1"), make_vector(2, AutoresetMode.SAME_STEP, "CartPole-v1")
    obs, _ = env.reset(seed=3)
    ref.reset(seed=3)
    for t in range(1100):
        step = env.step(balance(obs))
        assert_same(ref.step(balance(obs)), step, f"step {t}")
        obs = step[0]
        if t == 499:
            assert step[3].all() and "final_obs" in step[4]
    assert MAX_EPISODE_STEPS == {gym_id: gym.spec(gym_id).max_episode_steps for gym_id in MAX_EPISODE_STEPS}


def test_sub_env_in_a_batch_behaves_like_its_seed_alone():
    seeds = [3, 11, 4, 0, 8]
    batch = make_vector(5, AutoresetMode.SAME_STEP)
    alone = classic.make("CartPole-v0")
    obs, _ = batch.reset(seed=seeds)
    single, _ = alone.reset(seed=seeds[2])
    assert_same(obs[2], single)
    actions = np.random.default_rng(0).integers(0, 2, (600, 5))
    for a in actions:
        obs, reward, terminated, truncated, info = batch.step(a)
        single, r, te, tr, _ = alone.step(int(a[2]))
        assert (reward[2], terminated[2], truncated[2]) == (r, te, tr)
        if te or tr:
            assert_same(info["final_obs"][2], single)
            single, _ = alone.reset()  # same-step autoreset: unseeded, the sub-env's generator goes on
        assert_same(obs[2], single)


def test_unseeded_resets_get_fresh_entropy_and_int_seeds_count_up():
    first, second = make_vector(2, AutoresetMode.SAME_STEP), make_vector(2, AutoresetMode.SAME_STEP)
    assert not np.array_equal(first.reset()[0], second.reset()[0])
    counted = make_vector(3, AutoresetMode.SAME_STEP).reset(seed=5)[0]
    listed = make_vector(3, AutoresetMode.SAME_STEP).reset(seed=[5, 6, 7])[0]
    assert_same(counted, listed)
    bounds = {"low": -0.2, "high": 0.3}  # CartPole's own reset options
    assert_same(sync(3, AutoresetMode.SAME_STEP).reset(seed=1, options=dict(bounds)),
                make_vector(3, AutoresetMode.SAME_STEP).reset(seed=1, options=dict(bounds)))


def test_spaces_metadata_and_close_match_gymnasium():
    ref, env = sync(4, AutoresetMode.DISABLED), make_vector(4, AutoresetMode.DISABLED)
    single = classic.make("CartPole-v0")
    assert env.single_observation_space == single.observation_space == ref.single_observation_space
    assert env.single_action_space == single.action_space
    assert env.observation_space == ref.observation_space and env.action_space == ref.action_space
    assert env.num_envs == 4 and env.metadata["autoreset_mode"] == AutoresetMode.DISABLED
    assert env.spec is not None and env.spec.id == "CartPole-v0"  # one sub-env's spec, for calibrations
    env.close()
    assert env.closed


def test_bad_actions_and_misuse_give_one_line_errors():
    env = make_vector(3, AutoresetMode.DISABLED)
    with pytest.raises(gym.error.ResetNeeded, match="before step"):
        env.step(np.zeros(3, dtype=np.int64))
    env.reset(seed=0)
    for bad, match in [
        (np.zeros(4, dtype=np.int64), r"3 integers .* shape \(4,\)"),
        (np.zeros(3), "float64"),
        (np.array([0, 2, 1]), r"0 or 1, got \[2\]"),
        ([0, -1, 1], r"0 or 1, got \[-1\]"),
        (1, r"shape \(\)"),
    ]:
        with pytest.raises(gym.error.InvalidAction, match=match) as caught:
            env.step(bad)
        assert "\n" not in str(caught.value)
    while not env.step(np.ones(3, dtype=np.int64))[2].any():
        pass
    with pytest.raises(gym.error.ResetNeeded, match="reset_mask"):
        env.step(np.ones(3, dtype=np.int64))
    with pytest.raises(ValueError, match="shape"):
        env.reset(options={"reset_mask": np.ones(2, dtype=bool)})
    with pytest.raises(ValueError, match="2 seeds for 3 envs"):
        env.reset(seed=[1, 2])
    with pytest.raises(ConfigError, match="does not support render_mode"):
        make_vector(2, AutoresetMode.SAME_STEP, render_mode="rgb_array")
    with pytest.raises(ConfigError, match="gym_id"):
        make_vector(2, AutoresetMode.SAME_STEP, gym_id="LunarLander-v3")


def run_both(native: Any, synced: Any, steps: int, seed: int) -> None:
    assert_same(synced.reset(), native.reset(), "reset")
    actions = np.random.default_rng(seed).integers(0, 2, (steps, native.num_envs))
    for t, a in enumerate(actions):
        assert_same(synced.step(a), native.step(a), f"step {t}")


@pytest.mark.parametrize("interference", ["blackout-v0", "gaussian-v0"])
def test_make_vector_env_uses_the_native_env_and_matches_sync(interference, tmp_path, monkeypatch):
    monkeypatch.setenv("RESILBENCH_CACHE", str(tmp_path))  # gaussian-v0 calibrates on a single env
    options = dict(level=0.5, seeds=[4, 9, 2])
    native = make_vector_env("cartpole-v0", 3, interference, **options)
    assert isinstance(native.unwrapped, NumpyCartPoleVectorEnv)
    synced = make_vector_env("cartpole-v0", 3, interference, vectorization="sync", **options)
    assert isinstance(synced.unwrapped, SyncVectorEnv)
    run_both(native, synced, 300, 1)


def test_make_vector_env_falls_back_to_sync_for_unsupported_env_options():
    fallback = make_vector_env("cartpole-v0", 2, env_options={"render_mode": "rgb_array"})
    assert isinstance(fallback.unwrapped, SyncVectorEnv)
    v1 = make_vector_env("cartpole-v1", 2, env_options={"gym_id": "CartPole-v0"})
    assert isinstance(v1.unwrapped, NumpyCartPoleVectorEnv) and v1.unwrapped.max_episode_steps == 200


def test_interference_wrapper_calibrates_from_the_native_envs_spec(tmp_path, monkeypatch):
    """Without a calibration the wrapper makes a fresh single env from ``env.spec``, as over SyncVectorEnv."""
    monkeypatch.setenv("RESILBENCH_CACHE", str(tmp_path))
    native = VectorInterferenceWrapper(make_vector(2, AutoresetMode.SAME_STEP), "gaussian-v0", level=1.0, seeds=0)
    synced = VectorInterferenceWrapper(sync(2, AutoresetMode.SAME_STEP), "gaussian-v0", level=1.0, seeds=0)
    run_both(native, synced, 50, 2)
