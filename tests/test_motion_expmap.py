"""The ``expmap:`` source: CMU-Mocap benchmark exponential-map files.

Small files in the exact benchmark format (117 comma-separated values a row, 120 Hz, row 0 a
reference pose) are written into tmp_path; a real walking clip of ../shared/motion is checked for
a rigid skeleton, a plausible height, z up and feet on the floor.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from hrc_env.cli import main
from hrc_env.errors import MotionError
from hrc_env.motion import expand, load
from hrc_env.motion.bvh import CMU_UNIT
from hrc_env.motion.expmap import (
    OFFSETS,
    PARENTS,
    ROW_VALUES,
    ExpmapConfig,
    forward_kinematics,
    load_expmap,
    parse_expmap,
    rodrigues,
)
from hrc_env.motion.placement import PlacementConfig
from hrc_env.skeleton import EDGES, JOINT_INDEX, bone_lengths
from hrc_env.workcell import DEFAULT_WORKCELL

J = JOINT_INDEX
ROOT_HEIGHT = 16.7  # CMU units, about 0.94 m


def rest_chain(j: int) -> np.ndarray:
    """Position of joint ``j`` relative to the root with every rotation zero (sum of offsets)."""
    out = np.zeros(3)
    while j >= 0:
        out += OFFSETS[j]
        j = PARENTS[j]
    return out


def walking_rows(n: int, speed_units: float = 0.1) -> np.ndarray:
    """``(n + 1, 117)`` rows: a reference row, then the root moving along +z (forward in the
    rest pose) with a knee bending, in CMU units."""
    rows = np.zeros((n + 1, ROW_VALUES))
    rows[0, 3 + 3 * 2] = 0.37  # the reference row differs from the motion, as in real files
    rows[1:, 0] = 0.0
    rows[1:, 1] = ROOT_HEIGHT
    rows[1:, 2] = speed_units * np.arange(n)
    rows[1:, 3 + 3 * 3] = 0.3 * np.sin(np.linspace(0, np.pi, n))  # l_knee about x
    return rows


def write(path, rows: np.ndarray) -> None:
    path.write_text("\n".join(",".join(f"{v:.9g}" for v in r) for r in rows) + "\n")


@pytest.fixture
def clip(tmp_path):
    path = tmp_path / "walking" / "walking_7.txt"
    path.parent.mkdir()
    write(path, walking_rows(241))
    return path


def test_rodrigues_matches_scipy_and_zero():
    rng = np.random.default_rng(0)
    e = rng.normal(size=(5, 4, 3))
    e[0, 0] = 0.0
    r = rodrigues(e)
    np.testing.assert_allclose(r, Rotation.from_rotvec(e.reshape(-1, 3)).as_matrix()
                               .reshape(5, 4, 3, 3), atol=1e-12)
    np.testing.assert_allclose(r[0, 0], np.eye(3), atol=0)


def test_forward_kinematics_known_answers():
    rows = np.zeros((2, ROW_VALUES))
    rows[:, :3] = [1.0, 2.0, 3.0]
    rows[1, 3:6] = [0.0, np.pi / 2, 0.0]  # root turned 90 degrees about y
    p = forward_kinematics(rows)
    assert p.shape == (2, 38, 3)
    for j in (4, 19, 23, 32):
        np.testing.assert_allclose(p[0, j], rest_chain(j) + [1, 2, 3], atol=1e-12)
        # row vectors: p @ R with R the Rodrigues matrix of the root's map
        turned = rest_chain(j) @ Rotation.from_rotvec([0, np.pi / 2, 0]).as_matrix()
        np.testing.assert_allclose(p[1, j], turned + [1, 2, 3], atol=1e-12)
    # a child's rotation composes after its parent's: turning the left hip moves the ankle only
    rows[1, 3:6] = 0.0
    rows[1, 3 + 3 * 2: 6 + 3 * 2] = [0.4, 0.0, 0.0]
    q = forward_kinematics(rows)
    np.testing.assert_allclose(q[1, 2], q[0, 2])
    assert np.linalg.norm(q[1, 4] - q[0, 4]) > 0.5
    np.testing.assert_allclose(np.linalg.norm(q[1, 4] - q[1, 3]), np.linalg.norm(OFFSETS[4]))
    # both turned: R_hip,global = R(e_hip) @ R(e_root) on row vectors
    e_root, e_hip = np.array([0.2, -0.5, 0.3]), np.array([0.4, 0.1, -0.2])
    rows[1, 3:6], rows[1, 9:12] = e_root, e_hip
    m_root, m_hip = (Rotation.from_rotvec(e).as_matrix() for e in (e_root, e_hip))
    knee = [1, 2, 3] + OFFSETS[2] @ m_root + OFFSETS[3] @ m_hip @ m_root
    np.testing.assert_allclose(forward_kinematics(rows)[1, 3], knee, atol=1e-12)


def test_load_small_file(clip):
    m = load(f"expmap:{clip}")
    assert m.fps == 25 and m.source == f"expmap:{clip}" and m.action == "walking"
    assert m.num_frames == int((241 - 1) * 25 / 120) + 1 and m.valid.all()
    assert m.metadata["source_fps"] == 120 and m.metadata["dropped_first_frame"]
    lengths = bone_lengths(m.positions)
    assert lengths.std(axis=0).max() < 1e-5    # rigid (up to 120 -> 25 fps interpolation)
    thigh = np.linalg.norm(OFFSETS[3]) * CMU_UNIT
    np.testing.assert_allclose(lengths[:, EDGES.index((4, 5))], thigh, rtol=1e-9)
    # z up: head over pelvis over ankles; the rest pose's ankle height above the floor
    z = m.positions[..., 2]
    assert (z[:, J["nose"]] > z[:, J["pelvis"]]).all() and (z[:, 0] > z[:, J["r_ankle"]]).all()
    ankle = (ROOT_HEIGHT + rest_chain(10)[1]) * CMU_UNIT
    np.testing.assert_allclose(z[:, J["r_ankle"]], ankle, atol=1e-9)
    # placed like BVH: mean pelvis on the operator position, walking along the operator's facing
    np.testing.assert_allclose(m.positions[:, 0, :2].mean(0), DEFAULT_WORKCELL.operator_position,
                               atol=1e-9)
    step = m.positions[-1, 0, :2] - m.positions[0, 0, :2]
    yaw = DEFAULT_WORKCELL.operator_yaw
    # (the facing comes from the shoulder and hip lines of a slightly asymmetric skeleton)
    np.testing.assert_allclose(step / np.linalg.norm(step), [np.cos(yaw), np.sin(yaw)], atol=0.02)
    np.testing.assert_allclose(np.linalg.norm(step), 0.1 * 240 * CMU_UNIT, rtol=1e-9)
    # left is left: the left hip is to the left of the walking direction
    lat = m.positions[0, J["l_hip"], :2] - m.positions[0, J["r_hip"], :2]
    assert step[0] * lat[1] - step[1] * lat[0] > 0
    none = load(f"expmap:{clip}?placement=none")
    np.testing.assert_allclose(none.positions[0, 0], [0.0, 0.0, ROOT_HEIGHT * CMU_UNIT])
    kept = load_expmap(clip, ExpmapConfig(drop_first_frame=False,
                                          placement=PlacementConfig(mode="none")))
    assert kept.num_frames == int(241 * 25 / 120) + 1


@pytest.mark.parametrize("edit, match", [
    (lambda rows: rows[:3] + [rows[3] + ",0.5"] + rows[4:], "line 4: 118 values, expected 117"),
    (lambda rows: rows[:2] + [rows[2].rsplit(",", 1)[0]] + rows[3:], "line 3: 116 values"),
    (lambda rows: rows[:5] + [rows[5].replace(",", ",abc,", 1).replace(",0,", ",", 1)] + rows[6:],
     "line 6, value 2: 'abc' is not a number"),
    (lambda rows: rows[:7] + ["nan," + rows[7].split(",", 1)[1]] + rows[8:],
     "line 8, value 1: 'nan' is not finite"),
    (lambda rows: rows[:9] + [rows[9].rsplit(",", 1)[0] + ",-inf"] + rows[10:],
     "line 10, value 117: '-inf' is not finite"),
    (lambda rows: rows[:4] + [""] + rows[4:], "line 5: empty line"),
    (lambda rows: [], "empty file"),
    (lambda rows: rows[:1], "0 frames of motion after the reference row, need at least 2"),
])
def test_malformed_files_name_file_line_and_problem(tmp_path, edit, match):
    rows = [",".join(f"{v:.9g}" for v in r) for r in walking_rows(20)]
    path = tmp_path / "bad_1.txt"
    path.write_text("\n".join(edit(rows)))
    with pytest.raises(MotionError, match=match) as err:
        load(f"expmap:{path}")
    assert str(path) in str(err.value)


def test_missing_file_and_folder(tmp_path):
    with pytest.raises(MotionError, match="does not exist"):
        parse_expmap(tmp_path / "none_1.txt")
    with pytest.raises(MotionError, match="is a folder"):
        parse_expmap(tmp_path)


def test_expand_picks_benchmark_names_only(clip, tmp_path):
    (tmp_path / "LICENSE.repo-MIT.txt").write_text("MIT")
    (tmp_path / "notes.txt").write_text("x")
    assert expand(str(tmp_path)) == [f"expmap:{clip}"]
    assert expand(f"expmap:{tmp_path}/walking") == [f"expmap:{clip}"]
    assert expand(str(clip)) == [f"expmap:{clip}"]
    with pytest.raises(MotionError, match="known extensions"):
        expand(str(tmp_path / "notes.txt"))


def test_inspect_cli(clip, tmp_path, capsys):
    assert main(["data", "inspect", str(tmp_path), "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["ok"] and data["motions"] == 1
    report = data["reports"][0]
    assert report["source_fps"] == 120 and report["max_bone_relative_std"] < 1e-5
    write(tmp_path / "walking" / "walking_8.txt", walking_rows(3)[:, :-1])
    assert main(["data", "inspect", str(tmp_path)]) == 1
    out = capsys.readouterr().out
    assert "walking_8.txt, line 1: 116 values" in out and "1 errors" in out


def test_real_walking_clip(shared_motion):
    m = load(f"expmap:{shared_motion}/cmu-mocap-expmap/walking/walking_1.txt")
    assert m.fps == 25 and m.valid.all() and m.num_frames > 50
    lengths = bone_lengths(m.positions)
    limbs = [EDGES.index(e) for e in ((1, 2), (2, 3), (9, 10), (10, 11))]
    assert lengths[:, limbs].std(axis=0).max() < 1e-4                  # rigid limbs
    np.testing.assert_allclose(lengths[0, limbs], [0.43, 0.41, 0.275, 0.19], atol=0.01)
    z = m.positions[..., 2]
    assert 1.3 < np.median(z[:, J["nose"]]) < 1.8 and 0.85 < np.median(z[:, 0]) < 1.1  # height
    assert (z[:, J["nose"]] > z[:, J["neck"]]).all() and (z[:, J["neck"]] > z[:, 0]).all()
    feet = z[:, [J["r_ankle"], J["l_ankle"]]]
    assert 0.0 < feet.min() < 0.1 and np.median(feet.min(axis=1)) < 0.15    # feet near the floor
    speed = np.linalg.norm(np.diff(m.positions[:, 0, :2], axis=0), axis=-1) * m.fps
    assert 0.8 < np.median(speed) < 1.9                                  # walking pace
    # the body faces where it walks: forward = lateral x up
    lat = m.positions[:, J["l_shoulder"], :2] - m.positions[:, J["r_shoulder"], :2]
    forward = np.stack([lat[:, 1], -lat[:, 0]], axis=-1)
    vel = np.diff(m.positions[:, 0, :2], axis=0)
    assert np.mean(np.sum(forward[1:] * vel, axis=-1) > 0) > 0.95


def test_every_shared_expmap_clip(shared_motion):
    specs = expand(str(shared_motion / "cmu-mocap-expmap"))
    assert len(specs) == 72 and all(s.startswith("expmap:") for s in specs)
    walking = [s for s in specs if "/walking" in s]
    assert len(walking) == 45
