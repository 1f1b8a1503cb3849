"""Per-member random streams: a member draws the same numbers alone or in any batch."""

from __future__ import annotations

import numpy as np

from resilbench.agents.rng import MemberStreams


def test_a_members_draws_depend_on_its_seed_only():
    alone = MemberStreams([7], "replay")
    batch = MemberStreams([1, 7, 3], "replay")
    for shape in [(5,), (2, 3), (1,)]:
        np.testing.assert_array_equal(alone.uniform(shape)[0], batch.uniform(shape)[1])
    assert not np.array_equal(batch.uniform((8,))[0], batch.uniform((8,))[2])


def test_purposes_are_independent_streams():
    a, b = MemberStreams([7], "replay"), MemberStreams([7], "explore")
    assert not np.array_equal(a.uniform((8,)), b.uniform((8,)))


def test_drawing_for_some_members_leaves_the_others_untouched():
    full, partial = MemberStreams([0, 1, 2], "labels"), MemberStreams([0, 1, 2], "labels")
    first = partial.uniform((4,), members=np.array([2]))
    np.testing.assert_array_equal(first[0], full.uniform((4,))[2])
    np.testing.assert_array_equal(partial.counter, [0, 0, 4])
    # member 0 has drawn nothing yet: its next numbers are its stream's first
    np.testing.assert_array_equal(partial.uniform((4,))[0], MemberStreams([0], "labels").uniform((4,))[0])


def test_uniform_and_normal_moments():
    streams = MemberStreams([0, 1], "noise")
    u = streams.uniform((200_000,))
    assert u.min() >= 0.0 and u.max() < 1.0
    assert np.allclose(u.mean(axis=1), 0.5, atol=0.005) and np.allclose(u.var(axis=1), 1 / 12, atol=0.002)
    assert abs(np.corrcoef(u[0], u[1])[0, 1]) < 0.01
    z = streams.normal((200_000,))
    assert np.allclose(z.mean(axis=1), 0.0, atol=0.01) and np.allclose(z.std(axis=1), 1.0, atol=0.01)
