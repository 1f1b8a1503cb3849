"""What a run is: the request (``resilbench run``'s arguments) and its resolution against the plugins.

:func:`resolve` looks every id up, validates every option and builds the
run's config, config hash, directory and code fingerprint before any work
starts, so bad input fails fast and in one line.
"""

from __future__ import annotations

import re
from dataclasses import asdict, dataclass, field, is_dataclass
from pathlib import Path
from typing import Any

import numpy as np

from resilbench.errors import ConfigError
from resilbench.fingerprint import code_fingerprint
from resilbench.harness import checks
from resilbench.harness.protocol import DEFAULT_PROTOCOL, Protocol, get_protocol
from resilbench.options import parse_value
from resilbench.plugins import get_plugins
from resilbench.registry import AgentSpec, EnvSpec, InterferenceSpec
from resilbench.results import config_hash


@dataclass
class RunRequest:
    """Everything ``resilbench run`` was asked for."""

    env_id: str = "cartpole-v0"
    agent_id: str = "dqn"
    interference_id: str = "blackout"
    level: float | None = None
    test_interference_id: str | None = None
    first_seed: int = 0
    n_seeds: int | None = None
    protocol_id: str = DEFAULT_PROTOCOL
    out_dir: str = "runs"
    agent_options: dict[str, Any] = field(default_factory=dict)
    interference_options: dict[str, Any] = field(default_factory=dict)
    env_options: dict[str, Any] = field(default_factory=dict)
    record: str | None = None  # "" means <run dir>/rollouts.rrd
    record_episodes: int = 1
    record_seeds: tuple[int, ...] | None = None  # None: every seed
    record_conditions: tuple[str, ...] | None = None  # None: every test condition
    record_saliency: bool = False
    record_jpeg_quality: int | None = None
    shared_parameters: bool = False  # multi-agent envs: one learner per seed shared by all agents
    #: budget curves after the test conditions (harness/budget.py): the sweep on, its eps grid and its levels
    eps_sweep: bool = False
    eps_grid: tuple[float, ...] | None = None  # None: the default grid of the env's kind of frames
    eps_levels: tuple[float, ...] | None = None  # None: p = 1 and the protocol's i.i.d. levels above 0


@dataclass
class Resolved:
    """The request resolved against the installed plugins and the protocol."""

    protocol: Protocol
    env: EnvSpec
    agent: AgentSpec
    train_interference: InterferenceSpec
    test_interference: InterferenceSpec
    level: float
    seeds: list[int]
    agent_config: dict[str, Any]
    config: dict[str, Any]
    config_hash: str
    run_dir: Path
    #: the code that produces the numbers (:func:`resilbench.fingerprint.code_fingerprint`)
    fingerprint: dict[str, Any]
    #: what was asked for (agent options as given, recording, shared parameters)
    request: RunRequest
    #: the env options as values (``config["env"]["options"]`` keeps the strings given)
    env_options: dict[str, Any] = field(default_factory=dict)
    #: trained parameters per member of the agent as configured (``None``: it does not say)
    agent_parameters: int | None = None


def resolve(request: RunRequest) -> Resolved:
    """Look everything up and validate it, before any work starts (bad input fails fast)."""
    plugins = get_plugins()
    protocol = get_protocol(request.protocol_id)
    env = plugins.envs.get(request.env_id)
    env.check_available()
    if request.shared_parameters and env.observation != "multi-agent":
        raise ConfigError(f"--shared-parameters applies to multi-agent envs; {env.id} is single-agent")
    agent = plugins.agents.get(request.agent_id)
    agent.check_available()
    train_intf = plugins.interferences.get(request.interference_id)
    test_intf = plugins.interferences.get(request.test_interference_id or request.interference_id)
    level = protocol.train_level if request.level is None else float(request.level)
    if not 0.0 <= level <= 1.0:
        raise ConfigError(f"--level must be in [0, 1], got {level:g}")
    n_seeds = protocol.default_seeds if request.n_seeds is None else request.n_seeds
    checks.check_seeds(request.first_seed, n_seeds)
    seeds = list(range(request.first_seed, request.first_seed + n_seeds))
    checks.check_recording(request, protocol, seeds)

    from resilbench.agents.config import build_config

    env_options = {k: parse_value(v) for k, v in request.env_options.items()}
    frame_space, action_space = checks.probe_env(env, env_options)
    agent_class = agent.load()
    options = build_config(agent_class.Config, request.agent_options, env.agent_defaults, owner=agent.id)
    checks.check_device(getattr(options, "device", "cpu"))  # before config_for_env, which may build networks
    agent_config = plain(agent_class.config_for_env(options, env, frame_space, action_space))
    # multi-agent runs: at least one member per seed
    checks.check_agent(agent_config, env, frame_space, n_seeds, checks.training_transitions(protocol, env, env_options))
    interference_options = {k: parse_value(v) for k, v in request.interference_options.items()}
    checks.protocol_owned_options(interference_options)
    train_options = interference_params(train_intf, env, budgeted(protocol, env, train_intf, interference_options),
                                        frame_space)
    test_options = interference_params(test_intf, env, budgeted(protocol, env, test_intf, interference_options),
                                       frame_space)
    config = {
        "protocol_id": protocol.id,
        "env": {"id": env.id, "options": dict(request.env_options), "spec": numbers_spec(env)},
        "agent": {"id": agent.id, "config": agent_config, "spec": agent.to_dict()}
        | ({"shared_parameters": request.shared_parameters} if env.observation == "multi-agent" else {}),
        "interference": {
            "train": {"id": train_intf.id, "level": level, "schedule": protocol.train_schedule, "options": train_options},
            "test": {"id": test_intf.id, "level": None, "schedule": "protocol", "options": test_options},
        },
    }
    if request.eps_sweep or request.eps_grid is not None or request.eps_levels is not None:
        from resilbench.harness.budget import resolve_budget  # only a run with a sweep has this entry (and hash)

        config["budget"] = resolve_budget(test_intf, env, env_options, protocol, request.eps_grid, request.eps_levels)
    chash = config_hash(config)
    name = "__".join([env.id, agent.id, f"{train_intf.id}-{level:g}"])
    if test_intf.id != train_intf.id:
        name += f"__test-{test_intf.id}"
    if request.shared_parameters:
        name += "__shared"
    run_dir = Path(request.out_dir) / f"{re.sub(r'[^A-Za-z0-9_.=-]+', '_', name)}__{chash[:8]}"
    fingerprint = code_fingerprint([env, agent, train_intf, test_intf])
    from resilbench.agents.factory import make_agent

    parameters = make_agent(agent, env, [seeds[0]], request.agent_options, env_options=env_options,
                            observation_space=frame_space, action_space=action_space).parameter_count()
    return Resolved(protocol, env, agent, train_intf, test_intf, level, seeds, agent_config, config, chash, run_dir,
                    fingerprint, request, env_options, parameters)


