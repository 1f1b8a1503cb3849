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

The fits are scipy's ``weibull_max.fit``, computed for many sets of maxima at
once (:func:`reverse_weibull_locations`): the same Nelder-Mead steps on the
same penalized likelihood, vectorised over the sets, so every fit returns what
scipy returns for that set, bit for bit, in a fraction of the time.
:func:`clever_q_batched` scores several models together (the members of a
batched agent): they share the samples, their gradients come from one batched
pass, and each model gets exactly the result :func:`clever_q` gives it alone.
"""

from __future__ import annotations

import math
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

#: input elements per forward/backward pass (all models together) when ``chunk_points`` is not given: bounds
#: memory, and keeps a small network's activations in cache (2^17 scored CartPole agents fastest, 2^20 took 1.2-1.7x)
_CHUNK_ELEMENTS = 2**17

#: input elements per pass of the gradient-free forward pass at the clean states
_FORWARD_ELEMENTS = 2**20

#: relative spread of the batch maxima under which the Weibull fit is skipped (see reverse_weibull_location)
_DEGENERATE_SPREAD = 1e-6

#: reverse-Weibull shape above which a fit is taken to follow the Gumbel limit (no finite end point)
_GUMBEL_SHAPE = 1e3

#: log of the largest float: scipy.stats' fit adds 100 times this per sample outside the support (or of
#: non-finite log-density)
_LOGXMAX = np.log(np.finfo(np.float64).max)

#: scipy.optimize.fmin's Nelder-Mead: tolerances on the vertices and on the function values, ...
_NM_XATOL = 1e-4
_NM_FATOL = 1e-4
#: ... reflection, expansion, contraction and shrink coefficients, ...
_NM_RHO, _NM_CHI, _NM_PSI, _NM_SIGMA = 1, 2, 0.5, 0.5
#: ... and the relative step (absolute for a zero coordinate) of the initial simplex
_NM_NONZDELT, _NM_ZDELT = 0.05, 0.00025

#: ``q_fn`` of :func:`clever_q_batched`: states ``(S', n, *state_shape)`` of models ``models`` -> ``(S', n, A)``
BatchedQFn = Callable[["torch.Tensor", list[int]], "torch.Tensor"]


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


def _pairwise_sum(a: np.ndarray) -> np.ndarray:
    """``np.sum`` of every row of ``a`` ``(k, n)``, rounded exactly as numpy rounds the sum of a 1-D array.

    numpy sums a contiguous float array pairwise: fewer than 8 values one by
    one from 0; up to 128 in 8 interleaved partial sums, combined as a tree,
    then the rest one by one; longer arrays split in two (the first part a
    multiple of 8 long), each half summed so.
    """
    k, n = a.shape
    if n < 8:
        total = np.zeros(k)
        for i in range(n):
            total += a[:, i]
        return total
    if n <= 128:
        r = a[:, :8].copy()
        end = n - n % 8
        for i in range(8, end, 8):
            r += a[:, i : i + 8]
        total = ((r[:, 0] + r[:, 1]) + (r[:, 2] + r[:, 3])) + ((r[:, 4] + r[:, 5]) + (r[:, 6] + r[:, 7]))
        for i in range(end, n):
            total += a[:, i]
        return total
    half = n // 2
    half -= half % 8
    return _pairwise_sum(a[:, :half]) + _pairwise_sum(a[:, half:])


def _sums_of_kept(values: np.ndarray, keep: np.ndarray) -> np.ndarray:
    """``[np.sum(values[i][keep[i]]) for i in rows]``, bit for bit, without a Python loop over the rows.

    Rows that keep everything are summed by numpy directly; the others are
    compacted (kept values first, in order) and summed by :func:`_pairwise_sum`
    per kept count, which matches numpy's rounding of the compacted 1-D arrays.
    """
    out = values.sum(axis=1)
    partial = np.flatnonzero(~keep.all(axis=1))
    if partial.size:
        kept = keep[partial]
        order = np.argsort(~kept, axis=1, kind="stable")
        compact = np.take_along_axis(values[partial], order, axis=1)
        counts = np.count_nonzero(kept, axis=1)
        for count in np.unique(counts):
            rows = np.flatnonzero(counts == count)
            out[partial[rows]] = _pairwise_sum(compact[rows, :count])
    return out


def _weibull_max_nnlf(theta: np.ndarray, data: np.ndarray) -> np.ndarray:
    """scipy's penalized negative log-likelihood of ``weibull_max`` for every row: ``theta`` (k, 3), ``data`` (k, n).

    ``theta`` rows are ``(c, loc, scale)``. As ``rv_continuous._penalized_nnlf``
    computes it, term for term: ``inf`` unless ``c > 0`` and ``scale > 0``;
    otherwise ``-sum(logpdf)`` over the standardized samples inside the support
    with a finite log-density, plus ``100 log(float max)`` for each other sample,
    plus ``n log(scale)``.
    """
    from scipy import special

    n = data.shape[1]
    c, loc, scale = theta[:, 0], theta[:, 1], theta[:, 2]
    out = np.full(len(theta), np.inf)
    rows = np.flatnonzero((c > 0) & ~(scale <= 0))
    if rows.size == 0:
        return out
    c, loc, scale = c[rows, None], loc[rows, None], scale[rows, None]
    with np.errstate(all="ignore"):
        x = (data[rows] - loc) / scale
        logpdf = np.log(c) + special.xlogy(c - 1, -x) - (-x) ** c
        keep = (-np.inf <= x) & (x <= 0) & np.isfinite(logpdf)
        n_bad = n - np.count_nonzero(keep, axis=1)
        total = 0 + _sums_of_kept(logpdf, keep)
        out[rows] = (-total + n_bad * _LOGXMAX * 100) + n * np.log(scale[:, 0])
    return out


def _sort_simplices(sim: np.ndarray, fsim: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Each simplex's vertices in increasing order of their function values (numpy's argsort, as scipy)."""
    order = np.argsort(fsim, axis=1)
    return np.take_along_axis(sim, order[:, :, None], axis=1), np.take_along_axis(fsim, order, axis=1)


