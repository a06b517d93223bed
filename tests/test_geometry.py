import numpy as np
import pytest

from hrc_env.geometry import (
    capsule_axes,
    capsule_distances,
    closest_capsule_pairs,
    min_capsule_distance,
    segment_distance,
    swept_separations,
)
from hrc_env.skeleton import (
    EDGES,
    LIMB_AXIS_MAP,
    LIMB_RADII,
    NUM_JOINTS,
    NUM_LIMBS,
    bone_lengths,
    limb_axes,
    limb_segments,
)


def brute_segment_distance(p0, p1, q0, q1, n=401):
    s = np.linspace(0, 1, n)
    a = p0 + s[:, None] * (p1 - p0)
    b = q0 + s[:, None] * (q1 - q0)
    return np.min(np.linalg.norm(a[:, None] - b[None], axis=-1))


def test_segment_distance_hand_cases():
    o = np.zeros(3)
    x = np.array([1.0, 0, 0])
    # crossing segments at distance 1 in z
    assert np.isclose(segment_distance(-x, x, np.array([0, -1, 1.0]), np.array([0, 1, 1.0])), 1.0)
    # parallel, overlapping in x: distance is the gap in y
    assert np.isclose(segment_distance(o, x, np.array([0.5, 2, 0]), np.array([1.5, 2, 0])), 2.0)
    # collinear, disjoint: end to end
    assert np.isclose(segment_distance(o, x, np.array([3.0, 0, 0]), np.array([4.0, 0, 0])), 2.0)
    # point vs segment
    assert np.isclose(segment_distance(o, o, np.array([-1, 1.0, 0]), np.array([1, 1.0, 0])), 1.0)


def test_segment_distance_matches_brute_force_batched():
    rng = np.random.default_rng(0)
    p = rng.normal(size=(200, 4, 3))
    d = segment_distance(p[:, 0], p[:, 1], p[:, 2], p[:, 3])
    assert d.shape == (200,)
    brute = np.array([brute_segment_distance(*q) for q in p[:40]])
    assert np.all(d[:40] <= brute + 1e-9)
    assert np.allclose(d[:40], brute, atol=2e-3)


def test_min_capsule_distance_indices_and_penetration():
    a = np.array([[[0, 0, 0], [0, 0, 1.0]], [[5, 0, 0], [5, 0, 1.0]]])
    b = np.array([[[0.3, 0, 0.5], [0.3, 1, 0.5]]])
    res = min_capsule_distance(a, np.array([0.1, 0.1]), b, np.array([0.1]))
    assert np.isclose(res.distance, 0.1)
    assert res.index_a == 0 and res.index_b == 0
    pen = capsule_distances(a, np.array([0.2, 0.2]), b, np.array([0.2]))
    assert np.isclose(pen[0, 0], -0.1)


def test_limb_segments_shapes_and_head_sphere():
    rng = np.random.default_rng(1)
    pos = rng.normal(size=(5, 15, 3))
    seg = limb_segments(pos)
    assert seg.shape == (5, NUM_LIMBS, 2, 3)
    assert len(LIMB_RADII) == NUM_LIMBS
    assert np.allclose(seg[:, -1, 0], seg[:, -1, 1])
    assert bone_lengths(pos).shape == (5, len(EDGES))


def test_capsule_distances_matches_exact_segment_distance_incl_degenerate_and_parallel():
    rng = np.random.default_rng(3)
    a = rng.normal(size=(6, 5, 2, 3))
    b = rng.normal(size=(6, 4, 2, 3))
    a[:, 0, 1] = a[:, 0, 0]  # a point (sphere)
    b[:, 1, 1] = b[:, 1, 0] + 2.0 * (a[:, 2, 1] - a[:, 2, 0])  # parallel to a[2]
    ra, rb = rng.uniform(0.01, 0.1, 5), rng.uniform(0.01, 0.1, 4)
    fast = capsule_distances(a, ra, b, rb)
    exact = segment_distance(a[:, :, None, 0], a[:, :, None, 1], b[:, None, :, 0],
                             b[:, None, :, 1]) - ra[:, None] - rb[None, :]
    assert fast.shape == (6, 5, 4)
    np.testing.assert_allclose(fast, exact, atol=1e-7)


