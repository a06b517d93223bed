"""The pose layout a forecaster is built for, its input check and its body-centred frame.

Learnt models see poses in a *body frame*: origin at the last observed pelvis, x axis along the
operator's heading (horizontal, about z), z up. A forecast therefore does not depend on where the
operator stands or which way they face; ``to_body`` / ``to_world`` move poses between frames.
"""

from __future__ import annotations

import functools
from dataclasses import asdict, dataclass

import numpy as np

from forecaster.errors import ForecasterError


@dataclass(frozen=True)
class PoseLayout:
    """Window sizes and joint roles of a forecaster (defaults: CHICO, 25 fps, 15 joints)."""

    input_frames: int = 10
    """Observed frames (10 = 400 ms at 25 fps)."""
    output_frames: int = 25
    """Forecast frames (25 = 1 s at 25 fps)."""
    num_joints: int = 15
    """Joints per pose (CHICO order, see ``hrc_env.skeleton.JOINT_NAMES``)."""
    fps: float = 25.0
    """Frame rate the model was trained at (frames per second)."""
    pelvis: int = 0
    """Joint whose last observed position is the body-frame origin."""
    left_right_pairs: tuple[tuple[int, int], ...] = ((4, 1), (12, 9))
    """(left, right) joint pairs whose summed horizontal difference points to the operator's
    left; heading = left rotated -90 deg about z. CHICO: hips (4, 1) and shoulders (12, 9)."""

    def to_dict(self) -> dict:
        d = asdict(self)
        d["left_right_pairs"] = [list(p) for p in self.left_right_pairs]
        return d

    @classmethod
    def from_dict(cls, d: dict) -> "PoseLayout":
        d = dict(d)
        d["left_right_pairs"] = tuple(tuple(int(i) for i in p) for p in d["left_right_pairs"])
        return cls(**d)


CHICO_LAYOUT = PoseLayout()


def velocity_anchor(layout: PoseLayout, seconds: float) -> tuple[np.ndarray, np.ndarray]:
    """Coefficients of the velocity anchor: a forecast ``y`` becomes
    ``(1 - w) y + w c``, with ``c`` the constant-velocity extrapolation
    ``last + k (last - prev)`` of forecast frame ``k = 1..T_out`` and ``w = exp(-k dt / seconds)``.

    Over the first few frames the last observed velocity predicts better than the shipped
    SeS-GCN (docs/results/anchor.md); the weight hands the forecast over to the model within a
    few ``seconds``.
    Returns ``(1 - w, k w)``, each ``(T_out,)`` float32 (0 seconds: ``(1, 0)``, no anchor); the
    anchored forecast is ``(1 - w) y + (w + k w) last - k w prev``.
    """
    if not (np.isfinite(seconds) and seconds >= 0):
        raise ForecasterError(f"velocity anchor must be a time >= 0 s, got {seconds!r}")
    k = np.arange(1, layout.output_frames + 1, dtype=np.float64)
    w = np.exp(-k / (layout.fps * seconds)) if seconds > 0 else np.zeros_like(k)
    return (1.0 - w).astype(np.float32), (k * w).astype(np.float32)


def check_past(past, layout: PoseLayout) -> np.ndarray:
    """Validate a batch of observed poses and return it as float64 ``(B, T_in, V, 3)``."""
    try:
        arr = np.asarray(past, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ForecasterError(f"past poses must be a numeric array, got {type(past).__name__}") from exc
    want = (layout.input_frames, layout.num_joints, 3)
    if arr.ndim != 4 or arr.shape[1:] != want or arr.shape[0] < 1:
        raise ForecasterError(
            f"past poses must have shape (B, {want[0]}, {want[1]}, {want[2]}) in metres "
            f"(B >= 1 windows of {want[0]} frames x {want[1]} joints x xyz), got {arr.shape}"
        )
    if not np.all(np.isfinite(arr)):
        b, t, v, _ = np.argwhere(~np.isfinite(arr))[0]
        raise ForecasterError(
            f"past poses contain a non-finite value (window {b}, frame {t}, joint {v}); "
            "fill gaps before forecasting"
        )
    return arr


@functools.cache
def left_weights(layout: PoseLayout) -> np.ndarray:
    """``(V,)`` weights whose product with a pose's horizontal coordinates is the summed
    left-minus-right vector of ``layout.left_right_pairs`` (one matmul instead of four gathers;
    cached per layout, read-only)."""
    w = np.zeros(layout.num_joints)
    for left, right in layout.left_right_pairs:
        w[left] += 1.0
        w[right] -= 1.0
    w.setflags(write=False)
    return w


def body_frame(past: np.ndarray, layout: PoseLayout) -> tuple[np.ndarray, np.ndarray]:
    """Origin ``(B, 3)`` and rotation ``(B, 3, 3)`` (body -> world) of each window's body frame."""
    last = past[:, -1]
    left = left_weights(layout) @ last[:, :, :2]  # (B, 2): points to the operator's left
    norm = np.hypot(left[:, 0], left[:, 1])
    ok = norm > 1e-9
    if ok.all():
        left = left / norm[:, None]
    else:  # a degenerate pose (left/right joints on top of each other) keeps the world axes
        left = np.where(ok[:, None], left / np.where(ok, norm, 1.0)[:, None], (0.0, 1.0))
    # heading (body x) = left rotated by -90 deg about z; body y = left; body z = world z.
    rot = np.zeros((past.shape[0], 3, 3))
    rot[:, 0, 0] = rot[:, 1, 1] = left[:, 1]
    rot[:, 1, 0] = -left[:, 0]
    rot[:, 0, 1] = left[:, 0]
    rot[:, 2, 2] = 1.0
    return last[:, layout.pelvis].copy(), rot


def to_body(poses: np.ndarray, origin: np.ndarray, rot: np.ndarray) -> np.ndarray:
    """World ``(B, ..., 3)`` -> body frame: ``R^T (p - o)``, vectorised over the batch."""
    b = poses.shape[0]
    flat = poses.reshape(b, -1, 3) - origin[:, None, :]
    return (flat @ rot).reshape(poses.shape)


def to_world(poses: np.ndarray, origin: np.ndarray, rot: np.ndarray) -> np.ndarray:
    """Body frame ``(B, ..., 3)`` -> world: ``R p + o``."""
    b = poses.shape[0]
    flat = poses.reshape(b, -1, 3) @ np.swapaxes(rot, 1, 2)
    flat += origin[:, None, :]
    return flat.reshape(poses.shape)


class BodyFrameForecaster:
    """Base of the learnt forecasters: world-frame ``predict`` around a body-frame model.

    Subclasses set ``layout`` and implement ``predict_body`` (float32 body-frame history ->
    body-frame forecast); the world <-> body transforms and input checks live here once.
    """

    layout: PoseLayout

    @property
    def input_frames(self) -> int:
        return self.layout.input_frames

    @property
    def output_frames(self) -> int:
        return self.layout.output_frames

    def predict_body(self, past_body: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def predict(self, past) -> np.ndarray:
        """``(B, T_in, V, 3)`` observed world poses (m) -> ``(B, T_out, V, 3)`` forecast (m)."""
        past = check_past(past, self.layout)
        origin, rot = body_frame(past, self.layout)
        # float32 from here: the models run in it, and at metre scale it keeps ~0.1 um.
        body = to_body(past.astype(np.float32), origin.astype(np.float32),
                       rot.astype(np.float32))
        out = np.asarray(self.predict_body(body), dtype=np.float32)
        return to_world(out, origin, rot)
