"""The Motion type refuses what the env could not replay, with messages naming the problem."""

import numpy as np
import pytest

from hrc_env.errors import MotionError
from hrc_env.motion import Motion, load, sources


def good(frames=5):
    return np.zeros((frames, 15, 3)), np.ones((frames, 15), bool)


def test_wrong_shapes_and_non_finite_positions_are_refused():
    pos, valid = good()
    with pytest.raises(MotionError, match=r"shape \(T, 15, 3\)"):
        Motion(pos[:, :14], valid[:, :14])
    with pytest.raises(MotionError, match="valid mask"):
        Motion(pos, valid[:3])
    pos[2, 11, 0] = np.nan
    with pytest.raises(MotionError, match="frame 2, joint r_wrist"):
        Motion(pos, valid)
    with pytest.raises(MotionError, match="fps"):
        Motion(*good(), fps=0.0)


def test_spec_errors_list_the_sources():
    with pytest.raises(MotionError, match="no source prefix"):
        load("hammer")
    with pytest.raises(MotionError, match="valid: .*'procedural'"):
        load("mocap:foo")
    with pytest.raises(MotionError, match="must be a string or a Motion"):
        load(42)
    assert {"procedural", "chico", "bvh", "vicon"} <= set(sources())


def test_slice_and_transform_keep_the_metadata():
    m = load("procedural:hammer:0")
    part = m.slice(10, 20)
    assert part.num_frames == 10 and part.source == m.source
    shifted = m.transformed(np.eye(3), np.array([1.0, 0.0, 0.0]))
    offset = np.broadcast_to([1.0, 0.0, 0.0], m.positions.shape)
    np.testing.assert_allclose(shifted.positions - m.positions, offset)
