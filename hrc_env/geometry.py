"""Exact distances between segments and capsules, vectorised over any batch shape.

All inputs are numpy arrays in metres; leading dimensions broadcast. A capsule is a segment
(two end points) swept by a sphere of radius ``r``; the distance between two capsules is the
segment-segment distance minus both radii, negative when they overlap (penetration depth).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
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
    """

    distance: np.ndarray
    index_a: np.ndarray
    index_b: np.ndarray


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


#: Slack (m) of the kernel's pruning bound, far above its rounding error.
_BOUND_SLACK = 1e-9


@numba.njit(cache=True, nogil=True, inline="always")
def _axis_distance(a, b, i, j, nl, nk):  # pragma: no cover
    # The clamped closed form of axis_distances for one pair (i of A, j of B) of one frame:
    # a (2nl, 3) and b (2nk, 3) in the [starts; axis vectors] layout.
    px, py, pz = a[i, 0], a[i, 1], a[i, 2]
    ux, uy, uz = a[nl + i, 0], a[nl + i, 1], a[nl + i, 2]
    rx, ry, rz = px - b[j, 0], py - b[j, 1], pz - b[j, 2]
    vx, vy, vz = b[nk + j, 0], b[nk + j, 1], b[nk + j, 2]
    aa = max(ux * ux + uy * uy + uz * uz, _TINY)
    ee = max(vx * vx + vy * vy + vz * vz, _TINY)
    b_ = ux * vx + uy * vy + uz * vz
    c = ux * rx + uy * ry + uz * rz
    f = vx * rx + vy * ry + vz * rz
    s = min(max((b_ * f - c * ee) / max(aa * ee - b_ * b_, _TINY), 0.0), 1.0)
    t = min(max((b_ * s + f) / ee, 0.0), 1.0)
    s = min(max((b_ * t - c) / aa, 0.0), 1.0)
    dx, dy, dz = rx + s * ux - t * vx, ry + s * uy - t * vy, rz + s * uz - t * vz
    return math.sqrt(dx * dx + dy * dy + dz * dz)


@numba.njit(cache=True, nogil=True)
def _frame_closest(a, radius_a, b, radius_b, seed, mid_a, reach_a, mid_b,
                   reach_b):  # pragma: no cover
    # The closest pair of one frame, a (2nl, 3) against b (2nk, 3), starting from the pair
    # ``seed``; a pair is skipped when its bounding spheres (axis midpoint, half length +
    # radius) are farther apart than the best distance so far. mid_*/reach_* are scratch.
    nl = a.shape[0] // 2
    nk = b.shape[0] // 2
    for i in range(nl):
        for x in range(3):
            mid_a[i, x] = a[i, x] + 0.5 * a[nl + i, x]
        reach_a[i] = 0.5 * math.sqrt(a[nl + i, 0] ** 2 + a[nl + i, 1] ** 2
                                     + a[nl + i, 2] ** 2) + radius_a[i]
    for j in range(nk):
        for x in range(3):
            mid_b[j, x] = b[j, x] + 0.5 * b[nk + j, x]
        reach_b[j] = 0.5 * math.sqrt(b[nk + j, 0] ** 2 + b[nk + j, 1] ** 2
                                     + b[nk + j, 2] ** 2) + radius_b[j]
    si, sj = seed // nk, seed % nk
    best = _axis_distance(a, b, si, sj, nl, nk) - radius_a[si] - radius_b[sj]
    best_index = seed
    for i in range(nl):
        for j in range(nk):
            bound = best + reach_a[i] + reach_b[j] + _BOUND_SLACK
            gx = mid_a[i, 0] - mid_b[j, 0]
            gy = mid_a[i, 1] - mid_b[j, 1]
            gz = mid_a[i, 2] - mid_b[j, 2]
            if bound < 0.0 or gx * gx + gy * gy + gz * gz > bound * bound:
                continue  # the spheres, hence the capsules, are farther apart than best
            d = _axis_distance(a, b, i, j, nl, nk) - radius_a[i] - radius_b[j]
            k = i * nk + j
            if d < best or (d == best and k < best_index):  # ties: the first pair, as argmin
                best, best_index = d, k
    return best, best_index


