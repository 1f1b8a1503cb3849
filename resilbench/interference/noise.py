"""Gaussian noise: ``I(x) = x + n`` (Section 3.1)."""

from __future__ import annotations

import numpy as np

from resilbench.interference.base import Batch, FrameSpace, Interference, check_number, require_calibration


class GaussianNoise(Interference):
    """Add zero-mean Gaussian noise whose variance is that of the recorded clean states.

    The paper sets the noise variance to "the variance of all recorded
    states". We record it with the calibration rollout
    (:mod:`resilbench.interference.calibration`): per dimension for vector
    states, one scalar over all pixels for pixel frames. ``sigma`` scales the
    noise's standard deviation (1 = the paper's setting). Each frame's noise
    comes from its env's seeded noise generator.
    """

    type_id = "gaussian-v0"

    def __init__(self, *, sigma: float = 1.0) -> None:
        self.sigma = check_number("sigma", sigma, low=0.0)

    def needs_calibration(self, space: FrameSpace) -> bool:
        return True

    def corrupt(self, batch: Batch) -> np.ndarray:
        std = self.sigma * require_calibration(batch, self.type_id).std
        shape = batch.space.shape
        noise = np.stack([rng.standard_normal(shape) for rng in batch.rngs])
        return batch.frames + noise * std
