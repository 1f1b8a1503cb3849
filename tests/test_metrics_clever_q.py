"""CLEVER-Q (Theorem 1, Eq. 4) against closed forms, and its sampling and fitting pieces."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch
from scipy import stats

from resilbench.errors import ConfigError
from resilbench.metrics.clever_q import clever_q, reverse_weibull_location, sample_ball

DUAL = {2: 2, "inf": 1, 1: math.inf}


def linear_q(weight: torch.Tensor, bias: torch.Tensor):
    return lambda x: x.flatten(1) @ weight.T + bias


def closed_form_linear(weight, bias, states, norm, radius):
    """beta_L of a linear Q: g_a is linear, so L_q^a = ||w_a* - w_a||_q exactly."""
    q = states @ weight.T + bias
    out = []
    for row in q:
        best = int(row.argmax())
        ratios = [
            float((row[best] - row[a]) / torch.linalg.vector_norm(weight[best] - weight[a], ord=DUAL[norm]))
            for a in range(len(row))
            if row[a] < row[best]
        ]
        out.append(min(min(ratios), radius) if ratios else 0.0)
    return np.array(out)


@pytest.mark.parametrize("norm", [2, "inf", 1])
def test_linear_q_matches_closed_form(norm):
    gen = torch.Generator().manual_seed(3)
    weight = torch.randn(4, 6, generator=gen)
    bias = torch.randn(4, generator=gen)
    states = torch.randn(30, 6, generator=gen)
    uncapped = closed_form_linear(weight, bias, states, norm, math.inf)
    radius = float(np.median(uncapped))  # so that about half of the states are capped at R
    result = clever_q(linear_q(weight, bias), states, norm, n_batches=5, batch_size=8, radius=radius)
    expected = np.minimum(uncapped, radius)
    np.testing.assert_allclose(result.scores, expected, rtol=1e-5, atol=1e-7)
    assert result.fit_status["constant"] == 30 * 3  # constant gradients: no Weibull fit needed
    assert result.mean.value == pytest.approx(expected.mean(), rel=1e-5)


@pytest.mark.parametrize("norm", [2, "inf"])
def test_scale_measures_the_ball_in_units_of_the_scale(norm):
    # with y = x + scale * u, g_a is linear in u with weights scale * (w_a* - w_a)
    gen = torch.Generator().manual_seed(4)
    weight, bias = torch.randn(3, 5, generator=gen), torch.randn(3, generator=gen)
    states = torch.randn(10, 5, generator=gen)
    scale = torch.tensor([0.1, 1.0, 2.0, 0.5, 3.0])
    result = clever_q(linear_q(weight, bias), states, norm, n_batches=4, batch_size=8, radius=100.0, scale=scale)
    expected = closed_form_linear(weight * scale, bias, states / scale, norm, 100.0)
    np.testing.assert_allclose(result.scores, expected, rtol=1e-5)
    assert result.to_dict()["params"]["scale"] == pytest.approx(scale.tolist())


def test_scale_and_clip_together_keep_samples_in_the_box():
    seen = []

    def recording(y):
        if y.requires_grad:
            seen.append(y.detach())
        return torch.stack([y.sum(1), -y.sum(1)], 1)

    x = torch.full((1, 2), 0.9)
    clever_q(recording, x, "inf", n_batches=3, batch_size=50, radius=1.0, clip=(0.0, 1.0), scale=[0.05, 0.5])
    points = torch.cat(seen)  # q_fn always sees states in their own units
    assert float(points.max()) <= 1.0 + 1e-6 and float(points.min()) >= -1e-6
    assert float(points[:, 0].min()) >= 0.85 - 1e-6  # dimension 0 moves by at most 0.05
    assert float(points[:, 1].min()) < 0.5  # dimension 1 moves by up to 0.5


def quadratic_q(y: torch.Tensor) -> torch.Tensor:
    """Q = [1, ||y||^2 / 2]: g_1 = 1 - ||y||^2 / 2 has gradient -y, so L_q is max ||y||_q over the ball."""
    return torch.stack([torch.ones(len(y)), 0.5 * (y**2).sum(1)], dim=1)


@pytest.mark.parametrize(("norm", "lipschitz"), [(2, 1.5), ("inf", 2.0)])
def test_extreme_value_estimate_of_a_curved_margin(norm, lipschitz):
    # around x = (1, 0) with R = 0.5: max ||y||_2 = 1.5; max ||y||_1 over the square = 1.5 + 0.5 = 2
    x = torch.tensor([[1.0, 0.0]])
    result = clever_q(quadratic_q, x, norm, n_batches=60, batch_size=128, radius=0.5, seed=1)
    assert result.lipschitz[0, 1] == pytest.approx(lipschitz, rel=0.01)
    assert result.scores[0] == pytest.approx(0.5 / lipschitz, rel=0.01)  # g_1(x) = 1 - 0.5
    assert np.isnan(result.lipschitz[0, 0])  # the greedy action has no margin
    assert result.fit_status["fit"] == 1


def small_mlp(seed: int = 0) -> torch.nn.Module:
    torch.manual_seed(seed)
    net = torch.nn.Sequential(torch.nn.Linear(8, 32), torch.nn.Tanh(), torch.nn.Linear(32, 3))
    return net.eval()


def test_mlp_score_is_stable_across_seeds():
    net = small_mlp()
    states = torch.randn(20, 8, generator=torch.Generator().manual_seed(0))
    runs = [clever_q(net, states, 2, n_batches=40, batch_size=100, radius=2.0, seed=s) for s in (0, 1, 2)]
    first = runs[0]
    for other in runs[1:]:
        # the seed moves the mean far less than the interval over states is wide
        assert abs(other.mean.value - first.mean.value) < (first.mean.high - first.mean.value) / 4
        assert first.mean.low <= other.mean.value <= first.mean.high
        rel = np.abs(other.scores - first.scores) / first.scores
        assert np.median(rel) < 0.05
    assert not np.array_equal(runs[0].scores, runs[1].scores)  # the seed is used


def test_same_seed_reproduces_and_chunking_does_not_matter():
    net = small_mlp(1)
    states = torch.randn(6, 8, generator=torch.Generator().manual_seed(1))
    a = clever_q(net, states, "inf", n_batches=8, batch_size=16, radius=1.0, seed=5)
    again = clever_q(net, states, "inf", n_batches=8, batch_size=16, radius=1.0, seed=5)
    np.testing.assert_array_equal(a.scores, again.scores)
    # other chunkings or fewer states change only float32 rounding of the network (batch-size dependent kernels)
    b = clever_q(net, states, "inf", n_batches=8, batch_size=16, radius=1.0, seed=5, chunk_points=16)
    c = clever_q(net, states[:3], "inf", n_batches=8, batch_size=16, radius=1.0, seed=5)
    np.testing.assert_allclose(a.scores, b.scores, rtol=1e-4)
    np.testing.assert_allclose(a.scores[:3], c.scores, rtol=1e-4)


def test_batches_are_fresh_and_inside_the_ball():
    seen: list[torch.Tensor] = []

    def recording(y: torch.Tensor) -> torch.Tensor:
        if y.requires_grad:
            seen.append(y.detach().clone())
        return quadratic_q(y)

    x = torch.tensor([[1.0, 0.0]])
    clever_q(recording, x, 2, n_batches=10, batch_size=32, radius=0.5, chunk_points=32)
    points = torch.cat(seen)
    assert len(seen) == 10 and points.shape == (320, 2)
    assert torch.unique(points, dim=0).shape[0] == 320  # every batch drawn afresh, no shared pool
    assert float(torch.linalg.vector_norm(points - x, dim=1).max()) <= 0.5 + 1e-6


@pytest.mark.parametrize("p", [2.0, math.inf, 1.0])
def test_ball_samples_are_uniform(p):
    # uniform in a d-dim l_p ball <=> (||x||_p / R)^d ~ U(0, 1), the ball's volume scaling
    dim, radius = 5, 2.0
    x = sample_ball(np.random.default_rng(0), 4000, dim, p, radius)
    norms = np.linalg.norm(x, ord=p, axis=1)
    assert norms.max() <= radius * (1 + 1e-12)
    assert stats.kstest((norms / radius) ** dim, "uniform").pvalue > 0.01
    # symmetric: each coordinate has mean ~0 and no preferred sign
    assert np.all(np.abs(x.mean(axis=0)) < 0.1 * radius)


def test_ties_score_zero_and_constant_margin_scores_radius():
    def tied(y):
        return torch.zeros(len(y), 3) + 0.0 * y.sum(1, keepdim=True)

    def constant(y):  # margin 1 that no perturbation can change: L = 0
        return torch.tensor([1.0, 0.0]).expand(len(y), 2) + 0.0 * y.sum(1, keepdim=True)

    x = torch.zeros(4, 3)
    assert np.all(clever_q(tied, x, 2, n_batches=3, batch_size=4).scores == 0.0)
    result = clever_q(constant, x, 2, n_batches=3, batch_size=4, radius=0.7)
    np.testing.assert_array_equal(result.scores, 0.7)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_weibull_location_recovers_the_end_point(seed):
    maxima = stats.weibull_max(c=3.0, loc=2.0, scale=0.5).rvs(size=200, random_state=np.random.default_rng(seed))
    end = reverse_weibull_location(maxima)
    assert end.status == "fit" and end.shape == pytest.approx(3.0, rel=0.3)
    assert maxima.max() <= end.location == pytest.approx(2.0, rel=0.05)


def test_weibull_special_cases():
    assert reverse_weibull_location(np.full(10, 3.25))[::2] == (3.25, "constant")  # no fit
    assert reverse_weibull_location(np.zeros(10))[::2] == (0.0, "zero")


@pytest.mark.parametrize(
    ("fitted", "status"),
    [((1.0, 0.5, 1.0), "below-max"), ((2.0, float("nan"), 1.0), "below-max"), ((5e6, 4e4, 4e4), "unbounded")],
)
def test_untrustworthy_fits_fall_back_to_the_observed_maximum(monkeypatch, fitted, status):
    monkeypatch.setattr(stats.weibull_max, "fit", lambda *args, **kwargs: fitted)
    maxima = np.array([0.7, 0.9, 1.0, 0.8])
    assert reverse_weibull_location(maxima)[::2] == (1.0, status)


def test_result_records_parameters_and_serialises():
    net = small_mlp()
    result = clever_q(net, np.zeros((3, 8)), "inf", n_batches=4, batch_size=8, radius=0.25, seed=7)
    d = result.to_dict()
    json.dumps(d, allow_nan=False)
    assert d["params"] == {
        "norm": "inf",
        "n_batches": 4,
        "batch_size": 8,
        "radius": 0.25,
        "seed": 7,
        "clip": None,
        "scale": None,
    }
    assert d["n_states"] == 3 and len(d["scores"]) == 3
    assert d["clever_q"]["method"] == "t"


def test_clip_keeps_samples_in_the_valid_box():
    seen = []

    def recording(y):
        if y.requires_grad:
            seen.append(y.detach())
        return torch.stack([y.sum(1), -y.sum(1)], 1)

    clever_q(recording, torch.full((1, 4), 0.95), "inf", n_batches=3, batch_size=50, radius=0.2, clip=(0.0, 1.0))
    points = torch.cat(seen)
    assert float(points.max()) <= 1.0 and float(points.min()) >= 0.75 - 1e-6


@pytest.mark.parametrize(
    "kwargs",
    [
        {"norm": 3},
        {"norm": "l7"},
        {"scale": [1.0, 2.0]},
        {"scale": 0.0},
        {"radius": 0.0},
        {"n_batches": 2},
        {"batch_size": 0},
        {"clip": (1.0, 0.0)},
        {"seed": -1},
    ],
)
def test_bad_parameters_raise_config_error(kwargs):
    args = {"norm": 2, **kwargs}
    norm = args.pop("norm")
    with pytest.raises(ConfigError):
        clever_q(small_mlp(), np.zeros((2, 8)), norm, **args)


def test_q_fn_with_wrong_output_shape_is_reported():
    with pytest.raises(ConfigError, match="Q-values"):
        clever_q(lambda x: x.sum(1), np.zeros((2, 3)), 2, n_batches=3, batch_size=2)
