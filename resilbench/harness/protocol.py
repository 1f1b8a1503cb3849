"""Versioned benchmark protocols.

A protocol fixes everything that changes the numbers of a run apart from the
agent, the env and the interference being compared: the training budget and
its early stop, the test conditions, the number of evaluation episodes, the
seeds a leaderboard needs and the metric parameters. Changing any of these
means a new protocol id; ``docs/protocol.md`` specifies each protocol in full.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import asdict, dataclass, field
from typing import Any

from resilbench.errors import UnknownIdError


@dataclass(frozen=True)
class TestCondition:
    """One evaluation condition: an interference schedule at some level."""

    name: str  # stable key in results.json: "p=0.20", "cosine", "markov"
    schedule: str  # "iid" | "cosine" | "markov"
    level: float | None = None  # i.i.d. probability (None for the dynamic schedules)
    options: dict[str, Any] = field(default_factory=dict)  # schedule parameters


@dataclass(frozen=True)
class CleverQSettings:
    """CLEVER-Q (Section 3.5, Eq. 4) and the measured adversarial radius; the rules are in ``docs/metrics.md``.

    The defaults are ``ciq-aaai22-v1``'s, which scores the shared random-policy
    states only, in the state's own units, through the deployed Q (a hard
    switch included). Protocol v2 sets every later field.
    """

    norms: tuple[str, ...] = ("2", "inf")
    n_states: int = 50  # recorded clean states scored per seed (the shared random-policy reference set)
    n_batches: int = 50  # N_b
    batch_size: int = 64  # N_s
    radius: float = 1.0  # R, in the units below
    seed: int = 0
    #: units of R and the scores: "raw" (v1: the state's own units for vector envs) or "calibrated" (per-dimension
    #: calibrated std for vector envs, samples clipped to the valid range for pixel envs); pixels: of the range 255
    units: str = "raw"
    #: agents with a hard switch on predicted labels: "hard" (v1: differentiate the deployed Q, jump included) or
    #: "soft" (score the soft relaxation, q_values(..., soft_switch=True); "not applicable" without one)
    switch: str = "hard"
    #: clean states sampled from each member's own evaluation episodes and scored, per test condition (0: none)
    states_per_condition: int = 0
    #: the measured minimal adversarial radius: bisection rounds over PGD (0: not measured) and PGD steps per attack
    radius_bisections: int = 0
    radius_steps: int = 10


@dataclass(frozen=True)
class Protocol:
    id: str
    description: str
    #: training interference: i.i.d. at this probability unless the run overrides --level
    train_level: float
    train_schedule: str
    #: each member trains until its periodic evaluation reaches the env's target, or this many episodes
    max_train_episodes: int
    #: periodic evaluation (Algorithm 1's eval_steps): every this many env steps ...
    eval_every_steps: int
    #: ... with this many greedy episodes under the training interference
    eval_episodes_during_training: int
    #: extra env-step cap for envs without a short episode limit (None: episodes alone bound training)
    max_train_steps: int | None
    test_conditions: tuple[TestCondition, ...]
    test_episodes: int  # evaluation episodes per condition and seed
    default_seeds: int  # what `resilbench run` uses when --seeds is not given
    leaderboard_min_seeds: int
    clever_q: CleverQSettings
    #: seed offsets: evaluation streams are derived from (run seed, condition, episode) and never from the agent
    eval_seed_base: int = 1_000_003
    #: episodes of the periodic evaluations: "repeated" (v1: every evaluation replays the same paired episodes) or
    #: "fresh" (each evaluation plays new episodes, from a stream disjoint from the test episodes' streams)
    periodic_episodes: str = "repeated"
    #: whether a learner stops at the env's target (False: the fixed budget of max_train_episodes/steps)
    stop_at_target: bool = True
    #: how results are summarised over seeds: "finished-t" (v1: seeds that did not fail, Student-t intervals)
    #: or "all-bootstrap" (every seed counts; percentile bootstrap intervals of the mean and IQM)
    summary: str = "finished-t"
    #: bootstrap replicates and interval coverage of the "all-bootstrap" summary
    bootstrap_reps: int = 2000
    confidence: float = 0.95
    #: the ATE's potential outcomes (appendix C, Eqs. 9-10): "observed" (v1: Q of the state actually observed, so
    #: the outcome under treatment is missing on clean steps) or "counterfactual" (Q under I(s_t) and s_t at every
    #: step, I(x_t) drawn counterfactually where the schedule left the frame clean)
    ate_outcomes: str = "observed"
    #: test conditions whose steps the DoWhy refutations test, per seed, when the causal extra is installed
    refute_conditions: tuple[str, ...] = ()
    #: simulations per DoWhy refuter
    refute_simulations: int = 10
    #: the label predictor's recall, false-positive rate and balanced accuracy, and AC-Rate on interfered steps
    detection: bool = False
    #: the default ``eps`` of the gradient attacks per env id, in each attack's own units (calibrated stds for
    #: vector states), chosen from measurements so that an undefended DQN loses a clear share of its return at the
    #: protocol's training level (docs/interference.md); below the run's ``-i eps``, above the env's defaults.
    #: Envs not listed keep the attack's own default.
    attack_eps: dict[str, float] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready (tuples become lists), so it compares equal to what results.json holds.

        ``attack_eps`` came with ciq-aaai22-v3; a protocol without budgets leaves it out, so the records of the
        older protocols are what they always were.
        """
        out = json.loads(json.dumps(asdict(self)))
        if not out["attack_eps"]:
            del out["attack_eps"]
        return out


