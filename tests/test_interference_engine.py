"""The engine's vectorised drawing: streams, blocks of uniforms, the labels rule, fast paths and call contract."""

from __future__ import annotations

import numpy as np
import pytest
from gymnasium.vector import AutoresetMode, SyncVectorEnv
from test_interference_support import CountingEnv, vector_space

from resilbench.errors import ResilbenchError
from resilbench.interference.frozen import FrozenFrame
from resilbench.interference.mixture import Mixture
from resilbench.interference.occlusion import BlackOut
from resilbench.interference.process import STREAM_KEY, EpisodeStreams, InterferenceProcess, Uniforms
from resilbench.interference.schedules import Bernoulli, CosineWave, Fixed, Markov
from resilbench.interference.wrappers import INFO_KEYS, VectorInterferenceWrapper

SCHEDULES = [
    Bernoulli(0.3),
    Markov(p11=0.55, p10=0.05),
    Markov(p11=0.9, p10=0.2),
    CosineWave(low=0.1, high=0.8, every=3, period=50),
    Fixed(sequence=[[0, 1, 1], [1, 0, 0, 0, 1], [1]]),
]


@pytest.mark.parametrize(
    "base", [0, 5, 2**32 - 1, 2**32, 2**70 + 3, (1, 2), (3, 2**40), (0,), (1, 2, 3, 4, 5, 6), ((1, 2), 3)]
)
@pytest.mark.parametrize("episode", [0, 1, 37, 2**33 + 5])
def test_episode_streams_are_the_children_of_the_documented_seed_sequence(base, episode):
    entropy = list(base) if isinstance(base, tuple) else base
    children = np.random.SeedSequence(entropy, spawn_key=(STREAM_KEY, episode)).spawn(3)
    streams = EpisodeStreams(base, episode)
    for child, rng in zip(children, (streams.schedule, streams.type, streams.noise), strict=True):
        assert np.array_equal(rng.random(8), np.random.Generator(np.random.PCG64(child)).random(8))


def test_uniforms_give_one_random_per_frame_across_block_refills():
    uniforms = Uniforms(3, block=4)
    for j in range(3):
        uniforms.start(j, np.random.default_rng(j))
    expected = [np.random.default_rng(j).random(60) for j in range(3)]
    t = np.zeros(3, dtype=np.int64)
    pick = np.random.default_rng(7)
    while t.min() < 30:  # envs advance at different rates, in any order
        envs = pick.permutation(3)[: pick.integers(1, 4)]
        u = uniforms.take(envs, t[envs])
        assert np.array_equal(u, [expected[j][t[j]] for j in envs])
        t[envs] += 1
    # an env that starts again reads its new generator from its first draw
    uniforms.start(1, np.random.default_rng(99))
    assert uniforms.take(np.array([1]), np.array([0]))[0] == np.random.default_rng(99).random()


@pytest.mark.parametrize("schedule", SCHEDULES, ids=repr)
def test_labels_rule_for_many_envs_equals_one_frame_at_a_time(schedule):
    # 5 envs in different episodes and at different frames, as in one engine call
    rng = np.random.default_rng(0)
    episodes = [0, 1, 2, 3, 7]
    runs = [schedule.start(np.random.default_rng(e), e) for e in episodes]
    gens = [np.random.default_rng(e) for e in episodes]
    expected = np.array([[run.next() for _ in range(300)] for run in runs])
    t = np.zeros(5, dtype=np.int64)
    previous = np.full(5, -1)
    got = np.zeros((5, 300), dtype=bool)
    while (t < 300).any():
        envs = np.flatnonzero((t < 300) & (rng.random(5) < 0.7))
        if envs.size == 0:
            continue
        u = np.array([gens[j].random() if schedule.draws else 0.0 for j in envs])
        labels = schedule.labels(u, t[envs], previous[envs], np.array(episodes)[envs])
        got[envs, t[envs]] = labels
        previous[envs] = labels
        t[envs] += 1
    assert np.array_equal(got, expected)


def test_cosine_levels_match_level_at_far_into_an_episode():
    wave = CosineWave(low=0.05, high=0.9, every=7, period=97)
    t = np.array([0, 6, 7, 500, 10_000, 123_456])
    u = np.array([wave.level_at(int(x)) for x in t])
    # u just below the level is interfered, u at the level is not: the levels are exactly level_at's
    assert wave.labels(np.nextafter(u, 0), t, t, t).all()
    assert not wave.labels(u, t, t, t).any()
    assert wave == CosineWave(low=0.05, high=0.9, every=7, period=97)  # the level cache is not part of the value


