"""Training-time augmentation that keeps bodies plausible (numpy, vectorised over windows).

Each epoch the training windows are redrawn from their world-frame originals (one random draw
per window, seeded by run seed and epoch, so a run and its resume see the same data):

1. **time scaling** (:func:`time_scale`): the window is resampled at ``s`` times its recorded
   speed, ``s`` uniform in ``AugmentConfig.time_scale``, by linear interpolation of positions at
   ``t_k = k s`` frames. Windows are cut with :func:`extra_frames` more future frames so a
   speed-up still has data to read; the bone lengths are restored after interpolating (linear
   interpolation of a turning bone would shorten it).
2. **bone-length scaling** (:func:`scale_bones`): every bone of :data:`TREE_PARENTS` is scaled by
   ``1 + u``, ``u`` uniform in +-``bone_scale``, the same for a bone and its mirror image (a
   symmetric body), the same over the window; the pelvis trajectory is kept.
3. the body frame of the (augmented) observed poses, as at inference;
4. **rotation about z** (:func:`rotate_z`): the body-frame window is turned about the vertical
   through its origin (the last observed pelvis) by an angle uniform in +-``rotate_deg``: a
   heading estimate off by that much (other sensors' hips and shoulders), not a new pose. A
   world-frame rotation would change nothing, since the body frame removes it.

5. **joint offsets** (``AugmentConfig.joint_offset``): one constant offset per joint but the
   pelvis, the same over the window: another sensor's joint conventions.
6. **sensor corruption of the observed frames** (``input_noise``, ``input_dropout``): Gaussian
   noise on every observed joint, and observed frames lost (the previous one repeats), as
   :mod:`hrc_env.sensor` delivers them; applied in the world frame before the body frame is
   taken (as at inference, where the body frame comes from the sensed frames). The forecast
   target stays the true future, so the net learns to forecast the real body from a noisy view.
   With ``sensor_spread`` each window draws its own noise level and loss rate up to those
   given, so one net sees sensors from exact to the noisiest; ``sensor_clean`` leaves that
   fraction of windows exact, so exact motion capture keeps its share of the loss.

Left/right mirroring (:func:`mirror_poses`) stays per batch in the training loop
(``TrainConfig.mirror``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from forecaster.errors import ForecasterError
from forecaster.layout import CHICO_LAYOUT, PoseLayout, body_frame, to_body

#: Parent of each CHICO joint in the tree that bone scaling follows: pelvis -> hips -> knees ->
#: ankles, pelvis -> neck -> nose, neck -> shoulders -> elbows -> wrists.
TREE_PARENTS: tuple[int, ...] = (-1, 0, 1, 2, 0, 4, 5, 8, 0, 8, 9, 10, 8, 12, 13)
#: The joints in an order where every parent comes before its children.
TREE_ORDER: tuple[int, ...] = (0, 1, 2, 3, 4, 5, 6, 8, 7, 9, 10, 11, 12, 13, 14)
#: Bone group of each joint's bone to its parent (one scale per group: left and right alike).
BONE_GROUPS: tuple[int, ...] = (-1, 0, 1, 2, 0, 1, 2, 3, 4, 5, 6, 7, 5, 6, 7)
NUM_BONE_GROUPS = 8


@dataclass(frozen=True)
class AugmentConfig:
    """Ranges of the augmentations (all off when zero / (1, 1))."""

    rotate_deg: float = 0.0
    """Largest body-frame turn about z (degrees); 0: off."""
    time_scale: tuple[float, float] = (1.0, 1.0)
    """Speed factors (low, high) of the resampled windows; (1, 1): off."""
    bone_scale: float = 0.0
    """Largest relative change of a bone's length (0.05: +-5 %); 0: off."""
    joint_offset: float = 0.0
    """Standard deviation (m) of a constant offset added to every joint but the pelvis, drawn
    per window and axis: where another sensor puts its joints (a neck or hip a few centimetres
    elsewhere); 0: off."""

    input_noise: float = 0.0
    """Standard deviation (m) of the noise on each observed joint of each observed frame (per
    axis); the future is left clean; 0: off."""
    input_dropout: float = 0.0
    """Probability that an observed frame (not the first) is lost and the previous one repeats;
    0: off."""
    sensor_spread: bool = False
    """Draw each window's noise std and frame-loss probability uniformly in ``[0,
    input_noise]`` and ``[0, input_dropout]`` instead of using those for every window: one net
    for a range of sensors, exact motion capture included."""
    sensor_clean: float = 0.0
    """Fraction of training windows left exact by the sensor corruption (drawn per window): the
    noisy windows' larger errors would otherwise dominate the loss and cost accuracy on exact
    motion capture; 0: every window is corrupted."""

    def __post_init__(self) -> None:
        if not (math.isfinite(self.input_noise) and 0.0 <= self.input_noise <= 0.2):
            raise ForecasterError(f"input_noise must be in [0, 0.2] m, got {self.input_noise}")
        if not (math.isfinite(self.input_dropout) and 0.0 <= self.input_dropout < 1.0):
            raise ForecasterError(f"input_dropout must be in [0, 1), got {self.input_dropout}")
        if self.sensor_spread and self.input_noise == 0 and self.input_dropout == 0:
            raise ForecasterError("sensor_spread draws up to input_noise and input_dropout; "
                                  "set at least one of them above 0")
        if not (math.isfinite(self.sensor_clean) and 0.0 <= self.sensor_clean < 1.0):
            raise ForecasterError(f"sensor_clean must be in [0, 1), got {self.sensor_clean}")
        if self.sensor_clean > 0 and self.input_noise == 0 and self.input_dropout == 0:
            raise ForecasterError("sensor_clean is a share of the sensor corruption; set "
                                  "input_noise or input_dropout above 0")
        lo, hi = (float(v) for v in self.time_scale)
        if not (0.0 < lo <= hi) or not math.isfinite(hi):
            raise ForecasterError(f"time_scale must be 0 < low <= high, got {self.time_scale}")
        if not (0.0 <= self.bone_scale < 0.5):
            raise ForecasterError(f"bone_scale must be in [0, 0.5), got {self.bone_scale}")
        if not (math.isfinite(self.joint_offset) and 0.0 <= self.joint_offset <= 0.2):
            raise ForecasterError(f"joint_offset must be in [0, 0.2] m, got {self.joint_offset}")
        if not (0.0 <= self.rotate_deg <= 180.0):
            raise ForecasterError(f"rotate_deg must be in [0, 180], got {self.rotate_deg}")

    @property
    def active(self) -> bool:
        return (self.rotate_deg > 0 or tuple(self.time_scale) != (1.0, 1.0)
                or self.bone_scale > 0 or self.joint_offset > 0 or self.input_noise > 0
                or self.input_dropout > 0)