def _fit_reverse_weibull(data: np.ndarray, start: np.ndarray) -> np.ndarray:
    """Maximum-likelihood ``(c, loc, scale)`` of a reverse Weibull for every row of ``data`` (k, n); ``start`` (k, 3).

    Row ``i`` gets exactly ``scipy.stats.weibull_max.fit(data[i], start[i, 0],
    loc=start[i, 1], scale=start[i, 2])``: scipy's penalized likelihood
    (:func:`_weibull_max_nnlf`) minimised by scipy's Nelder-Mead
    (``scipy.optimize.fmin`` with its defaults: standard coefficients, initial
    simplex steps of 5 %, stop when vertices and values agree to 1e-4, at most
    200 evaluations per parameter). Every simplex takes the steps scipy takes,
    including which points are evaluated, how the evaluation budget runs out
    in the middle of a shrink, and how ties are sorted, but all simplices step
    together, one numpy expression per step for all of them. The equality is
    exact on the numpy and scipy this was written against (numpy 2.4, scipy
    1.17) and is tested against scipy.
    """
    k, n_par = start.shape
    n_vert = n_par + 1
    max_calls = max_iterations = 200 * n_par
    sim = np.repeat(start[:, None, :].astype(np.float64), n_vert, axis=1)
    for j in range(n_par):
        v = sim[:, j + 1, j]
        sim[:, j + 1, j] = np.where(v != 0, (1 + _NM_NONZDELT) * v, _NM_ZDELT)
    fsim = _weibull_max_nnlf(sim.reshape(-1, n_par), np.repeat(data, n_vert, axis=0)).reshape(k, n_vert)
    calls = np.full(k, n_vert)
    sim, fsim = _sort_simplices(*_sort_simplices(sim, fsim))  # scipy sorts twice (argsort need not be stable)
    iterations = np.ones(k, dtype=np.int64)
    running = np.ones(k, dtype=bool)
    while True:
        running &= (calls < max_calls) & (iterations < max_iterations)
        idx = np.flatnonzero(running)
        if idx.size == 0:
            break
        s, f = sim[idx], fsim[idx]
        with np.errstate(invalid="ignore"):
            converged = (np.abs(s[:, 1:] - s[:, :1]).max(axis=(1, 2)) <= _NM_XATOL) & (
                np.abs(f[:, :1] - f[:, 1:]).max(axis=1) <= _NM_FATOL
            )
        running[idx[converged]] = False
        idx, s, f = idx[~converged], s[~converged], f[~converged]
        if idx.size == 0:
            break
        z = data[idx]
        xbar = np.add.reduce(s[:, :-1], axis=1) / n_par
        worst = s[:, -1]
        xr = (1 + _NM_RHO) * xbar - _NM_RHO * worst
        fxr = _weibull_max_nnlf(xr, z)
        calls[idx] += 1
        with np.errstate(invalid="ignore"):
            expand = fxr < f[:, 0]
            reflect = ~expand & (fxr < f[:, -2])
            outside = ~expand & ~reflect & (fxr < f[:, -1])
        inside = ~(expand | reflect | outside)
        # the second point of this step: expansion, outside or inside contraction
        x2 = np.where(
            expand[:, None],
            (1 + _NM_RHO * _NM_CHI) * xbar - _NM_RHO * _NM_CHI * worst,
            np.where(
                outside[:, None],
                (1 + _NM_PSI * _NM_RHO) * xbar - _NM_PSI * _NM_RHO * worst,
                (1 - _NM_PSI) * xbar + _NM_PSI * worst,
            ),
        )
        second = ~reflect & (calls[idx] < max_calls)
        stopped = ~reflect & ~second  # scipy's evaluation budget ran out: the simplex stays as it was
        f2 = np.full(len(idx), np.nan)
        f2[second] = _weibull_max_nnlf(x2[second], z[second])
        calls[idx[second]] += 1
        with np.errstate(invalid="ignore"):
            take_r = reflect | (expand & second & ~(f2 < fxr))
            take_2 = second & ((expand & (f2 < fxr)) | (outside & (f2 <= fxr)) | (inside & (f2 < f[:, -1])))
        shrink = second & ~expand & ~take_2
        s[take_r, -1], f[take_r, -1] = xr[take_r], fxr[take_r]
        s[take_2, -1], f[take_2, -1] = x2[take_2], f2[take_2]
        rows = np.flatnonzero(shrink)
        if rows.size:
            # vertex j moves once j - 1 evaluations fit in the budget, and gets its value once j fit
            budget = max_calls - calls[idx[rows]]
            moved_rows, moved_vertices = [], []
            for j in range(1, n_vert):
                r = rows[budget >= j - 1]
                s[r, j] = s[r, 0] + _NM_SIGMA * (s[r, j] - s[r, 0])
                r = rows[budget >= j]
                moved_rows.append(r)
                moved_vertices.append(np.full(len(r), j))
            r, v = np.concatenate(moved_rows), np.concatenate(moved_vertices)
            f[r, v] = _weibull_max_nnlf(s[r, v], z[r])
            calls[idx[rows]] += np.minimum(budget, n_par)
            stopped[rows[budget < n_par]] = True
        iterations[idx[~stopped]] += 1
        sim[idx], fsim[idx] = _sort_simplices(s, f)
    return sim[:, 0]