def _levels(*levels: float) -> tuple[TestCondition, ...]:
    return tuple(TestCondition(name=f"p={p:.2f}", schedule="iid", level=p) for p in levels)


CIQ_AAAI22_V1 = Protocol(
    id="ciq-aaai22-v1",
    description="The CIQ paper's protocol (Yang et al., AAAI 2022): train under 20% i.i.d. interference until the "
    "target or 400 episodes; test at 0-50% i.i.d., on the cosine schedule and on the Markov schedule of appendix E.",
    train_level=0.2,
    train_schedule="iid",
    max_train_episodes=400,
    eval_every_steps=2000,
    eval_episodes_during_training=5,
    max_train_steps=None,
    test_conditions=_levels(0.0, 0.1, 0.2, 0.3, 0.4, 0.5)
    + (
        TestCondition(name="cosine", schedule="cosine", options={"low": 0.0, "high": 0.3, "every": 10}),
        TestCondition(name="markov", schedule="markov", options={"p11": 0.55, "p10": 0.05}),
    ),
    test_episodes=10,
    default_seeds=3,
    leaderboard_min_seeds=10,
    clever_q=CleverQSettings(),
)

#: protocol v2's CLEVER-Q: valid for switched agents, on the agent's own states, R in calibrated units, with the
#: measured radius beside it (the state counts and search steps are sized to the main job's cost: docs/metrics.md)
_CLEVER_Q_V2 = dataclasses.replace(CleverQSettings(), units="calibrated", switch="soft", states_per_condition=16,
                                   radius_bisections=8, radius_steps=10)

#: protocol v2's metric rules beside the statistics (docs/metrics.md)
_METRICS_V2: dict[str, Any] = {"ate_outcomes": "counterfactual", "refute_conditions": ("p=0.20",),
                               "refute_simulations": 3, "detection": True}

CIQ_AAAI22_V2 = dataclasses.replace(
    CIQ_AAAI22_V1,
    id="ciq-aaai22-v2",
    description="ciq-aaai22-v1 made sound: every seed counts, bootstrap intervals over seeds with IQM, periodic "
    "evaluations on fresh episodes disjoint from the test episodes, 10 seeds by default; CLEVER-Q of switched "
    "agents on their soft relaxation, on their own states per condition, in calibrated units, with the measured "
    "adversarial radius; the ATE from potential outcomes; detection rates of the label predictor.",
    default_seeds=10,
    periodic_episodes="fresh",
    summary="all-bootstrap",
    clever_q=_CLEVER_Q_V2,
    **_METRICS_V2,
)

