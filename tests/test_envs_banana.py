"""The MuJoCo banana collector: perception, rewards, motion and seeded layouts."""

import math

import numpy as np
import pytest

pytest.importorskip("mujoco")

from resilbench.envs import banana
from resilbench.envs.banana import (
    AGENT_RADIUS,
    ARENA_HALF,
    BACKWARD,
    BANANA_RADIUS,
    CAST_RADIUS,
    FORWARD,
    LEFT,
    RAY_ANGLES_DEG,
    RAY_LENGTH,
    RIGHT,
    Layout,
)

CENTRE = RAY_ANGLES_DEG.index(0.0)
YELLOW, BLUE, WALL, NOTHING, DISTANCE = range(5)


def rays(obs):
    return obs[: 5 * len(RAY_ANGLES_DEG)].reshape(len(RAY_ANGLES_DEG), 5)


@pytest.fixture
def env():
    e = banana.make()
    yield e
    e.close()


def start(env, **layout):
    obs, _ = env.reset(seed=0, options={"layout": Layout(**layout)})
    return obs


def test_observation_is_37_floats_in_the_documented_layout(env):
    obs, _ = env.reset(seed=0)
    assert obs.shape == (37,) and obs.dtype == np.float32
    one_hots = rays(obs)[:, :4]
    assert np.all(one_hots.sum(axis=1) == 1)  # exactly one class per ray
    assert env.action_space.n == 4


def test_ray_sees_a_yellow_banana_ahead_at_its_distance(env):
    obs = start(env, agent=(0.0, 0.0), heading=0.0, yellow=[(3.0, 0.0)])
    centre = rays(obs)[CENTRE]
    np.testing.assert_array_equal(centre[:4], [1, 0, 0, 0])
    # A sphere cast of radius r touches a banana of radius R when its centre is R + r away.
    assert centre[DISTANCE] == pytest.approx((3.0 - BANANA_RADIUS - CAST_RADIUS) / RAY_LENGTH, abs=1e-6)
    for i, ray in enumerate(rays(obs)):
        if i != CENTRE:
            np.testing.assert_array_equal(ray, [0, 0, 0, 1, 1])  # nothing in reach elsewhere


def test_ray_direction_follows_the_heading_and_tells_colours_apart(env):
    # Blue banana 45 degrees to the left of an agent facing +y (heading 90 degrees).
    angle = math.radians(90 + 45)
    obs = start(env, agent=(0.0, 0.0), heading=math.pi / 2, blue=[(4 * math.cos(angle), 4 * math.sin(angle))])
    left45 = rays(obs)[RAY_ANGLES_DEG.index(45.0)]
    np.testing.assert_array_equal(left45[:4], [0, 1, 0, 0])
    assert rays(obs)[RAY_ANGLES_DEG.index(-45.0)][NOTHING] == 1


def test_rays_see_walls_and_nothing_beyond_their_reach(env):
    # Facing the east wall from 3 m: the wall's face is 3 m away, the cast touches it r earlier.
    obs = start(env, agent=(ARENA_HALF - 3.0, 0.0), heading=0.0)
    centre = rays(obs)[CENTRE]
    np.testing.assert_array_equal(centre[:4], [0, 0, 1, 0])
    assert centre[DISTANCE] == pytest.approx((3.0 - CAST_RADIUS) / RAY_LENGTH, abs=1e-6)
    # Facing west from the same place, the west wall is 17 m away: out of reach.
    obs = start(env, agent=(ARENA_HALF - 3.0, 0.0), heading=math.pi)
    np.testing.assert_array_equal(rays(obs)[CENTRE], [0, 0, 0, 1, 1])


def test_a_nearer_banana_hides_a_farther_one(env):
    obs = start(env, agent=(0.0, 0.0), heading=0.0, yellow=[(6.0, 0.0)], blue=[(3.0, 0.0)])
    assert rays(obs)[CENTRE][BLUE] == 1


@pytest.mark.parametrize(("colour", "reward"), [("yellow", 1.0), ("blue", -1.0)])
def test_touching_a_banana_gives_its_reward_and_it_respawns(env, colour, reward):
    obs = start(env, agent=(0.0, 0.0), heading=0.0, **{colour: [(AGENT_RADIUS + BANANA_RADIUS + 0.1, 0.0)]})
    assert rays(obs)[CENTRE][YELLOW if colour == "yellow" else BLUE] == 1
    obs, r, terminated, truncated, info = env.step(FORWARD)
    assert r == reward and info[colour] == 1 and not terminated and not truncated
    moved = getattr(env.unwrapped.layout, colour)
    assert len(moved) == 1 and math.dist(moved[0], env.unwrapped.layout.agent) > AGENT_RADIUS + BANANA_RADIUS
    # The respawned banana is somewhere else: stepping on does not collect it again.
    assert env.step(FORWARD)[1] == 0.0


