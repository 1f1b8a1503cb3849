"""Replay buffers: frame-deduplicated storage round-trips exactly; prioritized sampling and weights."""

from __future__ import annotations

import numpy as np
import pytest

from resilbench.agents.replay import FrameReplay, PrioritizedReplay
from resilbench.agents.rng import MemberStreams
from resilbench.errors import ResilbenchError

M = 3


def episodes(rng, n_members, steps, pad="first", max_len=9):
    """Transitions of random episodes per member, stacked as the harness does, in lockstep."""

    def frames():
        return rng.normal(size=(n_members, 2)).astype(np.float32)

    def labels():
        return rng.integers(0, 2, n_members)

    x, i = frames(), labels()
    state = (
        np.repeat(x[:, None], M, axis=1)
        if pad == "first"
        else np.concatenate([np.zeros((n_members, M - 1, 2), np.float32), x[:, None]], 1)
    )
    state_labels = np.repeat(i[:, None], M, axis=1)
    left = rng.integers(1, max_len, n_members)
    out = []
    for _ in range(steps):
        nx, ni = frames(), labels()
        next_state = np.concatenate([state[:, 1:], nx[:, None]], axis=1)
        next_labels = np.concatenate([state_labels[:, 1:], ni[:, None]], axis=1)
        left -= 1
        done = left == 0
        terminated = done & (rng.random(n_members) < 0.5)
        out.append(
            (
                state,
                state_labels,
                rng.integers(0, 4, n_members),
                rng.normal(size=n_members).astype(np.float32),
                next_state,
                next_labels,
                terminated,
            )
        )
        state, state_labels = next_state.copy(), next_labels.copy()
        if done.any():  # reset: a new first frame fills the stack
            rx, ri = frames(), labels()
            state[done] = np.repeat(rx[done][:, None], M, axis=1) if pad == "first" else 0.0
            if pad != "first":
                state[done, -1] = rx[done]
            state_labels[done] = ri[done][:, None]
            left[done] = rng.integers(1, max_len, int(done.sum()))
    return out


@pytest.mark.parametrize("pad", ["first", "zeros"])
@pytest.mark.parametrize("capacity, max_len", [(1000, 9), (40, 30), (40, 9), (40, 2)])
def test_frame_storage_round_trips_every_stored_transition(pad, capacity, max_len):
    rng = np.random.default_rng(1)
    n = 3
    replay = FrameReplay(n, capacity, (2,), M, np.float32)
    stream = episodes(rng, n, 120, pad, max_len)
    for t in stream:
        replay.add(*t)
    sizes = replay.sizes()
    assert np.all(sizes <= capacity) and np.all(sizes >= 1)
    if max_len > 4 * M:  # episodes (mean length max_len / 2) long enough: nothing dropped beyond capacity
        assert np.all(sizes == min(capacity, len(stream)))
    for k in range(n):
        for age in range(sizes[k]):
            t = len(stream) - sizes[k] + age
            slot = np.full((n, 1), t % capacity)
            got = replay.gather(slot)
            state, labels, action, reward, next_state, next_labels, terminated = stream[t]
            np.testing.assert_array_equal(got.states[k, 0], state[k])
            np.testing.assert_array_equal(got.labels[k, 0], labels[k])
            np.testing.assert_array_equal(got.next_states[k, 0], next_state[k])
            np.testing.assert_array_equal(got.next_labels[k, 0], next_labels[k])
            assert got.actions[k, 0] == action[k] and got.rewards[k, 0] == reward[k]
            assert got.terminated[k, 0] == float(terminated[k])


def test_frames_are_stored_once_per_step_within_an_episode():
    rng = np.random.default_rng(2)
    replay = FrameReplay(1, 1000, (2,), M, np.float32)
    stream = episodes(rng, 1, 200, max_len=50)
    for t in stream:
        replay.add(*t)
    starts = 1 + sum(not np.array_equal(stream[t][0], stream[t - 1][4]) for t in range(1, len(stream)))
    # an episode's first transition writes its M + 1 frames, every other transition one frame
    assert replay.frames_written[0] == len(stream) + M * starts
    assert starts < 20


