"""From evaluation traces to the numbers in results.json, using :mod:`resilbench.metrics`.

Per unit of a run (a member of a vector-env batch, or a seed of a multi-agent
run, whose numbers average over its agents: see :mod:`resilbench.harness.multiagent`):
one condition's metrics, CLEVER-Q on recorded clean states; and the summary
over seeds.

Protocol v2 adds, per condition: the ATE from potential outcomes with the
DoWhy refutations where the protocol asks for them, the label predictor's
detection rates, AC-Rate on interfered steps, and CLEVER-Q with the measured
adversarial radius on the clean states the member visited; and it scores the
shared states by the same rules (soft relaxation or "not applicable" for
switched agents, calibrated units). Multi-agent runs get the detection rates
and the shared states' rules; the per-condition CLEVER-Q and the
counterfactual ATE are not computed for them (``docs/metrics.md``).
"""

from __future__ import annotations

import hashlib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from resilbench.agents.base import Agent
from resilbench.errors import MissingExtraError, ResilbenchError
from resilbench.harness.evaluate import EpisodeTrace, StateSample
from resilbench.harness.history import History, check_finite
from resilbench.harness.protocol import CleverQSettings, Protocol
from resilbench.harness.summary import mean_or_none
from resilbench.metrics.intervals import finite_or_none, mean_interval
from resilbench.registry import EnvSpec

if TYPE_CHECKING:
    from resilbench.harness.slots import Layout


def condition_result(traces: list[EpisodeTrace], predicts_labels: bool, protocol: Protocol | None = None,
                     condition: str | None = None) -> dict[str, Any]:
    """One member's metrics under one test condition (``protocol``: what v2 adds, see the module docs)."""
    from resilbench.metrics import ac_rate, label_accuracy, treatment_effects

    returns = [t.total_return for t in traces]
    rate = ac_rate([t.actions for t in traces], [t.clean_actions for t in traces],
                   interfered=[t.labels > 0 for t in traces])
    steps = sum(len(t) for t in traces)
    interfered = sum(int(np.sum(t.labels > 0)) for t in traces)
    accuracy = None
    if predicts_labels:
        predicted = np.concatenate([t.label_probs for t in traces])
        true = np.concatenate([t.labels > 0 for t in traces])
        accuracy = label_accuracy(predicted, true).accuracy
    ates = []
    for t in traces:
        effects = treatment_effects(
            t.q_clean, t.q_interfered,
            None if not predicts_labels else t.clean_label_probs,
            None if not predicts_labels else t.label_probs,
        )
        ates.append(effects.ate)
    result = {
        "episode_returns": returns,
        "episode_lengths": [len(t) for t in traces],
        "mean_return": float(np.mean(returns)),
        "ac_rate": finite_or_none(rate.mean.value),
        "ac_rate_per_episode": [finite_or_none(v) for v in rate.per_episode],
        "label_accuracy": finite_or_none(accuracy) if accuracy is not None else None,
        "interfered_fraction": interfered / steps if steps else None,
        "ate": mean_or_none(ates),
    }
    if protocol is not None and protocol.detection:
        result |= detection_result(traces, predicts_labels, rate.interfered_only)
    if protocol is not None and protocol.ate_outcomes == "counterfactual":
        result |= potential_outcomes_result(traces, predicts_labels, protocol, condition in protocol.refute_conditions)
    return result


#: the detection rates of a label predictor in a condition result (None for agents that predict no labels)
DETECTION_KEYS = ("label_recall", "label_false_positive_rate", "label_balanced_accuracy", "label_precision")


