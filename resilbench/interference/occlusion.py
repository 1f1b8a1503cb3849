"""Black-out and white-out: the whole frame replaced by its minimum or maximum intensity."""

from __future__ import annotations

import numpy as np

from resilbench.interference.base import Batch, FrameSpace, Interference, require_calibration


class BlackOut(Interference):
    """``I(x) = 0`` over the whole observation (Section 3.1, "Observation Black-Out").

    Every element is zeroed (the authors' demo code zeroed only 3 of 4
    CartPole dimensions). Where 0 lies outside the observation space, the
    engine's clipping moves it to the nearest bound.
    """

    type_id = "blackout-v0"

    def __init__(self) -> None:
        pass

    def corrupt(self, batch: Batch) -> np.ndarray:
        return np.zeros_like(batch.frames)


class WhiteOut(Interference):
    """``I(x) = x_max``: every element at its maximum intensity (appendix, "White-out Ablation").

    The maximum is the observation space's ``high`` where it is finite, and
    otherwise the largest value of that element seen in the calibration
    rollout (for pixels, the largest pixel value).
    """

    type_id = "whiteout-v0"

    def __init__(self) -> None:
        pass

    def needs_calibration(self, space: FrameSpace) -> bool:
        return not bool(np.all(np.isfinite(space.high)))

    def corrupt(self, batch: Batch) -> np.ndarray:
        high = batch.space.high
        if not np.all(np.isfinite(high)):
            high = np.where(np.isfinite(high), high, require_calibration(batch, self.type_id).max)
        return np.broadcast_to(high, batch.frames.shape).copy()
