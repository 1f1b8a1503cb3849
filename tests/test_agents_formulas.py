"""Exact checks of the agents' formulas on tiny hand-made batches.

Networks are given hand-set weights (zero weights, chosen biases) so that every
Q-value, probability and loss below can be computed by hand.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from gymnasium import spaces

from resilbench.agents.ciq import CIQAgent, CIQB1Agent, CIQB2Agent, CIQB3Agent
from resilbench.agents.classifier import DQNCF2HAgent, DQNCFAgent, DQNSAAgent, NoisyNetAgent
from resilbench.agents.config import DQNConfig
from resilbench.agents.dqn import DDQNAgent, DQNAgent, DuelingAgent, bootstrap_target, td_loss
from resilbench.agents.replay import Batch

OBS = spaces.Box(-np.inf, np.inf, (2,), np.float32)
ACTIONS = spaces.Discrete(2)
M = 3


def make(cls, seeds=(0,), **options):
    return cls(OBS, ACTIONS, seeds=list(seeds), frame_stack=M, config=options)


def set_constant(layers, bias):
    """Make the last of ``layers`` output ``bias`` for every input (zero weights)."""
    with torch.no_grad():
        for layer in layers:
            layer.weight.zero_()
            layer.bias.zero_()
        layers[-1].bias[:] = torch.as_tensor(bias, dtype=torch.float32)


def batch(s=1, b=2, labels=None, next_labels=None, actions=None, rewards=None, terminated=None):
    zeros = np.zeros((s, b, M, 2), np.float32)
    lab = np.zeros((s, b, M), np.int16) if labels is None else np.asarray(labels, np.int16)
    return Batch(
        states=zeros,
        labels=lab,
        actions=np.zeros((s, b), np.int64) if actions is None else np.asarray(actions, np.int64),
        rewards=np.zeros((s, b), np.float32) if rewards is None else np.asarray(rewards, np.float32),
        next_states=zeros.copy(),
        next_labels=lab.copy() if next_labels is None else np.asarray(next_labels, np.int16),
        terminated=np.zeros((s, b), np.float32) if terminated is None else np.asarray(terminated, np.float32),
        slots=np.zeros((s, b), np.int64),
    )


def huber(u):
    return 0.5 * u * u if abs(u) <= 1 else abs(u) - 0.5


# ----------------------------------------------------------------------------- losses and targets


def test_dqn_and_double_dqn_targets():
    q_next_target = torch.tensor([[[1.0, 4.0], [2.0, -1.0], [7.0, 8.0]]])
    q_next_online = torch.tensor([[[3.0, 0.0], [0.0, 5.0], [1.0, 0.0]]])
    rewards = torch.tensor([[1.0, 0.5, -1.0]])
    terminated = torch.tensor([[0.0, 0.0, 1.0]])
    dqn = bootstrap_target(rewards, terminated, q_next_target, 0.9)
    assert dqn[0].tolist() == pytest.approx([1.0 + 0.9 * 4.0, 0.5 + 0.9 * 2.0, -1.0])
    double = bootstrap_target(rewards, terminated, q_next_target, 0.9, q_next_online)
    # the online network picks the action, the target network values it
    assert double[0].tolist() == pytest.approx([1.0 + 0.9 * 1.0, 0.5 - 0.9 * 1.0, -1.0])


def test_td_losses():
    q = torch.tensor([0.0, 0.0, 0.0, 0.0])
    y = torch.tensor([0.5, -0.5, 3.0, -2.0])
    assert td_loss(q, y, "huber").tolist() == pytest.approx([0.125, 0.125, 2.5, 1.5])
    assert td_loss(q, y, "quantile_huber").tolist() == pytest.approx([0.0625, 0.0625, 1.25, 0.75])
    assert td_loss(q, y, "mse").tolist() == pytest.approx([0.25, 0.25, 9.0, 4.0])


def test_epsilon_schedules():
    lin = DQNConfig(eps_start=1.0, eps_end=0.1, eps_decay="linear", eps_decay_steps=100)
    assert [lin.epsilon(t) for t in (0, 50, 100, 1000)] == pytest.approx([1.0, 0.55, 0.1, 0.1])
    exp = DQNConfig(eps_start=1.0, eps_end=0.01, eps_decay="exponential", eps_decay_steps=100)
    assert [exp.epsilon(t) for t in (0, 50, 100, 1000)] == pytest.approx([1.0, 0.1, 0.01, 0.01])


@pytest.mark.parametrize("cls, expected", [(DQNAgent, 1.0 + 0.5 * 5.0), (DDQNAgent, 1.0 + 0.5 * 3.0)])
def test_agent_uses_its_target(cls, expected):
    agent = make(cls, gamma=0.5, lr=1e-9)
    net, target = agent.model, agent.target_model
    set_constant([*net.body.layers, net.head], [1.0, 2.0])  # online: argmax is action 1
    set_constant([*target.body.layers, target.head], [5.0, 3.0])  # target: max is action 0
    metrics = agent.update(batch(b=1, actions=[[1]], rewards=[[1.0]]))
    assert metrics["losses/td"][0] == pytest.approx(huber(expected - 2.0))
    assert metrics["charts/q_taken"][0] == pytest.approx(2.0)


def test_dueling_head_combines_value_and_advantage():
    agent = make(DuelingAgent)
    net = agent.model
    set_constant([*net.body.layers, net.head], [10.0, 1.0, 3.0])  # V = 10, A = (1, 3)
    q = agent.q_values(torch.zeros(1, 1, M, 2))
    assert q[0, 0].tolist() == pytest.approx([10.0 + 1.0 - 2.0, 10.0 + 3.0 - 2.0])


def test_losses_are_summed_over_members_and_averaged_within():
    agent = make(DQNAgent, seeds=(0, 1), lr=1e-9)
    net = agent.model
    set_constant([*net.body.layers, net.head], [0.0, 0.0])
    set_constant([*agent.target_model.body.layers, agent.target_model.head], [0.0, 0.0])
    metrics = agent.update(batch(s=2, b=2, rewards=[[0.5, 3.0], [1.0, 1.0]], terminated=[[1, 1], [1, 1]]))
    assert metrics["losses/td"].tolist() == pytest.approx([(0.125 + 2.5) / 2, 0.5])
    # the gradient of member 1 is its own: d/d bias_a of mean huber(r - b) over its 2 samples at b = 0
    assert net.head.bias.grad[1, 0].tolist() == pytest.approx([-1.0, 0.0])
    assert net.head.bias.grad[0, 0].tolist() == pytest.approx([-(0.5 + 1.0) / 2, 0.0])


# ----------------------------------------------------------------------------- classifier baselines


def test_dqn_cf_concatenates_the_label_to_the_state():
    agent = make(DQNCFAgent, hidden=(1,))
    q_net, classifier = agent.model.q_net, agent.model.classifier
    assert q_net.body.layers[0].weight.shape == (1, M * 2 + 1, 1)  # the M frames and one label
    with torch.no_grad():
        for layer in (*q_net.body.layers, q_net.head):
            layer.weight.zero_()
            layer.bias.zero_()
        q_net.body.layers[0].weight[0, -1, 0] = 1.0  # the hidden unit is the label input
        q_net.head.weight[0, 0] = torch.tensor([0.0, 7.0])
        set_constant(classifier.mlp.layers, [0.0, 4.0])  # p(i = 1) = sigmoid(4) ~ 0.98
    states = torch.zeros(1, 1, M, 2)
    train = agent.q_values(states, torch.tensor([[[0, 0, 0]]]))
    interfered = agent.q_values(states, torch.tensor([[[0, 0, 1]]]))
    test = agent.q_values(states, None)
    soft = agent.q_values(states, None, soft_switch=True)
    assert train[0, 0].tolist() == pytest.approx([0.0, 0.0])
    assert interfered[0, 0].tolist() == pytest.approx([0.0, 7.0])
    assert test[0, 0].tolist() == pytest.approx([0.0, 7.0])  # the classifier says interfered
    assert soft[0, 0, 1].item() == pytest.approx(7.0 / (1.0 + math.exp(-4.0)))
    assert agent.label_probs(states)[0, 0].item() == pytest.approx(1.0 / (1.0 + math.exp(-4.0)))


def test_dqn_cf_trains_the_classifier_with_bce_on_the_current_label():
    agent = make(DQNCFAgent, lam=2.0, lr=1e-9)
    for model in (agent.model, agent.target_model):
        set_constant([*model.q_net.body.layers, model.q_net.head], [0.0, 0.0])
        set_constant(model.classifier.mlp.layers, [0.0, 0.0])  # p = 0.5 everywhere
    labels = [[[1, 1, 0], [0, 0, 1]]]  # only the last frame's label is the target
    metrics = agent.update(batch(b=2, labels=labels, terminated=[[1, 1]]))
    assert metrics["losses/label"][0] == pytest.approx(math.log(2.0))
    assert metrics["losses/td"][0] == pytest.approx(0.0)


def test_dqn_cf2h_switches_heads_by_label_and_targets_use_the_next_label():
    agent = make(DQNCF2HAgent, gamma=1.0, lr=1e-9)
    for model in (agent.model, agent.target_model):
        set_constant(
            [*model.q_net.body.layers, model.q_net.head], [1.0, 2.0, 30.0, 40.0]
        )  # clean (1, 2), interfered (30, 40)
    states = torch.zeros(1, 2, M, 2)
    q = agent.q_values(states, torch.tensor([[[0, 0, 0], [0, 0, 1]]]))
    assert q[0].tolist() == [[1.0, 2.0], [30.0, 40.0]]
    # transition clean -> interfered: Q(s, a=0) = 1 (clean head), y = 0 + max interfered head = 40
    metrics = agent.update(batch(b=1, labels=[[[0, 0, 0]]], next_labels=[[[0, 0, 1]]]))
    assert metrics["losses/td"][0] == pytest.approx(40.0 - 1.0 - 0.5)


def _sa_agent():
    """DQN-SA whose greedy action is 0 when the last frame's first value is > 0, else 1."""
    agent = make(DQNSAAgent, hidden=(2,))
    q_net = agent.model.q_net
    with torch.no_grad():
        first, head = q_net.body.layers[0], q_net.head
        for tensor in (first.weight, first.bias, head.bias):
            tensor.zero_()
        last_x0 = (M - 1) * 2  # flattened index of x0 in the last frame
        first.weight[0, last_x0] = torch.tensor([1.0, -1.0])  # hidden = relu(x0), relu(-x0)
        head.weight[0] = torch.tensor([[1.0, -1.0], [-1.0, 1.0]])  # Q = (x0, -x0)
    return agent


