"""CLEVER-Q: an extreme-value estimate of how far a state can move before the greedy action changes.

Section 3.5 and Theorem 1 of the paper (proof in appendix A), extending CLEVER
(Weng et al., 2018) from classifiers to Q-networks. For a state ``x`` let
``A* = argmax_a Q(x, a)`` and, for every other action ``a``,

    g_a(y) = Q(y, a_hat) - Q(y, a)           (a_hat: the first action of A*)

If ``L_q^a`` bounds ``||grad g_a||_q`` on the ``l_p`` ball of radius ``R``
around ``x`` (``1/p + 1/q = 1``), no perturbation with ``||delta||_p <= beta_L``
changes the greedy action, where (Eq. 4)

    beta_L = min_{a not in A*} g_a(x) / L_q^a.

``L_q^a`` is unknown; as in CLEVER it is estimated by extreme value theory:
draw ``N_b`` batches of ``N_s`` points uniformly from the ball, take the
largest dual-norm gradient of each batch, fit a reverse Weibull distribution to
the ``N_b`` maxima and use its location (the distribution's finite right end
point) as the estimate. The CLEVER-Q score of a state is ``min(beta_L, R)``:
the bound says nothing beyond the ball the constant was estimated on.

Two departures from a bare fit keep the score from resting on optimizer
noise (see :func:`reverse_weibull_location`): ``L`` is never taken below the
largest gradient norm actually observed, and a fit that follows the Gumbel
limit (no finite end point) falls back to that observed maximum. Both are
counted in :attr:`CleverQResult.fit_status`. Unlike IBM ART's ``clever_u``,
which draws every batch from one resampled pool, every batch here is drawn
afresh, as in the CLEVER paper. CLEVER-Q is an estimate, not a certificate.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Literal, NamedTuple

import numpy as np
from numpy.typing import ArrayLike

if TYPE_CHECKING:
    import torch

from resilbench.errors import ConfigError
from resilbench.metrics.intervals import Estimate, IntervalMethod, check_confidence, finite_or_none, mean_interval

NormSpec = Literal[1, 2, "inf"] | float | str

#: dual exponent q of each supported p (1/p + 1/q = 1)
_DUAL = {1.0: math.inf, 2.0: 2.0, math.inf: 1.0}

#: input elements per forward/backward pass when ``chunk_points`` is not given (bounds memory)
_CHUNK_ELEMENTS = 2**20

#: relative spread of the batch maxima under which the Weibull fit is skipped (see reverse_weibull_location)
_DEGENERATE_SPREAD = 1e-6

#: reverse-Weibull shape above which a fit is taken to follow the Gumbel limit (no finite end point)
_GUMBEL_SHAPE = 1e3


def parse_norm(norm: NormSpec) -> float:
    """``1``, ``2`` or ``"inf"`` (also ``math.inf``, ``"1"``, ``"2"``) as the float ``p``."""
    if isinstance(norm, str):
        key = norm.strip().lower()
        table = {"1": 1.0, "l1": 1.0, "2": 2.0, "l2": 2.0, "inf": math.inf, "linf": math.inf}
        if key in table:
            return table[key]
    elif isinstance(norm, (int, float)) and not isinstance(norm, bool) and float(norm) in _DUAL:
        return float(norm)
    raise ConfigError(f"unsupported norm {norm!r}: CLEVER-Q supports p = 1, 2 or 'inf'")


def norm_name(p: float) -> str:
    return "inf" if math.isinf(p) else str(int(p))


def sample_ball(rng: np.random.Generator, n: int, dim: int, p: float, radius: float) -> np.ndarray:
    """``n`` points drawn uniformly from the ``l_p`` ball of radius ``radius`` around 0 in ``R^dim``.

    - ``p=2``: a Gaussian direction scaled to radius ``R * U^(1/dim)`` (the
      radial law of a uniform point in a ``dim``-ball);
    - ``p=inf``: uniform in the cube ``[-R, R]^dim``;
    - ``p=1``: ``(E_1..E_dim) / (E_1 + .. + E_{dim+1})`` with ``E_i ~ Exp(1)``
      is uniform on the corner simplex; random signs make it uniform in the ball.
    """
    if p == 2.0:
        direction = rng.standard_normal((n, dim))
        direction /= np.linalg.norm(direction, axis=1, keepdims=True)
        r = radius * rng.random(n) ** (1.0 / dim)
        return direction * r[:, None]
    if math.isinf(p):
        return rng.uniform(-radius, radius, size=(n, dim))
    if p == 1.0:
        e = rng.standard_exponential((n, dim + 1))
        corner = e[:, :dim] / e.sum(axis=1, keepdims=True)
        signs = rng.integers(0, 2, size=(n, dim)) * 2 - 1
        return radius * corner * signs
    raise ConfigError(f"cannot sample an l_{p} ball")


class EndPoint(NamedTuple):
    """The estimated right end point of a distribution of batch maxima and how it was obtained."""

    location: float
    #: fitted reverse-Weibull shape c (NaN when no fit was made)
    shape: float
    #: "fit", "constant", "zero", "below-max" or "unbounded" (see reverse_weibull_location)
    status: str


def reverse_weibull_location(maxima: ArrayLike) -> EndPoint:
    """Estimate the right end point of the distribution of batch maxima by a reverse Weibull fit.

    Fits ``scipy.stats.weibull_max`` (the reverse Weibull, support ``x <= loc``)
    by maximum likelihood with scipy's Nelder-Mead (``optimize.fmin``) from
    shape 1, ``loc`` just above the largest maximum and a scale of the maxima's
    range, and returns the fitted location (``status="fit"``). The data are
    divided by their largest value first (the family is closed under scaling),
    so the fit is the same for gradients of any size.

    Special cases:

    - ``"zero"``: all maxima are 0 (the sampled gradients vanish): location 0;
    - ``"constant"``: the maxima agree up to a relative 1e-6 (e.g. ``g_a`` linear
      on the ball, where every gradient is the same): no fit, location = that value;
    - ``"below-max"``: the fitted location is below the largest observed maximum
      (or not finite): the largest observed maximum is used. Every sample lies
      in the ball, so the local Lipschitz constant is at least that large;
    - ``"unbounded"``: the fitted shape exceeds 1e3. The maxima are then better
      described by the Gumbel limit (c -> inf), which has no finite end point:
      the likelihood keeps rising as shape, location and scale grow together, and
      the returned location is wherever the optimizer stopped (we saw values
      1e6 times the observed maximum). The largest observed maximum is used, as
      for "below-max". It is common for piecewise-linear (ReLU) networks, whose
      largest gradients sit in small linear regions that few batches hit
      (20-33 % of fits on a random 16-64-64-2 ReLU MLP, with 256 or 1024
      samples per batch alike).
    """
    from scipy import stats

    m = np.asarray(maxima, dtype=np.float64)
    top = float(m.max())
    if top <= 0.0:
        return EndPoint(0.0, math.nan, "zero")
    z = m / top
    spread = 1.0 - float(z.min())
    if spread <= _DEGENERATE_SPREAD:
        return EndPoint(top, math.nan, "constant")
    with warnings.catch_warnings():
        # the likelihood is flat or unbounded in parts of the search space; scipy warns there
        warnings.simplefilter("ignore", RuntimeWarning)
        shape, loc, _ = stats.weibull_max.fit(z, 1.0, loc=1.0 + 0.01 * spread, scale=spread)
    shape, location = float(shape), float(loc) * top
    if shape > _GUMBEL_SHAPE:
        return EndPoint(top, shape, "unbounded")
    if not math.isfinite(location) or location < top:
        return EndPoint(top, shape, "below-max")
    return EndPoint(location, shape, "fit")


FIT_STATUSES = ("fit", "constant", "zero", "below-max", "unbounded")


@dataclass(frozen=True)
class CleverQResult:
    """CLEVER-Q scores of a set of states and the parameters that produced them."""

    #: (N,) min(beta_L, R) per state (Eq. 4); 0 where every action is greedy
    scores: np.ndarray
    #: mean score over the states with its confidence interval
    mean: Estimate
    norm: str
    n_batches: int
    batch_size: int
    radius: float
    seed: int
    clip: tuple[float, float] | None
    #: the ``scale`` argument as given (None: perturbations in the state's own units)
    scale: float | list[Any] | None
    #: (N,) a_hat, the first greedy action of each state
    greedy_actions: np.ndarray
    #: (N, A) g_a(x) = Q(x, a_hat) - Q(x, a); 0 for greedy actions
    margins: np.ndarray
    #: (N, A) estimated L_q^a; NaN for greedy actions and states whose actions all tie
    lipschitz: np.ndarray
    #: how each (state, action) end point was obtained: {status: count}, see reverse_weibull_location
    fit_status: dict[str, int]

    def to_dict(self) -> dict[str, Any]:
        return {
            "clever_q": self.mean.to_dict(),
            "scores": [finite_or_none(s) for s in self.scores],
            "params": {
                "norm": self.norm,
                "n_batches": self.n_batches,
                "batch_size": self.batch_size,
                "radius": self.radius,
                "seed": self.seed,
                "clip": list(self.clip) if self.clip is not None else None,
                "scale": self.scale,
            },
            "n_states": int(self.scores.size),
            "fit_status": dict(self.fit_status),
        }


def _as_states(states: ArrayLike | torch.Tensor) -> torch.Tensor:
    import torch

    if isinstance(states, torch.Tensor):
        x = states.detach()
        return x if x.is_floating_point() else x.float()
    return torch.as_tensor(np.asarray(states), dtype=torch.get_default_dtype())


def _forward(q_fn: Callable[[torch.Tensor], torch.Tensor], x: torch.Tensor, chunk: int) -> np.ndarray:
    import torch

    with torch.no_grad():
        parts = [q_fn(x[i : i + chunk]) for i in range(0, len(x), chunk)]
    q = torch.cat(parts).double().cpu().numpy()
    if q.ndim != 2 or q.shape[0] != len(x):
        raise ConfigError(
            f"q_fn must map states (n, ...) to Q-values (n, A); got shape {tuple(q.shape)} for n={len(x)}"
        )
    return q


def _in_scaled_units(
    q_fn: Callable[[torch.Tensor], torch.Tensor], scale: torch.Tensor
) -> Callable[[torch.Tensor], torch.Tensor]:
    """``u -> q_fn(scale * u)``: Q as a function of the state in units of ``scale``."""
    import torch

    return lambda u: q_fn(u * scale)


def _gradient_norms(
    q_fn: Callable[[torch.Tensor], torch.Tensor],
    points: torch.Tensor,
    ref: torch.Tensor,
    actions: list[int],
    num_actions: int,
    q: float,
) -> torch.Tensor:
    """``||grad_y g_a(y)||_q`` for every point and every action in ``actions``; (k, A), zeros elsewhere.

    ``g_a`` of each row only depends on that row's input, so the gradient of
    the batch sum is the batch of per-row gradients: one backward per action.
    """
    import torch

    out = torch.zeros(len(points), num_actions, dtype=torch.float64)
    y = points.requires_grad_(True)
    with torch.enable_grad():
        qv = q_fn(y)
        q_ref = qv.gather(1, ref[:, None]).squeeze(1)
        for j, a in enumerate(actions):
            g = (q_ref - qv[:, a]).sum()
            if not g.requires_grad:  # Q does not depend on the input at all
                continue
            (grad,) = torch.autograd.grad(g, y, retain_graph=j < len(actions) - 1, allow_unused=True)
            if grad is not None:
                out[:, a] = torch.linalg.vector_norm(grad.flatten(1), ord=q, dim=1).double().cpu()
    return out


def _gradient_maxima(
    q_fn: Callable[[torch.Tensor], torch.Tensor],
    x: torch.Tensor,
    q0: np.ndarray,
    p: float,
    n_batches: int,
    batch_size: int,
    radius: float,
    seed: int,
    bounds: tuple[np.ndarray, np.ndarray] | None,
    chunk_points: int | None,
) -> np.ndarray:
    """``maxima[i, b, a]``: the largest ``||grad g_a||_q`` over batch ``b`` of fresh samples around state ``i``.

    Work is split into units of one batch of one state; units are evaluated
    several at a time (``chunk_points`` points per pass) but each is drawn in a
    fixed order from its state's own generator, so chunking changes no sample.
    States whose actions all tie are skipped (their score is 0). ``bounds``:
    per-element ``(low, high)`` arrays the samples are clipped into.
    """
    import torch

    n_states, state_shape = len(x), tuple(x.shape[1:])
    dim = math.prod(state_shape)
    if chunk_points is None:
        chunk_points = max(batch_size, _CHUNK_ELEMENTS // dim)
    units_per_chunk = max(1, chunk_points // batch_size)
    num_actions = q0.shape[1]
    greedy = q0 == q0.max(axis=1, keepdims=True)
    ref = q0.argmax(axis=1)
    active = np.flatnonzero(~greedy.all(axis=1))

    maxima = np.zeros((n_states, n_batches, num_actions))
    flat_x = x.reshape(n_states, dim).double().cpu().numpy()
    rngs = {int(i): np.random.default_rng([seed, int(i)]) for i in active}
    units = [(int(i), b) for i in active for b in range(n_batches)]
    for start in range(0, len(units), units_per_chunk):
        chunk = units[start : start + units_per_chunk]
        points = np.concatenate([flat_x[i] + sample_ball(rngs[i], batch_size, dim, p, radius) for i, _ in chunk])
        if bounds is not None:
            np.clip(points, bounds[0].reshape(-1), bounds[1].reshape(-1), out=points)
        rows = np.array([i for i, _ in chunk])
        needed = np.flatnonzero(~greedy[rows].all(axis=0)).tolist()  # actions that are not greedy somewhere
        y = torch.as_tensor(points, dtype=x.dtype, device=x.device).reshape(-1, *state_shape)
        ref_t = torch.as_tensor(np.repeat(ref[rows], batch_size), device=x.device)
        norms = _gradient_norms(q_fn, y, ref_t, needed, num_actions, _DUAL[p]).numpy()
        batch_max = norms.reshape(len(chunk), batch_size, num_actions).max(axis=1)
        for (i, b), m in zip(chunk, batch_max, strict=True):
            maxima[i, b] = m
    return maxima


def clever_q(
    q_fn: Callable[[torch.Tensor], torch.Tensor],
    states: ArrayLike | torch.Tensor,
    norm: NormSpec = 2,
    *,
    n_batches: int = 100,
    batch_size: int = 256,
    radius: float = 1.0,
    seed: int = 0,
    clip: tuple[float, float] | None = None,
    scale: float | ArrayLike | None = None,
    confidence: float = 0.95,
    interval: IntervalMethod = "t",
    chunk_points: int | None = None,
    num_threads: int | None = 1,
) -> CleverQResult:
    """CLEVER-Q score of each state (Theorem 1, Eq. 4, Section 3.5) and their mean with a CI.

    Args:
        q_fn: maps a float tensor of states ``(n, *state_shape)`` to Q-values
            ``(n, A)``, differentiably, treating rows independently (put a
            module in eval mode: no dropout or batch statistics).
        states: ``(N, *state_shape)`` clean states to score (the paper scores
            recorded clean states ``S_C``). A tensor keeps its dtype and device.
        norm: ``p`` of the perturbation ball: 1, 2 or ``"inf"``. Gradients are
            measured in the dual norm ``q`` (2 -> 2, inf -> 1, 1 -> inf). The
            paper's Table 1 uses ``l_2`` for Gaussian and ``l_inf`` for
            adversarial interference.
        n_batches: ``N_b``, number of batch maxima the Weibull is fitted to.
        batch_size: ``N_s``, points per batch. Every batch is drawn afresh.
        radius: ``R``, the ball radius, in the units of the state. The score
            never exceeds ``R``, and ``L_q^a`` is estimated over this ball, so
            pick ``R`` at least as large as the perturbations of interest
            (e.g. a few times the calibrated noise norm) and report it; scores
            with different ``R`` are not comparable.
        seed: state ``i`` samples from ``numpy.random.default_rng([seed, i])``,
            so a score does not depend on the other states or on chunking.
        clip: optional ``(low, high)`` box of valid states (e.g. pixels in
            [0, 1]); sampled points are clipped into it, as in CLEVER.
        scale: optional positive scale of the state, a scalar or an array
            broadcastable to ``state_shape`` (e.g. the calibrated per-dimension
            standard deviation). Perturbations, ``R`` and the scores are then
            measured in units of ``scale``: the ball is ``{x + scale * u :
            ||u||_p <= R}``, which keeps one ``R`` meaningful for dimensions of
            very different spread (CartPole's angle and cart velocity).
        confidence, interval: the interval of the mean over states (states are
            treated as independent items; for an interval over training seeds,
            average per seed and use :mod:`resilbench.metrics.aggregate`).
        chunk_points: points per forward/backward pass (default: about 2^20
            input elements per pass, at least one batch).
        num_threads: torch CPU threads while scoring, restored afterwards. One
            is fastest for small MLPs (thread start-up dominates their tiny
            kernels, badly so on a busy machine); ``None`` keeps torch's
            setting, better for large convolutional networks.

    States whose actions all tie score 0: any perturbation may change the argmax.
    A constant ``g_a`` (``L = 0``) imposes no limit, so the score is ``R``.
    """
    import torch

    p = parse_norm(norm)
    if n_batches < 3:
        raise ConfigError(f"n_batches must be >= 3 to fit a 3-parameter Weibull, got {n_batches}")
    if batch_size < 1:
        raise ConfigError(f"batch_size must be >= 1, got {batch_size}")
    if not (radius > 0 and math.isfinite(radius)):
        raise ConfigError(f"radius must be a positive number, got {radius}")
    if seed < 0:
        raise ConfigError(f"seed must be >= 0, got {seed}")
    if clip is not None and not clip[0] < clip[1]:
        raise ConfigError(f"clip must be (low, high) with low < high, got {clip}")
    check_confidence(confidence)
    if num_threads is not None and num_threads < 1:
        raise ConfigError(f"num_threads must be >= 1 or None, got {num_threads}")
    if chunk_points is not None and chunk_points < 1:
        raise ConfigError(f"chunk_points must be >= 1, got {chunk_points}")

    x = _as_states(states)
    if x.ndim < 2 or len(x) == 0:
        raise ConfigError(f"states must have shape (N, *state_shape) with N >= 1, got {tuple(x.shape)}")
    bounds = None if clip is None else (np.full(x.shape[1:], float(clip[0])), np.full(x.shape[1:], float(clip[1])))
    if scale is not None:
        # score Q(scale * u) at u = x / scale: the theorem holds in the scaled coordinates u
        try:
            s = np.broadcast_to(np.asarray(scale, dtype=np.float64), x.shape[1:]).copy()
        except ValueError:
            raise ConfigError(
                f"scale of shape {np.shape(scale)} does not broadcast to states {tuple(x.shape[1:])}"
            ) from None
        if not np.all(np.isfinite(s) & (s > 0)):
            raise ConfigError("scale must be positive and finite")
        s_t = torch.as_tensor(s, dtype=x.dtype, device=x.device)
        q_fn = _in_scaled_units(q_fn, s_t)
        x = x / s_t
        if bounds is not None:
            bounds = (bounds[0] / s, bounds[1] / s)
    threads = torch.get_num_threads()
    if num_threads is not None:
        torch.set_num_threads(num_threads)
    try:
        q0 = _forward(q_fn, x, max(1, _CHUNK_ELEMENTS // math.prod(x.shape[1:])))
        maxima = _gradient_maxima(q_fn, x, q0, p, n_batches, batch_size, radius, seed, bounds, chunk_points)
    finally:
        torch.set_num_threads(threads)

    n_states, num_actions = q0.shape
    best = q0.max(axis=1)
    greedy = q0 == best[:, None]
    margins = best[:, None] - q0
    active = np.flatnonzero(~greedy.all(axis=1))
    lipschitz = np.full((n_states, num_actions), np.nan)
    scores = np.zeros(n_states)
    fit_status = dict.fromkeys(FIT_STATUSES, 0)
    for i in active:
        ratios = []
        for a in np.flatnonzero(~greedy[i]):
            end = reverse_weibull_location(maxima[i, :, a])
            fit_status[end.status] += 1
            lipschitz[i, a] = end.location
            ratios.append(margins[i, a] / end.location if end.location > 0 else math.inf)
        scores[i] = min(min(ratios), radius)

    return CleverQResult(
        scores=scores,
        mean=mean_interval(scores, confidence=confidence, method=interval, seed=seed),
        norm=norm_name(p),
        n_batches=n_batches,
        batch_size=batch_size,
        radius=float(radius),
        seed=seed,
        clip=(float(clip[0]), float(clip[1])) if clip is not None else None,
        scale=None if scale is None else np.asarray(scale, dtype=np.float64).tolist(),
        greedy_actions=q0.argmax(axis=1),
        margins=margins,
        lipschitz=lipschitz,
        fit_status=fit_status,
    )
