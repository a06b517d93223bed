"""The CHICO 15-joint operator skeleton and the capsules that stand for its limbs.

Joint order and bones follow the CHICO dataset (see ``FACTS.md``). Two capsules are added that
CHICO's bone list lacks: a pelvis-neck ``torso`` and a ``head``, so that the body has volume
where a robot would meet it.

Capsule radii are half the body breadth of each segment, taken from rounded pooled
(male/female) means of the 2012 US Army anthropometric survey, ANSUR II (Gordon et al., 2014,
NATICK/TR-15/007): circumference / (2 pi) for limbs, half the chest depth for the torso and half
the head breadth for the head. They describe an average adult, not a particular operator.
"""

from __future__ import annotations

import numpy as np

JOINT_NAMES: tuple[str, ...] = (
    "pelvis", "r_hip", "r_knee", "r_ankle", "l_hip", "l_knee", "l_ankle",
    "nose", "neck", "r_shoulder", "r_elbow", "r_wrist", "l_shoulder", "l_elbow", "l_wrist",
)
NUM_JOINTS = len(JOINT_NAMES)
JOINT_INDEX = {name: i for i, name in enumerate(JOINT_NAMES)}

#: CHICO's bones (joint index pairs), in the dataset's own order.
EDGES: tuple[tuple[int, int], ...] = (
    (0, 1), (1, 2), (2, 3), (0, 4), (4, 5), (5, 6), (1, 9), (4, 12), (8, 7),
    (8, 9), (8, 12), (9, 10), (10, 11), (12, 13), (13, 14),
)

# (name, joint a, joint b, radius in metres, ANSUR II measure it comes from)
_LIMB_TABLE: tuple[tuple[str, int, int, float, str], ...] = (
    ("r_pelvis", 0, 1, 0.080, "hip breadth / 4"),
    ("r_thigh", 1, 2, 0.095, "thigh circumference 60 cm"),
    ("r_shank", 2, 3, 0.060, "calf circumference 38 cm"),
    ("l_pelvis", 0, 4, 0.080, "hip breadth / 4"),
    ("l_thigh", 4, 5, 0.095, "thigh circumference 60 cm"),
    ("l_shank", 5, 6, 0.060, "calf circumference 38 cm"),
    ("r_flank", 1, 9, 0.060, "chest breadth 32 cm, side of the trunk"),
    ("l_flank", 4, 12, 0.060, "chest breadth 32 cm, side of the trunk"),
    ("neck", 8, 7, 0.060, "neck circumference 37 cm"),
    ("r_clavicle", 8, 9, 0.060, "shoulder girdle, as neck"),
    ("l_clavicle", 8, 12, 0.060, "shoulder girdle, as neck"),
    ("r_upper_arm", 9, 10, 0.050, "biceps circumference 31 cm"),
    ("r_forearm", 10, 11, 0.045, "forearm circumference 28 cm"),
    ("l_upper_arm", 12, 13, 0.050, "biceps circumference 31 cm"),
    ("l_forearm", 13, 14, 0.045, "forearm circumference 28 cm"),
    ("torso", 0, 8, 0.125, "chest depth 25 cm"),
    ("head", 7, 7, 0.080, "head breadth 16 cm (sphere at the head centre, see limb_segments)"),
)

LIMB_NAMES: tuple[str, ...] = tuple(row[0] for row in _LIMB_TABLE)
NUM_LIMBS = len(LIMB_NAMES)
#: (L, 2) joint indices of each capsule's two end points.
LIMB_JOINTS: np.ndarray = np.array([(row[1], row[2]) for row in _LIMB_TABLE], dtype=np.intp)
#: (L,) capsule radii in metres.
LIMB_RADII: np.ndarray = np.array([row[3] for row in _LIMB_TABLE], dtype=np.float64)
HEAD_LIMB = LIMB_NAMES.index("head")

#: The head sphere sits this far from the nose back towards the neck (fraction of nose-neck).
HEAD_CENTRE_FROM_NOSE = 0.35


def limb_segments(positions: np.ndarray) -> np.ndarray:
    """Capsule axis end points of every limb.

    Args:
        positions: ``(..., 15, 3)`` joint positions in metres.

    Returns:
        ``(..., L, 2, 3)`` segment end points in the same frame; the head is a sphere (both end
        points equal) placed between nose and neck, since CHICO's "nose" lies on the face.
    """
    positions = np.asarray(positions, dtype=np.float64)
    if positions.shape[-2:] != (NUM_JOINTS, 3):
        raise ValueError(f"positions must have shape (..., {NUM_JOINTS}, 3), got {positions.shape}")
    segments = positions[..., LIMB_JOINTS, :]
    nose, neck = positions[..., 7, :], positions[..., 8, :]
    head = nose + HEAD_CENTRE_FROM_NOSE * (neck - nose)
    segments[..., HEAD_LIMB, 0, :] = head
    segments[..., HEAD_LIMB, 1, :] = head
    return segments


def _limb_axis_map() -> np.ndarray:
    """``(2L, 15)`` linear map from joints to [limb start points; limb axis vectors].

    :func:`limb_segments` is linear in the joint positions (the head centre is a fixed blend of
    nose and neck), so the map is read off once from unit inputs.
    """
    basis = np.zeros((NUM_JOINTS, NUM_JOINTS, 3))
    basis[np.arange(NUM_JOINTS), np.arange(NUM_JOINTS), 0] = 1.0
    seg = limb_segments(basis)[..., 0]  # (15 joints, L, 2): weight of joint j in each end point
    start, end = seg[:, :, 0].T, seg[:, :, 1].T
    return np.concatenate((start, end - start), axis=0)


LIMB_AXIS_MAP: np.ndarray = _limb_axis_map()


def bodies_axis_map(bodies: int) -> np.ndarray:
    """``(2 L bodies, 15 bodies)`` :data:`LIMB_AXIS_MAP` of ``bodies`` skeletons side by side
    (joints ``15 b .. 15 b + 14`` are body b's): [the starts of every body's limbs; their axis
    vectors], limb ``l`` of body ``b`` at row ``b L + l``. One body: :data:`LIMB_AXIS_MAP`."""
    if bodies == 1:
        return LIMB_AXIS_MAP
    n_limbs, n_joints = LIMB_AXIS_MAP.shape[0] // 2, LIMB_AXIS_MAP.shape[1]
    out = np.zeros((2 * n_limbs * bodies, n_joints * bodies))
    for b in range(bodies):
        cols = slice(b * n_joints, (b + 1) * n_joints)
        out[b * n_limbs:(b + 1) * n_limbs, cols] = LIMB_AXIS_MAP[:n_limbs]
        rows = slice((bodies + b) * n_limbs, (bodies + b + 1) * n_limbs)
        out[rows, cols] = LIMB_AXIS_MAP[n_limbs:]
    return out


def limb_axes(positions: np.ndarray) -> np.ndarray:
    """``(..., 2L, 3)`` limb capsule axes as [start points; axis vectors] (the layout of
    :func:`hrc_env.geometry.axis_distances`) from ``(..., 15, 3)`` joints: one matrix product,
    the hot-path form of :func:`limb_segments`."""
    return LIMB_AXIS_MAP @ np.asarray(positions, dtype=np.float64)


def bone_lengths(positions: np.ndarray) -> np.ndarray:
    """``(..., len(EDGES))`` lengths of CHICO's bones in the units of ``positions``."""
    positions = np.asarray(positions, dtype=np.float64)
    idx = np.array(EDGES, dtype=np.intp)
    return np.linalg.norm(positions[..., idx[:, 0], :] - positions[..., idx[:, 1], :], axis=-1)
