"""CHICO loader: layout, format, safe unpickling, errors, placement and the official split.

Files are written in CHICO's exact format (pickle.dump of nested lists of floats, mm) into
tmp_path.
"""

from __future__ import annotations

import os
import pickle
import re

import numpy as np
import pytest

from hrc_env.errors import ConfigError, MotionError
from hrc_env.motion import expand, load
from hrc_env.motion.chico import (
    ACTIONS,
    CRASH_ACTIONS,
    SPLITS,
    SUBJECTS,
    load_chico,
    safe_load_pickle,
    split_specs,
    split_subjects,
)
from hrc_env.motion.placement import PlacementConfig
from hrc_env.workcell import DEFAULT_WORKCELL, Workcell

# A standing operator (m, CHICO joint order) facing +x, pelvis at the origin, feet on z = -1.
_STANDING = np.array([
    [0, 0, 0], [0, -0.1, 0], [0, -0.1, -0.45], [0, -0.1, -0.9], [0, 0.1, 0], [0, 0.1, -0.45],
    [0, 0.1, -0.9], [0.1, 0, 0.65], [0, 0, 0.5], [0, -0.18, 0.5], [0.1, -0.25, 0.25],
    [0.3, -0.25, 0.2], [0, 0.18, 0.5], [0.1, 0.25, 0.25], [0.3, 0.25, 0.2],
])


def chico_frames(num_frames: int = 40, seed: int = 0) -> list:
    """CHICO-format frames: operator 1.2 m from a robot whose base is at (2000, 500, 750) mm."""
    rng = np.random.default_rng(seed)
    t = np.arange(num_frames)[:, None, None] / 25.0
    human = (_STANDING + [0.8, 0.5, 1.0])[None] + 0.05 * np.sin(2 * np.pi * 0.5 * t)
    human = human + rng.normal(scale=0.002, size=human.shape)
    chain = np.linspace([2.0, 0.5, 0.75], [1.4, 0.4, 1.1], 9)[None] + 0.02 * np.sin(t)
    return [[h.tolist(), r.tolist()] for h, r in zip(human * 1000, chain * 1000, strict=True)]


def write_pickle(path, obj) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "wb") as f:
        pickle.dump(obj, f)


@pytest.fixture
def root(tmp_path):
    write_pickle(tmp_path / "S02" / "hammer.pkl", chico_frames(40, 0))
    write_pickle(tmp_path / "S02" / "place-hp_CRASH.pkl", chico_frames(30, 1))
    write_pickle(tmp_path / "S00" / "lift.pkl", chico_frames(20, 2))
    write_pickle(tmp_path / "S05" / "polish.pkl", chico_frames(20, 3))
    write_pickle(tmp_path / "S05" / "polish_CRASH.pkl", chico_frames(20, 4))
    return tmp_path


def test_raw_frame_is_mm_to_m_with_robot_points(root):
    frames = chico_frames(40, 0)
    m = load(f"chico:{root}/S02/hammer?placement=none")
    assert m.positions.shape == (40, 15, 3) and m.robot_points.shape == (40, 9, 3)
    np.testing.assert_allclose(m.positions, np.array([f[0] for f in frames]) / 1000)
    np.testing.assert_allclose(m.robot_points, np.array([f[1] for f in frames]) / 1000)
    assert m.valid.all() and m.fps == 25
    assert m.source == f"chico:{root}/S02/hammer?placement=none"
    assert m.action == "hammer"
    assert m.metadata["subject"] == "S02" and m.metadata["crash"] is False
    assert m.metadata["file"] == str(root / "S02" / "hammer.pkl")
    assert m.metadata["placement"]["mode"] == "none"


def test_crash_file(root):
    m = load(f"chico:{root}/S02/place-hp_CRASH")
    assert m.num_frames == 30 and m.action == "place-hp" and m.metadata["crash"] is True


