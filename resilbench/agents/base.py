"""The interface every agent implements, and the contracts the harness relies on.

An agent is a batch of ``S`` independent learners ("members"), one per seed,
held in one batched model (stacked weights), so that many seeds train for
little more than the cost of one. Member ``k`` learns only from env ``k``.

Agents are stateless with respect to episodes: the harness keeps each env's
frame history (:class:`resilbench.harness.history.History`) and hands the
agent whole states ``s'_t = (x'_{t-M+1}, ..., x'_t)``, so a history never
crosses an episode boundary, in acting or in replay. The agent does not run the
training loop either: the harness does (Algorithm 1 of the paper), so all
agents share one protocol.

Shapes and dtypes (``S`` members, ``B`` samples per member, ``M`` frames,
``A`` actions, ``frame`` the shape of one observation):

- states: ``(S, B, M, *frame)``; when acting ``B == 1`` is dropped:
  ``(S, M, *frame)``. numpy arrays of the observation dtype (``uint8`` for
  pixel envs, ``float32`` for vector envs) in ``act`` and ``observe``; float32
  torch tensors, in the observation's own units (pixels not rescaled), in
  ``q_values`` and ``label_probs``;
- labels: ``(S, B, M)`` (``(S, M)`` when acting) int64 interference labels of
  each frame: 0 clean, 1 interfered, or a type index ``1..K`` for
  multi-interference agents;
- Q-values: ``(S, B, A)`` float32; actions ``(S,)`` int64 in ``[0, A)``.

What the harness relies on, beyond the signatures:

- **Members are independent.** Whatever member ``k`` computes (actions,
  Q-values, updates, random draws) depends on its own rows, weights and
  random streams only, so a seed trained and scored in a batch gives exactly
  (bitwise) what it gives alone. The harness batches seeds, and interference
  types, on that promise (``resilbench/harness/run.py``); a test checks it for
  every registered batched agent.
- **The greedy action is the argmax of the Q-values.** With ``explore=False``
  :meth:`Agent.act` takes the first maximal index of its ``q_values`` (as
  ``numpy.argmax``), unless the agent's own rule overrides it (DQN-SA holds its
  last clean action while interfered), and :meth:`Agent.q_values` in test mode
  (``labels=None``), under :meth:`Agent.counterfactual_streams`, gives the
  Q-values that act would have used. The clean counterfactual action of
  AC-Rate (``harness/evaluate.py``), the reference action of CLEVER-Q
  (``metrics/clever_q.py``) and the label the gradient attacks push away from
  (``interference/adversarial.py``) are all ``argmax q_values``.
- **Every per-member tensor of** :meth:`Agent.state_dict` **leads with the member
  axis.** A tensor whose first dimension is ``S`` holds member ``k``'s slice at
  ``[k]``; values shared by all members (step counters) are 0-dim tensors, or at
  least never lead with a dimension of size ``S``. ``harness/train.py`` freezes
  a member that stopped by copying ``t[k]`` of every such tensor and restores
  it with :meth:`Agent.load_state_dict`.
"""
from __future__ import annotations

import abc
from collections.abc import Mapping, Sequence
from contextlib import AbstractContextManager, nullcontext
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from resilbench.errors import ConfigError
from resilbench.registry import AgentSpec


@dataclass
class ActOutput:
    """What an agent did for one step of every member."""

    actions: np.ndarray  # (S,) int64 in [0, A)
    q_values: np.ndarray  # (S, A) float32, of the head that chose the action (non-finite or huge: diverged)
    label_prob: np.ndarray | None = None  # (S,) float, predicted p(i_t = 1 | x'_t), if the agent predicts labels
    epsilon: float | None = None  # exploration rate used, if any


