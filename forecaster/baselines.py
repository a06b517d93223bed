"""Parameter-free forecasters every learnt model is compared with."""

from __future__ import annotations

import numpy as np

from forecaster.layout import CHICO_LAYOUT, PoseLayout, check_past


class ZeroVelocity:
    """Holds the last observed pose for the whole horizon (a strong baseline, Martinez 2017)."""

    name = "zero_velocity"

    def __init__(self, layout: PoseLayout = CHICO_LAYOUT) -> None:
        self.layout = layout

    def predict(self, past) -> np.ndarray:
        past = check_past(past, self.layout)
        return np.repeat(past[:, -1:], self.layout.output_frames, axis=1)


class ConstantVelocity:
    """Extrapolates each joint with its last observed velocity (one frame difference)."""

    name = "const_velocity"

    def __init__(self, layout: PoseLayout = CHICO_LAYOUT) -> None:
        self.layout = layout

    def predict(self, past) -> np.ndarray:
        past = check_past(past, self.layout)
        velocity = past[:, -1] - past[:, -2]  # per frame
        steps = np.arange(1, self.layout.output_frames + 1, dtype=np.float64)
        return past[:, -1:] + steps[None, :, None, None] * velocity[:, None]
