"""DVRLQ and DVRLQ-CF: deep variational RL (Igl et al., ICML 2018) with the DQN loss (Sec. 4.2).

The agent keeps a belief over a latent state as ``P`` weighted particles
``(h^k_t, z^k_t, w^k_t)`` and updates it with every frame by a particle filter
whose model it learns. One filter step, for the current frame ``o_t = x'_t``
and the previous action ``a_{t-1}`` (Igl et al., Sec. 3.1 and Alg. 1):

1. resample ancestors ``u^k`` from the normalised weights ``w_{t-1}`` (systematic
   resampling; no gradient flows through the choice);
2. propose ``z^k_t ~ q(z_t | h^{u^k}_{t-1}, a_{t-1}, o_t)`` (reparameterised);
3. ``h^k_t = GRU([phi_o(o_t), phi_z(z^k_t), phi_a(a_{t-1})], h^{u^k}_{t-1})``;
4. weight ``log w^k_t = log p(z^k_t | h^{u^k}_{t-1}, a_{t-1}) + log p(o_t | h^{u^k}_{t-1}, z^k_t, a_{t-1})
   - log q(z^k_t | h^{u^k}_{t-1}, a_{t-1}, o_t)``, all diagonal Gaussians;
5. the step's ELBO term is ``log (1/P) sum_k w^k_t`` (:func:`~resilbench.agents.variational.log_mean_exp`);
6. the belief ``b_t = ReLU(W [sum_k wbar^k h^k_t, sum_k wbar^k phi_z(z^k_t)])``, ``wbar = w / sum w``
   (Igl et al. run a GRU over the particles instead: docs/agents/dvrl.md), and ``Q(b_t, .)``
   a two-layer head. DVRLQ-CF adds DQN-CF's classifier: ``p(i_t = 1 | b_t)``, and
   the Q head reads ``(b_t, i_t)``, ``i_t`` true in training and predicted at test
   (``label_mode``; ``soft_switch``: the probability).

The belief is per member (one env each) and starts afresh (``h = 0``, equal
weights, no previous action) at every reset: ``begin_episode``. The harness keeps
frame stacks; this agent reads only each state's newest frame.

Training (Igl et al. train A2C on the filter's rollouts; here the DQN loss on
replayed sequences, as R2D2, Kapturowski et al. 2019): each gradient step draws
``batch_size / sequence_length`` windows per member from its
:class:`~resilbench.agents.sequence_replay.SequenceReplay`, unrolls the online
filter over ``burn_in`` rows without gradient and ``sequence_length`` rows with
it, and the target filter over every row, then minimises, per member,

    L = mean_t L_TD(Q(b_t, a_t), r_t + gamma (1 - d_t) max_a Q^-(b^-_{t+1}, a))
        + elbo_coef * mean_t (-ELBO_t) [+ lam * mean_t BCE(p(i_t | b_t), i_t)]

over the rows that are steps of the sampled step's episode. A window that
reaches back past its episode's start resets the belief there, exactly; one
that starts later begins from a fresh belief, which the burn-in warms up.
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from functools import partial
from typing import Any, ClassVar

import numpy as np
import torch
from torch import Tensor, nn
from torch.nn import functional as F

from resilbench.agents.config import DQNConfig, LabelConfig
from resilbench.agents.dqn import DQNAgent, LabelPick, QOutput
from resilbench.agents.losses import bootstrap_target, td_loss
from resilbench.agents.nn import BatchedLinear, BatchedMLP, FrameEncoder, interference_logit
from resilbench.agents.rng import MemberStreams
from resilbench.agents.sequence_replay import SequenceBatch, SequenceReplay
from resilbench.agents.variational import bounded_log_std, gaussian_log_prob, log_mean_exp, reparameterize
from resilbench.errors import ConfigError


@dataclass(frozen=True)
class DVRLConfig(DQNConfig):
    """DVRLQ options: the filter's, the sequences' and the ELBO's weight. ``batch_size`` counts transitions."""

    #: particles P of the belief (Igl et al.: 10)
    particles: int = 10
    #: size of z; h, b and every encoding are the first ``hidden`` width
    latent: int = 8
    #: replayed rows per window trained on (the belief is backpropagated through them)
    sequence_length: int = 8
    #: rows before them that only warm up the belief (no gradient)
    burn_in: int = 8
    #: weight of the negative ELBO (lambda_E of Igl et al.; 1.0 learnt CartPole far slower, docs/agents/dvrl.md)
    elbo_coef: float = 0.1
    #: one gradient step every ``train_freq`` env steps (a step replays ``batch_size`` transitions)
    train_freq: int = 2

    def __post_init__(self) -> None:
        super().__post_init__()
        if min(self.particles, self.latent, self.sequence_length) < 1 or self.burn_in < 0 or self.elbo_coef < 0:
            raise ConfigError("options need particles, latent, sequence_length >= 1, burn_in >= 0 and elbo_coef >= 0 "
                              f"(got {self.particles}, {self.latent}, {self.sequence_length}, {self.burn_in}, "
                              f"{self.elbo_coef})")
        if self.double:
            raise ConfigError("DVRLQ uses the DQN target (the paper's DVRLQ): option double is not supported")