@numba.njit(cache=True, nogil=True)
def _closest_pairs_kernel(a_all, radius_a, b_all, radius_b, out_dist,
                          out_index):  # pragma: no cover
    # Compiled loop over frames (numba; coverage cannot see inside). Each frame starts from
    # the previous frame's closest pair (frames are close in time, so it is usually close again).
    nl = a_all.shape[1] // 2
    nk = b_all.shape[1] // 2
    mid_a, reach_a = np.empty((nl, 3)), np.empty(nl)
    mid_b, reach_b = np.empty((nk, 3)), np.empty(nk)
    seed = 0
    for h in range(a_all.shape[0]):
        best, seed = _frame_closest(a_all[h], radius_a[h], b_all[h], radius_b, seed, mid_a,
                                    reach_a, mid_b, reach_b)
        out_dist[h] = best
        out_index[h] = seed


@numba.njit(cache=True, nogil=True)
def _swept_kernel(joints, joint_map, owner, radii, radius_of, rest_start, caps, links,
                  link_radii, out_dist, out_index):  # pragma: no cover
    # Candidate i, frame k: operator owner[i]'s capsules at frame k (joint_map @ joints, the
    # limb axes) with radii[radius_of[i], 0 or 1 (from frame rest_start[i] on), k] against the
    # robot capsules caps[i * H + k, links]. The limb axes are formed once per operator frame.
    r_n, h_n, j_n = joints.shape[0], joints.shape[1], joints.shape[2]
    a_n = joint_map.shape[0]
    for i in range(owner.shape[0]):  # indices out of range: an error code for the caller
        if owner[i] < 0 or owner[i] >= r_n:
            return 1
        if radius_of[i] < 0 or radius_of[i] >= radii.shape[0]:
            return 2
        if rest_start[i] < 0 or rest_start[i] > h_n:
            return 3
    for j in range(links.shape[0]):
        if links[j] < 0 or links[j] >= caps.shape[1]:
            return 4
    limbs = np.zeros((r_n, h_n, a_n, 3))
    for a in range(a_n):
        for j in range(j_n):
            w = joint_map[a, j]
            if w == 0.0:
                continue
            for r in range(r_n):
                for k in range(h_n):
                    for x in range(3):
                        limbs[r, k, a, x] += w * joints[r, k, j, x]
    nl, nk = a_n // 2, links.shape[0]
    b = np.empty((2 * nk, 3))
    mid_a, reach_a = np.empty((nl, 3)), np.empty(nl)
    mid_b, reach_b = np.empty((nk, 3)), np.empty(nk)
    seed = 0
    for i in range(owner.shape[0]):
        for k in range(h_n):
            row = i * h_n + k
            for j in range(nk):
                for x in range(3):
                    b[j, x] = caps[row, links[j], 0, x]
                    b[nk + j, x] = caps[row, links[j], 1, x] - caps[row, links[j], 0, x]
            rest = 0 if k < rest_start[i] else 1
            best, seed = _frame_closest(limbs[owner[i], k], radii[radius_of[i], rest, k], b,
                                        link_radii, seed, mid_a, reach_a, mid_b, reach_b)
            out_dist[i, k] = best
            out_index[i, k] = seed
    return 0


