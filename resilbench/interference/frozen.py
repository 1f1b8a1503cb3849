"""Frozen frame: ``I(x_t) = x'_{t-1}`` (Section 3.1, "Frozen Frame")."""

from __future__ import annotations

import numpy as np

from resilbench.interference.base import Batch, Interference


class FrozenFrame(Interference):
    """Show the previously observed frame again.

    ``x'_{t-1}`` is the frame the agent saw last, so while the interference
    persists the screen stays at the first frozen frame, as the paper
    describes. The first frame of an episode has no previous frame: it is
    left clean and labelled 0 even when the schedule drew ``i_t = 1`` (a
    label of 1 on an unchanged frame would teach a label predictor noise).
    """

    type_id = "frozen-v0"

    def __init__(self) -> None:
        pass

    def applicable(self, batch: Batch) -> np.ndarray:
        return batch.has_previous.copy()

    def corrupt(self, batch: Batch) -> np.ndarray:
        return batch.previous.copy()