def test_closest_capsule_pairs_is_the_exact_minimum_and_its_pair():
    """The compiled, pruned kernel agrees with every-pair segment distances: minimum and pair,
    for scattered, overlapping, point-like and parallel capsules and for smooth frame sequences
    (where its warm start from the previous frame's pair matters)."""
    rng = np.random.default_rng(5)
    for trial in range(60):
        h, nl, nk = 25, 17, 9
        if trial % 2:  # smooth motion over frames
            a = np.cumsum(rng.normal(scale=0.02, size=(h, nl, 2, 3)), axis=0) + \
                rng.normal(scale=0.5, size=(1, nl, 2, 3))
            b = np.cumsum(rng.normal(scale=0.02, size=(h, nk, 2, 3)), axis=0) + \
                rng.normal(scale=0.5, size=(1, nk, 2, 3)) + 0.3
        else:
            a = rng.normal(scale=rng.uniform(0.05, 1.0), size=(h, nl, 2, 3))
            b = rng.normal(scale=rng.uniform(0.05, 1.0), size=(h, nk, 2, 3))
        a[:, 3, 1] = a[:, 3, 0]  # a sphere
        b[:, 2, 1] = b[:, 2, 0] + 1.5 * (a[:, 5, 1] - a[:, 5, 0])  # parallel to a limb
        ra, rb = rng.uniform(0.0, 0.15, nl), rng.uniform(0.0, 0.15, nk)
        exact = (segment_distance(a[:, :, None, 0], a[:, :, None, 1], b[:, None, :, 0],
                                  b[:, None, :, 1]) - ra[:, None] - rb).reshape(h, -1)
        dist, index = closest_capsule_pairs(capsule_axes(a), ra, capsule_axes(b), rb)
        np.testing.assert_allclose(dist, exact.min(axis=1), atol=1e-9)
        np.testing.assert_array_equal(index, exact.argmin(axis=1))


def test_swept_separations_equal_closest_pairs_of_the_capsules_they_describe():
    """The fused check of candidate plans (the shield's and the detector's) equals
    :func:`closest_capsule_pairs` of the capsules built explicitly: each candidate against its
    own operator, with its own radius set, the parked radii from its rest frame on, and only
    the chosen robot capsules."""
    rng = np.random.default_rng(11)
    r_n, h, n, k = 3, 25, 7, 9
    joints = rng.normal(scale=0.4, size=(r_n, h, NUM_JOINTS, 3)) + 0.2
    caps = rng.normal(scale=0.4, size=(n * h, k, 2, 3))
    radii = rng.uniform(0.0, 0.2, size=(2, 2, h, NUM_LIMBS))
    owner = rng.integers(0, r_n, n)
    radius_of = rng.integers(0, 2, n)
    rest_start = rng.integers(0, h + 1, n)
    links = np.array([1, 2, 4, 5, 8])
    link_radii = rng.uniform(0.0, 0.1, len(links))
    dist, index = swept_separations(joints, LIMB_AXIS_MAP, owner, radii, radius_of, rest_start,
                                    caps, links, link_radii)
    assert dist.shape == index.shape == (n, h)
    for i in range(n):
        frames = np.arange(h)
        ra = radii[radius_of[i], (frames >= rest_start[i]).astype(int), frames]   # (H, L)
        b = capsule_axes(caps[i * h:(i + 1) * h][:, links])
        want, pair = closest_capsule_pairs(limb_axes(joints[owner[i]]), ra, b, link_radii)
        np.testing.assert_allclose(dist[i], want, atol=1e-12)
        np.testing.assert_array_equal(index[i], pair)


def test_swept_separations_rejects_wrong_shapes_and_indices():
    """The compiled loop does not check bounds, so the wrapper refuses what would read outside
    its arrays, naming the argument."""
    h, n, k = 25, 2, 9
    joints, caps = np.zeros((1, h, NUM_JOINTS, 3)), np.zeros((n * h, k, 2, 3))
    radii = np.zeros((1, 2, h, NUM_LIMBS))
    ok = dict(joints=joints, joint_map=LIMB_AXIS_MAP, owner=np.zeros(n, int), radii=radii,
              radius_of=np.zeros(n, int), rest_start=np.full(n, h), caps=caps,
              links=np.arange(k), link_radii=np.zeros(k))
    assert swept_separations(**ok)[0].shape == (n, h)
    bad = [(dict(owner=np.array([0, 1])), "owner indices"),
           (dict(radius_of=np.array([0, -1])), "radius_of indices"),
           (dict(links=np.array([0, k]), link_radii=np.zeros(2)), "links indices"),
           (dict(rest_start=np.array([0, h + 1])), "rest_start indices"),
           (dict(rest_start=np.zeros(n + 1, int)), "rest_start"),
           (dict(radii=np.zeros((1, 2, h - 1, NUM_LIMBS))), "radii"),
           (dict(caps=caps[1:]), "robot capsules"),
           (dict(link_radii=np.zeros(k - 1)), "one radius per link"),
           (dict(joints=joints[..., :2]), "joints")]
    for change, match in bad:
        with pytest.raises(ValueError, match=match):
            swept_separations(**{**ok, **change})


def test_closest_capsule_pairs_rejects_wrong_shapes():
    a, b = np.zeros((2, 4, 3)), np.zeros((2, 6, 3))
    with pytest.raises(ValueError, match="radii"):
        closest_capsule_pairs(a, np.zeros(3), b, np.zeros(3))
    with pytest.raises(ValueError, match="capsule arrays"):
        closest_capsule_pairs(a, np.zeros(2), b[:1], np.zeros(3))