def swept_separations(joints: np.ndarray, joint_map: np.ndarray, owner: np.ndarray,
                      radii: np.ndarray, radius_of: np.ndarray, rest_start: np.ndarray,
                      caps: np.ndarray, links: np.ndarray,
                      link_radii: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per candidate plan and frame, the closest operator-capsule x robot-capsule pair, exactly.

    Args:
        joints: ``(R, H, J, 3)`` forecast joints of R operators; their capsules are
            ``joint_map`` ``(2L, J)`` @ joints (the [starts; axis vectors] layout, e.g.
            :data:`hrc_env.skeleton.LIMB_AXIS_MAP`).
        owner: ``(N,)`` operator of each candidate.
        radii: ``(M, 2, H, L)`` operator capsule radii, while the candidate moves (``[:, 0]``)
            and once it rests (``[:, 1]``); ``radius_of`` ``(N,)`` picks each candidate's set
            and ``rest_start`` ``(N,)`` its first frame at rest (H: never).
        caps: ``(N * H, K, 2, 3)`` robot capsule end points of every candidate's frames;
            ``links`` ``(K',)`` the capsules to check, with ``link_radii`` ``(K',)``.

    Returns:
        ``(N, H)`` distances, m (negative = overlap), and ``(N, H)`` flat indices
        ``limb * K' + link`` of the closest pairs, equal to :func:`closest_capsule_pairs` of the
        same capsules. One compiled call for the shield's and the detector's checks: it skips
        the per-call array building (repeated limbs, chosen radii, capsule axes) that cost more
        than the distances themselves at these sizes.

    Raises:
        ValueError: a shape does not fit the others, or an index (owner, radius set, link,
            rest frame) is out of range; the compiled loop itself does not check bounds.
    """
    joints = np.ascontiguousarray(joints, dtype=np.float64)
    joint_map = np.ascontiguousarray(joint_map, dtype=np.float64)
    radii = np.ascontiguousarray(radii, dtype=np.float64)
    caps = np.ascontiguousarray(caps, dtype=np.float64)
    link_radii = np.ascontiguousarray(link_radii, dtype=np.float64)
    owner, radius_of, rest_start, links = (np.ascontiguousarray(x, dtype=np.intp) for x in
                                           (owner, radius_of, rest_start, links))
    n = len(owner)
    if joints.ndim != 4 or joints.shape[3] != 3 or joint_map.ndim != 2 or \
            joint_map.shape[0] % 2 or joint_map.shape[1] != joints.shape[2]:
        raise ValueError(f"expected (R, H, J, 3) joints and a (2L, J) joint map, got "
                         f"{joints.shape} and {joint_map.shape}")
    r_n, h, l_n = joints.shape[0], joints.shape[1], joint_map.shape[0] // 2
    if radii.ndim != 4 or radii.shape[1:] != (2, h, l_n):
        raise ValueError(f"expected (M, 2, {h}, {l_n}) radii, got {radii.shape}")
    if caps.ndim != 4 or caps.shape[0] != n * h or caps.shape[2:] != (2, 3) or \
            link_radii.shape != links.shape:
        raise ValueError(f"expected ({n * h}, K, 2, 3) robot capsules and one radius per link "
                         f"index, got {caps.shape}, {link_radii.shape} and {links.shape}")
    if links.ndim != 1 or any(x.shape != (n,) for x in (owner, radius_of, rest_start)):
        raise ValueError(f"expected 1-D owner, radius_of and rest_start of one length and 1-D "
                         f"links, got {owner.shape}, {radius_of.shape}, {rest_start.shape} and "
                         f"{links.shape}")
    dist = np.empty((n, h))
    index = np.empty((n, h), dtype=np.intp)
    code = _swept_kernel(joints, joint_map, owner, radii, radius_of, rest_start, caps, links,
                         link_radii, dist, index)
    if code:
        name, idx, size = ((("owner", owner, r_n), ("radius_of", radius_of, len(radii)),
                            ("rest_start", rest_start, h + 1),
                            ("links", links, caps.shape[1]))[code - 1])
        raise ValueError(f"{name} indices must lie in [0, {size}), got {idx.min()}..{idx.max()}")
    return dist, index


def closest_capsule_pairs(a_all: np.ndarray, radius_a: np.ndarray, b_all: np.ndarray,
                          radius_b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per batch element, the minimum A x B capsule surface distance and its pair, exactly.

    Args:
        a_all: ``(H, 2La, 3)`` capsule axis starts then directions of set A (the layout of
            :func:`axis_distances`); ``radius_a`` ``(La,)``, or ``(H, La)`` for radii that
            differ per batch element (the shield's forecast margins grow with look-ahead).
        b_all: ``(H, 2Lb, 3)`` the same for set B; ``radius_b`` ``(Lb,)``.

    Returns:
        ``(H,)`` minimum surface distances, m (negative = overlap), and ``(H,)`` flat indices
        ``a * Lb + b`` of the closest pairs: the minimum over :func:`axis_distances` minus the
        radii (within 1e-9 m: here the difference vector is formed directly, not expanded).

    The env's hot path (every step: the current separation and 25 forecast frames). One compiled
    loop (numba) runs the clamped closed form of :func:`axis_distances` on the pairs whose
    bounding spheres are not already farther apart than the closest pair so far (exact: such a
    pair cannot be closer), starting each frame from the previous frame's closest pair. At these
    sizes (17 x 9 pairs x 25 frames) numpy spends its time in per-call overhead and
    temporaries; ``chico-hrc bench detector`` compares both. The first call compiles the loop
    (cached on disk afterwards).
    """
    a_all = np.ascontiguousarray(a_all, dtype=np.float64)
    b_all = np.ascontiguousarray(b_all, dtype=np.float64)
    if a_all.ndim != 3 or b_all.ndim != 3 or a_all.shape[0] != b_all.shape[0] or \
            a_all.shape[2] != 3 or b_all.shape[2] != 3 or a_all.shape[1] % 2 or b_all.shape[1] % 2:
        raise ValueError(f"expected (H, 2La, 3) and (H, 2Lb, 3) capsule arrays, got {a_all.shape} "
                         f"and {b_all.shape}")
    radius_a = np.asarray(radius_a, dtype=np.float64)
    radius_b = np.ascontiguousarray(radius_b, dtype=np.float64)
    na = a_all.shape[1] // 2
    if radius_a.shape not in ((na,), (a_all.shape[0], na)) or \
            radius_b.shape != (b_all.shape[1] // 2,):
        raise ValueError(f"expected {na} (or ({a_all.shape[0]}, {na})) and "
                         f"{b_all.shape[1] // 2} radii, got {radius_a.shape} and {radius_b.shape}")
    if radius_a.ndim == 1:  # the same radii in every batch element
        radius_a, shared = np.empty((a_all.shape[0], na)), radius_a
        radius_a[:] = shared
    else:
        radius_a = np.ascontiguousarray(radius_a)
    dist = np.empty(a_all.shape[0])
    index = np.empty(a_all.shape[0], dtype=np.intp)
    _closest_pairs_kernel(a_all, radius_a, b_all, radius_b, dist, index)
    return dist, index


def stack_batch(arrays) -> np.ndarray:
    """``np.stack(arrays)``, with one array only a view with a new leading axis (the single
    env's hot path: ``np.stack`` costs microseconds of Python per call)."""
    return np.asarray(arrays[0])[None] if len(arrays) == 1 else np.stack(arrays)


def capsule_axes(segments: np.ndarray) -> np.ndarray:
    """``(..., K, 2, 3)`` capsule end points -> ``(..., 2K, 3)`` [starts; axis vectors], the
    layout of :func:`axis_distances` and :func:`closest_capsule_pairs`."""
    seg = np.asarray(segments, dtype=np.float64)
    return np.concatenate((seg[..., 0, :], seg[..., 1, :] - seg[..., 0, :]), axis=-2)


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
    dist = axis_distances(capsule_axes(a), capsule_axes(b))
    dist -= np.asarray(radius_a, dtype=np.float64)[:, None] + np.asarray(radius_b, dtype=np.float64)
    return dist


def min_capsule_distance(
    a: np.ndarray, radius_a: np.ndarray, b: np.ndarray, radius_b: np.ndarray
) -> PairwiseDistance:
    """Minimum over all A x B capsule pairs, with the indices of the closest pair.

    ``a`` ``(..., La, 2, 3)`` and ``b`` ``(..., Lb, 2, 3)`` end points (leading shapes
    broadcast), radii ``(La,)`` and ``(Lb,)``; exact, by :func:`closest_capsule_pairs`.
    """
    a_all, b_all = capsule_axes(a), capsule_axes(b)
    batch = np.broadcast_shapes(a_all.shape[:-2], b_all.shape[:-2])
    a_all = np.broadcast_to(a_all, batch + a_all.shape[-2:]).reshape((-1,) + a_all.shape[-2:])
    b_all = np.broadcast_to(b_all, batch + b_all.shape[-2:]).reshape((-1,) + b_all.shape[-2:])
    dist, index = closest_capsule_pairs(a_all, radius_a, b_all, radius_b)
    nb = b_all.shape[-2] // 2
    return PairwiseDistance(distance=dist.reshape(batch), index_a=(index // nb).reshape(batch),
                            index_b=(index % nb).reshape(batch))


def segment_closest_points(p0: np.ndarray, p1: np.ndarray, q0: np.ndarray,
                           q1: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Closest-point parameters ``(s, t)`` in [0, 1] of segments ``p0-p1`` and ``q0-q1``.

    The points are ``p0 + s (p1 - p0)`` and ``q0 + t (q1 - q0)``; the same clamped closed form as
    :func:`segment_distance` (ends ``(..., 3)``, broadcast; points as segments are handled).
    Contact normals and contact points are read off these (:mod:`hrc_env.contact`).
    """
    p0, p1, q0, q1 = (np.asarray(x, dtype=np.float64) for x in (p0, p1, q0, q1))
    d1, d2, r = p1 - p0, q1 - q0, p0 - q0
    a = np.maximum(np.einsum("...i,...i->...", d1, d1), _TINY)
    e = np.maximum(np.einsum("...i,...i->...", d2, d2), _TINY)
    b = np.einsum("...i,...i->...", d1, d2)
    c = np.einsum("...i,...i->...", d1, r)
    f = np.einsum("...i,...i->...", d2, r)
    s = np.clip((b * f - c * e) / np.maximum(a * e - b * b, _TINY), 0.0, 1.0)
    t = np.clip((b * s + f) / e, 0.0, 1.0)
    s = np.clip((b * t - c) / a, 0.0, 1.0)
    return s, t
