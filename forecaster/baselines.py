"""Baselines every learnt model is compared with: two parameter-free ones and a fitted linear
one."""

from __future__ import annotations

import numpy as np

from forecaster.errors import ForecasterError
from forecaster.layout import CHICO_LAYOUT, BodyFrameForecaster, PoseLayout, check_past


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


class LinearRegression(BodyFrameForecaster):
    """Ridge regression from the observed displacements to the forecast displacements, in the
    body frame: a fitted baseline with the learnt models' input and output representation but
    no graph, depth or non-linearity. It shows how much of a source is linearly predictable from
    the training clips.

    Features: earlier frames minus the last, and the last pose (body frame, m), plus a bias.
    Targets: every forecast frame minus the last observed pose. Each joint's outputs are fitted
    on the windows that recorded that joint, so unrecorded joints (Vicon legs) never train it.
    """

    name = "linear"

    def __init__(self, layout: PoseLayout = CHICO_LAYOUT, ridge: float = 1.0) -> None:
        if not ridge >= 0.0:
            raise ForecasterError(f"ridge penalty must be >= 0, got {ridge}")
        self.layout = layout
        self.ridge = ridge
        self.weights: np.ndarray | None = None
        """``(features + 1, T_out V 3)`` once fitted."""

    @staticmethod
    def _features(past_body: np.ndarray) -> np.ndarray:
        n = past_body.shape[0]
        disp = (past_body[:, :-1] - past_body[:, -1:]).reshape(n, -1)
        return np.concatenate([disp, past_body[:, -1].reshape(n, -1), np.ones((n, 1))], axis=1)

    def fit(self, windows) -> "LinearRegression":
        """Least squares on ``forecaster.data.Windows`` (world frame); returns ``self``."""
        if len(windows) == 0:
            raise ForecasterError("cannot fit the linear baseline on zero windows")
        past, future, mask = windows.body_frame()
        if past.shape[1:] != (self.layout.input_frames, self.layout.num_joints, 3) or \
                future.shape[1] != self.layout.output_frames:
            raise ForecasterError(f"windows of shape {past.shape[1:]} -> {future.shape[1:]} do "
                                  f"not match the layout {self.layout}")
        x = self._features(past.astype(np.float64))
        y = (future - past[:, -1:]).astype(np.float64)  # (N, T_out, V, 3)
        t_out, v = self.layout.output_frames, self.layout.num_joints
        weights = np.zeros((x.shape[1], t_out, v, 3))
        penalty = self.ridge * np.eye(x.shape[1])
        penalty[-1, -1] = 0.0  # the bias is not shrunk
        for j in range(v):  # one solve per joint: its own recorded windows
            rows = mask[:, :, j].all(axis=1)
            if not rows.any():
                continue  # never recorded: forecast its last position
            xj = x[rows]
            sol = np.linalg.solve(xj.T @ xj + penalty, xj.T @ y[rows, :, j].reshape(-1, t_out * 3))
            weights[:, :, j] = sol.reshape(-1, t_out, 3)
        self.weights = weights.reshape(x.shape[1], -1)
        return self

    @property
    def parameters(self) -> int:
        return 0 if self.weights is None else int(self.weights.size)

    @property
    def nonzero(self) -> int:
        return 0 if self.weights is None else int(np.count_nonzero(self.weights))

    def predict_body(self, past_body: np.ndarray) -> np.ndarray:
        if self.weights is None:
            raise ForecasterError("the linear baseline is not fitted yet: call fit(windows)")
        n = past_body.shape[0]
        out = self._features(past_body.astype(np.float64)) @ self.weights
        shape = (n, self.layout.output_frames, self.layout.num_joints, 3)
        return (out.reshape(shape) + past_body[:, -1:]).astype(np.float32)