@dataclass(frozen=True)
class DVRLCFConfig(DVRLConfig, LabelConfig):
    """DVRLQ-CF options: DVRLQ's and DQN-CF's classifier's (``lam``, ``label_mode``)."""


@dataclass
class Belief:
    """Particles of ``S`` members over ``N`` envs each: ``h`` ``(S, N, P, H)``, log weights ``(S, N, P)``."""

    h: Tensor
    log_weights: Tensor

    def select(self, idx: Tensor | None) -> Belief:
        return self if idx is None else Belief(self.h.index_select(0, idx), self.log_weights.index_select(0, idx))


@dataclass
class FilterStep:
    """What one filter step gives: the new belief, its summary ``b`` ``(S, N, H)`` and the ELBO term ``(S, N)``."""

    belief: Belief
    summary: Tensor
    elbo: Tensor


#: elementwise kernels process this many floats at a time (two AVX-512 vectors, four AVX2 ones); see member_aligned
VECTOR_CHUNK = 32


def member_aligned(fn: Any, *tensors: Tensor) -> Tensor:
    """``fn(*tensors)`` for elementwise ``fn`` on ``(S, ...)`` tensors, each member's block padded to whole chunks.

    PyTorch's elementwise kernels run whole chunks of :data:`VECTOR_CHUNK` floats
    through vectorised code and the rest through scalar code, and the two round
    ``sigmoid`` differently. A member's elements must take the same path in a
    batch as alone, so each member's block starts a chunk here. Needed where a
    member's block is small and of any size (the classifier's loss over
    ``batch_size`` rows: with ``batch_size 4`` a member in a batch of 3 drifted by 1e-8).
    """
    s = tensors[0].shape[0]
    n = tensors[0][0].numel()
    width = -(-n // VECTOR_CHUNK) * VECTOR_CHUNK
    padded = [F.pad(t.reshape(s, n), (0, width - n)) for t in tensors]
    return fn(*padded)[:, :n].reshape(tensors[0].shape)


class BatchedGRUCell(nn.Module):
    """``S`` GRU cells (Cho et al. 2014, as ``torch.nn.GRUCell``): ``(S, N, in), (S, N, H) -> (S, N, H)``."""

    def __init__(self, generators: Sequence[torch.Generator], in_features: int, hidden: int) -> None:
        super().__init__()
        self.input = BatchedLinear(generators, in_features, 3 * hidden)
        self.state = BatchedLinear(generators, hidden, 3 * hidden)

    def forward(self, x: Tensor, h: Tensor, idx: Tensor | None = None) -> Tensor:
        xr, xu, xn = self.input.forward(x, idx).chunk(3, dim=-1)
        hr, hu, hn = self.state.forward(h, idx).chunk(3, dim=-1)
        reset, update = torch.sigmoid(xr + hr), torch.sigmoid(xu + hu)
        candidate = torch.tanh(xn + reset * hn)
        return (1.0 - update) * candidate + update * h


def _gaussian(mlp: BatchedMLP, x: Tensor, idx: Tensor | None) -> tuple[Tensor, Tensor]:
    mean, raw = mlp.forward(x, idx).chunk(2, dim=-1)
    return mean, bounded_log_std(raw)


class DVRLModel(nn.Module):
    """The filter's networks (module docs), for ``S`` members; widths ``W`` = the first ``hidden`` width."""

    def __init__(self, generators: Sequence[torch.Generator], frame_shape: tuple[int, ...], num_actions: int,
                 config: DVRLConfig, *, scale: float, classifier: bool) -> None:
        super().__init__()
        w, z = config.hidden[0], config.latent
        self.particles, self.hidden, self.num_actions, self.scale = config.particles, w, num_actions, scale
        self.label_frames = int(classifier)
        self.frame_encoder = FrameEncoder(generators, config.encoder, frame_shape, 1, scale)
        self.phi_o = BatchedMLP(generators, [self.frame_encoder.out_features, w], relu_last=True)
        self.phi_a = BatchedMLP(generators, [num_actions, w], relu_last=True)
        self.phi_z = BatchedMLP(generators, [z, w], relu_last=True)
        self.proposal = BatchedMLP(generators, [3 * w, w, 2 * z])  # q(z | h, a, o)
        self.prior = BatchedMLP(generators, [2 * w, w, 2 * z])  # p(z | h, a)
        self.emission = BatchedMLP(generators, [3 * w, w, 2 * math.prod(frame_shape)])  # p(o | h, z, a)
        self.transition = BatchedGRUCell(generators, 3 * w, w)
        self.summarise = BatchedMLP(generators, [2 * w, w], relu_last=True)  # of the particles' weighted mean
        self.classifier = BatchedMLP(generators, [w, w, 2]) if classifier else None
        width = config.hidden[-1]
        self.q_head = BatchedMLP(generators, [w, width, num_actions])
        if classifier:  # the first layer's column for the label (DQN-CF's label input), added elementwise
            bound = 1.0 / math.sqrt(w + 1)
            self.q_label = nn.Parameter(torch.stack([torch.empty(1, width).uniform_(-bound, bound, generator=g)
                                                     for g in generators]))

    def initial(self, s: int, n: int) -> Belief:
        p = self.particles
        return Belief(torch.zeros(s, n, p, self.hidden), torch.zeros(s, n, p))

    def encode(self, frames: Tensor, idx: Tensor | None = None) -> tuple[Tensor, Tensor]:
        """``phi_o(o)`` ``(S, N, W)`` and the emission's target (flattened, scaled) for frames ``(S, N, *frame)``."""
        s, n = frames.shape[:2]
        target = frames.reshape(s, n, -1)
        target = target if target.dtype == torch.float32 else target.to(torch.float32) * self.scale
        return self.phi_o.forward(self.frame_encoder.forward(frames[:, :, None], idx), idx), target

    def step(self, belief: Belief, encoded: tuple[Tensor, Tensor], previous: Tensor, normals: Tensor,
             uniforms: Tensor, idx: Tensor | None = None) -> FilterStep:
        """One filter step (module docs, 1-6) for ``N`` envs per member.

        ``encoded`` is :meth:`encode`'s; ``previous`` ``(S, N)`` the previous actions
        (``-1``: none, the belief starts afresh); ``normals`` ``(S, N, P, Z)`` and
        ``uniforms`` ``(S, N)`` the member's random draws.
        """
        (phi_o, target), p = encoded, self.particles
        s, n = previous.shape
        fresh = (previous < 0)[..., None]
        h = belief.h.masked_fill(fresh[..., None], 0.0)
        log_w = belief.log_weights.masked_fill(fresh, 0.0)
        with torch.no_grad():  # systematic resampling of the ancestors
            cdf = torch.softmax(log_w, dim=-1).cumsum(dim=-1)
            points = (torch.arange(p, dtype=cdf.dtype) + uniforms[..., None]) / p
            ancestors = torch.searchsorted(cdf.contiguous(), points.contiguous()).clamp(max=p - 1)
        h = h.gather(2, ancestors[..., None].expand(-1, -1, -1, self.hidden)).reshape(s, n * p, self.hidden)
        action = F.one_hot(previous.clamp(min=0), self.num_actions).to(phi_o.dtype) * (~fresh).to(phi_o.dtype)
        phi_a = self.phi_a.forward(action, idx)

        def per_particle(x: Tensor) -> Tensor:
            return x[:, :, None].expand(-1, -1, p, -1).reshape(s, n * p, -1)

        phi_o_k, phi_a_k = per_particle(phi_o), per_particle(phi_a)
        q_mean, q_log_std = _gaussian(self.proposal, torch.cat([phi_o_k, h, phi_a_k], dim=-1), idx)
        z = reparameterize(q_mean, q_log_std, normals.reshape(s, n * p, -1))
        p_mean, p_log_std = _gaussian(self.prior, torch.cat([h, phi_a_k], dim=-1), idx)
        phi_z = self.phi_z.forward(z, idx)
        o_mean, o_log_std = _gaussian(self.emission, torch.cat([phi_z, h, phi_a_k], dim=-1), idx)
        log_w = (gaussian_log_prob(z, p_mean, p_log_std) + gaussian_log_prob(per_particle(target), o_mean, o_log_std)
                 - gaussian_log_prob(z, q_mean, q_log_std)).view(s, n, p)
        h = self.transition.forward(torch.cat([phi_o_k, phi_z, phi_a_k], dim=-1), h, idx)
        weights = torch.softmax(log_w, dim=-1)[..., None]
        particles = torch.cat([h.view(s, n, p, -1), phi_z.view(s, n, p, -1)], dim=-1)
        summary = self.summarise.forward((weights * particles).sum(dim=2), idx)
        return FilterStep(Belief(h.view(s, n, p, -1), log_w), summary, log_mean_exp(log_w, dim=-1))

    def label_logit(self, summary: Tensor, idx: Tensor | None = None) -> Tensor:
        """Logit of ``p(i_t = 1 | b_t)`` ``(S, N)``."""
        return interference_logit(self.classifier.forward(summary, idx))[..., 0]

    def q(self, summary: Tensor, label: Tensor | None, idx: Tensor | None = None) -> Tensor:
        """``Q(b[, i])`` ``(S, N, A)``: the label ``(S, N)`` is one more input of the first layer, ``W_b b + w_i i``.

        Added elementwise rather than concatenated to ``b``: a member's block of ``W + 1`` columns would make
        its matrix product round differently in a batch than alone.
        """
        first, last = self.q_head.layers
        x = first.forward(summary, idx)
        if label is not None:
            weight = self.q_label if idx is None else self.q_label.index_select(0, idx)
            x = x + label[..., None] * weight
        return last.forward(torch.relu(x), idx)


class DVRLQAgent(DQNAgent):
    """DVRLQ (module docs). The belief is episode memory: saved around periodic evaluations and in checkpoints."""

    Config = DVRLConfig
    #: whether the model has DVRLQ-CF's classifier
    model_classifier: ClassVar[bool] = False
    scores_members_alone = True  # a filter step draws normals, then uniforms: see Agent.scores_members_alone

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        # the filter's draws: when acting (and in q_values) and when unrolling replayed windows
        self.streams |= {name: MemberStreams(self.seeds, name) for name in ("belief", "unroll")}
        self.belief = self.model.initial(self.n_members, 1)
        self.previous_action = np.full(self.n_members, -1, dtype=np.int64)
        self._stepped: Belief | None = None  # the belief after the last _forward, committed by act
        #: the belief, previous action and filter stream when the last greedy act started
        self._greedy: tuple[Belief, np.ndarray, np.ndarray] | None = None
        self._repeat_greedy = False  # inside counterfactual_streams: every pass redraws the greedy act's numbers

    def build_model(self, generators: Sequence[torch.Generator]) -> nn.Module:
        return DVRLModel(generators, self.frame_shape, self.num_actions, self.config, scale=self.scale,
                         classifier=self.model_classifier)

    def build_replay(self) -> SequenceReplay:
        cfg = self.config
        return SequenceReplay(self.n_members, cfg.buffer_size, self.frame_shape, self.frame_dtype,
                              burn_in=cfg.burn_in, length=cfg.sequence_length)

    # ----------------------------------------------------------------- acting: one filter step per call

    def _draws(self, stream: MemberStreams, shape: tuple[int, ...], index: np.ndarray | None) -> tuple[Tensor, Tensor]:
        """Standard normals ``(S', *shape, P, Z)`` and uniforms ``(S', *shape)`` of ``stream``."""
        cfg = self.config
        normals = stream.normal((*shape, cfg.particles, cfg.latent), members=index)
        uniforms = stream.uniform(shape, members=index)
        return (torch.as_tensor(normals, dtype=torch.float32, device=self.device),
                torch.as_tensor(uniforms, dtype=torch.float32, device=self.device))

    def _forward(self, model: nn.Module, states: Tensor, labels: Tensor | None, idx: Tensor | None = None,
                 index: np.ndarray | None = None, *, soft: bool = False, want_logits: bool = True) -> QOutput:
        """One filter step from each member's belief on the newest frame of states ``(S', B, M, *frame)``."""
        s, b = states.shape[:2]
        belief = self.belief.select(idx)
        belief = Belief(belief.h.expand(-1, b, -1, -1), belief.log_weights.expand(-1, b, -1))
        previous = self.previous_action if index is None else self.previous_action[index]
        previous = torch.as_tensor(np.repeat(previous[:, None], b, axis=1), device=self.device)
        stream = self.streams["belief"]
        if self._repeat_greedy and self._greedy is not None:
            stream.counter = self._greedy[2]
        normals, uniforms = self._draws(stream, (b,), index)
        step = model.step(belief, model.encode(states[:, :, -1], idx), previous, normals, uniforms, idx)
        self._stepped = step.belief
        logits = label = None
        if model.classifier is not None:
            logits = model.label_logit(step.summary, idx)
            if labels is not None:
                label = labels[..., -1]
            else:
                mode = "soft" if soft else self.config.label_mode
                pick = LabelPick(mode)
                if mode == "sample":
                    u = self.streams["labels"].uniform((b,), members=index)
                    pick.uniforms = torch.as_tensor(u, dtype=torch.float32, device=self.device)
                label = pick(torch.sigmoid(logits))
            logits = logits[..., None]
        return QOutput(model.q(step.summary, label, idx), logits, label)

    def act(self, states: np.ndarray, labels: np.ndarray | None, *, explore: bool) -> Any:
        if not explore:
            self._greedy = (self.belief, self.previous_action.copy(), self.streams["belief"].counter.copy())
        out = super().act(states, labels, explore=explore)
        stepped = self._stepped  # computed in inference mode: clones are ordinary tensors, usable with autograd
        self.belief = Belief(stepped.h.clone(), stepped.log_weights.clone())
        self.previous_action = np.asarray(out.actions, dtype=np.int64).copy()
        return out

    def label_probs(self, states: Any, *, members: Sequence[int] | None = None) -> Tensor | None:
        if self.model.classifier is None:
            return None
        idx, index = self._members(members)
        out = self._forward(self.model, self._state_tensor(states), None, idx, index, soft=True)
        return torch.sigmoid(out.label_logits[..., -1])

    # ----------------------------------------------------------------- episode memory

    def begin_episode(self, mask: np.ndarray) -> None:
        """Fresh beliefs for the members whose env was reset (and a new episode in their replay)."""
        mask = np.asarray(mask, dtype=bool)
        self.previous_action[mask] = -1  # the next filter step starts from h = 0 and equal weights
        self.replay.starts[mask] = True

    def episode_memory(self) -> tuple[Belief, np.ndarray, np.ndarray]:
        return self.belief, self.previous_action.copy(), self.replay.starts.copy()

    def restore_episode_memory(self, memory: tuple[Belief, np.ndarray, np.ndarray]) -> None:
        self.belief, self.previous_action[:], self.replay.starts[:] = memory

    @contextmanager
    def evaluation_streams(self, key: int) -> Iterator[None]:
        """The streams at the condition's position (``DQNAgent``'s) and fresh beliefs, all restored on exit."""
        memory = self.episode_memory()
        self.begin_episode(np.ones(self.n_members, dtype=bool))
        try:
            with super().evaluation_streams(key):
                yield
        finally:
            self.restore_episode_memory(memory)

    @contextmanager
    def counterfactual_streams(self) -> Iterator[None]:
        """The belief, previous action and draws of the last greedy act's start, for every pass inside."""
        memory, counter = self.episode_memory(), self.streams["belief"].counter.copy()
        if self._greedy is not None:
            self.belief, self.previous_action[:] = self._greedy[0], self._greedy[1]
        self._repeat_greedy = True
        try:
            with super().counterfactual_streams():
                yield
        finally:
            self._repeat_greedy = False
            self.restore_episode_memory(memory)
            self.streams["belief"].counter = counter

    def extra_state(self) -> dict[str, Tensor]:
        belief = self.belief
        return {"memory.h": belief.h.detach().clone(), "memory.log_weights": belief.log_weights.detach().clone(),
                "memory.previous_action": torch.from_numpy(self.previous_action.copy()),
                "memory.starts": torch.from_numpy(self.replay.starts.copy())}

    def load_extra_state(self, state: Any) -> None:
        self.belief = Belief(*(state[f"memory.{name}"].to(self.device).clone() for name in ("h", "log_weights")))
        self.previous_action = state["memory.previous_action"].cpu().numpy().astype(np.int64)
        self.replay.starts[:] = state["memory.starts"].cpu().numpy().astype(bool)

    # ----------------------------------------------------------------- learning from replayed windows

    def learn(self) -> dict[str, np.ndarray]:
        windows = max(1, self.config.batch_size // self.config.sequence_length)
        return self.update(self.replay.sample(self.streams["replay"].uniform((windows,))))

    def _unroll(self, model: DVRLModel, batch: SequenceBatch, first: int, last: int,
                grad_from: int) -> tuple[Tensor, Tensor]:
        """Filter rows ``0 .. last - 1`` of every window; the summaries ``(S, B, R, W)`` and ELBO terms ``(S, B, R)``
        of the ``R`` rows from ``first`` on. Rows before ``grad_from`` run without gradient."""
        s, b, rows = batch.previous_actions.shape
        frames = self._tensor(np.ascontiguousarray(batch.frames[:, :, :last]))
        encoded = model.encode(frames.reshape(s, b * last, *self.frame_shape))
        encoded = tuple(t.view(s, b, last, -1) for t in encoded)
        previous = self._tensor(batch.previous_actions)
        normals, uniforms = self._draws(self.streams["unroll"], (last, b), None)
        belief = model.initial(s, b)
        summaries, elbos = [], []
        for j in range(last):
            with torch.set_grad_enabled(j >= grad_from and torch.is_grad_enabled()):
                step = model.step(belief, (encoded[0][:, :, j], encoded[1][:, :, j]), previous[:, :, j],
                                  normals[:, j], uniforms[:, j])
                belief = step.belief
                if j >= first:
                    summaries.append(step.summary)
                    elbos.append(step.elbo)
        return torch.stack(summaries, dim=2), torch.stack(elbos, dim=2)

    def _heads(self, model: DVRLModel, summaries: Tensor, labels: Tensor | None) -> tuple[Tensor, Tensor | None]:
        """Q-values ``(S, B, R, A)`` and label logits ``(S, B, R)`` of summaries ``(S, B, R, W)``, all rows in one pass.

        One pass of ``B R`` rows rather than ``R`` passes of ``B``: fewer calls, and each member's rows
        form a block of the size a DQN batch has (a member's matrix block of another size can round
        differently in a batch than alone, see docs/agents/dvrl.md).
        """
        s, b, r, w = summaries.shape
        flat = summaries.reshape(s, b * r, w)
        q = model.q(flat, None if labels is None else labels.reshape(s, b * r)).view(s, b, r, -1)
        logits = None if model.classifier is None else model.label_logit(flat).view(s, b, r)
        return q, logits

    def update(self, batch: SequenceBatch) -> dict[str, np.ndarray]:
        """One gradient step for every member on windows ``batch`` (module docs)."""
        cfg = self.config
        burn, length = cfg.burn_in, cfg.sequence_length
        loss_rows = slice(burn, burn + length)
        labels = self._label_tensor(batch.labels) if self.model.classifier is not None else None
        summaries, elbos = self._unroll(self.model, batch, burn, burn + length, burn)
        q, logits = self._heads(self.model, summaries, None if labels is None else labels[:, :, loss_rows])
        with torch.no_grad():
            next_summaries, _ = self._unroll(self.target_model, batch, burn + 1, burn + length + 1, 0)
            next_labels = None if labels is None else labels[:, :, burn + 1 : burn + length + 1]
            next_q, _ = self._heads(self.target_model, next_summaries, next_labels)
        valid = self._tensor(batch.valid[:, :, loss_rows].astype(np.float32))
        count = valid.sum(dim=1).sum(dim=1)
        actions = self._tensor(batch.actions[:, :, loss_rows])
        q_taken = q.gather(-1, actions[..., None]).squeeze(-1)  # (S, B, L)
        rewards = self._tensor(batch.rewards[:, :, loss_rows])
        terminated = self._tensor(batch.terminated[:, :, loss_rows])
        target = bootstrap_target(rewards, terminated, next_q, cfg.gamma)

        def mean(x: Tensor) -> Tensor:
            return (x * valid).sum(dim=1).sum(dim=1) / count

        loss_td = mean(td_loss(q_taken, target, cfg.loss))
        negative_elbo = -mean(elbos)
        loss = loss_td + cfg.elbo_coef * negative_elbo
        metrics = {"losses/td": loss_td, "charts/q_taken": mean(q_taken.detach()), "losses/elbo": negative_elbo}
        if logits is not None:
            truth = labels[:, :, loss_rows]
            bce = partial(F.binary_cross_entropy_with_logits, reduction="none")
            loss_label = mean(member_aligned(bce, logits, truth))
            loss = loss + cfg.lam * loss_label
            metrics["losses/label"] = loss_label
            metrics["charts/label_accuracy"] = mean(((logits > 0).to(torch.float32) == truth).to(torch.float32))
        self.gradient_step(loss)
        values = torch.stack(list(metrics.values())).detach().cpu().numpy()
        return dict(zip(metrics, values, strict=True))


class DVRLQCFAgent(DVRLQAgent):
    """DVRLQ-CF: DVRLQ with an interference classifier on the belief, its label in the Q head's input."""

    Config = DVRLCFConfig
    model_classifier = True


class DVRLQCFV1Agent(DVRLQCFAgent):
    """``dvrlq-cf-v1``: DVRLQ-CF whose classifier logit the evasion attack can follow; trained exactly as v0.

    ``dvrlq-cf-v0`` keeps no ``label_logits`` for the attacks (its probability comes from the filter, which the
    DQN family's logit does not reach), so ``evasion-v0`` and ``worst-case-v0`` meet it as a defence without a
    label predictor. This version returns the logit of ``p(i_t = 1 | b_t)`` after one filter step from the
    member's belief on the newest frame, differentiable with respect to the frames; the step draws from the
    agent's belief stream, so the attack target calls it under ``attack_draws`` (the acting draw or an EOT draw,
    neither consuming the agent's numbers). Every number of a run without those attacks is v0's.
    """

    def label_logits(self, states: Any, *, members: Sequence[int] | None = None) -> Tensor:
        idx, index = self._members(members)
        return self._forward(self.model, self._state_tensor(states), None, idx, index, soft=True).label_logits[..., -1]