def test_default_placement_puts_robot_base_on_workcell_and_operator_on_its_side(root):
    raw = load(f"chico:{root}/S02/hammer?placement=none")
    m = load(f"chico:{root}/S02/hammer")
    wc = DEFAULT_WORKCELL
    np.testing.assert_allclose(m.robot_points[0, 0], wc.robot_base, atol=1e-12)
    pelvis = np.median(m.positions[:, 0, :2], axis=0)
    toward = pelvis - np.array(wc.robot_base[:2])
    target = np.array(wc.operator_position) - np.array(wc.robot_base[:2])
    cos = toward @ target / np.linalg.norm(toward) / np.linalg.norm(target)
    # (a per-coordinate median turns with the frame only approximately)
    assert cos == pytest.approx(1.0, abs=1e-5)
    # One rigid move for human and robot alike: every human-robot distance is kept.
    both_raw = np.concatenate([raw.positions, raw.robot_points], axis=1)
    both = np.concatenate([m.positions, m.robot_points], axis=1)
    d_raw = np.linalg.norm(both_raw[:, :, None] - both_raw[:, None], axis=-1)
    d = np.linalg.norm(both[:, :, None] - both[:, None], axis=-1)
    np.testing.assert_allclose(d, d_raw, atol=1e-12)
    # Rotation about z only: heights above the robot base are kept.
    np.testing.assert_allclose(m.positions[..., 2] - m.robot_points[0, 0, 2],
                               raw.positions[..., 2] - raw.robot_points[0, 0, 2], atol=1e-12)
    assert m.metadata["placement"]["mode"] == "robot_base"


def test_placement_follows_a_custom_workcell(root):
    wc = Workcell(robot_base=(0.0, 0.5, 0.9), operator_position=(0.0, -0.5))
    m = load_chico(f"{root}/S02/hammer", PlacementConfig(workcell=wc))
    np.testing.assert_allclose(m.robot_points[0, 0], (0.0, 0.5, 0.9), atol=1e-12)
    pelvis = np.median(m.positions[:, 0, :2], axis=0)
    assert abs(pelvis[0]) < 1e-9 and pelvis[1] < 0.5


def test_extra_yaw_and_offset_turn_about_the_robot_base(root):
    ref = load(f"chico:{root}/S02/hammer")
    m = load_chico(f"{root}/S02/hammer", PlacementConfig(extra_yaw=np.pi / 2,
                                                          offset=(0.0, 0.0, 0.1)))
    base = np.array(DEFAULT_WORKCELL.robot_base)
    np.testing.assert_allclose(m.robot_points[0, 0], base + (0, 0, 0.1), atol=1e-12)
    before, after = ref.positions[5, 0] - base, m.positions[5, 0] - base - (0, 0, 0.1)
    np.testing.assert_allclose(after, (-before[1], before[0], before[2]), atol=1e-12)


class _RunsCode:
    """Unpickling this calls os.system: what a hostile .pkl would do."""

    def __init__(self, marker):
        self.marker = marker

    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


def test_pickle_that_runs_code_is_refused_and_does_not_run(tmp_path):
    marker = tmp_path / "pwned"
    payload = pickle.dumps([[_RunsCode(marker), [[0.0] * 3] * 9]])
    assert b"system" in payload  # the payload really names os.system
    (tmp_path / "S02").mkdir()
    (tmp_path / "S02" / "hammer.pkl").write_bytes(payload)
    with pytest.raises(MotionError, match="refusing to load global"):
        load(f"chico:{tmp_path}/S02/hammer")
    assert not marker.exists()


@pytest.mark.parametrize("obj", [np.zeros((2, 15, 3)), {1, 2}.__class__, complex(1, 2)])
def test_other_objects_are_refused(obj):
    with pytest.raises(MotionError, match="not a plain-data pickle"):
        safe_load_pickle(pickle.dumps(obj), "x.pkl")


def test_plain_data_loads():
    data = [[[1.0, 2.0, 3.0]], (4, 5)]
    assert safe_load_pickle(pickle.dumps(data)) == data