def _state(x0):
    s = np.zeros((1, M, 2), np.float32)
    s[0, -1, 0] = x0
    return s


def test_dqn_sa_holds_the_last_clean_action_while_interfered():
    agent = _sa_agent()
    agent.begin_episode(np.array([True]))

    def step(x0, label):
        labels = np.array([[0, 0, label]])
        return int(agent.act(_state(x0), labels, explore=False).actions[0])

    assert step(1.0, 0) == 0  # clean: greedy
    assert step(-1.0, 1) == 0  # interfered: greedy would be 1, holds 0
    assert step(-2.0, 1) == 0
    assert step(-1.0, 0) == 1  # clean again: greedy
    assert step(1.0, 1) == 1  # holds the new safe action
    agent.begin_episode(np.array([True]))
    assert step(1.0, 1) == 0  # nothing to hold at an episode's start: greedy


def test_dqn_sa_uses_the_classifier_at_test():
    agent = _sa_agent()
    set_constant(agent.model.classifier.mlp.layers, [0.0, -9.0])  # predicts clean
    agent.begin_episode(np.array([True]))
    assert agent.act(_state(1.0), None, explore=False).actions[0] == 0
    set_constant(agent.model.classifier.mlp.layers, [0.0, 9.0])  # predicts interfered
    out = agent.act(_state(-1.0), None, explore=False)
    assert out.actions[0] == 0 and out.label_prob[0] > 0.99


