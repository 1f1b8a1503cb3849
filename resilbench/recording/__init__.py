"""Rerun recordings of evaluation rollouts and training scalars.

``resilbench run --record`` writes every recorded evaluation step (the clean
and the corrupted observation, the interference flag and type, the agent's
predicted label, Q-values, chosen and clean-counterfactual actions, reward)
to a rerun ``.rrd`` file; ``resilbench inspect`` opens it. The layout is in
:mod:`resilbench.recording.entities` and ``docs/recording.md``.

rerun-sdk is an optional extra: this package imports it only inside the
functions that need it, so importing :mod:`resilbench.recording.entities`
(which the harness does for every results.json) costs nothing.
"""

from __future__ import annotations

from types import ModuleType

from resilbench.errors import MissingExtraError

INSTALL_HINT = "pip install 'resilbench[rerun]'"

#: the rerun application id of every resilbench recording
APPLICATION_ID = "resilbench"


def require_rerun() -> ModuleType:
    """Import and return ``rerun``, or raise a one-line error that says how to install it."""
    try:
        import rerun
    except ImportError:
        raise MissingExtraError(f"recordings need rerun-sdk: install it with {INSTALL_HINT}") from None
    return rerun
