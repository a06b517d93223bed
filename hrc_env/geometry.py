"""Exact distances between segments and capsules, vectorised over any batch shape.

All inputs are numpy arrays in metres; leading dimensions broadcast. A capsule is a segment
(two end points) swept by a sphere of radius ``r``; the distance between two capsules is the
segment-segment distance minus both radii, negative when they overlap (penetration depth).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

_EPS = 1e-12
_TINY = 1e-300  # floor for squared lengths of degenerate (point) segments


def segment_distance(p0: np.ndarray, p1: np.ndarray, q0: np.ndarray, q1: np.ndarray) -> np.ndarray:
    """Minimum Euclidean distance between segments ``p0-p1`` and ``q0-q1``.

    Args: end points of shape ``(..., 3)`` (broadcastable). Degenerate segments (points) are
    handled. Returns an array of the broadcast batch shape.

    Uses the closed-form clamped solution (closest points on both lines, clamped to the
    segments, then re-projected), which is exact for all configurations incl. parallel ones.
    """
    d1 = p1 - p0
    d2 = q1 - q0
    r = p0 - q0
    a = np.einsum("...i,...i->...", d1, d1)
    e = np.einsum("...i,...i->...", d2, d2)
    f = np.einsum("...i,...i->...", d2, r)
    c = np.einsum("...i,...i->...", d1, r)
    b = np.einsum("...i,...i->...", d1, d2)
    denom = a * e - b * b
    # s on segment 1: from the infinite-line solution when not parallel, else 0.
    safe_denom = np.where(denom > _EPS * np.maximum(a * e, _EPS), denom, 1.0)
    s = np.where(denom > _EPS * np.maximum(a * e, _EPS), (b * f - c * e) / safe_denom, 0.0)
    s = np.clip(s, 0.0, 1.0)
    # t on segment 2 for that s, then clamp and recompute s for the clamped t.
    safe_e = np.where(e > _EPS, e, 1.0)
    t = np.where(e > _EPS, (b * s + f) / safe_e, 0.0)
    t = np.clip(t, 0.0, 1.0)
    safe_a = np.where(a > _EPS, a, 1.0)
    s = np.where(a > _EPS, np.clip((b * t - c) / safe_a, 0.0, 1.0), 0.0)
    diff = (p0 + s[..., None] * d1) - (q0 + t[..., None] * d2)
    return np.sqrt(np.einsum("...i,...i->...", diff, diff))


@dataclass(frozen=True)
class PairwiseDistance:
    """Result of :func:`min_capsule_distance`.

    Attributes:
        distance: minimum surface distance in metres (negative = overlap), batch shape.
        index_a: index of the closest capsule of set A, batch shape.
        index_b: index of the closest capsule of set B, batch shape.
        all_pairs: ``(..., La, Lb)`` surface distances of every pair.
    """

    distance: np.ndarray
    index_a: np.ndarray
    index_b: np.ndarray
    all_pairs: np.ndarray


def capsule_distances(
    a: np.ndarray, radius_a: np.ndarray, b: np.ndarray, radius_b: np.ndarray
) -> np.ndarray:
    """Surface distances between every capsule of A and every capsule of B.

    Args:
        a: ``(..., La, 2, 3)`` segment end points of set A; ``radius_a`` ``(La,)``.
        b: ``(..., Lb, 2, 3)`` segment end points of set B (same leading shape); ``radius_b``
            ``(Lb,)``.

    Returns:
        ``(..., La, Lb)`` distances in metres, negative where capsules overlap.

    The same clamped closest-point solution as :func:`segment_distance`, but every dot product
    comes from one matrix product of ``[p0; d1]`` with ``[q0; d2]``, and the squared distance is
    expanded in them: about 2x faster for the env's 17 x 9 pairs and 25 frames. Expansion costs
    precision only where axes touch (``sqrt(rounding)``, about 1e-8 m).
    """
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    p0, d1 = a[..., 0, :], a[..., 1, :] - a[..., 0, :]
    q0, d2 = b[..., 0, :], b[..., 1, :] - b[..., 0, :]
    na, nb = p0.shape[-2], q0.shape[-2]
    left = np.concatenate((p0, d1), axis=-2)  # (..., 2La, 3)
    right = np.concatenate((q0, d2), axis=-2)  # (..., 2Lb, 3)
    gram = left @ np.swapaxes(right, -1, -2)  # (..., 2La, 2Lb): every cross dot product
    sq_left = np.einsum("...ij,...ij->...i", left, left)  # |p0|^2, |d1|^2
    sq_right = np.einsum("...ij,...ij->...i", right, right)  # |q0|^2, |d2|^2
    # Floors keep point-like capsules (the head sphere) finite without changing any result.
    aa = np.maximum(sq_left[..., na:], _TINY)[..., :, None]  # |d1|^2
    ee = np.maximum(sq_right[..., nb:], _TINY)[..., None, :]  # |d2|^2
    bb = gram[..., na:, nb:]  # d1 . d2
    c = np.einsum("...ij,...ij->...i", d1, p0)[..., :, None] - gram[..., na:, :nb]  # d1.(p0-q0)
    f = gram[..., :na, nb:] - np.einsum("...ij,...ij->...i", d2, q0)[..., None, :]  # d2.(p0-q0)
    r2 = sq_left[..., :na, None] + sq_right[..., None, :nb] - 2.0 * gram[..., :na, :nb]
    # s on A's axis from the infinite lines (arbitrary when parallel), t for that s, then s
    # re-projected for the clamped t: the exact constrained minimum of a convex quadratic.
    s = np.clip((bb * f - c * ee) / np.maximum(aa * ee - bb * bb, _TINY), 0.0, 1.0)
    t = np.clip((bb * s + f) / ee, 0.0, 1.0)
    s = np.clip((bb * t - c) / aa, 0.0, 1.0)
    squared = r2 + s * (s * aa + 2.0 * c - 2.0 * t * bb) + t * (t * ee - 2.0 * f)
    axis = np.sqrt(np.maximum(squared, 0.0))
    return axis - np.asarray(radius_a)[:, None] - np.asarray(radius_b)[None, :]


def min_capsule_distance(
    a: np.ndarray, radius_a: np.ndarray, b: np.ndarray, radius_b: np.ndarray
) -> PairwiseDistance:
    """Minimum over all A x B capsule pairs, with the indices of the closest pair."""
    pairs = capsule_distances(a, radius_a, b, radius_b)
    nb = pairs.shape[-1]
    flat = pairs.reshape(*pairs.shape[:-2], -1)
    arg = np.argmin(flat, axis=-1)
    dist = np.take_along_axis(flat, arg[..., None], axis=-1)[..., 0]
    return PairwiseDistance(distance=dist, index_a=arg // nb, index_b=arg % nb, all_pairs=pairs)
