"""Action discretisation, the discrete-actions guard for agents, and action repeat."""

import gymnasium as gym
import numpy as np
import pytest

from resilbench.envs.action_repeat import ActionRepeat
from resilbench.envs.discretize import DiscretizeAction, action_table, discretize, require_discrete
from resilbench.errors import ConfigError
from resilbench.registry import EnvSpec

BOX2 = gym.spaces.Box(np.array([-1.0, 0.0], np.float32), np.array([1.0, 4.0], np.float32))


def test_bins_make_every_combination():
    table = action_table("bins3", BOX2)
    assert table.shape == (9, 2) and table.dtype == np.float32
    np.testing.assert_array_equal(table[0], [-1, 0])
    np.testing.assert_array_equal(table[4], [0, 2])  # the centre
    np.testing.assert_array_equal(table[8], [1, 4])
    assert {tuple(row) for row in action_table("bins2", BOX2)} == {(-1, 0), (-1, 4), (1, 0), (1, 4)}


def test_axes_move_one_dimension_at_a_time():
    table = action_table("axes", BOX2)
    np.testing.assert_array_equal(table, [[0, 2], [-1, 2], [1, 2], [0, 0], [0, 4]])
    big = gym.spaces.Box(-1.0, 1.0, shape=(6,), dtype=np.float32)
    table = action_table("axes", big)
    assert table.shape == (13, 6)
    assert np.all(np.count_nonzero(table, axis=1) <= 1)


@pytest.mark.parametrize(
    ("scheme", "space", "message"),
    [
        ("bin3", BOX2, "unknown discretize='bin3'"),
        ("bins1", BOX2, "at least 2"),
        ("bins3", gym.spaces.Box(-1.0, 1.0, shape=(7,)), "discretize=axes"),
        ("bins3", gym.spaces.Box(-np.inf, np.inf, shape=(2,)), "finite"),
        ("axes", gym.spaces.Discrete(3), "Box"),
    ],
)
def test_bad_schemes_are_config_errors(scheme, space, message):
    with pytest.raises(ConfigError, match=message):
        action_table(scheme, space)


class Recorder(gym.Env):
    """Records the actions it gets; rewards 1 per step; ends after `length` steps."""

    observation_space = gym.spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float32)
    action_space = BOX2

    def __init__(self, length=10):
        self.length, self.actions, self.t = length, [], 0

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        return np.zeros(1, np.float32), {}

    def step(self, action):
        self.actions.append(np.array(action))
        self.t += 1
        return np.zeros(1, np.float32), 1.0, False, self.t >= self.length, {}


def test_wrapper_maps_indices_to_table_rows():
    inner = Recorder()
    env = DiscretizeAction(inner, "bins3")
    assert env.action_space == gym.spaces.Discrete(9)
    env.reset(seed=0)
    env.step(np.int64(5))
    np.testing.assert_array_equal(inner.actions[-1], env.table[5])
    inner.actions[-1][0] = 99.0  # an env that writes into its action must not change the table
    assert env.table[5][0] != 99.0
    assert discretize(inner, None) is inner and discretize(inner, "None") is inner


def test_action_repeat_sums_rewards_and_stops_at_the_episode_end():
    inner = Recorder(length=10)
    env = ActionRepeat(inner, 4)
    env.reset(seed=0)
    assert env.step(np.zeros(2, np.float32))[1] == 4.0
    env.step(np.zeros(2, np.float32))
    _, reward, _, truncated, _ = env.step(np.zeros(2, np.float32))
    assert (reward, truncated, inner.t) == (2.0, True, 10)
    with pytest.raises(ConfigError):
        ActionRepeat(inner, 0)


def spec(action_space, **kwargs):
    return EnvSpec(
        id="x-v0", entry_point="m:f", description="d", observation="vector", action_space=action_space, kwargs=kwargs
    )


def test_require_discrete_names_the_option():
    require_discrete(spec("discrete"))
    require_discrete(spec("discrete", discretize="bins3"))
    with pytest.raises(ConfigError, match="-e discretize=bins3"):
        require_discrete(spec("discrete", discretize="bins3"), {"discretize": "none"})
    with pytest.raises(ConfigError, match="-e discretize=bins3"):
        require_discrete(spec("continuous", discretize=None))
    require_discrete(spec("continuous", discretize=None), {"discretize": "axes"})
    with pytest.raises(ConfigError, match="DiscretizeAction"):
        require_discrete(spec("continuous"))


def test_registered_continuous_tasks_name_their_discretisation():
    from resilbench.plugins import get_plugins

    for s in get_plugins(reload=True).envs:
        if s.family in ("dm_control", "mujoco") and s.id != "banana-v0":
            assert s.action_space == "discrete" and s.kwargs["discretize"] in ("bins3", "axes"), s.id
            require_discrete(s)