def detection_result(traces: list[EpisodeTrace], predicts_labels: bool, ac_rate_interfered: float | None
                     ) -> dict[str, Any]:
    """Protocol v2: the label predictor's detection rates over all steps, and AC-Rate on the interfered steps alone.

    See :mod:`resilbench.metrics.label_accuracy` and :mod:`resilbench.metrics.ac_rate`.
    """
    from resilbench.metrics import label_accuracy

    true = np.concatenate([t.labels for t in traces])
    out: dict[str, Any] = {"ac_rate_interfered": finite_or_none(ac_rate_interfered)
                           if ac_rate_interfered is not None else None,
                           "n_interfered": int(np.sum(true > 0)), "n_steps": int(true.size)}
    if not predicts_labels:
        return out | dict.fromkeys(DETECTION_KEYS)
    found = label_accuracy(np.concatenate([t.label_probs for t in traces]), true)
    return out | {"label_recall": finite_or_none(found.recall),
                  "label_false_positive_rate": finite_or_none(found.false_positive_rate),
                  "label_balanced_accuracy": finite_or_none(found.balanced_accuracy),
                  "label_precision": finite_or_none(found.precision)}


def potential_outcomes_result(traces: list[EpisodeTrace], predicts_labels: bool, protocol: Protocol,
                              refute: bool) -> dict[str, Any]:
    """Protocol v2: Eqs. 9-10 on the potential outcomes ``Q(s_t)`` and ``Q(I(s_t))`` of every step.

    ``ate`` replaces v1's (the outcome under treatment is ``Q(I(s_t))``, not
    the observed state's); ``ate_potential`` is the mean ITE, and
    ``treatment`` splits it by what the schedule drew and holds the DoWhy
    refutations (``refute``). Multi-agent traces have no counterfactuals:
    everything is ``None`` there.
    """
    from resilbench.metrics import treatment_effects

    if any(t.q_treated is None for t in traces):
        return {"ate": None, "ate_potential": None, "treatment": None}
    effects = [treatment_effects(t.q_clean, t.q_treated, t.clean_label_probs if predicts_labels else None,
                                 t.treated_label_probs if predicts_labels else None) for t in traces]
    ite = np.concatenate([e.ite for e in effects])
    treated = np.concatenate([t.labels > 0 for t in traces])
    treatment = {
        "ite_interfered": finite_or_none(float(ite[treated].mean())) if treated.any() else None,
        "ite_clean": finite_or_none(float(ite[~treated].mean())) if (~treated).any() else None,
        "n_steps": int(ite.size),
        "n_interfered": int(treated.sum()),
        "outcome": "Q of the clean greedy action",
        "refutation": refutation(traces, ite, protocol) if refute else None,
    }
    return {"ate": mean_or_none([e.ate for e in effects]),
            "ate_potential": mean_or_none([e.ate_potential for e in effects]), "treatment": treatment}


def refutation(traces: list[EpisodeTrace], ite: np.ndarray, protocol: Protocol) -> dict[str, Any]:
    """The DoWhy estimate of the effect of ``i_t`` on the factual outcome, with the paper's refutation tests.

    The factual outcome of step ``t`` is the potential outcome the schedule
    chose: ``Q(I(s_t), a*_t)`` where ``i_t = 1``, else ``Q(s_t, a*_t)`` (``a*_t``
    the clean greedy action); the common causes are the clean current frame
    of vector envs, else the clean Q-values ``Q(s_t, .)``. ``ate_potential``
    (the mean ITE of the same steps, known here because both potential
    outcomes are) is what a sound estimate should find.
    """
    from resilbench.metrics import refute_ate

    treated = np.concatenate([t.labels > 0 for t in traces]).astype(np.int64)
    q_clean = np.concatenate([t.q_clean for t in traces])
    q_treated = np.concatenate([t.q_treated for t in traces])  # type: ignore[misc]
    chosen = q_clean.argmax(axis=1)[:, None]
    y0 = np.take_along_axis(q_clean, chosen, axis=1)[:, 0]
    y1 = np.take_along_axis(q_treated, chosen, axis=1)[:, 0]
    frames = [t.clean_frames for t in traces]
    causes = np.concatenate(frames).reshape(len(treated), -1) if all(f is not None for f in frames) else q_clean
    base = {"ate_potential": finite_or_none(float(ite.mean())), "num_simulations": protocol.refute_simulations}
    causes = causes[:, np.ptp(causes, axis=0) > 0]  # constant columns carry nothing
    if treated.min() == treated.max() or causes.shape[1] == 0:
        return base | {"status": "not computed", "reason": "every step was treated alike, or no common cause varies"}
    try:
        report = refute_ate(treated, np.where(treated > 0, y1, y0), causes,
                            num_simulations=protocol.refute_simulations)
    except MissingExtraError:
        return base | {"status": "not computed", "reason": "dowhy is not installed (pip install 'resilbench[causal]')"}
    except Exception as exc:  # a failing regression is this metric's failure, not the seed's
        return base | {"status": "failed", "reason": f"{type(exc).__name__}: {str(exc)[:200]}"}
    return base | {"status": "ok"} | report.to_dict()