def test_turning_and_moving(env):
    obs = start(env, agent=(0.0, 0.0), heading=0.0)
    assert env.step(LEFT)[0][-2:].tolist() == [0.0, 0.0]  # turning alone does not move
    assert env.unwrapped.layout.heading == pytest.approx(math.radians(20))
    env.step(RIGHT)
    assert env.unwrapped.layout.heading == pytest.approx(0.0)
    obs = env.step(FORWARD)[0]
    assert obs[-2] > 0 and obs[-1] == pytest.approx(0.0)  # forward velocity, none sideways
    assert env.unwrapped.layout.agent[0] > 0
    # Velocity keeps its world direction while the agent turns: after a left turn it points right.
    obs = env.step(LEFT)[0]
    assert obs[-1] < 0
    for _ in range(20):
        obs = env.step(BACKWARD)[0]
    assert -1.0 <= obs[-2] < 0


def test_walls_stop_the_agent(env):
    start(env, agent=(ARENA_HALF - 1.0, 0.0), heading=0.0)
    for _ in range(30):
        obs = env.step(FORWARD)[0]
    assert env.unwrapped.layout.agent[0] == pytest.approx(ARENA_HALF - AGENT_RADIUS)
    assert obs[-2] == 0.0


def test_same_seed_same_layout_and_respawns():
    def episode(seed):
        env = banana.make()
        env.reset(seed=seed)
        layout = env.unwrapped.layout
        rng = np.random.default_rng(0)
        trace = [env.step(int(rng.integers(4)))[:2] for _ in range(300)]
        env.close()
        return layout, trace

    layout_a, trace_a = episode(7)
    layout_b, trace_b = episode(7)
    layout_c, _ = episode(8)
    assert layout_a == layout_b and layout_a != layout_c
    assert len(layout_a.yellow) == 15 and len(layout_a.blue) == 10
    for (obs_a, r_a), (obs_b, r_b) in zip(trace_a, trace_b, strict=True):
        np.testing.assert_array_equal(obs_a, obs_b)
        assert r_a == r_b


def test_random_layouts_keep_bananas_apart_and_clear_of_the_agent():
    env = banana.make()
    for seed in range(5):
        env.reset(seed=seed)
        layout = env.unwrapped.layout
        spots = np.array(layout.yellow + layout.blue)
        assert np.all(np.abs(spots) < ARENA_HALF - BANANA_RADIUS)
        gaps = np.hypot(*(spots[:, None] - spots[None]).transpose(2, 0, 1))
        assert gaps[~np.eye(len(spots), dtype=bool)].min() > 2 * BANANA_RADIUS
        assert np.hypot(*(spots - layout.agent).T).min() > AGENT_RADIUS + BANANA_RADIUS
    env.close()


def test_episode_lasts_300_steps(env):
    env.reset(seed=0)
    for step in range(1, 301):
        _, _, terminated, truncated, _ = env.step(step % 4)
        assert not terminated
    assert truncated and step == 300


def greedy(obs):
    """Steer towards the nearest yellow banana a ray sees, away from walls; else go forward."""
    r = rays(obs)
    yellow = [i for i in range(len(r)) if r[i, YELLOW]]
    if yellow:
        i = min(yellow, key=lambda i: r[i, DISTANCE])
        return FORWARD if i == CENTRE else (LEFT if i < CENTRE else RIGHT)
    if r[CENTRE, WALL] and r[CENTRE, DISTANCE] < 0.2:
        return LEFT
    return FORWARD


def test_perception_is_enough_to_collect_bananas():
    # A scripted policy that reads the rays collects far more than random actions.
    env = banana.make()
    rng = np.random.default_rng(0)
    scores = {"greedy": 0.0, "random": 0.0}
    for seed in range(3):
        for name in scores:
            obs, _ = env.reset(seed=seed)
            done = False
            while not done:
                action = greedy(obs) if name == "greedy" else int(rng.integers(4))
                obs, reward, terminated, truncated, _ = env.step(action)
                scores[name] += reward
                done = terminated or truncated
    env.close()
    assert scores["greedy"] / 3 > 8 and scores["random"] / 3 < 3


def test_layout_must_fit_the_env(env):
    with pytest.raises(ValueError, match="at most 15"):
        env.reset(options={"layout": Layout(agent=(0, 0), heading=0, yellow=[(1, 1)] * 16)})


def test_render_is_a_top_down_picture():
    env = banana.make(render_mode="rgb_array")
    env.reset(seed=0)
    frame = env.render()
    assert frame.shape == (480, 480, 3) and frame.dtype == np.uint8
    yellowish = (frame[..., 0] > 200) & (frame[..., 1] > 170) & (frame[..., 2] < 80)
    assert yellowish.any()
    env.close()
