"""Exact distances between segments and capsules, vectorised over any batch shape.

All inputs are numpy arrays in metres; leading dimensions broadcast. A capsule is a segment
(two end points) swept by a sphere of radius ``r``; the distance between two capsules is the
segment-segment distance minus both radii, negative when they overlap (penetration depth).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

_EPS = 1e-12
_TINY = 1e-24  # m^2 floor for divisors: keeps point-like segments finite, never changes a result
_ZERO, _ONE = np.float64(0.0), np.float64(1.0)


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


def _clip01(x: np.ndarray) -> None:
    """Clamp to [0, 1] in place (np.clip's Python wrapper costs more than the arithmetic here)."""
    np.minimum(np.maximum(x, _ZERO, out=x), _ONE, out=x)


def axis_distances(a_all: np.ndarray, b_all: np.ndarray) -> np.ndarray:
    """Segment-segment distances from stacked starts and directions.

    Args:
        a_all: ``(..., 2La, 3)``: segment starts ``p0`` of set A, then their directions ``d1``
            (``p1 - p0``).
        b_all: ``(..., 2Lb, 3)``: the same for set B (``q0``, then ``d2``).

    Returns:
        ``(..., La, Lb)`` distances between the segment axes, m.

    The clamped closest-point solution of :func:`segment_distance` with every dot product taken
    from one matrix product of ``a_all`` with ``b_all``; per-set terms are spread to contiguous
    arrays once and the arithmetic runs in place (numpy is several times slower on small
    broadcast operands). The squared distance is expanded in the dot products, so axes that
    touch come out at sqrt(rounding), about 2e-8 m, instead of 0.
    """
    nl, nk = a_all.shape[-2] // 2, b_all.shape[-2] // 2
    p0, d1 = a_all[..., :nl, :], a_all[..., nl:, :]
    q0, d2 = b_all[..., :nk, :], b_all[..., nk:, :]
    b_all_t = np.swapaxes(b_all, -1, -2)
    gram = a_all @ b_all_t
    sq_a = np.einsum("...ij,...ij->...i", a_all, a_all)              # |p0|^2, |d1|^2
    sq_b = np.einsum("...ij,...ij->...j", b_all_t, b_all_t)          # |q0|^2, |d2|^2
    # Per-A and per-B terms are spread to full (..., L, K) arrays once: numpy is several
    # times slower on broadcast operands than on contiguous ones of this small size. Floors on
    # the squared lengths keep point-like capsules (spheres) finite without changing results.
    aa = np.repeat(np.maximum(sq_a[..., nl:, None], _TINY), nk, axis=-1)
    ee = np.repeat(np.maximum(sq_b[..., None, nk:], _TINY), nl, axis=-2)
    b = 1.0 * gram[..., nl:, nk:]                                    # d1 . d2
    c = np.repeat(np.einsum("...i,...i->...", d1, p0)[..., :, None], nk, axis=-1)
    c -= gram[..., nl:, :nk]                                         # d1 . (p0 - q0)
    f = np.repeat(np.einsum("...i,...i->...", d2, q0)[..., None, :], nl, axis=-2)
    np.subtract(gram[..., :nl, nk:], f, out=f)                       # d2 . (p0 - q0)
    r2 = np.repeat(sq_a[..., :nl, None], nk, axis=-1)
    r2 += np.repeat(sq_b[..., None, :nk], nl, axis=-2)
    r2 -= 2.0 * gram[..., :nl, :nk]                                  # |p0 - q0|^2
    # s on A's axis from the infinite lines, clamped; t for it, clamped; s again for t.
    # (Parallel axes make the first s arbitrary, which the two re-projections correct.)
    work = aa * ee
    work -= b * b
    np.maximum(work, _TINY, out=work)
    s = b * f
    s -= c * ee
    s /= work
    _clip01(s)
    t = b * s
    t += f
    t /= ee
    _clip01(t)
    s = b * t
    s -= c
    s /= aa
    _clip01(s)
    # |(p0 + s d1) - (q0 + t d2)|^2 = r2 + s (s aa + 2c - 2 t b) + t (t ee - 2f)
    b *= t
    aa *= s
    aa += c
    aa += c
    aa -= b
    aa -= b
    aa *= s
    r2 += aa
    ee *= t
    ee -= f
    ee -= f
    ee *= t
    r2 += ee
    np.maximum(r2, _ZERO, out=r2)  # rounding can leave -1e-17 where axes touch
    np.sqrt(r2, out=r2)
    return r2


def capsule_distances(
    a: np.ndarray, radius_a: np.ndarray, b: np.ndarray, radius_b: np.ndarray
) -> np.ndarray:
    """Surface distances between every capsule of A and every capsule of B.

    Args:
        a: ``(..., La, 2, 3)`` segment end points of set A; ``radius_a`` ``(La,)``.
        b: ``(..., Lb, 2, 3)`` segment end points of set B (same leading shape); ``radius_b``
            ``(Lb,)``.

    Returns:
        ``(..., La, Lb)`` distances in metres, negative where capsules overlap (exact up to the
        ~1e-8 m rounding of :func:`axis_distances`).
    """
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    a_all = np.concatenate((a[..., 0, :], a[..., 1, :] - a[..., 0, :]), axis=-2)
    b_all = np.concatenate((b[..., 0, :], b[..., 1, :] - b[..., 0, :]), axis=-2)
    dist = axis_distances(a_all, b_all)
    dist -= np.asarray(radius_a, dtype=np.float64)[:, None] + np.asarray(radius_b, dtype=np.float64)
    return dist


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