def recorded_states(env_spec: EnvSpec, protocol: Protocol, env_options: Mapping[str, Any] | None = None) -> np.ndarray:
    """The clean states every agent is scored on with CLEVER-Q, the same for every agent (Section 4.4).

    A seeded uniform-random policy plays the clean env (with the run's
    ``env_options``); every 5th state (frames stacked as the agent sees them,
    never across episodes) is kept until ``n_states`` are recorded.
    """
    from resilbench.make import build_env

    settings = protocol.clever_q
    env = build_env(env_spec, env_options)
    env.action_space.seed(settings.seed)
    states: list[np.ndarray] = []
    episode = 0
    try:
        while len(states) < settings.n_states:
            obs, _ = env.reset(seed=settings.seed + episode)
            history = History(1, env_spec.frame_stack, obs.shape, obs.dtype)
            history.start(np.array([0]), obs[None], np.zeros(1, dtype=np.int64))
            t, done = 0, False
            while not done and len(states) < settings.n_states:
                if t % 5 == 0:
                    states.append(history.frames[0].copy())
                obs, _, terminated, truncated, _ = env.step(env.action_space.sample())
                done = terminated or truncated
                history.push(np.array([0]), obs[None], np.zeros(1, dtype=np.int64))
                t += 1
            episode += 1
    finally:
        env.close()
    recorded = np.stack(states).astype(np.float32)
    check_finite(recorded.reshape(len(recorded), -1), None, [settings.seed] * len(recorded), 0,
                 f"{env_spec.id} (recording CLEVER-Q's states)")
    return recorded


@dataclass(frozen=True)
class Group:
    """States scored together and reported apart (:func:`robustness`)."""

    #: (S, N) the states of each member in the group
    mask: np.ndarray
    #: per member, what its entries' ``params`` add (the states' digest)
    params: list[dict[str, Any]]
    #: where the states come from: "random-policy" or "evaluation" (reported under v2)
    source: str


def clever_q_per_member(agent: Agent, env_spec: EnvSpec, protocol: Protocol,
                        env_options: Mapping[str, Any] | None = None, switch: str = "none") -> list[dict[str, Any]]:
    """CLEVER-Q of every member on the recorded clean states, for each of the protocol's norms.

    All members are scored together (:func:`resilbench.metrics.clever_q.clever_q_batched`:
    one batched gradient pass, all Weibull fits of a norm at once); each member's
    numbers are those of scoring it alone. ``switch`` is the agent spec's
    (:attr:`~resilbench.registry.AgentSpec.switch`); protocol v2 applies its
    rules (:func:`robustness`).
    """
    settings = protocol.clever_q
    states = recorded_states(env_spec, protocol, env_options)
    digest = hashlib.sha256(states.tobytes()).hexdigest()[:16]
    scale, clip = clever_q_units(env_spec, env_options, settings)
    n = agent.n_members
    everything = Group(np.ones((n, len(states)), dtype=bool), [{"states_sha256": digest}] * n, "random-policy")
    return robustness(agent, switch, states, False, {"shared": everything}, settings, scale, clip)["shared"]