def reverse_weibull_locations(maxima: ArrayLike) -> list[EndPoint]:
    """:func:`reverse_weibull_location` of every row of ``maxima`` ``(k, n)``, the fits made together.

    Row ``i`` gets exactly ``reverse_weibull_location(maxima[i])``; the fits
    run as one vectorised Nelder-Mead (:func:`_fit_reverse_weibull`), many
    times faster than one scipy fit per row.
    """
    m = np.asarray(maxima, dtype=np.float64)
    if m.ndim != 2 or m.shape[1] < 1:
        raise ValueError(f"maxima must have shape (k, n) with n >= 1, got {m.shape}")
    if not np.isfinite(m).all():
        raise ValueError("The batch maxima contain non-finite values.")
    top = m.max(axis=1) if m.size else np.zeros(len(m))
    out: list[EndPoint | None] = [None] * len(m)
    positive = np.flatnonzero(top > 0.0)
    for i in np.flatnonzero(~(top > 0.0)):
        out[i] = EndPoint(0.0, math.nan, "zero")
    z = m[positive] / top[positive, None]
    spread = 1.0 - z.min(axis=1)
    fit = spread > _DEGENERATE_SPREAD
    for i in positive[~fit]:
        out[i] = EndPoint(float(top[i]), math.nan, "constant")
    if fit.any():
        start = np.stack([np.ones(int(fit.sum())), 1.0 + 0.01 * spread[fit], spread[fit]], axis=1)
        params = _fit_reverse_weibull(z[fit], start)
        for i, (shape, loc, _) in zip(positive[fit], params, strict=True):
            peak = float(top[i])
            shape, location = float(shape), float(loc) * peak
            if shape > _GUMBEL_SHAPE:
                out[i] = EndPoint(peak, shape, "unbounded")
            elif not math.isfinite(location) or location < peak:
                out[i] = EndPoint(peak, shape, "below-max")
            else:
                out[i] = EndPoint(location, shape, "fit")
    return out  # type: ignore[return-value]