def test_noisynet_explores_with_noise_only():
    agent = make(NoisyNetAgent, seeds=(0, 1))
    states, labels = np.zeros((2, M, 2), np.float32), np.zeros((2, M), np.int64)
    greedy = [agent.act(states, labels, explore=False).q_values for _ in range(2)]
    noisy = [agent.act(states, labels, explore=True) for _ in range(2)]
    assert np.array_equal(greedy[0], greedy[1])  # mean weights: deterministic
    assert not np.array_equal(noisy[0].q_values, noisy[1].q_values)  # fresh noise every step
    assert noisy[0].epsilon == 0.0


# ----------------------------------------------------------------------------- CIQ


def _ciq(cls=CIQAgent, **options):
    agent = make(cls, hidden=(4, 4), **options)
    for model in (agent.model, agent.target_model):
        set_constant(model.f_i.layers, [0.0, 0.0])  # p = 0.5 for every frame
        set_constant(model.f2.layers, [10.0, 0.0])  # interfered head
        if model.f3 is not None:
            set_constant(model.f3.layers, [0.0, 10.0])  # clean head
    return agent


def test_ciq_switch_in_training_uses_the_true_current_label():
    agent = _ciq()
    states = torch.zeros(1, 2, M, 2)
    q = agent.q_values(states, torch.tensor([[[1, 1, 0], [0, 0, 1]]]))
    assert q[0].tolist() == [[0.0, 10.0], [10.0, 0.0]]  # f3 for i_t = 0, f2 for i_t = 1


