"""Small vectorised helpers: rotations, yaw frames, analytic two-link IK, minimum-jerk
interpolation and postural sway.
"""

from __future__ import annotations

import numpy as np

from hrc_env.motion.procedural.constants import ELBOW_MAX_FLEXION, SWAY_COMPONENTS


def rotation(yaw: np.ndarray, pitch: np.ndarray, roll: np.ndarray) -> np.ndarray:
    """``(N, 3, 3)`` rotations Rz(yaw) Ry(pitch) Rx(roll); positive pitch tips +z toward +x."""
    cy, sy = np.cos(yaw), np.sin(yaw)
    cp, sp = np.cos(pitch), np.sin(pitch)
    cr, sr = np.cos(roll), np.sin(roll)
    r = np.empty(np.shape(yaw) + (3, 3))
    r[..., 0, 0] = cy * cp
    r[..., 0, 1] = cy * sp * sr - sy * cr
    r[..., 0, 2] = cy * sp * cr + sy * sr
    r[..., 1, 0] = sy * cp
    r[..., 1, 1] = sy * sp * sr + cy * cr
    r[..., 1, 2] = sy * sp * cr - cy * sr
    r[..., 2, 0] = -sp
    r[..., 2, 1] = cp * sr
    r[..., 2, 2] = cp * cr
    return r


def yaw_frame(yaw: np.ndarray, local: np.ndarray) -> np.ndarray:
    """Rotate ``(..., 3)`` (forward, left, up) vectors by ``yaw`` (...,) about z into world axes."""
    c, s = np.cos(yaw), np.sin(yaw)
    x, y, z = np.moveaxis(np.asarray(local), -1, 0)
    return np.stack(np.broadcast_arrays(c * x - s * y, s * x + c * y, z), axis=-1)


def two_link(root: np.ndarray, target: np.ndarray, l1: float, l2: float,
              pole: np.ndarray, max_extension: float) -> tuple[np.ndarray, np.ndarray]:
    """Analytic two-link IK: the middle joint swings toward ``pole`` (N,3); lengths exact.

    Returns ``(middle, end)``: ``end`` equals ``target`` when it is within reach, else lies on the
    root-target line at the reachable distance.
    """
    v = target - root
    dist = np.linalg.norm(v, axis=-1, keepdims=True)
    direction = v / np.maximum(dist, 1e-9)
    d_min = np.sqrt(l1 * l1 + l2 * l2 - 2 * l1 * l2 * np.cos(np.pi - ELBOW_MAX_FLEXION))
    d = np.clip(dist, d_min, (l1 + l2) * max_extension)
    along = (l1 * l1 - l2 * l2 + d * d) / (2 * d)
    radius = np.sqrt(np.maximum(l1 * l1 - along * along, 0.0))
    swivel = pole - np.sum(pole * direction, axis=-1, keepdims=True) * direction
    norm = np.linalg.norm(swivel, axis=-1, keepdims=True)
    # A pole parallel to the limb leaves the swivel free: any perpendicular will do.
    fallback = np.cross(direction, np.array([0.0, 0.0, 1.0]))
    fallback /= np.maximum(np.linalg.norm(fallback, axis=-1, keepdims=True), 1e-12)
    swivel = np.where(norm > 1e-6, swivel / np.maximum(norm, 1e-12), fallback)
    return root + along * direction + radius * swivel, root + d * direction


def min_jerk(t: np.ndarray, key_t: np.ndarray, key_v: np.ndarray) -> np.ndarray:
    """Minimum-jerk interpolation (zero velocity and acceleration at every keyframe).

    ``t`` (T,), ``key_t`` (K,) increasing, ``key_v`` (K, ...) -> (T, ...).
    """
    k = np.clip(np.searchsorted(key_t, t, side="right") - 1, 0, key_t.size - 2)
    s = np.clip((t - key_t[k]) / (key_t[k + 1] - key_t[k]), 0.0, 1.0)
    w = s * s * s * (10.0 + s * (-15.0 + 6.0 * s))
    w = w.reshape(w.shape + (1,) * (key_v.ndim - 1))
    return key_v[k] + w * (key_v[k + 1] - key_v[k])


def sway(t: np.ndarray, rng: np.random.Generator, rms: np.ndarray,
          band: tuple[float, float]) -> np.ndarray:
    """Smooth random sway ``(T, *rms.shape)``: a few sinusoids per channel in ``band`` (Hz)."""
    shape = (SWAY_COMPONENTS,) + rms.shape
    freq = rng.uniform(*band, size=shape)
    phase = rng.uniform(0.0, 2 * np.pi, size=shape)
    waves = np.sin(2 * np.pi * freq * t.reshape((-1,) + (1,) * len(shape)) + phase)
    return waves.sum(axis=1) * rms * np.sqrt(2.0 / SWAY_COMPONENTS)


# --- The operator's body in the cell -------------------------------------------------------------