def test_truncated_and_garbage_pickles(tmp_path):
    good = pickle.dumps(chico_frames(5))
    for name, data in (("cut", good[: len(good) // 2]), ("garbage", b"\x80\x04not a pickle"),
                       ("empty", b"")):
        path = tmp_path / "S03" / f"{name}.pkl"
        path.parent.mkdir(exist_ok=True)
        path.write_bytes(data)
        with pytest.raises(MotionError, match="pickle"):
            load(f"chico:{path}")


def _write_and_load(tmp_path, frames):
    write_pickle(tmp_path / "S02" / "lift.pkl", frames)
    return load(f"chico:{tmp_path}/S02/lift")


def test_wrong_shapes(tmp_path):
    frames = chico_frames(10)
    short_human = [[f[0][:14], f[1]] for f in frames]
    with pytest.raises(MotionError, match="human poses must be 15x3"):
        _write_and_load(tmp_path, short_human)
    short_robot = [[f[0], f[1][:8]] for f in frames]
    with pytest.raises(MotionError, match="robot poses must be 9x3"):
        _write_and_load(tmp_path, short_robot)
    ragged = list(frames)
    ragged[6] = [frames[6][0][:3], frames[6][1]]
    with pytest.raises(MotionError, match="frame 6 "):
        _write_and_load(tmp_path, ragged)
    with pytest.raises(MotionError, match="frame 3 "):
        _write_and_load(tmp_path, frames[:3] + [[frames[3][0]]] + frames[4:])
    with pytest.raises(MotionError, match="list of frames"):
        _write_and_load(tmp_path, {"frames": frames})
    with pytest.raises(MotionError, match="empty"):
        _write_and_load(tmp_path, [])


@pytest.mark.parametrize("bad", [float("nan"), float("inf")])
def test_non_finite_values(tmp_path, bad):
    frames = chico_frames(10)
    frames[4][0][11][2] = bad
    with pytest.raises(MotionError, match="non-finite human coordinate at frame 4, point 11"):
        _write_and_load(tmp_path, frames)
    frames = chico_frames(10)
    frames[2][1][0][0] = bad
    with pytest.raises(MotionError, match="non-finite robot coordinate at frame 2"):
        _write_and_load(tmp_path, frames)


def test_unknown_subject_action_and_missing_file(root):
    with pytest.raises(MotionError, match="unknown CHICO subject 'S25'.*'S00', 'S01'"):
        load(f"chico:{root}/S25/hammer")
    with pytest.raises(MotionError, match="unknown CHICO action 'dance'.*'hammer'"):
        load(f"chico:{root}/S02/dance")
    with pytest.raises(MotionError, match="does not exist.*'hammer'"):
        load(f"chico:{root}/S02/lift")
    with pytest.raises(MotionError, match="does not exist"):
        load(f"chico:{root}/S07/lift")
    with pytest.raises(MotionError, match="does not exist"):
        load(f"chico:{root}/nothing.pkl")


def test_bad_options(root):
    with pytest.raises(MotionError, match="unknown option 'scale'.*'placement'"):
        load(f"chico:{root}/S02/hammer?scale=2")
    with pytest.raises(ConfigError, match="'none', 'robot_base'"):
        load(f"chico:{root}/S02/hammer?placement=sideways")


def test_official_split():
    assert split_subjects("train") == ("S01",) + tuple(f"S{i:02d}" for i in range(5, 18))
    assert split_subjects("val") == ("S00", "S04")
    assert split_subjects("test") == ("S02", "S03", "S18", "S19")
    everyone = [s for split in SPLITS.values() for s in split]
    assert sorted(everyone) == list(SUBJECTS) and len(set(everyone)) == 20
    with pytest.raises(ConfigError, match="'test', 'train', 'val'"):
        split_subjects("validation")


def test_split_specs_list_existing_files(root):
    assert split_specs(root, "test") == [f"chico:{root}/S02/hammer"]
    assert split_specs(root, "test", crash=True) == [f"chico:{root}/S02/place-hp_CRASH"]
    assert split_specs(root, "train", crash=None) == [
        f"chico:{root}/S05/polish", f"chico:{root}/S05/polish_CRASH"]
    assert split_specs(root, "val") == [f"chico:{root}/S00/lift"]
    for spec in split_specs(root, "train", crash=None):
        assert load(spec).num_frames == 20
    with pytest.raises(MotionError, match="not a folder"):
        split_specs(root / "missing", "train")
    assert set(CRASH_ACTIONS) < set(ACTIONS)


def test_expand_a_chico_root(root):
    specs = expand(str(root))
    assert len(specs) == 5 and all(s.startswith("chico:") for s in specs)
    assert {load(s).metadata["subject"] for s in specs} == {"S00", "S02", "S05"}
    assert expand(f"chico:{root}/S0*/polish") == [f"chico:{root}/S05/polish.pkl"]
    assert expand(f"chico:{root}/S02/hammer") == [f"chico:{root}/S02/hammer"]
    assert len(expand(f"chico:{root}")) == 5


@pytest.mark.parametrize("bad", ["12.5", "x", None])
def test_a_string_or_none_for_a_number_names_its_frame(tmp_path, bad):
    frames = chico_frames(10)
    frames[7][0][3][1] = bad  # even a numeric string: a CHICO file holds numbers
    with pytest.raises(MotionError, match=rf"frame 7 is not .*human holds "
                                          rf"{type(bad).__name__} {re.escape(repr(bad))}"):
        _write_and_load(tmp_path, frames)
    frames = chico_frames(10)
    frames[5][1][8][0] = bad
    with pytest.raises(MotionError, match=r"frame 5 is not .*robot holds"):
        _write_and_load(tmp_path, frames)