def extra_frames(config: AugmentConfig, layout: PoseLayout = CHICO_LAYOUT) -> int:
    """Future frames beyond ``layout.output_frames`` a window needs for the fastest time scale."""
    span = layout.input_frames + layout.output_frames - 1
    return max(0, math.ceil(span * max(config.time_scale[1], 1.0) - 1e-9) - span)


def _ancestor_matrix() -> np.ndarray:
    """``(V, V)``: entry ``[j, k]`` is 1 when joint ``k``'s bone lies on the path from the
    pelvis to joint ``j`` (so positions = pelvis + this @ bone vectors)."""
    out = np.zeros((len(TREE_PARENTS),) * 2)
    for j in range(len(TREE_PARENTS)):
        k = j
        while TREE_PARENTS[k] >= 0:
            out[j, k] = 1.0
            k = TREE_PARENTS[k]
    out.setflags(write=False)
    return out


_PARENT_INDEX = np.maximum(np.array(TREE_PARENTS), 0)
_ANCESTORS = _ancestor_matrix()


def _bones(poses: np.ndarray) -> np.ndarray:
    """``(..., V, 3)`` vector from each joint's tree parent to it (0 for the pelvis)."""
    return poses - np.take(poses, _PARENT_INDEX, axis=-2)


def tree_lengths(poses: np.ndarray) -> np.ndarray:
    """``(..., V)`` length of each joint's bone to its :data:`TREE_PARENTS` parent (0: root)."""
    return np.sqrt(np.square(_bones(poses)).sum(axis=-1))


def set_bone_lengths(poses: np.ndarray, lengths: np.ndarray) -> np.ndarray:
    """Poses with each tree bone's direction kept and its length set to ``lengths`` (..., V),
    rebuilt outwards from the pelvis (which stays); one matrix product, no loop over joints."""
    bones = _bones(np.asarray(poses))
    norm = np.sqrt(np.square(bones).sum(axis=-1))
    bones *= (lengths / np.where(norm > 1e-12, norm, 1.0))[..., None].astype(bones.dtype)
    rebuilt = np.moveaxis(np.tensordot(_ANCESTORS, bones, axes=([1], [-2])), 0, -2)
    return poses[..., :1, :] + rebuilt


def _per_joint(factors: np.ndarray) -> np.ndarray:
    """``(N, V)`` length factor of each joint's bone from ``(N, NUM_BONE_GROUPS)`` factors."""
    groups = np.array(BONE_GROUPS)
    return np.where(groups >= 0, factors[:, np.maximum(groups, 0)], 1.0)