def test_long_episode_labels_and_mixture_types_equal_per_frame_draws():
    """Thousands of frames: the blocks refill from the episode's own generators."""
    mixture = Mixture(components=[BlackOut(), FrozenFrame()], weights=[0.3, 0.7])
    process = InterferenceProcess(mixture, Markov(p11=0.7, p10=0.2), vector_space(2), 2, seeds=[4, 9])
    frames = np.ones((2, 2), dtype=np.float32)
    labels = []
    for t in range(2000):
        labels.append(process.corrupt(frames, [0, 1], [t == 0, t == 0]).labels)
    labels = np.array(labels).T
    for j, seed in enumerate([4, 9]):
        streams = EpisodeStreams(seed, 0)
        run = Markov(p11=0.7, p10=0.2).start(streams.schedule, 0)
        drawn = np.array([run.next() for _ in range(2000)])
        component = np.array([mixture.draw(streams.type) for _ in range(2000)])
        expected = np.where(drawn, component + 1, 0)
        expected[0] = 0 if component[0] == 1 else expected[0]  # a reset frame cannot be frozen
        assert np.array_equal(labels[j], expected)


def test_clean_and_obs_are_copies_the_caller_can_keep():
    # frozen on every frame but the reset frames, which it cannot freeze: the first call takes the fast path
    process = InterferenceProcess(FrozenFrame(), Bernoulli(1.0), vector_space(2), 2, seeds=[0, 1])
    frames = np.array([[1.0, 2.0], [3.0, 4.0]], dtype=np.float32)
    result = process.corrupt(frames, [0, 1], [True, True])
    assert not np.shares_memory(result.obs, frames) and not np.shares_memory(result.clean, frames)
    assert not np.shares_memory(result.obs, result.clean)
    assert result.types.tolist() == [None, None] and result.labels.tolist() == [0, 0]
    result.obs[:] = -1  # the engine remembers its own copy of what was shown
    frozen = process.corrupt(frames + 10, [0, 1], [False, False])
    assert frozen.obs.tolist() == frames.tolist() and frozen.labels.tolist() == [1, 1]


@pytest.mark.parametrize(
    ("env_index", "first"),
    [([0, 0], [False, False]), ([1, 1], [True, True]), ([0, 1, 0], [False, True, False])],
)
def test_an_env_twice_outside_the_ending_and_reset_pair_is_refused(env_index, first):
    process = InterferenceProcess(BlackOut(), Bernoulli(0.5), vector_space(2), 2, seeds=[0, 1])
    process.corrupt(np.zeros((2, 2)), [0, 1], [True, True])
    with pytest.raises(ResilbenchError, match="appears twice"):
        process.corrupt(np.zeros((len(env_index), 2)), env_index, first)


def test_an_ending_frame_listed_after_its_reset_frame_is_still_the_old_episodes():
    def run(order):
        process = InterferenceProcess(FrozenFrame(), Fixed(sequence=[1]), vector_space(2), 1, seeds=[0])
        process.corrupt(np.array([[5.0, 5.0]]), [0], [True])
        frames = np.array([[6.0, 6.0], [0.0, 0.0]])[order]
        return process.corrupt(frames, [0, 0], np.array([False, True])[order]).obs[np.argsort(order)]

    # the ending frame is frozen at the old episode's frame; the reset frame is left clean
    assert run([0, 1]).tolist() == run([1, 0]).tolist() == [[5.0, 5.0], [0.0, 0.0]]


def test_types_without_noise_make_no_noise_generators():
    process = InterferenceProcess(BlackOut(), Bernoulli(1.0), vector_space(2), 3, seeds=[0, 1, 2])
    for t in range(5):
        process.corrupt(np.ones((3, 2)), [0, 1, 2], [t == 0] * 3)
    assert all(streams._rngs[2] is None for streams in process._streams)


def test_vector_info_columns_and_masks_are_separate_arrays():
    vec = VectorInterferenceWrapper(
        SyncVectorEnv([lambda: CountingEnv(length=3)] * 2, autoreset_mode=AutoresetMode.SAME_STEP),
        BlackOut(),
        level=0.5,
        seeds=0,
    )
    vec.reset()
    for _ in range(3):
        obs, *_, info = vec.step(np.zeros(2, dtype=np.int64))
    for infos in (info, info["final_info"]):
        arrays = [infos[key] for key in INFO_KEYS] + [infos[f"_{key}"] for key in INFO_KEYS]
        for a in range(len(arrays)):
            for b in range(a + 1, len(arrays)):
                assert not np.shares_memory(arrays[a], arrays[b])
    assert not np.shares_memory(obs, info["clean_obs"])