def reverse_weibull_location(maxima: ArrayLike) -> EndPoint:
    """Estimate the right end point of the distribution of batch maxima by a reverse Weibull fit.

    Fits ``scipy.stats.weibull_max`` (the reverse Weibull, support ``x <= loc``)
    by maximum likelihood with scipy's Nelder-Mead (``optimize.fmin``) from
    shape 1, ``loc`` just above the largest maximum and a scale of the maxima's
    range, and returns the fitted location (``status="fit"``). The data are
    divided by their largest value first (the family is closed under scaling),
    so the fit is the same for gradients of any size. The fit is computed by
    :func:`_fit_reverse_weibull`, which returns what
    ``scipy.stats.weibull_max.fit`` returns, bit for bit; use
    :func:`reverse_weibull_locations` to fit many sets of maxima at once.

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
    return reverse_weibull_locations(np.asarray(maxima, dtype=np.float64).reshape(1, -1))[0]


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


def _single_model(q_fn: Callable[[torch.Tensor], torch.Tensor]) -> BatchedQFn:
    """``q_fn`` ``(n, *state_shape) -> (n, A)`` as a one-model :data:`BatchedQFn`, checking its output's shape."""

    def batched(y: torch.Tensor, models: list[int]) -> torch.Tensor:
        q = q_fn(y[0])
        if q.ndim != 2 or q.shape[0] != y.shape[1]:
            raise ConfigError(
                f"q_fn must map states (n, ...) to Q-values (n, A); got shape {tuple(q.shape)} for n={y.shape[1]}"
            )
        return q[None]

    return batched


def _checked(q: torch.Tensor, n_models: int, n: int) -> torch.Tensor:
    if q.ndim != 3 or tuple(q.shape[:2]) != (n_models, n):
        raise ConfigError(
            f"q_fn must map states (S', n, ...) of S' models to Q-values (S', n, A); "
            f"got shape {tuple(q.shape)} for S'={n_models}, n={n}"
        )
    return q


