"""Make registered components: an env wrapped with an interference, a vector env, an agent.

``make_env("cartpole-v0", "gaussian-v0", level=0.2, seed=0)`` looks the env up
in the plugin registry, creates it with ``spec.load()(**spec.kwargs)`` and
wraps it with :class:`~resilbench.interference.wrappers.InterferenceWrapper`
(or the PettingZoo wrapper for multi-agent envs). Interference defaults come
from ``EnvSpec.interference_defaults``; the calibration that Gaussian noise,
vector ``eps`` and white-out need is recorded on a separate fresh env, as
``EnvSpec.calibration`` says, and cached.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

from resilbench import plugins
from resilbench.errors import ConfigError
from resilbench.registry import EnvSpec


def _factory(spec: EnvSpec) -> Callable[[], Any]:
    spec.check_available()

    def make() -> Any:
        return spec.load()(**spec.kwargs)

    return make


def _calibration_source(spec: EnvSpec, make: Callable[[], Any]) -> Callable[[], Any]:
    """Compute (or load) ``spec``'s calibration on a fresh env, only when a type asks for it."""

    def source() -> Any:
        from resilbench.interference.calibration import load_or_calibrate

        return load_or_calibrate(
            make,
            spec.id,
            pixels=spec.observation == "pixels",
            env_kwargs=spec.kwargs,
            config=spec.calibration,
            parallel=spec.observation == "multi-agent",
        )

    return source


def make_env(
    env_id: str,
    interference: str | None = None,
    level: float | None = None,
    seed: int | None = None,
    **options: Any,
) -> Any:
    """Make env ``env_id`` wrapped with ``interference`` (see :class:`~resilbench.interference.wrappers.InterferenceWrapper`).

    ``level`` is the interference probability (the schedule's mean level),
    ``seed`` seeds the interference and the env's first reset, and
    ``options`` are the type's parameters and the schedule's (``eps=0.05``,
    ``schedule="markov"``, ``p11=0.55``...); unknown names raise
    :class:`~resilbench.errors.ConfigError` listing the valid ones. With
    ``interference=None`` every frame is clean but the info keys are still
    reported. Multi-agent envs return a PettingZoo ``ParallelEnv``.
    """
    spec = plugins.envs().get(env_id)
    make = _factory(spec)
    pixels = spec.observation == "pixels"
    common = dict(
        level=level,
        seed=seed,
        calibration=_calibration_source(spec, make),
        pixels=pixels,
        defaults=spec.interference_defaults,
        **options,
    )
    if spec.observation == "multi-agent":
        from resilbench.interference.multiagent import ParallelInterferenceWrapper

        return ParallelInterferenceWrapper(make(), interference, **common)
    from resilbench.interference.wrappers import InterferenceWrapper

    return InterferenceWrapper(make(), interference, **common)


def make_vector_env(
    env_id: str,
    num_envs: int,
    interference: str | None = None,
    level: float | None = None,
    seeds: int | Sequence[int] | None = None,
    *,
    vectorization: str = "sync",
    autoreset_mode: Any = None,
    **options: Any,
) -> Any:
    """``num_envs`` copies of env ``env_id`` in one Gymnasium vector env, with one interference engine.

    Sub-env ``j`` is seeded with ``seeds[j]`` (an int ``s`` means ``s + j``)
    for its first reset and its interference. ``autoreset_mode`` defaults to
    same-step autoreset, the mode the harness uses. ``vectorization`` is
    ``"sync"`` (fastest for small envs) or ``"async"`` (one process per
    sub-env).
    """
    import gymnasium as gym

    from resilbench.interference.wrappers import VectorInterferenceWrapper

    spec = plugins.envs().get(env_id)
    if spec.observation == "multi-agent":
        raise ConfigError(f"{spec.id} is a multi-agent env: use make_env() for its ParallelEnv")
    if isinstance(num_envs, bool) or not isinstance(num_envs, int) or num_envs < 1:
        raise ConfigError(f"num_envs must be an integer >= 1, got {num_envs!r}")
    make = _factory(spec)
    mode = gym.vector.AutoresetMode.SAME_STEP if autoreset_mode is None else autoreset_mode
    if vectorization == "sync":
        vec = gym.vector.SyncVectorEnv([make] * num_envs, autoreset_mode=mode)
    elif vectorization == "async":
        vec = gym.vector.AsyncVectorEnv([make] * num_envs, autoreset_mode=mode)
    else:
        raise ConfigError(f"vectorization must be 'sync' or 'async', got {vectorization!r}")
    return VectorInterferenceWrapper(
        vec,
        interference,
        level=level,
        seeds=seeds,
        calibration=_calibration_source(spec, make),
        pixels=spec.observation == "pixels",
        defaults=spec.interference_defaults,
        **options,
    )


def make_agent(
    agent_id: str,
    env_id: str,
    *,
    seeds: Sequence[int] = (0,),
    num_interference_types: int = 1,
    **options: Any,
) -> Any:
    """Make agent ``agent_id`` for env ``env_id``: one member per seed, ``options`` over the env's agent defaults."""
    import gymnasium as gym

    agent_spec = plugins.agents().get(agent_id)
    env_spec = plugins.envs().get(env_id)
    if env_spec.observation == "multi-agent":
        raise ConfigError(f"{agent_spec.id} needs a single-agent env; {env_spec.id} is multi-agent")
    if agent_spec.discrete_actions and env_spec.action_space != "discrete":
        raise ConfigError(f"{agent_spec.id} needs discrete actions; {env_spec.id} has {env_spec.action_space} actions")
    if num_interference_types > 1 and not agent_spec.multi_interference:
        raise ConfigError(f"{agent_spec.id} cannot be trained on a mixture of interference types")
    env = _factory(env_spec)()
    try:
        observation_space, action_space = env.observation_space, env.action_space
    finally:
        env.close()
    if agent_spec.discrete_actions and not isinstance(action_space, gym.spaces.Discrete):
        raise ConfigError(f"{agent_spec.id} needs a Discrete action space, {env_spec.id} has {action_space}")
    cls = agent_spec.load()
    return cls(
        observation_space,
        action_space,
        seeds=list(seeds),
        frame_stack=env_spec.frame_stack,
        config={**env_spec.agent_defaults, **options},
        num_interference_types=num_interference_types,
    )