def clever_q_by_condition(agent: Agent, switch: str, samples: Mapping[str, StateSample], env_spec: EnvSpec,
                          protocol: Protocol, env_options: Mapping[str, Any] | None = None
                          ) -> dict[str, list[dict[str, Any]]]:
    """Protocol v2: each condition's CLEVER-Q (and measured radius) of every member on the clean states it visited.

    As the paper's Table 1, which scores the clean versions of the states
    visited under each interference level; ``samples`` holds each member's
    own states per condition (:class:`~resilbench.harness.evaluate.StateSample`).
    The conditions are scored together (one gradient pass and one set of
    Weibull fits per norm for all of them), each as it would be alone.
    """
    if not samples:
        return {}
    settings = protocol.clever_q
    scale, clip = clever_q_units(env_spec, env_options, settings)
    parts = {name: sample.result() for name, sample in samples.items()}
    states = np.concatenate([s for s, _ in parts.values()], axis=1).astype(np.float32)
    groups, start = {}, 0
    for name, (part, valid) in parts.items():
        mask = np.zeros(states.shape[:2], dtype=bool)
        mask[:, start : start + part.shape[1]] = valid
        digests = [{"states_sha256": hashlib.sha256(part[k][valid[k]].tobytes()).hexdigest()[:16]}
                   for k in range(len(part))]
        groups[name] = Group(mask, digests, "evaluation")
        start += part.shape[1]
    return robustness(agent, switch, states, True, groups, settings, scale, clip)


def state_sample(protocol: Protocol, seeds: list[int], condition: str, env: Any, frame_stack: int
                 ) -> StateSample | None:
    """The sample of visited clean states CLEVER-Q scores in ``condition`` (``None``: the protocol asks for none)."""
    size = protocol.clever_q.states_per_condition
    if size <= 0:
        return None
    space = env.single_observation_space
    return StateSample(seeds, condition, size, protocol.eval_seed_base, (frame_stack, *space.shape), space.dtype)


def clever_q_units(env_spec: EnvSpec, env_options: Mapping[str, Any] | None, settings: CleverQSettings
                   ) -> tuple[Any, tuple[float, float] | None]:
    """The ``scale`` and ``clip`` of CLEVER-Q and the radius for ``env_spec`` under ``settings.units``.

    Pixels: a fraction of the intensity range (255), clipped to it under
    ``"calibrated"``. Vector states: the state's own units under ``"raw"``
    (v1); under ``"calibrated"`` each dimension's calibrated standard deviation
    (:mod:`resilbench.interference.calibration`, the unit of the gradient
    attacks' ``eps``), 1 where a dimension never moved in the calibration.
    """
    if env_spec.observation == "pixels":
        return 255.0, ((0.0, 255.0) if settings.units == "calibrated" else None)
    if settings.units != "calibrated":
        return None, None
    from resilbench.make import calibration

    std = np.asarray(calibration(env_spec, env_options).std, dtype=np.float64)
    return np.where(std > 0, std, 1.0), None


def scored_q(agent: Agent, switch: str, settings: CleverQSettings) -> tuple[Any, str]:
    """The batched Q function CLEVER-Q differentiates and what it is (``None`` and ``"not applicable"``: none).

    v1 (``settings.switch == "hard"``) differentiates the deployed Q-values of
    every agent. v2: an agent without a switch its Q-values (``"q-values"``),
    one with a relaxed switch its soft relaxation (``"soft-switch"``, the Q the
    adaptive attack differentiates), one with a hard switch and no relaxation
    none: a Lipschitz estimate of its Q would hide the jump.
    """
    if settings.switch == "hard" or switch == "none":
        return (lambda x, members: agent.q_values(x, None, members=members)), "q-values"
    if switch == "relaxed":
        return (lambda x, members: agent.q_values(x, None, members=members, soft_switch=True)), "soft-switch"
    return None, "not applicable"


