"""Built-in interferences, registered through the public `register_interferences` hook."""

from __future__ import annotations

from resilbench import hookimpl


@hookimpl
def register_interferences(register) -> None:
    pass