def components(resolved: Resolved) -> dict[str, dict[str, str]]:
    """Each component of the run with the distribution that registered it (for provenance)."""
    registry = get_plugins()
    parts = {"env": (registry.envs, resolved.env), "agent": (registry.agents, resolved.agent),
             "train_interference": (registry.interferences, resolved.train_interference),
             "test_interference": (registry.interferences, resolved.test_interference)}
    return {role: {"id": spec.id, "distribution": reg.source(spec.id)} for role, (reg, spec) in parts.items()}


def request_record(request: RunRequest) -> dict[str, Any]:
    """What ``results.json`` keeps of the request: enough to run any of its seeds again (``leaderboard verify``)."""
    return {
        "env_id": request.env_id, "agent_id": request.agent_id, "interference_id": request.interference_id,
        "level": request.level, "test_interference_id": request.test_interference_id,
        "protocol_id": request.protocol_id, "agent_options": dict(request.agent_options),
        "interference_options": dict(request.interference_options), "env_options": dict(request.env_options),
        "shared_parameters": request.shared_parameters,
    } | ({"eps_sweep": True, "eps_grid": None if request.eps_grid is None else list(request.eps_grid),
          "eps_levels": None if request.eps_levels is None else list(request.eps_levels)}
         if request.eps_sweep or request.eps_grid is not None or request.eps_levels is not None else {})


def numbers_spec(env: EnvSpec) -> dict[str, Any]:
    """The env spec as it enters the config hash: without ``vector_entry_point``, which must not change results."""
    spec = env.to_dict()
    spec.pop("vector_entry_point", None)
    return spec


def budgeted(protocol: Protocol, env: EnvSpec, spec: InterferenceSpec, options: dict[str, Any]) -> dict[str, Any]:
    """``options`` with the protocol's attack budget for ``env`` as ``eps``, where the gradient attack takes one.

    A type takes it where an explicit ``-i eps`` would reach a part of it: its own ``eps``, or a mixture
    component's. An explicit ``eps`` always wins; a type that takes none, or an env the protocol has no
    budget for, keeps ``options`` as given.
    """
    from resilbench.interference.options import configure

    eps = protocol.attack_eps.get(env.id)
    if eps is None or "eps" in options or not spec.needs_gradients:
        return options
    candidate = {"eps": eps} | options
    try:
        configure(spec.id, level=None, options=candidate, defaults=env.interference_defaults)
    except ConfigError:  # no part of this type has an eps (the same options without it are checked later)
        return options
    return candidate


def interference_params(spec: InterferenceSpec, env: EnvSpec, options: dict[str, Any],
                        frame_space: Any = None) -> dict[str, Any]:
    """Validate ``options`` for interference ``spec`` on ``env``; return the type's full parameters.

    Schedules are the protocol's, so schedule options are refused here. With
    ``frame_space`` (one frame of the env), the type (and each component of a
    mixture) must accept such frames (``Interference.check_space``): JPEG on a
    state vector fails here, not an hour into a run.
    """
    from resilbench.interference.options import configure

    interference, _ = configure(spec.id, level=None, options=options, defaults=env.interference_defaults)
    if frame_space is not None:
        from resilbench.interference.base import FrameSpace

        space = FrameSpace.from_space(frame_space, env.observation == "pixels")
        for part in (interference, *getattr(interference, "components", ())):
            part.check_space(space)
    return plain(interference.params)


def plain(value: Any) -> Any:
    if is_dataclass(value) and not isinstance(value, type):
        value = asdict(value)
    if isinstance(value, dict):
        return {k: plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [plain(v) for v in value]
    if isinstance(value, np.generic):
        return value.item()
    return value


def without_schedule(options: dict[str, Any]) -> dict[str, Any]:
    return {k: v for k, v in options.items() if k != "schedule"}
