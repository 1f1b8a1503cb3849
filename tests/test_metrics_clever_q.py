"""CLEVER-Q (Theorem 1, Eq. 4) against closed forms, and its sampling and fitting pieces."""

from __future__ import annotations

import importlib
import json
import math
import warnings

import numpy as np
import pytest
import torch
from scipy import optimize, stats

from resilbench.errors import ConfigError
from resilbench.metrics.clever_q import (
    EndPoint,
    clever_q,
    clever_q_batched,
    reverse_weibull_location,
    reverse_weibull_locations,
    sample_ball,
)

#: the module (``resilbench.metrics.clever_q`` is the function once the package is imported)
cq = importlib.import_module("resilbench.metrics.clever_q")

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
    monkeypatch.setattr(cq, "_fit_reverse_weibull", lambda data, start: np.tile(fitted, (len(data), 1)))
    maxima = np.array([0.7, 0.9, 1.0, 0.8])
    assert reverse_weibull_location(maxima)[::2] == (1.0, status)
    together = reverse_weibull_locations(np.stack([maxima, 2 * maxima]))
    assert [end[::2] for end in together] == [(1.0, status), (2.0, status)]


def _scipy_fit(z: np.ndarray, flags: set[int] | None = None) -> tuple[float, float, float]:
    """The fit exactly as reverse_weibull_location made it before it was vectorised.

    ``flags`` collects scipy's fmin warnflags (0: converged, 1: evaluation budget spent).
    """

    def recording_fmin(func, x0, args=(), disp=0):
        xopt, *_, warnflag = optimize.fmin(func, x0, args, disp=0, full_output=True)
        if flags is not None:
            flags.add(warnflag)
        return xopt

    spread = 1.0 - float(z.min())
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        return stats.weibull_max.fit(z, 1.0, loc=1.0 + 0.01 * spread, scale=spread, optimizer=recording_fmin)


def realistic_maxima(monkeypatch) -> np.ndarray:
    """Sets of 50 batch maxima: gradient norms of a ReLU MLP and a CartPole DQN (l2 and l_inf), and synthetic sets."""
    from resilbench.agents.factory import make_agent

    captured = []
    real = cq.reverse_weibull_locations

    def capture(m):
        captured.append(np.array(m))
        return real(m)

    monkeypatch.setattr(cq, "reverse_weibull_locations", capture)
    torch.manual_seed(0)
    net = torch.nn.Sequential(
        torch.nn.Linear(16, 64), torch.nn.ReLU(), torch.nn.Linear(64, 64), torch.nn.ReLU(), torch.nn.Linear(64, 2)
    ).eval()
    states = torch.randn(12, 16, generator=torch.Generator().manual_seed(0))
    agent = make_agent("dqn", "cartpole-v0", [0])
    frames = np.random.default_rng(1).normal(0.0, 0.5, (8, 4, 4)).astype(np.float32)
    for norm in (2, "inf"):
        clever_q(net, states, norm, n_batches=50, batch_size=64, radius=1.0)
        clever_q(lambda x: agent.q_values(x[None], None, members=[0])[0], frames, norm, n_batches=50, batch_size=64)
    rng = np.random.default_rng(0)
    synthetic = [
        *(stats.weibull_max(c=rng.uniform(0.5, 8), loc=2.0, scale=rng.uniform(0.05, 2)).rvs(50, random_state=rng)
          for _ in range(20)),
        *(rng.standard_normal((50, 64)).max(axis=1) + 5 for _ in range(20)),  # Gumbel domain: the fit runs away
        *(rng.random((50, 64)).max(axis=1) for _ in range(10)),  # uniform maxima: shape 1
        *(rng.choice(rng.random(3) + 1, 50) for _ in range(10)),  # a few distinct values, as ReLU nets give
    ]
    return np.concatenate([*captured, np.array(synthetic)])


