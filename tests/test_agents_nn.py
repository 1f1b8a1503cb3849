"""Batched layers compute, for each member, exactly that member's own layer."""

from __future__ import annotations

import numpy as np
import torch
from gymnasium import spaces
from torch.nn import functional as F

from resilbench.agents.ciq import CIQAgent
from resilbench.agents.dqn import DQNAgent
from resilbench.agents.nn import BatchedConv2d, BatchedLinear, FrameEncoder, NoisyBatchedLinear, member_generators


def test_batched_linear_is_one_linear_layer_per_member():
    layer = BatchedLinear(member_generators([0, 1, 2]), 4, 3)
    x = torch.randn(3, 5, 4)
    y = layer(x)
    for k in range(3):
        torch.testing.assert_close(y[k], x[k] @ layer.weight[k] + layer.bias[k])
    sub = layer(x[[2, 0]], torch.tensor([2, 0]))
    torch.testing.assert_close(sub, y[[2, 0]])
    alone = BatchedLinear(member_generators([2]), 4, 3)
    assert torch.equal(alone.weight[0], layer.weight[2]) and torch.equal(alone.bias[0], layer.bias[2])
    assert layer.weight.abs().max() <= 0.5  # U(+-1/sqrt(4))


def test_batched_conv_is_one_conv_per_member():
    conv = BatchedConv2d(member_generators([0, 1]), 3, 4, kernel=3, stride=2)
    x = torch.randn(2, 5, 3, 9, 9)
    y = conv(x)
    assert y.shape == (2, 5, 4, 4, 4)
    for k in range(2):
        torch.testing.assert_close(y[k], F.conv2d(x[k], conv.weight[k], conv.bias[k], stride=2))


def test_noisy_linear_uses_factorised_noise():
    layer = NoisyBatchedLinear(member_generators([0, 1]), 3, 2, sigma0=0.5)
    assert torch.allclose(layer.weight_sigma, torch.tensor(0.5 / 3**0.5))
    x = torch.randn(2, 4, 3)
    torch.testing.assert_close(layer(x), torch.baddbmm(layer.bias_mu, x, layer.weight_mu))  # no noise: the means
    normals = torch.randn(2, 5)
    layer.set_noise(normals)
    f = normals.sign() * normals.abs().sqrt()
    for k in range(2):
        w = layer.weight_mu[k] + layer.weight_sigma[k] * torch.outer(f[k, :3], f[k, 3:])
        b = layer.bias_mu[k] + layer.bias_sigma[k] * f[k, 3:]
        torch.testing.assert_close(layer(x)[k], x[k] @ w + b)


def test_frame_encoder_shapes():
    grey = FrameEncoder(member_generators([0]), "conv", (36, 48), 4, 1 / 255)
    assert grey(torch.zeros(1, 2, 4, 36, 48, dtype=torch.uint8)).shape == (1, 2, grey.out_features)
    rgb = FrameEncoder(member_generators([0]), "conv", (36, 36, 3), 2, 1 / 255)
    assert rgb.trunk.conv1.weight.shape[2] == 6  # 2 frames x 3 channels
    assert rgb(torch.zeros(1, 2, 2, 36, 36, 3)).shape == (1, 2, rgb.out_features)
    flat = FrameEncoder(member_generators([0]), "mlp", (5,), 3, 1.0)
    assert flat(torch.zeros(1, 2, 3, 5)).shape == (1, 2, 15)


def test_pixel_agents_store_uint8_frames_and_learn():
    obs = spaces.Box(0, 255, (36, 40), np.uint8)
    rng = np.random.default_rng(0)
    for cls in (DQNAgent, CIQAgent):
        agent = cls(
            obs,
            spaces.Discrete(2),
            seeds=[0, 1],
            frame_stack=2,
            config={"encoder": "conv", "hidden": (16,), "learning_starts": 3, "batch_size": 4},
        )
        assert agent.replay.frames.dtype == np.uint8
        states = rng.integers(0, 256, (2, 2, 36, 40), dtype=np.uint8)
        labels = np.zeros((2, 2), np.int64)
        for _ in range(5):
            out = agent.act(states, labels, explore=True)
            nxt = np.concatenate([states[:, 1:], rng.integers(0, 256, (2, 1, 36, 40), dtype=np.uint8)], 1)
            metrics = agent.observe(states, labels, out.actions, np.ones(2), nxt, labels, np.zeros(2, bool))
            states = nxt
        assert np.isfinite(metrics["losses/td"]).all()
        q = agent.q_values(torch.tensor(states[:, None], dtype=torch.float32, requires_grad=True))
        assert q.shape == (2, 1, 2) and q.requires_grad
