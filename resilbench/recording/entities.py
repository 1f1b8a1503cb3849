"""The stable entity paths and timelines of a resilbench recording.

These names are a contract: they are what ``docs/recording.md`` documents,
what ``results.json`` lists under ``"recording": {"entities": ...}`` and what
scripts that read recordings rely on. Changing one means bumping
:data:`ENTITY_SCHEMA_VERSION`.

Placeholders in the patterns:

- ``{seed}``: the run seed (not the member index);
- ``{condition}``: the test condition's name made path-safe by :func:`path_part`
  (``p=0.20`` becomes ``p_0.20``; ``cosine`` and ``markov`` stay as they are);
- ``{episode}``: the evaluation episode index within that condition (0-based);
- ``{dim}``: a vector observation's dimension name (``EnvSpec.obs_names``,
  else ``dim_0``, ``dim_1``, ...);
- ``{metric}``: a training metric's name as the agent reports it, its
  ``/``-separated parts kept as path levels (``losses/td``).

This module imports nothing heavy: the harness reads :data:`ENTITY_PATHS`
when it writes ``results.json``, with or without rerun installed.
"""

from __future__ import annotations

import re

#: version of the layout below; stored in every recording's properties
ENTITY_SCHEMA_VERSION = 1

# Timelines. Every per-step row carries both `step` and `episode`; episode
# summaries carry `episode` only; training scalars carry `train_step` only.
STEP = "step"  # t within an episode, 0-based
EPISODE = "episode"  # evaluation episode index
TRAIN_STEP = "train_step"  # env steps of training, per member
TIMELINES = (STEP, EPISODE, TRAIN_STEP)

#: the root of one recorded evaluation episode; everything per step lives below it
ROLLOUT = "seed_{seed}/{condition}/episode_{episode}"

OBS_CORRUPTED = ROLLOUT + "/obs/corrupted"  # pixel envs: the frame the agent received (Image)
OBS_CLEAN = ROLLOUT + "/obs/clean"  # pixel envs: the frame before interference (Image)
OBS_SALIENCY = ROLLOUT + "/obs/corrupted/saliency"  # pixel envs, on request: RGBA overlay on the frame
OBS_DIM_CORRUPTED = ROLLOUT + "/obs/{dim}/corrupted"  # vector envs: one series per dimension
OBS_DIM_CLEAN = ROLLOUT + "/obs/{dim}/clean"
INTERFERENCE_ACTIVE = ROLLOUT + "/interference/active"  # 1 when the frame was interfered with, else 0
INTERFERENCE_PREDICTED = ROLLOUT + "/interference/predicted"  # the agent's p(i_t = 1), if it predicts labels
INTERFERENCE_TYPE = ROLLOUT + "/interference/type"  # text, at the first step and whenever it changes
Q_VALUES = ROLLOUT + "/q_values"  # one series per action
ACTION_CHOSEN = ROLLOUT + "/action/chosen"  # a_t, greedy on the corrupted state
ACTION_CLEAN = ROLLOUT + "/action/clean"  # a*_t, greedy on the clean state (the counterfactual)
ACTION_MISMATCH = ROLLOUT + "/action/mismatch"  # a_t at the steps where a_t != a*_t (a marker)
REWARD = ROLLOUT + "/reward"
RETURN = ROLLOUT + "/return"  # running return, including this step's reward

SUMMARY = "seed_{seed}/{condition}/summary"  # one row per recorded episode, on the `episode` timeline
SUMMARY_RETURN = SUMMARY + "/return"
SUMMARY_STEPS = SUMMARY + "/steps"
SUMMARY_INTERFERED = SUMMARY + "/interfered_steps"
SUMMARY_MISMATCHES = SUMMARY + "/action_mismatches"

TRAIN_METRIC = "seed_{seed}/train/{metric}"  # training scalars (losses, epsilon, label accuracy)

#: every entity a recording can hold, as patterns; which ones a given file has
#: depends on the env (pixels or vector), the agent (label prediction) and the options
ENTITY_PATHS: list[str] = [
    OBS_CORRUPTED,
    OBS_CLEAN,
    OBS_SALIENCY,
    OBS_DIM_CORRUPTED,
    OBS_DIM_CLEAN,
    INTERFERENCE_ACTIVE,
    INTERFERENCE_PREDICTED,
    INTERFERENCE_TYPE,
    Q_VALUES,
    ACTION_CHOSEN,
    ACTION_CLEAN,
    ACTION_MISMATCH,
    REWARD,
    RETURN,
    SUMMARY_RETURN,
    SUMMARY_STEPS,
    SUMMARY_INTERFERED,
    SUMMARY_MISMATCHES,
    TRAIN_METRIC,
]

#: a part that is reserved below ``seed_{seed}/``, so no condition may take its name
RESERVED_PARTS = frozenset({"train"})

_UNSAFE = re.compile(r"[^A-Za-z0-9_.-]+")


def path_part(name: str) -> str:
    """``name`` as one entity-path part: each run of characters outside ``[A-Za-z0-9_.-]`` becomes ``_``.

    Those characters need no escaping in rerun entity paths, so the same string
    appears in the recording, in the viewer and in these docs.
    """
    part = _UNSAFE.sub("_", str(name))
    if not part.strip("._"):
        part = "_" + part + "_"  # "", "." and ".." are not usable path parts
    return part


def metric_part(name: str) -> str:
    """A metric name as path parts: ``"losses/td"`` stays two levels, each made path-safe."""
    return "/".join(path_part(part) for part in name.split("/") if part)


def entity(pattern: str, **fields: object) -> str:
    """Fill one of the patterns above: ``entity(REWARD, seed=0, condition="p=0.20", episode=1)``.

    ``condition`` and ``dim`` go through :func:`path_part`, ``metric`` through
    :func:`metric_part`; the result has no leading slash.
    """
    safe = {}
    for key, value in fields.items():
        if key == "metric":
            safe[key] = metric_part(str(value))
        elif key in ("seed", "episode"):
            safe[key] = str(int(value))  # type: ignore[call-overload]
        else:
            safe[key] = path_part(str(value))
    return pattern.format(**safe)


def pattern_regex(pattern: str) -> re.Pattern[str]:
    """A regex that matches concrete paths of ``pattern`` and captures its placeholders by name."""
    pieces = re.split(r"\{(\w+)\}", pattern)
    out = []
    for i, piece in enumerate(pieces):
        if i % 2 == 0:
            out.append(re.escape(piece))
        elif piece == "metric":
            out.append(r"(?P<metric>[A-Za-z0-9_.-]+(?:/[A-Za-z0-9_.-]+)*)")
        elif piece in ("seed", "episode"):
            out.append(rf"(?P<{piece}>\d+)")
        else:
            out.append(rf"(?P<{piece}>[A-Za-z0-9_.-]+)")
    return re.compile("^/?" + "".join(out) + "$")
