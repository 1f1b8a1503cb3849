"""Every registered env: it makes, seeds, steps and passes its API checker; its spec agrees with it."""

import warnings

import gymnasium as gym
import numpy as np
import pytest

from resilbench.plugins import get_plugins

SPECS = list(get_plugins(reload=True).envs)


def make(spec, **overrides):
    if not spec.available:
        pytest.skip(f"{spec.id} needs the {spec.extra} extra")
    return spec.load()(**{**spec.kwargs, **overrides})


@pytest.fixture
def quiet_checker():
    # The checkers warn about wrapped envs and unbounded vector spaces, which are deliberate here.
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        yield


def test_all_families_are_registered():
    ids = {s.id for s in SPECS}
    for expected in (
        "cartpole-v0",
        "cartpole-v1",
        "lunarlander-v3",
        "pixel-cartpole-v0",
        "banana-v0",
        "dmc/cartpole-swingup-v0",
        "dmc/cartpole-swingup-pixels-v0",
        "dmc/ball-in-cup-catch-pixels-v0",
        "dmc/finger-spin-pixels-v0",
        "dmc/reacher-easy-pixels-v0",
        "dmc/cheetah-run-pixels-v0",
        "dmc/walker-walk-pixels-v0",
        "mujoco/invertedpendulum-pixels-v0",
        "mujoco/halfcheetah-pixels-v0",
        "pettingzoo/simple-spread-v0",
        "pettingzoo/pursuit-v0",
    ):
        assert expected in ids
    assert get_plugins().envs.source("cartpole-v0") == "resilbench"


@pytest.mark.parametrize("spec", [s for s in SPECS if s.observation != "multi-agent"], ids=lambda s: s.id)
def test_single_agent_env(spec, quiet_checker):
    from gymnasium.utils.env_checker import check_env

    env = make(spec)
    try:
        check_env(env, skip_render_check=True)

        first, _ = env.reset(seed=3)
        again, _ = env.reset(seed=3)
        np.testing.assert_array_equal(first, again)  # same seed, same first observation
        if spec.observation == "vector":
            other, _ = env.reset(seed=4)
            assert not np.array_equal(first, other)
            assert first.dtype == np.float32 and first.ndim == 1
            if spec.obs_names:
                assert len(spec.obs_names) == first.shape[0]
        else:
            assert first.dtype == np.uint8 and first.ndim in (2, 3)
            assert first.std() > 0  # a frame of something, not a blank image

        assert isinstance(env.action_space, gym.spaces.Discrete) == (spec.action_space == "discrete")
        env.action_space.seed(0)
        for _ in range(3):
            obs, reward, terminated, truncated, _ = env.step(env.action_space.sample())
            assert env.observation_space.contains(obs)
            assert np.isfinite(reward)
            if terminated or truncated:
                env.reset()
    finally:
        env.close()


@pytest.mark.parametrize("spec", [s for s in SPECS if s.observation == "multi-agent"], ids=lambda s: s.id)
def test_multi_agent_env(spec, quiet_checker):
    env = make(spec)  # skips without the pettingzoo extra
    from pettingzoo.test import parallel_api_test

    parallel_api_test(make(spec), num_cycles=20)
    first, _ = env.reset(seed=3)
    again, _ = env.reset(seed=3)
    assert first.keys() == again.keys()
    for agent in first:
        np.testing.assert_array_equal(first[agent], again[agent])
        assert isinstance(env.action_space(agent), gym.spaces.Discrete)
    env.close()


@pytest.mark.parametrize("spec", [s for s in SPECS if "discretize" in s.kwargs], ids=lambda s: s.id)
def test_discretize_none_gives_the_continuous_env(spec):
    env = make(spec, discretize=None)
    try:
        assert isinstance(env.action_space, gym.spaces.Box)
        env.reset(seed=0)
        env.step(env.action_space.sample())
    finally:
        env.close()


@pytest.mark.parametrize(
    "spec", [s for s in SPECS if s.observation == "vector" and s.max_episode_steps <= 1000], ids=lambda s: s.id
)
def test_episode_never_outlasts_the_spec_limit(spec):
    env = make(spec)
    env.reset(seed=0)
    env.action_space.seed(0)
    for step in range(1, spec.max_episode_steps + 1):
        _, _, terminated, truncated, _ = env.step(env.action_space.sample())
        if terminated or truncated:
            break
    assert terminated or truncated, f"no episode end after {spec.max_episode_steps} steps"
    if truncated and not terminated:
        assert step == spec.max_episode_steps
    env.close()


def test_pixel_action_repeat_shortens_episodes_to_the_spec_limit():
    spec = get_plugins().envs.get("dmc/cartpole-swingup-pixels-v0")
    env = make(spec, size=16)  # small frames: this test is about episode length, not pictures
    env.reset(seed=0)
    steps = 0
    while True:
        steps += 1
        _, _, terminated, truncated, _ = env.step(0)
        if terminated or truncated:
            break
    assert (steps, terminated, truncated) == (spec.max_episode_steps, False, True) == (125, False, True)
    env.close()


def test_dmc_observation_names_match_the_suite():
    pytest.importorskip("dm_control")
    from resilbench.envs.dmc import DMCEnv

    for spec in SPECS:
        if spec.family == "dm_control" and spec.observation == "vector":
            env = DMCEnv(spec.kwargs["domain"], spec.kwargs["task"])
            assert env.obs_names == spec.obs_names, spec.id
            env.close()


def test_banana_observation_names_match_the_env():
    pytest.importorskip("mujoco")
    from resilbench.envs.banana import OBS_NAMES

    assert get_plugins().envs.get("banana-v0").obs_names == OBS_NAMES


def test_listing_envs_imports_no_simulator():
    import subprocess
    import sys

    code = (
        "import sys; from resilbench.plugins import get_plugins; get_plugins().envs.ids(); "
        "heavy = [m for m in ('gymnasium', 'mujoco', 'dm_control', 'pettingzoo', 'torch', 'pygame') if m in sys.modules]; "
        "print(','.join(heavy))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.strip()
    assert out == ""
