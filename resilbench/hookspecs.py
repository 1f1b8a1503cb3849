"""The plugin hooks: the whole surface a plugin package implements.

A plugin is a module (or object) with functions marked ``@resilbench.hookimpl``,
declared in its ``pyproject.toml`` under ``[project.entry-points.resilbench]``.
Each hook is handed a typed registrar and calls it once per component.
resilbench's own environments, interferences and agents register through these
same hooks. ``docs/plugins.md`` documents each hook with its signature; a test
fails when a hook is missing there.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Protocol

import pluggy

if TYPE_CHECKING:
    import click

    from resilbench.registry import AgentSpec, EnvSpec, InterferenceSpec

PROJECT = "resilbench"

hookspec = pluggy.HookspecMarker(PROJECT)
hookimpl = pluggy.HookimplMarker(PROJECT)


class EnvRegistrar(Protocol):
    def __call__(self, spec: EnvSpec) -> None: ...


class InterferenceRegistrar(Protocol):
    def __call__(self, spec: InterferenceSpec) -> None: ...


class AgentRegistrar(Protocol):
    def __call__(self, spec: AgentSpec) -> None: ...


@hookspec
def register_envs(register: EnvRegistrar) -> None:
    """Register environments: call ``register(EnvSpec(...))`` once per env."""


@hookspec
def register_interferences(register: InterferenceRegistrar) -> None:
    """Register interference types: call ``register(InterferenceSpec(...))`` once per type."""


@hookspec
def register_agents(register: AgentRegistrar) -> None:
    """Register agents: call ``register(AgentSpec(...))`` once per agent."""


@hookspec
def register_commands(cli: click.Group) -> None:
    """Add subcommands to the ``resilbench`` CLI, e.g. ``@cli.command() def mycmd(): ...``."""