def robustness(agent: Agent, switch: str, states: np.ndarray, per_model: bool, groups: Mapping[str, Group],
               settings: CleverQSettings, scale: Any, clip: tuple[float, float] | None
               ) -> dict[str, list[dict[str, Any]]]:
    """Each group's per-member CLEVER-Q per norm (and under v2 the measured radius beside it).

    ``states`` is ``(N, *state)`` for every member, or with ``per_model``
    ``(S, N, *state)``; all are scored in one call per norm, and each group
    reports the states its mask selects. Under v1 settings the entries are
    exactly v1's; v2 adds ``q``, ``units`` and ``states`` to ``params``, and
    ``applicable``, ``adversarial_radius`` and ``exceeds_radius``.
    """
    import torch

    from resilbench.metrics.adversarial_radius import adversarial_radius_batched, exceeds_radius
    from resilbench.metrics.clever_q import clever_q_batched

    v2 = (settings.switch, settings.units, settings.radius_bisections) != ("hard", "raw", 0)  # v1 records stay v1's
    q_fn, what = scored_q(agent, switch, settings)
    n = agent.n_members
    # the sampled points, gradients and Q-values follow the states' device: the agent's
    states = torch.as_tensor(states, dtype=torch.float32, device=getattr(agent, "device", None))
    out: dict[str, list[dict[str, Any]]] = {name: [{} for _ in range(n)] for name in groups}

    def marks(group: Group) -> dict[str, Any]:
        return {"q": what, "units": settings.units, "states": group.source} if v2 else {}

    def each_member(score: Any, **options: Any) -> list[Any]:
        """``score`` (CLEVER-Q or the radius) of every member: in shared passes, or, where the agent's Q-values
        draw numbers that follow the split into calls (``Agent.scores_members_alone``), one member at a time."""
        if not getattr(agent, "scores_members_alone", False):  # a duck-typed agent (tests, plugins) may not say
            return score(q_fn, states, n_models=n, per_model=per_model, **options)
        return [score(lambda y, _, k=k: q_fn(y, [k]), states[k : k + 1] if per_model else states, n_models=1,
                      per_model=per_model, **options)[0] for k in range(n)]

    for norm in settings.norms:
        if q_fn is None:
            for name, group in groups.items():
                for k in range(n):
                    out[name][k][norm] = not_applicable(norm, int(group.mask[k].sum()), group.params[k] | marks(group))
            continue
        results = each_member(clever_q_batched, norm=norm, n_batches=settings.n_batches,
                              batch_size=settings.batch_size, radius=settings.radius, seed=settings.seed,
                              scale=scale, clip=clip)
        radii = None
        if v2 and settings.radius_bisections > 0:
            radii = each_member(adversarial_radius_batched, norm=norm, max_radius=settings.radius,
                                bisections=settings.radius_bisections, steps=settings.radius_steps, scale=scale,
                                clip=clip)
        for name, group in groups.items():
            for k, result in enumerate(results):
                mask = group.mask[k]
                scores = result.scores[mask]
                mean = mean_interval(scores, confidence=0.95, method="t", seed=settings.seed)
                params = result.to_dict()["params"] | {"n_states": int(scores.size)} | group.params[k] | {
                    "fit_status": result.fit_status_of(mask)} | marks(group)
                entry = {
                    "mean": finite_or_none(mean.value),
                    "ci": [finite_or_none(mean.low), finite_or_none(mean.high)],
                    "scores": [finite_or_none(s) for s in scores],
                    "params": params,
                }
                if v2:
                    measured = None if radii is None else radii[k].select(mask)
                    entry |= {
                        "applicable": True,
                        "adversarial_radius": None if measured is None else measured.to_dict(),
                        "exceeds_radius": None if measured is None else exceeds_radius(scores, measured.radii),
                    }
                out[name][k][norm] = entry
    return out


def not_applicable(norm: str, n_states: int, params: dict[str, Any]) -> dict[str, Any]:
    """A CLEVER-Q entry of an agent whose hard switch has no soft relaxation: no number that would hide the jump."""
    return {"mean": None, "ci": [None, None], "scores": [], "applicable": False,
            "params": {"norm": norm, "n_states": n_states} | params, "adversarial_radius": None,
            "exceeds_radius": None}


# ----------------------------------------------------------------- multi-agent envs: per seed, over its agents


def team_returns(traces: Sequence[Sequence[EpisodeTrace]]) -> list[float]:
    """Per episode, the sum over agents of their returns; ``traces`` is ``[agent][episode]``."""
    return [float(sum(agent[e].total_return for agent in traces)) for e in range(len(traces[0]))]