def test_vectorised_fit_is_scipys_fit_bit_for_bit(monkeypatch):
    maxima = realistic_maxima(monkeypatch)
    z = maxima / maxima.max(axis=1, keepdims=True)
    spread = 1.0 - z.min(axis=1)
    start = np.stack([np.ones(len(z)), 1.0 + 0.01 * spread, spread], axis=1)
    ours = cq._fit_reverse_weibull(z, start)
    flags: set[int] = set()
    reference = np.array([_scipy_fit(row, flags) for row in z])
    np.testing.assert_array_equal(ours, reference)
    # the sets reach both ends of scipy's Nelder-Mead: converged fits and fits stopped by its evaluation budget
    assert {0, 1} <= flags
    # and the guards see both fits and runaway (Gumbel) fits
    statuses = {end.status for end in reverse_weibull_locations(maxima)}
    assert {"fit", "unbounded"} <= statuses


def test_locations_of_many_sets_are_those_of_each_set(monkeypatch):
    maxima = realistic_maxima(monkeypatch)[::3]
    rows = np.concatenate([maxima, np.zeros((1, 50)), np.full((1, 50), 0.5)])
    together = reverse_weibull_locations(rows)
    for row, end in zip(rows, together, strict=True):
        alone = reverse_weibull_location(row)
        assert end[::2] == alone[::2]
        assert end.shape == alone.shape or (math.isnan(end.shape) and math.isnan(alone.shape))
    assert together[-2][::2] == (0.0, "zero") and together[-1][::2] == (0.5, "constant")
    assert isinstance(together[0], EndPoint)


@pytest.mark.parametrize("n", [1, 7, 8, 50, 128, 129, 300])
def test_sums_of_kept_values_round_as_numpy(n):
    rng = np.random.default_rng(n)
    values = rng.standard_normal((400, n)) * 10.0 ** rng.uniform(-8, 8, (400, 1))
    keep = rng.random((400, n)) < rng.uniform(0, 1, (400, 1))
    expected = np.array([np.sum(v[k]) for v, k in zip(values, keep, strict=True)])
    np.testing.assert_array_equal(cq._sums_of_kept(values, keep), expected)


def _restore_streams(agent, saved) -> None:
    for name, stream in getattr(agent, "streams", {}).items():
        stream.counter = saved[name].copy()


@pytest.mark.parametrize(("agent_id", "chunk_points"), [("dqn", 5 * 8 * 3), ("ciq", 5 * 8 * 3), ("ciq", 16)])
def test_scoring_members_together_gives_each_what_it_gets_alone(agent_id, chunk_points):
    # CIQ samples its labels per evaluated row from each member's stream: the streams must end where they would
    from resilbench.agents.factory import make_agent

    agent = make_agent(agent_id, "cartpole-v0", [3, 4, 5])
    states = np.random.default_rng(0).normal(0.0, 0.5, (6, 4, 4)).astype(np.float32)
    kwargs = {"n_batches": 6, "batch_size": 8, "radius": 1.0, "seed": 2}
    saved = {name: s.counter.copy() for name, s in getattr(agent, "streams", {}).items()}
    alone = []
    for norm in ("2", "inf"):
        for k in range(3):
            alone.append(clever_q(lambda x, k=k: agent.q_values(x[None], None, members=[k])[0], states, norm, **kwargs))
    after_alone = {name: s.counter.copy() for name, s in getattr(agent, "streams", {}).items()}
    _restore_streams(agent, saved)
    together = []  # chunk_points 120: passes that split a state's batches; 16: two members per pass
    for norm in ("2", "inf"):
        together += clever_q_batched(lambda y, m: agent.q_values(y, None, members=m), states, norm, n_models=3,
                                     chunk_points=chunk_points, **kwargs)
    for a, b in zip(alone, together, strict=True):
        np.testing.assert_array_equal(a.scores, b.scores)
        np.testing.assert_array_equal(a.lipschitz, b.lipschitz)
        np.testing.assert_array_equal(a.margins, b.margins)
        assert a.fit_status == b.fit_status and a.mean == b.mean and a.to_dict() == b.to_dict()
    assert len({float(r.mean.value) for r in together}) > 1  # the members differ, so mixing them up would show
    for name, s in getattr(agent, "streams", {}).items():
        np.testing.assert_array_equal(s.counter, after_alone[name])


