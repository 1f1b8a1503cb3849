"""Errors that reach users.

Every mistake a user can make (an unknown id, an out-of-range level, a corrupt
result file, a broken plugin) raises a :class:`ResilbenchError`. The CLI turns
it into one line on stderr and a non-zero exit code; Python callers can catch
it like any other exception.
"""

from __future__ import annotations


class ResilbenchError(Exception):
    """A user-facing error: its message is one line and says what to do."""


class UnknownIdError(ResilbenchError, KeyError):
    """An id that no installed plugin registered."""

    def __str__(self) -> str:  # KeyError would quote the message
        return str(self.args[0])


class DuplicateIdError(ResilbenchError):
    """Two plugins registered the same id."""


class ConfigError(ResilbenchError, ValueError):
    """A bad option value (level outside [0, 1], negative eps, ...)."""


class MissingExtraError(ResilbenchError, ImportError):
    """A component needs an optional dependency that is not installed."""