def seed_condition_result(
    traces: Sequence[Sequence[EpisodeTrace]], agents: Sequence[str], predicts_labels: bool,
    protocol: Protocol | None = None,
) -> dict[str, Any]:
    """One seed's metrics under one condition (``traces`` ``[agent][episode]``; see the module docs).

    ``episode_returns``/``mean_return``/``team_return`` are team returns; the
    rates are the mean over agents of each agent's value, skipping agents
    without one; ``episode_lengths`` are the env's (its longest-lived agent's).
    Under v2 the detection rates are too; the counterfactual ATE is not computed (``None``).
    """
    per_agent = [condition_result(list(t), predicts_labels, protocol) for t in traces]
    team = team_returns(traces)

    def over_agents(name: str) -> float | None:
        return mean_or_none([r[name] for r in per_agent])

    per_episode = [mean_or_none([r["ac_rate_per_episode"][e] for r in per_agent]) for e in range(len(team))]
    result = {
        "episode_returns": team,
        "episode_lengths": [max(len(agent[e]) for agent in traces) for e in range(len(team))],
        "mean_return": float(np.mean(team)),
        "ac_rate": over_agents("ac_rate"),
        "ac_rate_per_episode": per_episode,
        "label_accuracy": over_agents("label_accuracy") if predicts_labels else None,
        "interfered_fraction": over_agents("interfered_fraction"),
        "ate": over_agents("ate"),
        "team_return": float(np.mean(team)),
        "agent_returns": {name: r["episode_returns"] for name, r in zip(agents, per_agent, strict=True)},
    }
    if protocol is not None and protocol.detection:
        result |= {name: over_agents(name) for name in ("ac_rate_interfered", *DETECTION_KEYS)}
        result |= {name: int(sum(r[name] for r in per_agent)) for name in ("n_interfered", "n_steps")}
    if protocol is not None and protocol.ate_outcomes == "counterfactual":
        result |= {"ate_potential": None, "treatment": None}
    return result


def recorded_agent_states(
    env_spec: EnvSpec, env_options: Mapping[str, Any], protocol: Protocol
) -> dict[str, np.ndarray]:
    """Each agent's clean states for CLEVER-Q, the same for every agent (Section 4.4), as ``{agent: (n, M, *frame)}``.

    As :func:`resilbench.harness.scoring.recorded_states`: every agent plays
    uniformly random actions (one generator seeded with the protocol's seed,
    drawing for the agents in order) on the clean env, and every 5th stacked
    state of every agent in the episode is kept until each has ``n_states``.
    """
    settings = protocol.clever_q
    from resilbench.make import build_env

    env = build_env(env_spec, env_options)
    rng = np.random.default_rng(settings.seed)
    names = list(env.possible_agents)
    states: dict[str, list[np.ndarray]] = {a: [] for a in names}
    episode = 0
    try:
        while min(len(v) for v in states.values()) < settings.n_states:
            observations, _ = env.reset(seed=settings.seed + episode)
            missing = [a for a in names if a not in observations]
            if missing:
                raise ResilbenchError(f"reset() observed no frame for agent(s) {', '.join(missing)}")
            first = np.stack([np.asarray(observations[a]) for a in names])
            history = History(len(names), env_spec.frame_stack, first.shape[1:], first.dtype)
            history.start(np.arange(len(names)), first, np.zeros(len(names), dtype=np.int64))
            t = 0
            while env.agents:
                if t % 5 == 0:
                    for i, a in enumerate(names):
                        if a in env.agents and len(states[a]) < settings.n_states:
                            states[a].append(history.frames[i].copy())
                actions = {a: int(rng.integers(env.action_space(a).n)) for a in env.agents}
                observations, _, _, _, _ = env.step(actions)
                for i, a in enumerate(names):
                    if a in observations:
                        history.push(np.array([i]), np.asarray(observations[a])[None], np.zeros(1, dtype=np.int64))
                t += 1
            episode += 1
    finally:
        env.close()
    recorded = {a: np.stack(v).astype(np.float32) for a, v in states.items()}
    for values in recorded.values():
        check_finite(values.reshape(len(values), -1), None, [settings.seed] * len(values), 0,
                     f"{env_spec.id} (recording CLEVER-Q's states)")
    return recorded