def test_ciq_switch_at_test_uses_predicted_labels():
    agent = _ciq(label_mode="argmax")
    states = torch.zeros(1, 1, M, 2)
    set_constant(agent.model.f_i.layers, [0.0, 3.0])
    assert agent.q_values(states)[0, 0].tolist() == [10.0, 0.0]
    set_constant(agent.model.f_i.layers, [0.0, -3.0])
    assert agent.q_values(states)[0, 0].tolist() == [0.0, 10.0]
    p = 1.0 / (1.0 + math.exp(3.0))
    soft = agent.q_values(states, soft_switch=True)[0, 0]
    assert soft.tolist() == pytest.approx([10.0 * p, 10.0 * (1 - p)])  # Q = p f2 + (1 - p) f3


def test_ciq_samples_predicted_labels_by_default():
    agent = _ciq()
    assert agent.config.label_mode == "sample"
    q = agent.q_values(torch.zeros(1, 400, M, 2))[0]  # p = 0.5: each state draws its own label
    interfered = (q[:, 0] == 10.0).float().mean().item()
    assert 0.4 < interfered < 0.6
    assert set(map(tuple, q.tolist())) == {(10.0, 0.0), (0.0, 10.0)}


def test_ciq_state_concatenates_latents_and_labels():
    agent = make(CIQAgent, hidden=(4, 4), latent=3)
    f2_in = agent.model.f2.layers[0].weight.shape[1]
    assert f2_in == M * (3 + 1)
    assert make(CIQB1Agent, hidden=(4, 4), latent=3).model.f2.layers[0].weight.shape[1] == M * 3
    with torch.no_grad():  # make f2 read only the label slots of s^CI
        for layer in agent.model.f2.layers:
            layer.weight.zero_()
            layer.bias.zero_()
        for j in range(M):
            agent.model.f2.layers[0].weight[0, j * 4 + 3, 0] = 2.0**j
        agent.model.f2.layers[1].weight[0, 0, 0] = 1.0
    q = agent.q_values(torch.zeros(1, 1, M, 2), torch.tensor([[[1, 0, 1]]]))
    assert q[0, 0, 0].item() == pytest.approx(1.0 + 4.0)  # labels 1, 0, 1 of the frames in order


