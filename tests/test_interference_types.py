"""Each interference type I(x) on cases small enough to check by hand."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch
from scipy.stats import chi2
from test_interference_support import (
    CountingEnv,
    PixelEnv,
    always,
    attack,
    greedy,
    linear_q,
    mlp_q,
    unit_calibration,
    vector_space,
)

from resilbench.errors import ConfigError, UnknownIdError
from resilbench.interference.adversarial import FGSM, PGD, PIXEL_EPS, AdaptivePGD
from resilbench.interference.base import FrameSpace, NoAttackTargetError
from resilbench.interference.calibration import Calibration
from resilbench.interference.frozen import FrozenFrame
from resilbench.interference.mixture import Mixture
from resilbench.interference.noise import GaussianNoise
from resilbench.interference.occlusion import BlackOut, WhiteOut
from resilbench.interference.options import configure
from resilbench.interference.process import InterferenceProcess
from resilbench.interference.schedules import Bernoulli, Fixed
from resilbench.interference.wrappers import InterferenceWrapper


pytestmark = pytest.mark.usefixtures("one_torch_thread")


def test_blackout_zeroes_every_dimension():
    env = InterferenceWrapper(CountingEnv(), BlackOut(), schedule=Bernoulli(1.0), seed=0)
    obs, info = env.reset()
    assert obs.tolist() == [0.0, 0.0] and info["interfered"] and info["interference_label"] == 1
    assert info["clean_obs"].tolist() == [0.0, 100.0]
    obs, *_, info = env.step(0)
    assert obs.tolist() == [0.0, 0.0] and info["clean_obs"].tolist() == [1.0, 101.0]


def test_blackout_respects_bounds_that_exclude_zero():
    space = FrameSpace.from_space(gym.spaces.Box(1.0, 5.0, shape=(3,), dtype=np.float32))
    out = attack(always(BlackOut(), space, 1), np.full((1, 3), 3.0))
    assert out.tolist() == [[1.0, 1.0, 1.0]]


def test_whiteout_uses_space_high_else_calibrated_max():
    low, high = np.array([-1, -np.inf, 0], dtype=np.float32), np.array([2, np.inf, 9], dtype=np.float32)
    space = FrameSpace.from_space(gym.spaces.Box(low, high, dtype=np.float32))
    cal = Calibration(mean=[0, 0, 0], std=[1, 1, 1], min=[-1, -5, 0], max=[1.5, 7.0, 3.0], frames=10, pixels=False)
    assert WhiteOut().needs_calibration(space)
    out = attack(always(WhiteOut(), space, 2, calibration=cal), np.zeros((2, 3)))
    assert out.tolist() == [[2.0, 7.0, 9.0]] * 2
    pixels = FrameSpace.from_space(gym.spaces.Box(0, 255, shape=(2, 2), dtype=np.uint8))
    assert not WhiteOut().needs_calibration(pixels)
    assert attack(always(WhiteOut(), pixels, 1), np.zeros((1, 2, 2))).tolist() == [[[255, 255], [255, 255]]]


def test_gaussian_variance_equals_calibration():
    std = np.array([0.5, 2.0, 0.1, 4.0])
    cal = unit_calibration(std=std)
    k = 4000
    process = always(GaussianNoise(), vector_space(), k, calibration=cal)
    x = np.tile(np.array([1.0, -2.0, 0.5, 3.0]), (k, 1))
    noise = attack(process, x).astype(np.float64) - x
    # sample variance of k zero-mean normals: (k - 1) s^2 / var ~ chi2(k - 1)
    stat = (k - 1) * noise.var(axis=0, ddof=1) / std**2
    assert np.all(stat > chi2.ppf(1e-4, k - 1)) and np.all(stat < chi2.ppf(1 - 1e-4, k - 1))
    assert np.all(np.abs(noise.mean(axis=0)) < 5 * std / np.sqrt(k))
    doubled = attack(always(GaussianNoise(sigma=2.0), vector_space(), k, calibration=cal), x) - x
    assert np.allclose(doubled.std(axis=0) / noise.std(axis=0), 2.0, rtol=0.1)


def test_gaussian_on_pixels_uses_one_scalar_and_stays_uint8():
    space = FrameSpace.from_space(gym.spaces.Box(0, 255, shape=(20, 30), dtype=np.uint8))
    cal = Calibration(mean=120.0, std=10.0, min=0.0, max=255.0, frames=3, pixels=True)
    frames = np.full((50, 20, 30), 128, dtype=np.uint8)
    out = always(GaussianNoise(), space, 50, calibration=cal).corrupt(frames, np.arange(50), np.ones(50, bool)).obs
    assert out.dtype == np.uint8
    diff = out.astype(float) - 128
    assert diff.std() == pytest.approx(10.0, rel=0.03)


def test_frozen_frame_holds_first_frozen_and_skips_reset_frames():
    # clean, frozen, frozen, clean, frozen on frames 0..4 of each 5-step episode
    env = InterferenceWrapper(CountingEnv(length=5), FrozenFrame(), schedule=Fixed(sequence=[1, 1, 1, 0, 1]), seed=0)
    obs, info = env.reset()
    seen = [(obs[0], info["interference_label"])]
    for _ in range(4):
        obs, *_, info = env.step(0)
        seen.append((obs[0], info["interference_label"]))
    # the reset frame has no previous frame: it stays clean with label 0
    assert seen == [(0, 0), (0, 1), (0, 1), (3, 0), (3, 1)]
    obs, info = env.reset()
    assert obs[0] == 0 and info["interference_label"] == 0 and not info["interfered"]


def test_fgsm_is_exactly_eps_times_std_times_sign_of_gradient():
    net = linear_q(seed=1)
    std = np.array([0.5, 2.0, 0.1, 4.0])
    states = np.random.default_rng(0).normal(size=(64, 4)) * std
    out = attack(always(FGSM(eps=0.1), vector_space(), 64, unit_calibration(std=std), net), states)
    # For Q = Wx + b the cross-entropy gradient is p_other (W_other - W_y): its sign is that of W_other - W_y.
    w = net.weight.numpy().astype(np.float64)
    y = greedy(net, states)
    expected = states.astype(np.float32) + 0.1 * std * np.sign(w[1 - y] - w[y])
    assert np.allclose(out, expected.astype(np.float32), atol=1e-6)
    assert np.allclose(np.abs(out - states.astype(np.float32)), 0.1 * std, rtol=1e-5)


def test_fgsm_on_pixels_moves_whole_levels():
    torch.manual_seed(0)
    net = torch.nn.Sequential(torch.nn.Flatten(), torch.nn.Linear(48, 3))
    space = FrameSpace.from_space(gym.spaces.Box(0, 255, shape=(6, 8), dtype=np.uint8))
    frames = np.random.default_rng(1).integers(10, 240, size=(5, 6, 8), dtype=np.uint8)
    for eps, levels in ((None, 1), (2 / 255, 2), (0.01, 2)):  # 0.01 * 255 = 2.55 rounds down to stay in the ball
        process = always(FGSM(eps=eps), space, 5, target=lambda x: net(x / 255.0))
        out = process.corrupt(frames, np.arange(5), np.ones(5, bool)).obs
        assert out.dtype == np.uint8
        assert set(np.unique(out.astype(int) - frames.astype(int))) <= {-levels, levels}
    assert FGSM().resolved_eps(space) == PIXEL_EPS


def _flip_rate(net, states, process) -> float:
    return float(np.mean(greedy(net, attack(process, states)) != greedy(net, states)))


@pytest.mark.parametrize("make_net", [linear_q, mlp_q])
def test_attacks_flip_more_than_random_signs_and_pgd_beats_fgsm(make_net):
    net = make_net(seed=3)
    std = np.array([1.0, 0.5, 2.0, 1.0])
    cal = unit_calibration(std=std)
    states = np.random.default_rng(4).normal(size=(400, 4)) * std * 0.3
    eps = 0.2
    signs = np.random.default_rng(5).choice([-1.0, 1.0], size=states.shape)
    random_rate = float(np.mean(greedy(net, states + eps * std * signs) != greedy(net, states)))
    fgsm_rate = _flip_rate(net, states, always(FGSM(eps=eps), vector_space(), 400, cal, net))
    pgd_rate = _flip_rate(net, states, always(PGD(eps=eps), vector_space(), 400, cal, net))
    l2_rate = _flip_rate(net, states, always(PGD(eps=eps, norm="l2"), vector_space(), 400, cal, net))
    assert fgsm_rate >= random_rate and fgsm_rate > 0.05
    assert pgd_rate >= fgsm_rate
    # the L2 ball of radius eps lies inside the L-inf ball: weaker, but still a real attack
    assert 0 < l2_rate <= pgd_rate


def test_pgd_stays_in_the_ball_and_bounds():
    net = mlp_q(seed=2)
    std = np.array([1.0, 0.5, 2.0, 1.0])
    clean = np.clip(np.random.default_rng(0).normal(size=(50, 4)), -1.5, 1.5).astype(np.float32)
    space = vector_space(bound=1.5)
    out = attack(always(PGD(eps=0.3), space, 50, unit_calibration(std=std), net), clean)
    assert np.all(np.abs(out - clean) <= 0.3 * std + 1e-6)
    assert np.all(np.abs(out) <= 1.5)
    l2 = attack(always(PGD(eps=0.3, norm="l2"), space, 50, unit_calibration(std=std), net), clean)
    assert np.all(np.linalg.norm((l2 - clean) / std, axis=1) <= 0.3 + 1e-5)


class HardSwitchDefence:
    """A defence that only hides gradients: a hard switch onto a constant head.

    The label predictor ``p(x) = sigmoid(4 * (sum(x) - 0.4))`` switches from
    ``head0(x)`` (prefers action 1) to a constant head (prefers action 0).
    On states with ``sum(x) = 0.8`` the constant head is active, so the hard
    Q-values have no gradient; moving every coordinate by -0.2 reaches
    ``sum(x) = 0``, where head0 takes over and the greedy action flips.
    """

    def _parts(self, obs):
        p = torch.sigmoid(4.0 * (obs.sum(dim=1, keepdim=True) - 0.4))
        head0 = torch.stack([torch.zeros_like(obs[:, 0]), 5.0 + obs[:, 0]], dim=1)
        head1 = torch.tensor([[5.0, 0.0]]).expand(len(obs), 2)
        return p, head0, head1

    def __call__(self, obs, env_index, first, *, soft_switch=False):
        p, head0, head1 = self._parts(obs)
        if soft_switch:
            return p * head1 + (1 - p) * head0
        return torch.where(p > 0.5, head1, head0)


def test_adaptive_attack_defeats_gradient_hiding():
    defence = HardSwitchDefence()
    rng = np.random.default_rng(0)
    states = np.full((200, 4), 0.2) + rng.uniform(-0.01, 0.01, size=(200, 4))
    states[:, 3] = 0.8 - states[:, :3].sum(axis=1)  # sum(x) = 0.8 exactly
    cal = unit_calibration()

    def rate(interference):
        out = attack(always(interference, vector_space(), 200, cal, defence), states)
        with torch.no_grad():
            before = defence(torch.as_tensor(states, dtype=torch.float32), None, None).argmax(1)
            after = defence(torch.as_tensor(out), None, None).argmax(1)
        return float((before != after).float().mean())

    assert rate(FGSM(eps=0.25)) == 0.0  # no gradient: FGSM does not move at all
    assert rate(PGD(eps=0.25)) < 0.2  # only lucky random starts cross the switch
    assert rate(AdaptivePGD(eps=0.25)) > 0.95


def test_adaptive_attack_warns_without_soft_switch():
    process = always(AdaptivePGD(eps=0.1), vector_space(), 2, unit_calibration(), linear_q())
    with pytest.warns(UserWarning, match="does not accept soft_switch"):
        attack(process, np.zeros((2, 4)))


def test_gradient_attack_without_target_fails_at_first_interfered_step():
    env = InterferenceWrapper(
        CountingEnv(length=10), "fgsm-v0", schedule="fixed", sequence=[0, 0, 1], calibration=unit_calibration(2)
    )
    env.reset(seed=0)
    env.step(0)
    with pytest.raises(NoAttackTargetError, match="attach"):
        env.step(0)


def test_plain_callables_and_full_targets_are_both_accepted():
    net = linear_q(seed=0)
    seen = {}

    def full(obs, env_index, first):
        seen["env_index"], seen["first"] = env_index.tolist(), first.tolist()
        return net(obs)

    states = np.random.default_rng(0).normal(size=(3, 4))
    a = attack(always(FGSM(eps=0.1), vector_space(), 3, unit_calibration(), lambda obs: net(obs)), states)
    b = attack(always(FGSM(eps=0.1), vector_space(), 3, unit_calibration(), full), states)
    assert np.array_equal(a, b)
    assert seen == {"env_index": [0, 1, 2], "first": [True, True, True]}


def test_mixture_labels_types_and_weights():
    mixture = Mixture(components=[BlackOut(), WhiteOut()], weights=[3, 1])
    env = InterferenceWrapper(CountingEnv(length=10_000), mixture, schedule=Bernoulli(0.5), seed=2)
    env.reset()
    labels, types, values = [], [], []
    for _ in range(4000):
        obs, *_, info = env.step(0)
        labels.append(info["interference_label"])
        types.append(info["interference_type"])
        values.append(obs[0])
    labels = np.array(labels)
    assert set(labels) == {0, 1, 2}
    assert all(t == {0: None, 1: "blackout-v0", 2: "whiteout-v0"}[lab] for lab, t in zip(labels, types, strict=True))
    assert all(v == {1: 0.0, 2: 1000.0}[lab] for lab, v in zip(labels, values, strict=True) if lab)
    interfered = labels[labels > 0]
    assert abs(interfered.size / labels.size - 0.5) < 0.03
    assert abs(np.mean(interfered == 1) - 0.75) < 0.03


def test_mixture_options_route_to_components():
    obj, _ = configure(
        "mixture-v0", level=0.2, options={"components": ["gaussian-v0", "pgd-v0"], "eps": 0.05, "steps": 3}
    )
    gaussian, pgd = obj.components
    assert pgd.eps == 0.05 and pgd.steps == 3 and gaussian.sigma == 1.0
    obj, _ = configure("mixture-v0", options={"components": {"fgsm-v0": {"eps": 0.3}, "blackout-v0": {}}})
    assert obj.components[0].eps == 0.3 and obj.type_id == "mixture-v0"
    with pytest.raises(ConfigError, match="unknown option 'sigma_typo'"):
        configure("mixture-v0", options={"sigma_typo": 1})
    with pytest.raises(ConfigError, match="another mixture"):
        configure("mixture-v0", options={"components": ["mixture-v0"]})
    with pytest.raises(ConfigError, match="one number per component"):
        Mixture(components=["blackout-v0"], weights=[1, 2])


@pytest.mark.parametrize(
    ("type_id", "options", "message"),
    [
        ("fgsm-v0", {"eps": -0.1}, "eps must be >= 0"),
        ("pgd-v0", {"norm": "l1"}, "norm must be"),
        ("pgd-v0", {"steps": 0}, "steps must be"),
        ("gaussian-v0", {"sigma": "big"}, "sigma must be a number"),
        ("gaussian-v0", {"epsilon": 0.1}, "unknown option 'epsilon'.*valid: level, schedule, sigma"),
        ("blackout-v0", {"eps": 0.1}, "unknown option 'eps'"),
    ],
)
def test_bad_type_options(type_id, options, message):
    with pytest.raises(ConfigError, match=message):
        configure(type_id, options=options)


def test_unknown_type_suggests_a_close_id():
    with pytest.raises(UnknownIdError, match="did you mean 'gaussian-v0'"):
        configure("gausian-v0")


def test_pixel_env_end_to_end_stays_in_space():
    env = InterferenceWrapper(PixelEnv(), "gaussian-v0", level=1.0, seed=0)
    assert env.calibration.pixels and env.calibration.std.shape == ()
    obs, info = env.reset()
    assert obs.dtype == np.uint8 and env.observation_space.contains(obs)
    assert not np.array_equal(obs, info["clean_obs"])


def test_calibrated_std_zero_dimension_is_never_perturbed():
    cal = unit_calibration(std=np.array([1.0, 0.0, 1.0, 1.0]))
    out = attack(always(PGD(eps=0.5), vector_space(), 20, cal, mlp_q()), np.ones((20, 4)))
    assert np.all(out[:, 1] == 1.0)


def test_engine_requires_a_calibration_when_a_type_reads_one():
    with pytest.raises(ConfigError, match="calibration"):
        InterferenceProcess(GaussianNoise(), Bernoulli(0.5), vector_space(), 1)
