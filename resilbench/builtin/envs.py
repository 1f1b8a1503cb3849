"""Built-in envs, registered through the public `register_envs` hook."""

from __future__ import annotations

from resilbench import hookimpl


@hookimpl
def register_envs(register) -> None:
    pass