def test_ciq_loss_terms_by_hand():
    agent = _ciq(gamma=0.9, lam=0.5, lr=1e-9)
    # two transitions: clean -> interfered (a = 1, r = 1) and interfered -> clean (a = 0, r = 2, terminal)
    labels = [[[0, 0, 0], [1, 0, 1]]]
    next_labels = [[[0, 0, 1], [0, 1, 0]]]
    metrics = agent.update(
        batch(b=2, labels=labels, next_labels=next_labels, actions=[[1, 0]], rewards=[[1.0, 2.0]], terminated=[[0, 1]])
    )
    # sample 1: clean head f3 = (0, 10), Q(s, 1) = 10; next is interfered: max f2 = 10; y = 1 + 0.9 * 10
    # sample 2: interfered head f2 = (10, 0), Q(s, 0) = 10; terminal: y = 2
    td = (huber(10.0 - 10.0) + huber(2.0 - 10.0)) / 2
    assert metrics["losses/td"][0] == pytest.approx(td)
    assert metrics["losses/label"][0] == pytest.approx(math.log(2.0))  # p = 0.5 on every frame
    p = 1.0 / (1.0 + math.exp(-1.5))
    set_constant(agent.model.f_i.layers, [0.0, 1.5])  # BCE over all M frames: 2 of the 6 labels are 1
    metrics = agent.update(
        batch(b=2, labels=labels, next_labels=next_labels, actions=[[1, 0]], rewards=[[1.0, 2.0]], terminated=[[0, 1]])
    )
    bce = -(2 * math.log(p) + 4 * math.log(1 - p)) / 6
    assert metrics["losses/label"][0] == pytest.approx(bce, rel=1e-5)


def test_ciq_joint_loss_gradient_includes_lambda_times_bce():
    agent = _ciq(lam=0.5, lr=1e-9)
    agent.update(batch(b=1, labels=[[[1, 1, 1]]], terminated=[[1]]))
    # logit c = l_1 - l_0; d/dc of 0.5 * mean_j BCE(sigmoid(c), 1) at c = 0 is 0.5 * (p - 1) = -0.25
    assert agent.model.f_i.layers[-1].bias.grad[0, 0].tolist() == pytest.approx([0.25, -0.25])


def test_ciq_b2_has_one_head_and_b3_never_sees_true_labels():
    b2 = _ciq(CIQB2Agent)
    assert b2.model.f3 is None
    q = b2.q_values(torch.zeros(1, 2, M, 2), torch.tensor([[[0, 0, 0], [0, 0, 1]]]))
    assert q[0].tolist() == [[10.0, 0.0], [10.0, 0.0]]
    b3 = _ciq(CIQB3Agent, label_mode="argmax")
    set_constant(b3.model.f_i.layers, [0.0, -3.0])  # predicts clean whatever the true label
    q = b3.q_values(torch.zeros(1, 1, M, 2), torch.tensor([[[1, 1, 1]]]))
    assert q[0, 0].tolist() == [0.0, 10.0]
    metrics = b3.update(batch(b=1, labels=[[[1, 1, 1]]], terminated=[[1]]))
    assert "losses/label" not in metrics
    assert b3.model.f_i.layers[-1].bias.grad is None or b3.model.f_i.layers[-1].bias.grad.abs().max() == 0


def test_dqn_sa_episode_memory_survives_a_periodic_evaluation():
    """The harness saves and restores the held action around evaluations that play their own episodes."""
    from resilbench.agents.factory import make_agent

    agent = make_agent("dqn-sa", "cartpole-v0", seeds=[0, 1], options={"learning_starts": 0})
    agent.safe_action[:] = [1, 0]
    agent.has_safe_action[:] = [True, False]
    memory = agent.episode_memory()
    agent.begin_episode(np.ones(2, dtype=bool))
    assert not agent.has_safe_action.any()
    agent.restore_episode_memory(memory)
    assert agent.safe_action.tolist() == [1, 0] and agent.has_safe_action.tolist() == [True, False]