def time_scale(seq: np.ndarray, valid: np.ndarray, scales: np.ndarray, frames: int,
               bone_factors: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Resample ``(N, L, V, 3)`` windows at ``scales`` (N,) times their speed into ``frames``.

    Output frame ``k`` is the linear interpolation at source frame ``k * s``; bone lengths are
    those interpolated from the source (so rigid bones stay rigid), times ``bone_factors`` if
    given (as :func:`scale_bones`, in the same pass). ``valid`` (N, L, V): an output entry is
    valid where both source frames are.
    """
    n, length = seq.shape[:2]
    t = np.arange(frames)[None, :] * np.asarray(scales, dtype=np.float64)[:, None]  # (N, F)
    if t.max(initial=0.0) > length - 1 + 1e-9:
        raise ForecasterError(f"time scale {float(np.max(scales)):.3f} needs "
                              f"{math.ceil(t.max()) + 1} frames, the windows have {length}")
    i0 = np.clip(np.floor(t + 1e-9).astype(np.intp), 0, length - 1)
    i1 = np.minimum(i0 + 1, length - 1)
    w = np.clip(t - i0, 0.0, 1.0)[..., None].astype(seq.dtype)  # (N, F, 1)
    rows = np.arange(n)[:, None]
    a, b = seq[rows, i0], seq[rows, i1]
    out = a + w[..., None] * (b - a)
    la = tree_lengths(a)
    lengths = la + w * (tree_lengths(b) - la)
    if bone_factors is not None:
        lengths = lengths * _per_joint(bone_factors)[:, None, :]
    out = set_bone_lengths(out, lengths)
    on_sample = (w[..., 0] < 1e-9)[..., None]
    return out, valid[rows, i0] & (valid[rows, i1] | on_sample)


def scale_bones(seq: np.ndarray, factors: np.ndarray) -> np.ndarray:
    """``(N, L, V, 3)`` windows with every tree bone of group ``g`` scaled by ``factors[:, g]``
    (``factors`` (N, :data:`NUM_BONE_GROUPS`)), the pelvis kept."""
    return set_bone_lengths(seq, tree_lengths(seq) * _per_joint(factors)[:, None, :])


def _z_rotations(angles: np.ndarray) -> np.ndarray:
    c, s = np.cos(angles), np.sin(angles)
    rot = np.zeros((len(angles), 3, 3))
    rot[:, 0, 0], rot[:, 0, 1], rot[:, 1, 0], rot[:, 1, 1] = c, -s, s, c
    rot[:, 2, 2] = 1.0
    return rot


def rotate_z(poses: np.ndarray, angles: np.ndarray) -> np.ndarray:
    """``(N, ..., 3)`` poses turned about the z axis through the origin by ``angles`` (N,) rad."""
    flat = poses.reshape(len(angles), -1, 3) @ np.swapaxes(_z_rotations(angles), 1, 2)
    return flat.reshape(poses.shape)


def mirror_poses(poses, swap):
    """Poses (numpy or torch, ``(..., V, 3)``) mirrored about the body x-z plane: y -> -y and
    each joint takes the place of its mirror image ``swap[j]``. Twice is the identity."""
    out = poses[..., swap, :] * 1.0
    out[..., 1] = -out[..., 1]
    return out


def corrupt_windows(past: np.ndarray, rng: np.random.Generator, noise_m: float = 0.0,
                    dropout: float = 0.0, offset_m: float = 0.0,
                    spread: bool = False, clean: float = 0.0,
                    return_delivered: bool = False, occlusion: float = 0.0,
                    occlusion_s: float = 0.2, frame_dt: float = 0.04):
    """World-frame ``(N, T, V, 3)`` observed frames as a sensor would deliver them (a new
    float32 array), vectorised over windows; the effects of :class:`hrc_env.sensor.SensorConfig`
    but latency:

    - ``dropout``: each frame but the first is lost with this probability and the previous one
      repeats;
    - ``noise_m``: Gaussian noise of this std on every joint and axis;
    - ``offset_m``: one constant offset of this std per joint and axis, per window;
    - ``occlusion``: each joint hidden this fraction of the time, in spells of ``occlusion_s``
      on average (the sensor's Markov chain, started in its stationary state); a hidden joint
      keeps its last delivered position.

    With ``spread`` each window draws its own loss rate and noise std uniformly up to the given
    ones. With ``clean`` > 0 each window stays exact with that probability (drawn first).
    Draws come in that order (exact windows, rates, losses, stds, noise, offsets), each only
    where used, occlusions last. With ``return_delivered`` it returns ``(past, delivered)``, the
    second ``(N, T, V)`` bool False where a frame was lost or a joint hidden
    (:func:`hrc_env.sensor.restore_lost` puts them back).
    """
    n, t = past.shape[:2]
    exact = rng.random(n) < clean if clean > 0 else None
    recorded = past  # the exact frames, for the windows left exact
    kept = np.ones((n, t), dtype=bool)
    if dropout > 0:
        rate = rng.uniform(0.0, dropout, (n, 1)) if spread else dropout
        kept = rng.random((n, t)) >= rate
        kept[:, 0] = True
        last = np.maximum.accumulate(np.where(kept, np.arange(t), 0), axis=1)
        past = np.take_along_axis(past, last[:, :, None, None], axis=1)
    if noise_m > 0:
        std = rng.uniform(0.0, noise_m, (n, 1, 1, 1)) if spread else noise_m
        past = past + (std * rng.normal(0.0, 1.0, past.shape)).astype(np.float32)
    if offset_m > 0:
        past = past + rng.normal(0.0, offset_m, (n, 1) + past.shape[2:]).astype(np.float32)
    past = past.astype(np.float32)
    kept = np.repeat(kept[:, :, None], past.shape[2], axis=2)
    if occlusion > 0:
        from hrc_env.sensor import SensorConfig

        hide, show = SensorConfig(occlusion=occlusion, occlusion_s=occlusion_s) \
            .occlusion_rates(frame_dt)
        hidden = rng.random((n,) + past.shape[2:3]) < occlusion
        for i in range(1, t):  # the chain is sequential in time, vectorised over windows
            u = rng.random(hidden.shape)
            hidden = np.where(hidden, u >= show, u < hide)
            past[:, i] = np.where(hidden[:, :, None], past[:, i - 1], past[:, i])
            kept[:, i] &= ~hidden
    if exact is not None:
        past[exact] = recorded[exact]
        kept[exact] = True
    return (past, kept) if return_delivered else past


def _corrupt(past: np.ndarray, config: AugmentConfig, rng: np.random.Generator) -> np.ndarray:
    """The training draw of :func:`corrupt_windows` for ``config``'s noise and lost frames."""
    return corrupt_windows(past, rng, config.input_noise, config.input_dropout,
                           spread=config.sensor_spread, clean=config.sensor_clean)


def augment_windows(past: np.ndarray, future: np.ndarray, mask: np.ndarray,
                    config: AugmentConfig, rng: np.random.Generator,
                    layout: PoseLayout = CHICO_LAYOUT) -> tuple[np.ndarray, ...]:
    """One random draw of body-frame ``(past, future, mask)`` (float32) from world-frame
    windows whose future may be longer than ``layout.output_frames`` (see :func:`extra_frames`).

    Equal to :func:`time_scale` (or :func:`scale_bones`), the body frame and :func:`rotate_z`
    in turn, with draws taken in that order (speeds, bone factors, angles), fused into fewer
    passes (it runs once per training batch).
    """
    n = past.shape[0]
    t_in, frames = layout.input_frames, layout.input_frames + layout.output_frames
    seq = np.concatenate([past, future], axis=1).astype(np.float32)
    recorded = np.broadcast_to(mask.any(axis=1, keepdims=True), past.shape[:3])  # past: recorded
    valid = np.concatenate([recorded, mask], axis=1)
    lo, hi = config.time_scale
    timed = (lo, hi) != (1.0, 1.0)
    scales = rng.uniform(lo, hi, n) if timed else None
    b = config.bone_scale
    factors = rng.uniform(1.0 - b, 1.0 + b, (n, NUM_BONE_GROUPS)) if b > 0 else None
    angles = (np.radians(rng.uniform(-config.rotate_deg, config.rotate_deg, n))
              if config.rotate_deg > 0 else None)
    if timed:
        seq, valid = time_scale(seq, valid, scales, frames, factors)
    else:
        seq, valid = seq[:, :frames], valid[:, :frames]
        if factors is not None:
            seq = scale_bones(seq, factors)
    if config.input_noise > 0 or config.input_dropout > 0:
        seq = np.concatenate([_corrupt(seq[:, :t_in], config, rng), seq[:, t_in:]], axis=1)
    origin, rot = body_frame(seq[:, :t_in], layout)
    if angles is not None:  # turning the body-frame result = one more factor on the rotation
        rot = rot @ np.swapaxes(_z_rotations(angles), 1, 2)
    body = to_body(seq, origin.astype(np.float32), rot.astype(np.float32)).astype(np.float32)
    if config.joint_offset > 0:  # drawn last, so the other draws stay those of runs without it
        offsets = rng.normal(0.0, config.joint_offset, (n, 1, body.shape[2], 3)).astype(np.float32)
        offsets[:, :, 0] = 0.0  # the pelvis stays: the body frame's origin
        body += offsets
    return body[:, :t_in], body[:, t_in:], valid[:, t_in:]
