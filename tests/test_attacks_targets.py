"""The harness's attack target implements the contract's draws and label logits for the built-in agents."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from resilbench.agents.factory import make_agent
from resilbench.harness.attack import AgentAttackTarget, CounterfactualAttackTarget
from resilbench.harness.history import History
from resilbench.interference.adaptive import Evasion, StrongAttack, WorstCase
from resilbench.interference.base import as_attack_target

SEEDS = [0, 1, 2]


def _setup(agent_id: str, **options):
    agent = make_agent(agent_id, "cartpole-v0", SEEDS, options)
    history = History(len(SEEDS), agent.frame_stack, (4,), np.float32)
    rng = np.random.default_rng(0)
    frames = rng.normal(0, 0.3, size=(len(SEEDS), 4)).astype(np.float32)
    history.start(np.arange(len(SEEDS)), frames, np.zeros(len(SEEDS), dtype=np.int64))
    for _ in range(agent.frame_stack):
        history.push(np.arange(len(SEEDS)), rng.normal(0, 0.3, size=(len(SEEDS), 4)).astype(np.float32),
                     np.zeros(len(SEEDS), dtype=np.int64))
    return agent, history, rng.normal(0, 0.3, size=(len(SEEDS), 4)).astype(np.float32)


def _counters(agent):
    return {name: s.counter.copy() for name, s in agent.streams.items()}


def test_ciq_acting_draw_is_the_one_the_agent_acts_with_and_nothing_is_consumed():
    agent, history, obs = _setup("ciq")
    target = as_attack_target(AgentAttackTarget(agent, history))
    assert target.supports_draw and target.stochastic is True and target.has_label_logit
    idx, first = np.arange(len(SEEDS)), np.zeros(len(SEEDS), dtype=bool)
    before = _counters(agent)
    x = torch.as_tensor(obs)
    with torch.no_grad():
        acting = target(x, idx, first, draw="acting")
        eot = [target(x, idx, first, draw=j) for j in (0, 0, 1)]
    after = _counters(agent)
    for name in before:
        np.testing.assert_array_equal(before[name], after[name])  # the attack consumed none of the agent's draws
    torch.testing.assert_close(eot[0], eot[1])  # an EOT draw is fixed for the step
    states, _ = history.successors(obs, np.zeros(len(SEEDS), dtype=np.int64))
    out = agent.act(states, None, explore=False)
    np.testing.assert_array_equal(out.q_values, acting.numpy())  # the act drew what the attack was scored under
    # the label logit is the one label_probs squashes, and has a gradient where the probability saturates
    x = x.clone().requires_grad_(True)
    logit = target.label_logit(x, idx, first)
    probs = agent.label_probs(history.peek(x, idx, first)[:, None], members=list(idx))[:, 0]
    torch.testing.assert_close(torch.sigmoid(logit), probs)
    (grad,) = torch.autograd.grad(logit.sum(), x)
    assert torch.isfinite(grad).all() and grad.abs().sum() > 0


def test_ciq_eot_draws_differ_from_each_other():
    agent, history, obs = _setup("ciq")
    target = AgentAttackTarget(agent, history)
    idx, first = np.arange(len(SEEDS)), np.zeros(len(SEEDS), dtype=bool)
    x = torch.as_tensor(obs)
    # the sampled labels are what the draws change: compare which labels the model used, through its Q-values
    with torch.no_grad():
        draws = torch.stack([target(x, idx, first, draw=j) for j in range(24)])
    assert (draws - draws[0]).abs().amax() > 0


def test_deterministic_agents_say_so_and_have_no_logit_to_attack():
    for agent_id, options in (("dqn", {}), ("ciq", {"label_mode": "argmax"})):
        agent, history, obs = _setup(agent_id, **options)
        target = as_attack_target(AgentAttackTarget(agent, history))
        assert target.stochastic is False
    agent, history, obs = _setup("dqn")
    target = as_attack_target(AgentAttackTarget(agent, history))
    assert target.label_logit(torch.as_tensor(obs), np.arange(3), np.zeros(3, dtype=bool)) is None


@pytest.mark.parametrize("cls", [StrongAttack, Evasion, WorstCase])
def test_v1_attacks_run_against_ciq_through_the_harness_target(cls):
    from resilbench.interference.base import Batch, FrameSpace
    from resilbench.interference.calibration import Calibration

    agent, history, obs = _setup("ciq")
    before = _counters(agent)
    space = FrameSpace(shape=(4,), dtype=np.dtype(np.float32), low=np.full(4, -np.inf), high=np.full(4, np.inf),
                       pixels=False)
    cal = Calibration(mean=np.zeros(4), std=np.full(4, 0.5), min=np.full(4, -2.0), max=np.full(4, 2.0), frames=10,
                      pixels=False)
    for target in (AgentAttackTarget(agent, history), CounterfactualAttackTarget(agent, history)):
        batch = Batch(frames=obs.astype(np.float64), env_index=np.arange(3), first=np.zeros(3, dtype=bool),
                      previous=obs.astype(np.float64), has_previous=np.ones(3, dtype=bool),
                      rngs=[np.random.default_rng(i) for i in range(3)], space=space, calibration=cal,
                      target=as_attack_target(target))
        adv = cls(eps=0.1, steps=3, eot=2).corrupt(batch)
        assert np.abs(adv - obs).max() <= 0.1 * 0.5 + 1e-6
    for name, counter in _counters(agent).items():
        np.testing.assert_array_equal(counter, before[name])


def test_dvrlq_cf_v1_shows_its_classifier_logit_and_v0_does_not():
    from resilbench.agents.attackable import attack_draws

    agent, history, obs = _setup("dvrlq-cf-v1")
    target = as_attack_target(AgentAttackTarget(agent, history))
    assert target.stochastic is True and target.has_label_logit
    idx, first = np.arange(len(SEEDS)), np.zeros(len(SEEDS), dtype=bool)
    v0 = as_attack_target(AgentAttackTarget(_setup("dvrlq-cf-v0")[0], history))
    assert v0.label_logit(torch.as_tensor(obs), idx, first, draw="acting") is None
    before = _counters(agent)
    x = torch.as_tensor(obs).requires_grad_(True)
    logit = target.label_logit(x, idx, first, draw="acting")
    (grad,) = torch.autograd.grad(logit.sum(), x)
    assert torch.isfinite(grad).all() and grad.abs().sum() > 0
    with attack_draws(agent, "acting"):  # the same filter draws: the probability the agent's label_probs gives
        probs = agent.label_probs(history.peek(x.detach(), idx, first)[:, None], members=list(idx))[:, 0]
    torch.testing.assert_close(torch.sigmoid(logit.detach()), probs)
    for name, counter in _counters(agent).items():
        np.testing.assert_array_equal(counter, before[name])  # nothing consumed


def test_dvrlq_cf_v1_trains_and_scores_exactly_as_v0_without_the_evasion_attack(tmp_path):
    from resilbench.harness.run import RunRequest, run_benchmark

    records = [run_benchmark(RunRequest(agent_id=agent, interference_id="fgsm-v0", protocol_id="smoke-v1",
                                        out_dir=str(tmp_path / agent), n_seeds=1), progress=False).document["runs"][0]
               for agent in ("dvrlq-cf-v0", "dvrlq-cf-v1")]
    v0, v1 = ({k: r[k] for k in ("train", "eval", "clever_q")} for r in records)
    assert v0 == v1


def test_the_evasion_attack_follows_dvrlq_cf_v1s_logit():
    from resilbench.interference.base import Batch, FrameSpace
    from resilbench.interference.calibration import Calibration

    agent, history, obs = _setup("dvrlq-cf-v1")
    calls = []
    own = agent.label_logits

    def counted(states, *, members=None):
        calls.append(len(members))
        return own(states, members=members)

    agent.label_logits = counted  # what the attack target asks for, through the attack contract
    space = FrameSpace(shape=(4,), dtype=np.dtype(np.float32), low=np.full(4, -np.inf), high=np.full(4, np.inf),
                       pixels=False)
    cal = Calibration(mean=np.zeros(4), std=np.full(4, 0.5), min=np.full(4, -2.0), max=np.full(4, 2.0), frames=10,
                      pixels=False)
    batch = Batch(frames=obs.astype(np.float64), env_index=np.arange(3), first=np.zeros(3, dtype=bool),
                  previous=obs.astype(np.float64), has_previous=np.ones(3, dtype=bool),
                  rngs=[np.random.default_rng(i) for i in range(3)], space=space, calibration=cal,
                  target=as_attack_target(AgentAttackTarget(agent, history)))
    adv = Evasion(eps=0.1, steps=5, eot=2).corrupt(batch)
    assert np.abs(adv - obs).max() <= 0.1 * 0.5 + 1e-6
    assert len(calls) >= 5 * 2 and set(calls) == {3}  # every step's EOT draws asked for the 3 frames' logits