def test_uniform_sampling_stays_inside_each_members_valid_range():
    rng = np.random.default_rng(3)
    replay = FrameReplay(2, 30, (2,), M, np.float32)
    for t in episodes(rng, 2, 100):
        replay.add(*t)
    stream = MemberStreams([0, 1], "replay")
    for _ in range(50):
        batch = replay.sample(stream.uniform((16,)))
        age = (replay.added - 1 - batch.slots) % replay.capacity  # 0 = newest
        assert np.all(age < replay.sizes()[:, None])


def test_a_state_that_is_not_a_sliding_window_is_refused():
    replay = FrameReplay(1, 10, (2,), M, np.float32)
    state = np.zeros((1, M, 2), np.float32)
    labels = np.zeros((1, M), np.int64)
    with pytest.raises(ResilbenchError, match="sliding window"):
        replay.add(state, labels, [0], [0.0], state + 1.0, labels, [False])


def _filled_per(alpha=1.0, beta=0.5, n=1, capacity=4):
    """A full prioritized replay of one long episode, and the episode's next transition."""
    replay = PrioritizedReplay(n, capacity, (2,), M, np.float32, alpha=alpha, beta=beta, eps=1e-6)
    rng = np.random.default_rng(4)
    stream = episodes(rng, n, capacity + 1, max_len=1000)
    for t in stream[:-1]:
        replay.add(*t)
    return replay, stream[-1]


def test_prioritized_sampling_follows_priorities():
    replay, _ = _filled_per(alpha=1.0)
    replay.update_priorities(np.arange(4)[None], np.array([[1.0, 2.0, 3.0, 4.0]]) - 1e-6)
    assert replay.tree[0, 1] == pytest.approx(10.0)  # the root holds the total
    stream = MemberStreams([0], "replay")
    counts = np.zeros(4)
    for _ in range(500):
        np.add.at(counts, replay.sample(stream.uniform((8,))).slots[0], 1)
    assert counts / counts.sum() == pytest.approx([0.1, 0.2, 0.3, 0.4], abs=0.02)


def test_prioritized_weights_are_normalised_by_the_batch_max():
    replay, _ = _filled_per(alpha=0.5, beta=0.4)
    td = np.array([[3.0, 0.0, 8.0, 1.0]])
    replay.update_priorities(np.arange(4)[None], td)
    priority = (np.abs(td[0]) + 1e-6) ** 0.5
    batch = replay.sample(np.array([[0.5, 0.5, 0.5, 0.5]]))
    prob = priority[batch.slots[0]] / priority.sum()
    weights = (4 * prob) ** -0.4
    np.testing.assert_allclose(batch.weights[0], weights / weights.max(), rtol=1e-6)
    assert batch.weights.max() == pytest.approx(1.0)


def test_new_transitions_get_the_largest_priority_and_dropped_ones_none():
    replay, following = _filled_per(alpha=1.0, capacity=4)
    replay.update_priorities(np.array([[0, 1]]), np.array([[5.0, 0.5]]))
    replay.add(*following)  # overwrites slot 0
    rng = np.random.default_rng(5)
    leaves = replay.tree[0, replay.leaves : replay.leaves + 4]
    assert leaves[0] == pytest.approx(5.0 + 1e-6)  # max priority seen so far
    assert leaves[1] == pytest.approx(0.5 + 1e-6)
    short = PrioritizedReplay(1, 8, (2,), M, np.float32, alpha=1.0, beta=0.4, eps=1e-6)
    for t in episodes(rng, 1, 40, max_len=2):  # short episodes: frames run out before slots
        short.add(*t)
    slot_age_order = [(short.added - 1 - a) % 8 for a in range(8)]
    live = np.zeros(8, bool)
    live[slot_age_order[: short.sizes()[0]]] = True
    leaves = short.tree[0, short.leaves : short.leaves + 8]
    assert np.all(leaves[~live] == 0) and np.all(leaves[live] > 0)
    assert short.tree[0, 1] == pytest.approx(leaves.sum())
