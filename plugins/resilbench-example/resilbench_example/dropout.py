"""Sensor drop-out: an interference type written against resilbench's public interface."""

from __future__ import annotations

import numpy as np

from resilbench.interference.base import Batch, Interference, check_probability


class SensorDropout(Interference):
    """``I(x)_j = 0`` with probability ``rate``, else ``x_j``, for each dimension ``j`` independently."""

    type_id = "example/dropout-v0"

    def __init__(self, *, rate: float = 0.5) -> None:
        self.rate = check_probability("rate", rate)

    def corrupt(self, batch: Batch) -> np.ndarray:
        out = batch.frames.copy()
        for i, rng in enumerate(batch.rngs):
            out[i][rng.random(out[i].shape) < self.rate] = 0.0
        return out