#: ciq-aaai22-v2 with gradient attacks at budgets that matter: eps chosen per env from measurements
#: (docs/interference.md, "Default budgets"); an env without a measurement keeps each attack's own default
CIQ_AAAI22_V3 = dataclasses.replace(
    CIQ_AAAI22_V2,
    id="ciq-aaai22-v3",
    description="ciq-aaai22-v2 with measured attack budgets: the gradient attacks' default eps per env, chosen so "
    "that an undefended DQN loses a clear share of its return at p = 0.2 (CartPole-v0: 1 calibrated std); envs "
    "not yet measured keep the attacks' own default.",
    attack_eps={"cartpole-v0": 1.0},
)

#: ciq-aaai22-v2 without the early stop: every learner trains for the whole budget
CIQ_FIXED_BUDGET_V1 = dataclasses.replace(
    CIQ_AAAI22_V2,
    id="ciq-fixed-budget-v1",
    description="ciq-aaai22-v2 with a fixed training budget: no stop at the target, 400 episodes for every learner.",
    stop_at_target=False,
)

# A tiny protocol for tests and smoke runs: same structure, budgets cut to seconds.
SMOKE_V1 = Protocol(
    id="smoke-v1",
    description="A seconds-long smoke test of the whole pipeline; its numbers mean nothing.",
    train_level=0.2,
    train_schedule="iid",
    max_train_episodes=3,
    eval_every_steps=50,
    eval_episodes_during_training=1,
    max_train_steps=300,
    test_conditions=_levels(0.0, 0.2)
    + (
        TestCondition(name="cosine", schedule="cosine", options={"low": 0.0, "high": 0.3, "every": 10}),
        TestCondition(name="markov", schedule="markov", options={"p11": 0.55, "p10": 0.05}),
    ),
    test_episodes=1,
    default_seeds=2,
    leaderboard_min_seeds=2,
    clever_q=CleverQSettings(n_states=4, n_batches=5, batch_size=8),
)

#: smoke-v1 with ciq-aaai22-v2's rules, for tests of them
SMOKE_V2 = dataclasses.replace(SMOKE_V1, id="smoke-v2", description="smoke-v1 under ciq-aaai22-v2's rules; its "
                               "numbers mean nothing.", periodic_episodes="fresh", summary="all-bootstrap",
                               bootstrap_reps=500,
                               clever_q=dataclasses.replace(_CLEVER_Q_V2, n_states=4, n_batches=5, batch_size=8,
                                                            states_per_condition=4, radius_bisections=3,
                                                            radius_steps=3),
                               **_METRICS_V2 | {"refute_simulations": 1})

#: the protocol ``resilbench run`` and the leaderboards use unless told otherwise (docs/protocol.md says why)
DEFAULT_PROTOCOL = CIQ_AAAI22_V3.id

PROTOCOLS: dict[str, Protocol] = {p.id: p for p in (CIQ_AAAI22_V1, CIQ_AAAI22_V2, CIQ_AAAI22_V3, CIQ_FIXED_BUDGET_V1,
                                                    SMOKE_V1, SMOKE_V2)}


def same_budgets(a: Protocol, b: Protocol) -> bool:
    """Whether ``a`` and ``b`` differ in their attack budgets at most: the same training, test and metric work."""
    return dataclasses.replace(a, id=b.id, description=b.description, attack_eps=b.attack_eps) == b


def get_protocol(protocol_id: str) -> Protocol:
    try:
        return PROTOCOLS[protocol_id.lower()]
    except KeyError:
        import difflib

        close = difflib.get_close_matches(protocol_id.lower(), PROTOCOLS, n=2)
        hint = f"; did you mean {' or '.join(map(repr, close))}?" if close else ""
        raise UnknownIdError(f"unknown protocol {protocol_id!r}{hint} (known: {', '.join(PROTOCOLS)})") from None