def test_pixel_members_together_give_each_what_it_gets_alone():
    # CIQ's per-frame convolutions round differently with more members or rows per pass: with the default chunks a
    # pixel pass holds one model, and the clean-state pass runs per model, so each member still gets its own result
    from resilbench.agents.factory import make_agent

    agent = make_agent("ciq", "pixel-cartpole-v0", [0, 1])
    states = np.random.default_rng(0).integers(0, 256, (3, 4, *agent.frame_shape)).astype(np.float32)
    kwargs = {"n_batches": 3, "batch_size": 4, "radius": 0.05, "seed": 0, "scale": 255.0}
    saved = {name: s.counter.copy() for name, s in agent.streams.items()}
    alone = [clever_q(lambda x, k=k: agent.q_values(x[None], None, members=[k])[0], states, "inf", **kwargs)
             for k in range(2)]
    _restore_streams(agent, saved)
    together = clever_q_batched(lambda y, m: agent.q_values(y, None, members=m), states, "inf", n_models=2, **kwargs)
    for a, b in zip(alone, together, strict=True):
        np.testing.assert_array_equal(a.margins, b.margins)
        np.testing.assert_array_equal(a.lipschitz, b.lipschitz)
        np.testing.assert_array_equal(a.scores, b.scores)


def test_models_that_tie_on_different_states_evaluate_what_they_would_alone():
    # model 1 has no bias, so at the zero state its actions tie and that state is skipped for it, but not for model 0
    gen = torch.Generator().manual_seed(5)
    weight, bias = torch.randn(2, 3, 4, generator=gen), torch.tensor([[0.5, 0.0, -0.5], [0.0, 0.0, 0.0]])
    curvature = torch.tensor([[0.3, -0.2, 0.1], [0.2, 0.4, -0.3]])
    rows_seen: list[tuple[int, int]] = []

    def q_fn(y, models):
        idx = torch.as_tensor(models)
        if y.requires_grad:
            rows_seen.extend((m, y.shape[1]) for m in models)
        linear = torch.einsum("snd,sad->sna", y, weight[idx]) + bias[idx][:, None]
        return linear + curvature[idx][:, None] * (y**2).sum(-1, keepdim=True)

    states = torch.cat([torch.zeros(1, 4), torch.randn(4, 4, generator=gen)])
    kwargs = {"n_batches": 5, "batch_size": 16, "radius": 0.5, "seed": 1}
    together = clever_q_batched(q_fn, states, "inf", n_models=2, **kwargs)
    seen_together = sorted(rows_seen)
    rows_seen.clear()
    alone = [clever_q(lambda x, k=k: q_fn(x[None], [k])[0], states, "inf", **kwargs) for k in range(2)]
    assert sorted(rows_seen) == seen_together  # each model evaluated exactly the points it evaluates alone
    assert together[1].scores[0] == 0.0 and together[0].scores[0] > 0.0
    for a, b in zip(alone, together, strict=True):  # einsum is not the agents' layers: allow for its rounding
        np.testing.assert_allclose(a.scores, b.scores, rtol=1e-6)
        assert a.fit_status == b.fit_status


def test_batched_q_fn_with_wrong_output_shape_is_reported():
    with pytest.raises(ConfigError, match="S' models"):
        clever_q_batched(lambda y, m: y.sum(-1), np.zeros((2, 3)), 2, n_models=2, n_batches=3, batch_size=2)
    with pytest.raises(ConfigError, match="n_models"):
        clever_q_batched(lambda y, m: y, np.zeros((2, 3)), 2, n_models=0)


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