def _forward(q_fn: BatchedQFn, x: torch.Tensor, models: list[int]) -> np.ndarray:
    """Q-values ``(S', N, A)`` of every model in ``models`` at every state of ``x``.

    One model at a time, in passes of about 2^20 input elements, so that each
    model's pass is exactly the one it makes when scored alone (this pass is
    cheap; convolutions round differently for other batch sizes).
    """
    import torch

    chunk = max(1, _FORWARD_ELEMENTS // math.prod(x.shape[1:]))
    out = []
    with torch.no_grad():
        for k in models:
            parts = [_checked(q_fn(x[i : i + chunk][None], [k]), 1, len(x[i : i + chunk]))
                     for i in range(0, len(x), chunk)]
            out.append(torch.cat(parts, dim=1)[0])
    return torch.stack(out).double().cpu().numpy()


def _in_scaled_units(q_fn: BatchedQFn, scale: torch.Tensor) -> BatchedQFn:
    """``u -> q_fn(scale * u)``: Q as a function of the state in units of ``scale``."""
    return lambda u, models: q_fn(u * scale, models)


def _gradient_norms(
    q_fn: BatchedQFn,
    points: torch.Tensor,
    models: list[int],
    ref: torch.Tensor,
    others: torch.Tensor,
    num_actions: int,
    q: float,
) -> np.ndarray:
    """``||grad_y g_a(y)||_q`` of every model at every point for the actions in ``others``; (S', n, A), zeros elsewhere.

    ``points`` is ``(S', n, *state_shape)``, ``ref`` ``(S', n)`` the reference
    action ``a_hat`` of each row and ``others`` ``(S', n, J)`` its non-greedy
    actions (``ref`` itself, whose ``g`` is 0, where a row has fewer than ``J``).
    ``g`` of each row of each model only depends on that row's input, so the
    gradient of the sum over all rows is the batch of per-row gradients: pass
    ``j`` differentiates every row's ``g`` of its ``j``-th non-greedy action, one
    backward pass per non-greedy action of the row that has the most.
    """
    import torch

    n_models, n = points.shape[:2]
    out = np.zeros((n_models, n, num_actions))
    y = points.requires_grad_(True)
    with torch.enable_grad():
        qv = _checked(q_fn(y, models), n_models, n)
        q_ref = qv.gather(2, ref[..., None]).squeeze(2)
        n_pass = others.shape[2]
        for j in range(n_pass):
            a = others[..., j : j + 1]
            g = (q_ref - qv.gather(2, a).squeeze(2)).sum()
            if not g.requires_grad:  # Q does not depend on the input at all
                continue
            (grad,) = torch.autograd.grad(g, y, retain_graph=j < n_pass - 1, allow_unused=True)
            if grad is not None:
                norms = torch.linalg.vector_norm(grad.reshape(n_models * n, -1), ord=q, dim=1).double().cpu()
                np.put_along_axis(out, a.cpu().numpy(), norms.numpy().reshape(n_models, n, 1), axis=2)
    return out


def _gradient_maxima(
    q_fn: BatchedQFn,
    x: torch.Tensor,
    q0: np.ndarray,
    models: list[int],
    p: float,
    n_batches: int,
    batch_size: int,
    radius: float,
    seed: int,
    bounds: tuple[np.ndarray, np.ndarray] | None,
    chunk_points: int | None,
) -> np.ndarray:
    """``maxima[k, i, b, a]``: the largest ``||grad g_a||_q`` of model ``models[k]`` in batch ``b`` around state ``i``.

    ``q0`` ``(S', N, A)`` are the models' Q-values at the states; the models must
    agree on which states have all actions tied (those are skipped: they score
    0). Work is split into units of one batch of one state; units are evaluated
    several at a time (``chunk_points`` points per pass, all models together)
    but each is drawn in a fixed order from its state's own generator, so
    chunking changes no sample, and every model sees the same samples: the ones
    it would see scored alone. ``bounds``: per-element ``(low, high)`` arrays the
    samples are clipped into.
    """
    import torch

    n_models = len(models)
    n_states, state_shape = len(x), tuple(x.shape[1:])
    dim = math.prod(state_shape)
    if chunk_points is None:
        chunk_points = max(batch_size * n_models, _CHUNK_ELEMENTS // dim)
    units_per_chunk = max(1, chunk_points // (batch_size * n_models))
    num_actions = q0.shape[2]
    greedy = q0 == q0.max(axis=2, keepdims=True)
    ref = q0.argmax(axis=2)
    # others[k, i, j]: the j-th action that is not greedy for model k at state i, then ref
    n_other = np.count_nonzero(~greedy, axis=2)
    order = np.argsort(greedy, axis=2, kind="stable")
    others = np.where(np.arange(num_actions) < n_other[..., None], order, ref[..., None])
    active = np.flatnonzero(~greedy[0].all(axis=1))

    maxima = np.zeros((n_models, n_states, n_batches, num_actions))
    flat_x = x.reshape(n_states, dim).double().cpu().numpy()
    rngs = {int(i): np.random.default_rng([seed, int(i)]) for i in active}
    units = [(int(i), b) for i in active for b in range(n_batches)]
    for start in range(0, len(units), units_per_chunk):
        chunk = units[start : start + units_per_chunk]
        points = np.concatenate([flat_x[i] + sample_ball(rngs[i], batch_size, dim, p, radius) for i, _ in chunk])
        if bounds is not None:
            np.clip(points, bounds[0].reshape(-1), bounds[1].reshape(-1), out=points)
        unit_states = np.array([i for i, _ in chunk])
        unit_batches = np.array([b for _, b in chunk])
        rows = np.repeat(unit_states, batch_size)
        n_pass = int(n_other[:, unit_states].max())
        y = torch.as_tensor(points, dtype=x.dtype, device=x.device).reshape(1, -1, *state_shape)
        y = y.repeat(n_models, *[1] * (y.ndim - 1))  # the same samples for every model
        ref_t = torch.as_tensor(ref[:, rows], device=x.device)
        others_t = torch.as_tensor(others[:, rows, :n_pass], device=x.device)
        norms = _gradient_norms(q_fn, y, models, ref_t, others_t, num_actions, _DUAL[p])
        batch_max = norms.reshape(n_models, len(chunk), batch_size, num_actions).max(axis=2)
        maxima[:, unit_states, unit_batches] = batch_max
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
        chunk_points: points per forward/backward pass (default: about 2^17
            input elements per pass, at least one batch).
        num_threads: torch CPU threads while scoring, restored afterwards. One
            is fastest for small MLPs (thread start-up dominates their tiny
            kernels, badly so on a busy machine); ``None`` keeps torch's
            setting, better for large convolutional networks.

    States whose actions all tie score 0: any perturbation may change the argmax.
    A constant ``g_a`` (``L = 0``) imposes no limit, so the score is ``R``.
    To score several models (the members of a batched agent), use
    :func:`clever_q_batched`: it gives each the same result, faster.
    """
    (result,) = clever_q_batched(
        _single_model(q_fn), states, norm, n_models=1, n_batches=n_batches, batch_size=batch_size, radius=radius,
        seed=seed, clip=clip, scale=scale, confidence=confidence, interval=interval, chunk_points=chunk_points,
        num_threads=num_threads,
    )
    return result


def clever_q_batched(
    q_fn: BatchedQFn,
    states: ArrayLike | torch.Tensor,
    norm: NormSpec = 2,
    *,
    n_models: int,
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
) -> list[CleverQResult]:
    """:func:`clever_q` of each of ``n_models`` models that are evaluated together, such as an agent's members.

    ``q_fn(y, models)`` maps states ``y`` ``(S', n, *state_shape)`` to Q-values
    ``(S', n, A)``, differentiably, where row ``k`` of ``y`` is evaluated by model
    ``models[k]`` (``models`` is a list of indices into ``range(n_models)``), and
    models and rows are independent. For an agent:
    ``lambda y, models: agent.q_values(y, None, members=models)``.

    Element ``k`` of the result is what ``clever_q`` returns for model ``k``
    alone with the same arguments: every model is scored on the same seeded
    samples as alone, and a pass over ``S'`` models computes for each what a
    pass over that model alone would (for an agent's batched layers, bit for
    bit). Differences from calling :func:`clever_q` per model are in speed
    only: one gradient pass for all models (``chunk_points`` counts the points
    of all models; when one batch of each model does not fit into it, the
    models are split over several passes), samples drawn once, and all the
    Weibull fits of a norm made together (:func:`reverse_weibull_locations`).
    Models that disagree on which states have all actions tied are scored in
    separate passes, so each model evaluates exactly the points it would
    alone (which matters for a ``q_fn`` that draws random numbers per
    evaluated row, as CIQ with sampled labels does: each model must draw what
    it would draw alone).

    The other arguments are :func:`clever_q`'s.
    """
    import torch

    p = parse_norm(norm)
    if n_models < 1:
        raise ConfigError(f"n_models must be >= 1, got {n_models}")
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
    everyone = list(range(n_models))
    threads = torch.get_num_threads()
    if num_threads is not None:
        torch.set_num_threads(num_threads)
    try:
        q0 = _forward(q_fn, x, everyone)
        greedy = q0 == q0.max(axis=2, keepdims=True)
        maxima = np.zeros((n_models, len(x), n_batches, q0.shape[2]))
        groups: dict[bytes, list[int]] = {}  # models by their set of all-tied states
        for k in everyone:
            groups.setdefault(greedy[k].all(axis=1).tobytes(), []).append(k)
        # models per pass: as many as fit a batch each into a pass (one model alone may exceed it)
        dim = math.prod(x.shape[1:])
        budget = chunk_points if chunk_points is not None else max(batch_size, _CHUNK_ELEMENTS // dim)
        per_pass = max(1, budget // batch_size)
        for group in groups.values():
            for start in range(0, len(group), per_pass):
                part = group[start : start + per_pass]
                maxima[part] = _gradient_maxima(
                    q_fn, x, q0[part], part, p, n_batches, batch_size, radius, seed, bounds, chunk_points
                )
    finally:
        torch.set_num_threads(threads)

    margins = q0.max(axis=2, keepdims=True) - q0
    pairs = np.argwhere(~greedy)  # (model, state, action) of every margin to estimate
    ends = reverse_weibull_locations(maxima[pairs[:, 0], pairs[:, 1], :, pairs[:, 2]])
    lipschitz = np.full(q0.shape, np.nan)
    ratios = np.full(q0.shape, np.inf)
    fit_status = [dict.fromkeys(FIT_STATUSES, 0) for _ in everyone]
    for (k, i, a), end in zip(pairs, ends, strict=True):
        fit_status[k][end.status] += 1
        lipschitz[k, i, a] = end.location
        if end.location > 0:
            ratios[k, i, a] = margins[k, i, a] / end.location
    scores = np.where(greedy.all(axis=2), 0.0, np.minimum(ratios.min(axis=2), radius))

    return [
        CleverQResult(
            scores=scores[k],
            mean=mean_interval(scores[k], confidence=confidence, method=interval, seed=seed),
            norm=norm_name(p),
            n_batches=n_batches,
            batch_size=batch_size,
            radius=float(radius),
            seed=seed,
            clip=(float(clip[0]), float(clip[1])) if clip is not None else None,
            scale=None if scale is None else np.asarray(scale, dtype=np.float64).tolist(),
            greedy_actions=q0[k].argmax(axis=1),
            margins=margins[k],
            lipschitz=lipschitz[k],
            fit_status=fit_status[k],
        )
        for k in everyone
    ]
