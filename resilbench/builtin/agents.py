"""Built-in agents, registered through the public `register_agents` hook."""

from __future__ import annotations

from resilbench import hookimpl


@hookimpl
def register_agents(register) -> None:
    pass