class Agent(abc.ABC):
    """A batch of independent DQN-family learners, one per seed."""

    #: the agent's config dataclass; fields are the ``-o key=value`` options
    Config: ClassVar[type]
    #: whether :meth:`q_values` draws random numbers that depend on how the rows it evaluates are split into
    #: calls (DVRLQ draws its particles' normals, then their resampling uniforms, in every call): CLEVER-Q and
    #: the measured adversarial radius then score each member in the calls it would make alone, not all members
    #: in shared passes, whose split into calls depends on how many members there are
    scores_members_alone: ClassVar[bool] = False

    def __init__(
        self,
        observation_space: Any,
        action_space: Any,
        *,
        seeds: Sequence[int],
        frame_stack: int,
        config: Any = None,
        num_interference_types: int = 1,
    ) -> None:
        """Build ``len(seeds)`` members, member ``k`` seeded by ``seeds[k]`` alone.

        ``observation_space`` is the ``gymnasium.spaces.Box`` of one frame
        (``uint8`` for pixels, ``float32`` for vectors); ``action_space`` a
        ``gymnasium.spaces.Discrete`` starting at 0 (agents whose spec says
        ``discrete_actions``). ``frame_stack`` is ``M >= 1``. ``config`` is an
        instance of :attr:`Config` (``make_agent`` builds it from the env's
        defaults and the user's options), a mapping of its fields, or ``None``
        for the defaults. ``num_interference_types`` is ``K``, the number of
        label values besides clean (1 unless the spec says ``multi_interference``).
        """

    #: S, the number of members (``len(seeds)``)
    n_members: int
    #: A, the number of actions
    num_actions: int

    @classmethod
    def config_for_env(cls, config: Any, env: Any, observation_space: Any, action_space: Any) -> Any:
        """``config`` with what depends on the env filled in, before the agent is built (default: as it is).

        ``make_agent`` and the harness's ``resolve`` both call it, so the config
        recorded in ``results.json`` is the one the agent runs with (the
        capacity-matched DQN picks its widths here). ``env`` is the
        :class:`~resilbench.registry.EnvSpec`, the spaces those of one frame
        and of the actions.
        """
        return config

    def parameter_count(self) -> int | None:
        """Trained parameters per member (target networks and optimizer state excluded); ``None``: not known."""
        return None

    @classmethod
    def registered_spec(cls) -> AgentSpec:
        """The :class:`~resilbench.registry.AgentSpec` registered for this class, where its flags are declared.

        The class is found by its entry point (``"module:QualName"``); an
        unregistered subclass (a test's, say) has the spec of its nearest
        registered base class. Specs that name the same class must agree on
        every flag, since the class reads them from here.
        """
        from resilbench import plugins

        for klass in cls.__mro__:
            entry_point = f"{klass.__module__}:{klass.__qualname__}"
            found = [spec for spec in plugins.agents() if spec.entry_point == entry_point]
            if len({spec.flags() for spec in found}) > 1:
                raise ConfigError(f"{', '.join(s.id for s in found)} name {entry_point} with different flags")
            if found:
                return found[0]
        raise ConfigError(f"{cls.__qualname__} is not registered: its flags are declared on its AgentSpec")

    @abc.abstractmethod
    def act(self, states: np.ndarray, labels: np.ndarray | None, *, explore: bool) -> ActOutput:
        """Choose actions for all members: ``states`` is ``(S, M, *frame)`` of the observation dtype.

        ``labels`` ``(S, M)`` int64 are the true labels in training, for agents
        whose spec says ``uses_labels``, and ``None`` otherwise and at test,
        when label-predicting agents use their predictions. ``explore`` turns
        exploration (epsilon-greedy, noisy weights) on; with ``explore=False``
        the action is the argmax of ``q_values`` (see the module docstring).
        """

    def begin_episode(self, mask: np.ndarray) -> None:
        """Called by the harness at every reset: ``mask`` ``(S,)`` bool marks the members whose env starts an episode.

        Agents with per-episode memory (DQN-SA's last safe action, DVRLQ's belief) clear it here;
        the default does nothing.
        """

    def episode_memory(self) -> Any:
        """A copy of the per-episode memory :meth:`begin_episode` clears (``None``: the agent has none).

        The harness saves it before a periodic evaluation, which plays its own
        episodes with the same agent, and restores it afterwards, so the
        training episodes in flight keep their memory.
        """
        return None

    def restore_episode_memory(self, memory: Any) -> None:
        """Put back what :meth:`episode_memory` returned."""

    def evaluation_streams(self, key: int) -> AbstractContextManager[None]:
        """A context in which every random draw of greedy acting depends on ``key`` (an int >= 0) and the member alone.

        The harness evaluates inside it (one ``key`` per test condition). Agents
        that draw random numbers when acting greedily (CIQ's sampled labels) put
        each member's streams at a position derived from ``key`` on entry and
        back on exit. Otherwise a member's evaluation would depend on how many
        draws came before it, which in a batch depends on how long the *other*
        members' episodes and training lasted: seed ``k`` in a batch would no
        longer give exactly what seed ``k`` gives alone. The default (an agent
        that draws nothing when greedy) does nothing.
        """
        return nullcontext()

    def counterfactual_streams(self) -> AbstractContextManager[None]:
        """A context in which the agent's random draws repeat those of the last greedy :meth:`act`.

        The harness asks for the clean counterfactual of each evaluation step
        (the Q-values and action on the clean state) inside it, so both sides
        of the comparison see the same random numbers (common random numbers):
        what differs between them is the interference alone, and with no
        interference AC-Rate is exactly 1 even for an agent that samples its
        labels. On exit the streams continue from where the act left them. The
        default (an agent that draws nothing when greedy) does nothing.
        """
        return nullcontext()

    def subset(self, members: Sequence[int]) -> Agent | None:
        """A new agent holding only ``members`` (indices in ``[0, S)``, in that order), each exactly as it is here.

        ``None``: unsupported (the harness then keeps computing every member).

        The harness uses it to stop computing for members that stopped learning
        (see :func:`resilbench.harness.train.train`): member ``members[i]`` here
        and member ``i`` of the result must act and learn identically from then
        on (weights, optimizer state, random streams, replay, episode memory).
        """
        return None

    @abc.abstractmethod
    def observe(
        self,
        states: np.ndarray,
        labels: np.ndarray,
        actions: np.ndarray,
        rewards: np.ndarray,
        next_states: np.ndarray,
        next_labels: np.ndarray,
        terminated: np.ndarray,
    ) -> Mapping[str, np.ndarray]:
        """Store one transition per member and learn; return per-member training scalars.

        ``states`` and ``next_states`` are ``(S, M, *frame)`` of the observation
        dtype, ``next_states`` the window one frame later (``next_states[:, :-1]
        == states[:, 1:]``); ``labels`` and ``next_labels`` ``(S, M)`` int64,
        always the true labels (an agent that does not use them may ignore
        them); ``actions`` ``(S,)`` int64, the ones :meth:`act` returned;
        ``rewards`` ``(S,)`` float; ``terminated`` ``(S,)`` bool.
        ``next_states`` is the true successor (the final observation of an episode
        that just ended, never the reset observation). Truncation is not
        termination: ``terminated`` alone stops bootstrapping. The result maps
        stable metric names (``losses/td``, ``losses/label``, ``charts/epsilon``...)
        to ``(S,)`` float arrays (or scalars shared by all members); it may be
        empty. A non-finite value marks the member as diverged: the harness
        stops training it (``harness/train.py``).
        """

    @abc.abstractmethod
    def q_values(self, states: Any, labels: Any | None = None, *, members: Sequence[int] | None = None, soft_switch: bool = False) -> Any:
        """Differentiable Q-values, a float32 torch tensor ``(S', B, A)`` for states ``(S', B, M, *frame)``.

        ``states`` is a float32 tensor (or an array) in the observation's units;
        row ``i`` is evaluated by member ``members[i]`` (default: all, ``S' ==
        S``), and the result is
        differentiable with respect to ``states`` (CLEVER-Q and the gradient
        attacks take its gradient). ``labels`` ``(S', B, M)``, or ``None`` for
        test mode: agents with a label predictor use their predicted labels.
        ``soft_switch=True`` replaces a hard, non-differentiable label switch by
        its expectation under the predicted label probability, for adaptive
        attacks.
        """

    def label_probs(self, states: Any, *, members: Sequence[int] | None = None) -> Any | None:
        """Predicted ``p(i_t = 1 | x'_t)`` of the last frame, a float32 tensor ``(S', B)``, for states as :meth:`q_values`.

        ``None`` if the agent predicts no labels (then its spec must not say ``predicts_labels``).
        """
        return None

    @abc.abstractmethod
    def state_dict(self) -> dict[str, Any]:
        """All tensors needed to act identically after :meth:`load_state_dict` (weights, not replay), by name.

        Per-member tensors lead with the member axis (see the module docstring).
        """

    @abc.abstractmethod
    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        """Take the state :meth:`state_dict` returned (the same names and shapes, possibly with other member slices)."""

    def save(self, path: str) -> None:
        """Save weights with safetensors (atomically)."""
        from resilbench.agents.checkpoint import save_checkpoint

        save_checkpoint(self, path)

    def load(self, path: str) -> None:
        from resilbench.agents.checkpoint import load_checkpoint

        load_checkpoint(self, path)
