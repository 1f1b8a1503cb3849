"""CLEVER-Q of a member in a batch equals the member's alone, for an agent whose Q-values draw per call.

DVRLQ's ``q_values`` takes a filter step that draws its particles' normals, then their resampling
uniforms. When all members share CLEVER-Q's passes, each member's sampled points are split into calls
by a budget for all members together, so a member of a 3-member batch draws its numbers in other calls,
and so gets other numbers, than alone: the 10-seed DVRLQ cell of the Markov grid recorded CLEVER-Q
scores that its cheapest seed, re-run alone, did not reproduce (every return and training number did).
``Agent.scores_members_alone`` makes such agents score one member at a time.
"""

from __future__ import annotations

import numpy as np
import pytest

from resilbench.agents.factory import make_agent
from resilbench.harness.protocol import CleverQSettings
from resilbench.harness.scoring import Group, robustness

SMALLER = {"particles": "4", "burn_in": "4", "sequence_length": "4"}
#: points of 2,048 per batch: alone 4 (state, batch) units fit a pass, in a batch of 3 members only 1
SETTINGS = CleverQSettings(norms=("2",), n_states=4, n_batches=4, batch_size=2048, radius=50.0, units="raw", switch="soft",
                           radius_bisections=2, radius_steps=2)


def _scores(agent, states):
    n = agent.n_members
    groups = {"shared": Group(np.ones((n, len(states)), dtype=bool), [{}] * n, "random-policy")}
    return robustness(agent, "none", states, False, groups, SETTINGS, None, None)["shared"]


@pytest.fixture(scope="module")
def states():
    return np.random.default_rng(0).normal(scale=0.2, size=(4, 4, 4)).astype(np.float32)  # (N, M, 4)


@pytest.mark.parametrize("agent_id", ["dvrlq-v0", "dvrlq-cf-v0"])
def test_a_member_of_a_batch_gets_the_clever_q_it_gets_alone(agent_id, states, monkeypatch):
    batch = make_agent(agent_id, "cartpole-v0", [0, 1, 2], SMALLER)
    alone = make_agent(agent_id, "cartpole-v0", [1], SMALLER)
    assert batch.scores_members_alone
    assert _scores(batch, states)[1] == _scores(alone, states)[0]
    # what the flag is for: the same agents scored in shared passes get other numbers for the same member
    monkeypatch.setattr(type(batch), "scores_members_alone", False)
    batch, alone = make_agent(agent_id, "cartpole-v0", [0, 1, 2], SMALLER), make_agent(agent_id, "cartpole-v0", [1],
                                                                                         SMALLER)
    assert _scores(batch, states)[1] != _scores(alone, states)[0]