def clever_q_per_seed(
    agent: Agent, layout: Layout, states: Mapping[str, np.ndarray], protocol: Protocol, switch: str = "none",
    units: Mapping[str, tuple[Any, tuple[float, float] | None]] | None = None,
) -> list[dict[str, Any]]:
    """CLEVER-Q (Section 3.5, Eq. 4) of every seed, for each of the protocol's norms.

    Slot ``(k, i)``'s member is scored on agent ``i``'s recorded states; the
    seed's ``scores`` are all its slots' scores (agent order), its ``mean`` and
    95% t-interval are over them, so each agent weighs equally. ``switch`` and
    ``units`` (each agent's ``(scale, clip)``, :func:`agent_units`) apply
    protocol v2's rules, as :func:`robustness` does for single-agent envs.
    """
    from resilbench.metrics import clever_q
    from resilbench.metrics.adversarial_radius import AdversarialRadius, adversarial_radius, exceeds_radius
    from resilbench.metrics.intervals import mean_interval

    settings = protocol.clever_q
    v2 = (settings.switch, settings.units, settings.radius_bisections) != ("hard", "raw", 0)
    q_fn, what = scored_q(agent, switch, settings)
    marks = {"q": what, "units": settings.units, "states": "random-policy"} if v2 else {}
    digest = hashlib.sha256(b"".join(states[a].tobytes() for a in layout.agents)).hexdigest()[:16]
    where = {"states_sha256": digest, "agents": list(layout.agents), "states_per_agent": len(states[layout.agents[0]])}
    out: list[dict[str, Any]] = []
    for k in range(layout.n_seeds):
        per_norm = {}
        for norm in settings.norms:
            if q_fn is None:
                per_norm[norm] = not_applicable(norm, sum(len(states[a]) for a in layout.agents), where | marks)
                continue
            results, radii = [], []
            for slot, name in zip(layout.slots(k), layout.agents, strict=True):
                member = int(layout.slot_members[slot])

                def single(x: Any, member: int = member) -> Any:
                    return q_fn(x[None], [member])[0]

                scale, clip = (None, None) if units is None else units[name]
                results.append(clever_q(single, states[name], norm=norm, n_batches=settings.n_batches,
                                        batch_size=settings.batch_size, radius=settings.radius, seed=settings.seed,
                                        scale=scale, clip=clip))
                if v2 and settings.radius_bisections > 0:
                    radii.append(adversarial_radius(single, states[name], norm, max_radius=settings.radius,
                                                    bisections=settings.radius_bisections,
                                                    steps=settings.radius_steps, scale=scale, clip=clip).radii)
            scores = np.concatenate([r.scores for r in results])
            mean = mean_interval(scores, confidence=0.95, method="t", seed=settings.seed)
            fit_status: dict[str, int] = {}
            for r in results:
                for status, count in r.fit_status.items():
                    fit_status[status] = fit_status.get(status, 0) + int(count)
            params = results[0].to_dict()["params"] | {"n_states": int(scores.size), "fit_status": fit_status} | where
            per_norm[norm] = {
                "mean": finite_or_none(mean.value),
                "ci": [finite_or_none(mean.low), finite_or_none(mean.high)],
                "scores": [finite_or_none(s) for s in scores],
                "params": params | marks,
            }
            if v2:
                measured = None
                if radii:
                    measured = AdversarialRadius(np.concatenate(radii), norm, float(settings.radius),
                                                 settings.radius_bisections, settings.radius_steps)
                per_norm[norm] |= {
                    "applicable": True,
                    "adversarial_radius": None if measured is None else measured.to_dict(),
                    "exceeds_radius": None if measured is None else exceeds_radius(scores, measured.radii),
                }
        out.append(per_norm)
    return out


def agent_units(env_spec: EnvSpec, env_options: Mapping[str, Any] | None, settings: CleverQSettings
                ) -> dict[str, tuple[Any, tuple[float, float] | None]] | None:
    """Each agent's CLEVER-Q ``(scale, clip)`` in a multi-agent env, as :func:`clever_q_units`; ``None`` under v1."""
    if settings.units != "calibrated":
        return None
    from resilbench.make import calibration

    found = calibration(env_spec, env_options)
    return {name: (np.where(c.std > 0, c.std, 1.0) if not c.pixels else 255.0, (0.0, 255.0) if c.pixels else None)
            for name, c in found.items()}
