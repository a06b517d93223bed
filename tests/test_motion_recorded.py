"""Recorded sources: gap filling, resampling, synthetic legs, placement, Vicon CSV and BVH.

Small files in each format are written into tmp_path; a few real clips from ../shared/motion
are checked for the facts a user relies on (fps, bone lengths, wrist speeds, leg mask).
"""

from __future__ import annotations

import numpy as np
import pytest

from hrc_env.errors import ConfigError, MotionError
from hrc_env.motion import expand, load
from hrc_env.motion.bvh import CMU_UNIT, forward_kinematics, load_bvh, parse_bvh
from hrc_env.motion.placement import PlacementConfig, facing_yaw
from hrc_env.motion.processing import SyntheticLegs, fill_gaps, resample, synthesize_legs
from hrc_env.motion.vicon import ViconConfig, load_vicon
from hrc_env.skeleton import EDGES, JOINT_INDEX, bone_lengths
from hrc_env.workcell import DEFAULT_WORKCELL

J = JOINT_INDEX


# ---------------------------------------------------------------------------------------------
# processing
# ---------------------------------------------------------------------------------------------
def test_fill_gaps_short_long_and_edge_gaps():
    t = np.arange(60, dtype=float)
    pos = np.stack([np.stack([t, 2 * t, -t], axis=-1)] * 2, axis=1)  # (60, 2, 3), linear
    truth = pos.copy()
    pos[10:14, 0] = np.nan      # 4 rows: interpolated, valid
    pos[30:45, 0] = np.nan      # 15 rows: filled, invalid
    pos[:3, 1] = np.nan         # leading gap: held, invalid
    filled, valid, report = fill_gaps(pos, 10, 100.0, ("a", "b"))
    assert np.all(np.isfinite(filled))
    np.testing.assert_allclose(filled[:, 0], truth[:, 0])  # linear data: interpolation exact
    np.testing.assert_allclose(filled[:3, 1], np.repeat(truth[3:4, 1], 3, axis=0))
    assert valid[10:14, 0].all() and not valid[30:45, 0].any() and valid[45:, 0].all()
    assert not valid[:3, 1].any() and valid[3:, 1].all()
    assert [(g.joint, g.start, g.stop, g.interpolated) for g in report.gaps] == [
        ("a", 10, 14, True), ("a", 30, 45, False), ("b", 0, 3, False)]
    summary = report.as_dict()
    assert summary["num_gaps"] == 3 and summary["longest_rows"] == 15
    assert summary["long_gaps"][0] == {"joint": "a", "start": 30, "stop": 45, "rows": 15,
                                       "seconds": 0.15}


def test_fill_gaps_margin_and_untracked_joints():
    pos = np.zeros((40, 2, 3))
    pos[20:32, 0] = np.nan
    pos[:, 1] = np.nan
    _, valid, _ = fill_gaps(pos, 10, 100.0, ("a", "b"), track=np.array([True, False]),
                            margin_rows=3)
    assert not valid[17:35, 0].any() and valid[:17, 0].all() and valid[35:, 0].all()
    assert not valid[:, 1].any()
    with pytest.raises(MotionError, match=r"\['b'\] have no measurement"):
        fill_gaps(pos, 10, 100.0, ("a", "b"))


def test_resample_every_fourth_row_and_interpolation():
    rows = np.arange(101, dtype=float)[:, None] * [1.0, -1.0]
    valid = np.ones((101, 2), dtype=bool)
    valid[6, 0] = False  # between output samples 4 and 8: dropped exactly
    out, out_valid = resample(rows, valid, 100.0, 25.0)
    assert out.shape == (26, 2)
    np.testing.assert_array_equal(out[:, 0], np.arange(0, 101, 4))
    assert out_valid.all()
    valid[8, 0] = False  # on an output sample
    assert not resample(rows, valid, 100.0, 25.0)[1][2, 0]
    # 120 -> 25: a ramp stays a ramp at t = k / 25
    ramp = np.arange(241, dtype=float) / 120.0
    out, _ = resample(ramp, None, 120.0, 25.0)
    assert out.shape == (51,)
    np.testing.assert_allclose(out, np.arange(51) / 25.0, atol=1e-12)
    with pytest.raises(MotionError):
        resample(ramp, None, 0.0, 25.0)


def _upper_body(num_frames: int = 5) -> np.ndarray:
    """(T, 15, 3) m: legs NaN, pelvis 1.0 m up at the origin, facing +y (left is -x)."""
    pos = np.full((num_frames, 15, 3), np.nan)
    pos[:, J["pelvis"]] = (0.0, 0.0, 1.0)
    pos[:, J["neck"]] = (0.0, 0.0, 1.5)
    pos[:, J["nose"]] = (0.0, 0.1, 1.65)
    pos[:, J["l_shoulder"]] = (-0.18, 0.0, 1.45)
    pos[:, J["r_shoulder"]] = (0.18, 0.0, 1.45)
    for side, x in (("l", -0.25), ("r", 0.25)):
        pos[:, J[f"{side}_elbow"]] = (x, 0.1, 1.2)
        pos[:, J[f"{side}_wrist"]] = (x, 0.35, 1.15)
    return pos


def test_synthetic_legs_geometry_and_floor_fit():
    pos, fill = synthesize_legs(_upper_body())
    np.testing.assert_allclose(pos[0, J["r_hip"]], (0.09, 0.0, 0.92))
    np.testing.assert_allclose(pos[0, J["l_hip"]], (-0.09, 0.0, 0.92))
    np.testing.assert_allclose(pos[0, J["r_knee"]], (0.09, 0.0, 0.50))
    np.testing.assert_allclose(pos[0, J["l_ankle"]], (-0.09, 0.0, 0.10))
    assert fill.scale == 1.0 and not fill.fitted and len(fill.joints) == 6
    legs = SyntheticLegs()
    fitted, fill = synthesize_legs(_upper_body(), legs, floor_known=True)
    assert fill.fitted
    np.testing.assert_allclose(fitted[:, [J["r_ankle"], J["l_ankle"]], 2], legs.ankle_height)
    assert fill.scale == pytest.approx((0.92 - legs.ankle_height) / 0.82)


def test_facing_yaw():
    pos = _upper_body()
    valid = np.isfinite(pos).all(-1)
    assert facing_yaw(pos, valid) == pytest.approx(np.pi / 2)
    turned = pos @ np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]).T  # +90 deg
    assert facing_yaw(turned, valid) == pytest.approx(np.pi, abs=1e-12) or \
        facing_yaw(turned, valid) == pytest.approx(-np.pi, abs=1e-12)


# ---------------------------------------------------------------------------------------------
# Vicon
# ---------------------------------------------------------------------------------------------
OBJECTS = ("collar", "head", "left_elbow", "left_hand", "left_shoulder", "right_elbow",
           "right_hand", "right_shoulder", "hip")
_VICON_JOINT = {"collar": "neck", "head": "nose", "left_elbow": "l_elbow", "left_hand": "l_wrist",
                "left_shoulder": "l_shoulder", "right_elbow": "r_elbow",
                "right_hand": "r_wrist", "right_shoulder": "r_shoulder", "hip": "pelvis"}


def vicon_tracks(num_rows: int = 200) -> dict[str, np.ndarray]:
    """Object positions (mm, Vicon lab frame): a subject at y = -0.9 m facing +y, the right
    hand sliding along +x at 0.5 m/s."""
    base = _upper_body(1)[0] * 1000 + np.array([300.0, -900.0, -820.0])
    tracks = {o: np.repeat(base[J[_VICON_JOINT[o]]][None], num_rows, axis=0) for o in OBJECTS}
    tracks["right_hand"] = tracks["right_hand"] + np.arange(num_rows)[:, None] * [5.0, 0, 0]
    return tracks


def write_vicon(path, tracks, first_frame: int = 7, fps: int = 100, units: str = "mm") -> None:
    """A Vicon Tracker objects export; NaN becomes an empty field (occlusion)."""
    names = list(tracks)
    num_rows = len(next(iter(tracks.values())))
    lines = ["\ufeffObjects", str(fps),
             ",," + ",".join(f"Global Angle {o}:{o},,,,," for o in names),
             "Frame,Sub Frame," + ",".join(["RX,RY,RZ,TX,TY,TZ"] * len(names)),
             ",," + ",".join([f"rad,rad,rad,{units},{units},{units}"] * len(names))]
    for r in range(num_rows):
        cells = [str(first_frame + r), "0"]
        for o in names:
            p = tracks[o][r]
            cells += ["" if np.isnan(p[0]) else "0.1"] * 3
            cells += ["" if np.isnan(v) else f"{v:.6f}" for v in p]
        lines.append(",".join(cells))
    path.write_text("\r\n".join(lines) + "\r\n", encoding="utf-8")


@pytest.fixture
def vicon_file(tmp_path):
    tracks = vicon_tracks()
    tracks["right_hand"][50:56] = np.nan    # 6 rows: interpolated
    tracks["left_hand"][100:140] = np.nan   # 40 rows: long gap
    path = tmp_path / "Task" / "0.csv"
    path.parent.mkdir()
    write_vicon(path, tracks)
    return path


def test_vicon_raw_frame_mapping_gaps_and_legs(vicon_file):
    m = load(f"vicon:{vicon_file}?placement=none")
    truth = vicon_tracks()
    assert m.fps == 25 and m.num_frames == 50 and m.action == "Task"
    for obj, joint in _VICON_JOINT.items():
        np.testing.assert_allclose(m.positions[:, J[joint]], truth[obj][::4] / 1000, atol=1e-9)
    legs = [J[n] for n in ("r_hip", "r_knee", "r_ankle", "l_hip", "l_knee", "l_ankle")]
    assert not m.valid[:, legs].any() and np.all(np.isfinite(m.positions))
    assert m.metadata["synthetic_joints"] == ["r_hip", "r_knee", "r_ankle", "l_hip", "l_knee",
                                              "l_ankle"]
    assert m.valid[:, J["r_wrist"]].all()  # the short gap is interpolated
    lw = m.valid[:, J["l_wrist"]]  # rows 100..139 plus a 5-row margin: frames 24..36
    assert not lw[24:37].any() and lw[:24].all() and lw[37:].all()
    gaps = m.metadata["gaps"]
    assert gaps["fps"] == 100 and gaps["num_gaps"] == 2
    assert gaps["long_gaps"] == [{"joint": "l_wrist", "start": 100, "stop": 140, "rows": 40,
                                  "seconds": 0.4}]
    assert m.metadata["source_fps"] == 100 and m.metadata["source_frames"] == [7, 206]
    # synthetic hips beside the pelvis, across the shoulder line
    np.testing.assert_allclose(m.positions[:, J["r_hip"]] - m.positions[:, J["pelvis"]],
                               np.repeat([[0.09, 0.0, -0.08]], 50, axis=0), atol=1e-9)


def test_vicon_skipped_frame_numbers_count_as_occlusion(tmp_path):
    tracks = vicon_tracks(40)
    path = tmp_path / "skip.csv"
    write_vicon(path, tracks)
    lines = path.read_text(encoding="utf-8-sig").splitlines()
    path.write_text("\n".join(lines[:5 + 10] + lines[5 + 13:]), encoding="utf-8")  # rows 10-12
    m = load(f"vicon:{path}?placement=none")
    assert m.num_frames == 10 and m.valid[:, J["neck"]].all()
    np.testing.assert_allclose(m.positions[:, J["r_wrist"]], tracks["right_hand"][::4] / 1000)
    assert m.metadata["gaps"]["num_gaps"] == 9  # every tracked object, interpolated


def test_vicon_default_placement_at_the_bench(vicon_file):
    raw = load(f"vicon:{vicon_file}?placement=none")
    m = load(f"vicon:{vicon_file}")
    wc = DEFAULT_WORKCELL
    np.testing.assert_allclose(m.positions[:, J["pelvis"], :2].mean(axis=0), wc.operator_position,
                               atol=1e-9)
    # lab axes kept (the subject faces +y there and here); lab z = 0 is the table surface
    np.testing.assert_allclose(m.positions[:, J["neck"]] - raw.positions[:, J["neck"]],
                               m.positions[:, J["r_wrist"]] - raw.positions[:, J["r_wrist"]],
                               atol=1e-9)
    assert m.positions[0, J["neck"], 2] - raw.positions[0, J["neck"], 2] == \
        pytest.approx(wc.table_height)
    ankles = m.positions[:, [J["r_ankle"], J["l_ankle"]], 2]
    np.testing.assert_allclose(np.median(ankles), SyntheticLegs().ankle_height, atol=1e-9)
    assert m.metadata["placement"]["mode"] == "operator"
    origin = load(f"vicon:{vicon_file}?placement=origin")
    np.testing.assert_allclose(origin.positions[:, J["neck"]] - raw.positions[:, J["neck"]],
                               np.repeat([wc.robot_base], 50, axis=0), atol=1e-9)


def test_vicon_placement_offset(vicon_file):
    cfg = ViconConfig(placement=PlacementConfig(offset=(0.1, 0.2, 0.0)))
    moved = load_vicon(vicon_file, cfg)
    ref = load(f"vicon:{vicon_file}")
    np.testing.assert_allclose(moved.positions[:, J["neck"]] - ref.positions[:, J["neck"]],
                               np.repeat([[0.1, 0.2, 0.0]], 50, axis=0), atol=1e-9)


def _vicon_error(tmp_path, text=None, tracks=None, **kw):
    path = tmp_path / "bad.csv"
    if text is not None:
        path.write_text(text, encoding="utf-8")
    else:
        write_vicon(path, tracks, **kw)
    with pytest.raises(MotionError) as info:
        load(f"vicon:{path}")
    return str(info.value)


def test_vicon_malformed_files(tmp_path):
    tracks = vicon_tracks(20)
    no_hip = {k: v for k, v in tracks.items() if k != "hip"}
    assert "['hip'] missing" in _vicon_error(tmp_path, tracks=no_hip)
    assert "positions must be in mm" in _vicon_error(tmp_path, tracks=tracks, units="m")
    assert "'Objects'" in _vicon_error(tmp_path, text="Trajectories\n100\n")
    write_vicon(tmp_path / "ok.csv", tracks)
    text = (tmp_path / "ok.csv").read_text(encoding="utf-8-sig")
    assert "malformed data row" in _vicon_error(tmp_path, text=text.rstrip()[:-30])
    assert "no data rows" in _vicon_error(tmp_path, text="\n".join(text.splitlines()[:5]))
    assert "frame rate" in _vicon_error(tmp_path, text=text.replace("\n100\n", "\nfast\n", 1))
    lines = text.splitlines()
    lines[8], lines[9] = lines[9], lines[8]
    assert "increasing" in _vicon_error(tmp_path, text="\n".join(lines))
    lines = text.splitlines()
    lines[-1] = "99999," + lines[-1].split(",", 1)[1]
    assert "skip" in _vicon_error(tmp_path, text="\n".join(lines))
    occluded = dict(tracks, hip=np.full((20, 3), np.nan))
    assert "['pelvis'] have no measurement" in _vicon_error(tmp_path, tracks=occluded)
    with pytest.raises(MotionError, match="does not exist"):
        load(f"vicon:{tmp_path}/missing.csv")
    with pytest.raises(ConfigError, match="'none', 'operator', 'origin'"):
        load(f"vicon:{tmp_path}/ok.csv?placement=robot_base")


# ---------------------------------------------------------------------------------------------
# BVH
# ---------------------------------------------------------------------------------------------
ROT = "CHANNELS 3 Zrotation Yrotation Xrotation"


def _chain(names_offsets, end):
    """Nested JOINT blocks for a chain [(name, offset)], ending in an End Site."""
    if not names_offsets:
        return f"End Site {{ OFFSET {end} }}"
    (name, offset), rest = names_offsets[0], names_offsets[1:]
    return f"JOINT {name} {{ OFFSET {offset} {ROT} {_chain(rest, end)} }}"


BVH_HIERARCHY = f"""HIERARCHY
ROOT Hips
{{
  OFFSET 0 0 0
  CHANNELS 6 Xposition Yposition Zposition Zrotation Yrotation Xrotation
  {_chain([("LeftUpLeg", "1 -1 0"), ("LeftLeg", "0 -7 0"), ("LeftFoot", "0 -7 0")], "0 0 1")}
  {_chain([("RightUpLeg", "-1 -1 0"), ("RightLeg", "0 -7 0"), ("RightFoot", "0 -7 0")], "0 0 1")}
  JOINT Spine1
  {{
    OFFSET 0 4 0
    {ROT}
    {_chain([("Neck", "0 1 0"), ("Head", "0 1 0")], "0 2 0")}
    {_chain([("LeftArm", "3 1 0"), ("LeftForeArm", "5 0 0"), ("LeftHand", "3.5 0 0")], "1 0 0")}
    {_chain([("RightArm", "-3 1 0"), ("RightForeArm", "-5 0 0"), ("RightHand", "-3.5 0 0")],
            "-1 0 0")}
  }}
}}
"""
# channel columns: Hips 6, then 3 per joint in file order
BVH_JOINTS = ["Hips", "LeftUpLeg", "LeftLeg", "LeftFoot", "RightUpLeg", "RightLeg", "RightFoot",
              "Spine1", "Neck", "Head", "LeftArm", "LeftForeArm", "LeftHand", "RightArm",
              "RightForeArm", "RightHand"]
NUM_CHANNELS = 6 + 3 * (len(BVH_JOINTS) - 1)


def write_bvh(path, motion: np.ndarray, frame_time: float = 1 / 120) -> None:
    rows = "\n".join(" ".join(f"{v:.6f}" for v in row) for row in motion)
    path.write_text(BVH_HIERARCHY + f"MOTION\nFrames: {len(motion)}\nFrame Time: {frame_time}\n"
                    + rows + "\n")


def _column(joint: str, channel: str) -> int:
    if joint == "Hips":
        return ["Xposition", "Yposition", "Zposition", "Zrotation", "Yrotation",
                "Xrotation"].index(channel)
    return 6 + 3 * (BVH_JOINTS.index(joint) - 1) + ["Zrotation", "Yrotation",
                                                    "Xrotation"].index(channel)


def test_bvh_forward_kinematics_by_hand(tmp_path):
    motion = np.zeros((3, NUM_CHANNELS))
    motion[:, :3] = (10.0, 20.0, 30.0)
    motion[1, _column("Hips", "Yrotation")] = 90.0
    motion[2, _column("Hips", "Zrotation")] = 90.0    # intrinsic Z then X: Rz(90) @ Rx(90)
    motion[2, _column("Hips", "Xrotation")] = 90.0
    motion[:, _column("LeftForeArm", "Zrotation")] = 90.0
    path = tmp_path / "t.bvh"
    write_bvh(path, motion)
    clip = parse_bvh(path)
    assert clip.skeleton.num_channels == NUM_CHANNELS and clip.frame_time == pytest.approx(1 / 120)
    p = forward_kinematics(clip)
    names = clip.skeleton.names
    at = {n: p[:, names.index(n)] - p[:, names.index("Hips")] for n in ("LeftUpLeg", "LeftHand")}
    np.testing.assert_allclose(p[:, names.index("Hips")], [[10, 20, 30]] * 3)
    np.testing.assert_allclose(at["LeftUpLeg"][0], (1, -1, 0), atol=1e-12)
    np.testing.assert_allclose(at["LeftUpLeg"][1], (0, -1, -1), atol=1e-12)   # Ry(90)
    np.testing.assert_allclose(at["LeftUpLeg"][2], (0, 1, -1), atol=1e-12)    # Rz Rx, not Rx Rz
    # elbow bent 90 deg about z: the hand 3.5 above the forearm (at (8, 5, 0) from the hips)
    np.testing.assert_allclose(at["LeftHand"][0], (8, 8.5, 0), atol=1e-12)
    assert "Head_End" in names


def test_bvh_load_units_axes_fps(tmp_path):
    num = 1 + 241  # reference frame + 2 s at 120 Hz
    motion = np.zeros((num, NUM_CHANNELS))
    motion[:, 0] = np.arange(num) * 0.1  # Hips x moves 12 units/s
    motion[:, 1] = 17.0
    motion[:, 2] = 5.0
    motion[0, :] = 99.0  # the reference frame is dropped
    path = tmp_path / "walk.bvh"
    write_bvh(path, motion)
    m = load(f"bvh:{path}?placement=none")
    assert m.fps == 25 and m.num_frames == 51 and m.valid.all() and m.action == "walk"
    pelvis = m.positions[:, J["pelvis"]]
    np.testing.assert_allclose(pelvis[:, 0], (0.1 + np.arange(51) * 0.1 * 4.8) * CMU_UNIT,
                               atol=1e-9)
    np.testing.assert_allclose(pelvis[:, 2], 17.0 * CMU_UNIT)   # y up -> z up
    np.testing.assert_allclose(pelvis[:, 1], -5.0 * CMU_UNIT)   # z (rest-pose forward) -> -y
    # neck = shoulder midpoint; head between skull base and crown
    np.testing.assert_allclose(m.positions[0, J["neck"]] - pelvis[0], (0, 0, 5 * CMU_UNIT),
                               atol=1e-12)
    np.testing.assert_allclose(m.positions[0, J["nose"]] - pelvis[0], (0, 0, 7 * CMU_UNIT),
                               atol=1e-12)
    np.testing.assert_allclose(m.positions[0, J["l_hip"]] - pelvis[0],
                               (CMU_UNIT, 0, -CMU_UNIT), atol=1e-12)
    assert m.metadata["source_fps"] == pytest.approx(120.0)
    placed = load(f"bvh:{path}")
    np.testing.assert_allclose(placed.positions[:, J["pelvis"], :2].mean(0),
                               DEFAULT_WORKCELL.operator_position, atol=1e-9)
    assert facing_yaw(placed.positions, placed.valid) == pytest.approx(
        DEFAULT_WORKCELL.operator_yaw)
    np.testing.assert_allclose(placed.positions[..., 2], m.positions[..., 2])  # floor kept


def test_bvh_malformed_files(tmp_path):
    path = tmp_path / "bad.bvh"
    motion = np.zeros((4, NUM_CHANNELS))
    write_bvh(path, motion)
    text = path.read_text()
    for broken, match in (
        (text[:-40], "motion values, expected 4 frames"),
        (text.replace("MOTION", "MOTON"), "no MOTION section"),
        (text.replace("HIERARCHY", "HIERARCH"), "starts with HIERARCHY"),
        (text.replace("Xposition", "Wposition", 1), "unknown channels"),
        (text.replace("LeftHand", "LeftPaw"), r"\['LeftHand'\] are missing"),
        (text.replace("Frame Time: ", "Frame Time: -"), "Frame Time must be positive"),
        (text.replace("0.000000", "nan", 1), "non-finite value in frame 0"),
        (text.replace("OFFSET 0 4 0", "OFFSET 0 4"), "malformed HIERARCHY"),
    ):
        path.write_text(broken)
        with pytest.raises(MotionError, match=match):
            load_bvh(path)
    with pytest.raises(MotionError, match="does not exist"):
        load(f"bvh:{tmp_path}/none.bvh")


# ---------------------------------------------------------------------------------------------
# expand and the real clips in ../shared/motion
# ---------------------------------------------------------------------------------------------
def test_expand_files_globs_and_specs(tmp_path, vicon_file):
    write_bvh(tmp_path / "a.bvh", np.zeros((3, NUM_CHANNELS)))
    (tmp_path / "notes.txt").write_text("x")
    assert expand(str(tmp_path)) == [f"bvh:{tmp_path}/a.bvh", f"vicon:{vicon_file}"]
    assert expand(f"{tmp_path}/**/*.csv") == [f"vicon:{vicon_file}"]
    assert expand(f"vicon:{tmp_path}") == [f"vicon:{vicon_file}"]
    assert expand(f"{tmp_path}/a.bvh") == [f"bvh:{tmp_path}/a.bvh"]
    assert expand("procedural:hammer:3") == ["procedural:hammer:3"]
    with pytest.raises(MotionError, match="known extensions"):
        expand(str(tmp_path / "notes.txt"))
    with pytest.raises(MotionError, match="no motion files"):
        expand(f"{tmp_path}/*.pkl")
    with pytest.raises(MotionError, match="neither an existing file"):
        expand(f"{tmp_path}/nothing")


def test_real_bvh_clip(shared_motion):
    m = load(f"bvh:{shared_motion}/cmu-mocap-subject62/62_07.bvh")
    assert m.fps == 25 and m.num_frames == int((1115 - 2) / 4.8) + 1 and m.valid.all()
    lengths = bone_lengths(m.positions)
    limbs = [EDGES.index(e) for e in ((1, 2), (2, 3), (9, 10), (10, 11), (12, 13), (13, 14))]
    assert lengths[:, limbs].std(axis=0).max() < 1e-3                 # rigid skeleton
    np.testing.assert_allclose(lengths[0, limbs], [0.412, 0.420, 0.296, 0.203, 0.298, 0.200],
                               atol=0.003)
    wrists = m.positions[:, [J["r_wrist"], J["l_wrist"]]]
    speed = np.linalg.norm(np.diff(wrists, axis=0), axis=-1) * m.fps
    assert 0.05 < np.median(speed) < 0.6 and speed.max() < 3.5
    ankles = m.positions[:, [J["r_ankle"], J["l_ankle"]], 2]
    assert 0.04 < ankles.min() < 0.12                                 # feet on the floor
    np.testing.assert_allclose(m.positions[:, 0, :2].mean(0), DEFAULT_WORKCELL.operator_position,
                               atol=1e-9)


def test_real_vicon_clip(shared_motion):
    m = load(f"vicon:{shared_motion}/human-robot-animations/CollaborativeHammering/0.csv")
    assert m.fps == 25 and m.num_frames == 428 and m.metadata["source_fps"] == 100
    legs = [J[n] for n in ("r_hip", "r_knee", "r_ankle", "l_hip", "l_knee", "l_ankle")]
    assert not m.valid[:, legs].any() and m.valid[:, J["neck"]].all()
    long = m.metadata["gaps"]["long_gaps"]
    assert max(g["rows"] for g in long) == 258 and long[0]["joint"] == "l_wrist"
    assert 0.75 < m.valid[:, J["l_wrist"]].mean() < 0.9
    w = m.positions[:, [J["r_wrist"], J["l_wrist"]]]
    ok = m.valid[1:, [J["r_wrist"], J["l_wrist"]]] & m.valid[:-1, [J["r_wrist"], J["l_wrist"]]]
    speed = (np.linalg.norm(np.diff(w, axis=0), axis=-1) * m.fps)[ok]
    assert 0.05 < np.median(speed) < 0.6 and speed.max() < 3.0
    # elbow-hand is a nearly rigid segment in this data
    fore = np.linalg.norm(m.positions[:, J["r_wrist"]] - m.positions[:, J["r_elbow"]], axis=-1)
    assert fore.std() < 0.02 and 0.2 < fore.mean() < 0.3


def test_every_shared_clip_loads(shared_motion):
    specs = expand(str(shared_motion))
    assert sum(s.startswith("vicon:") for s in specs) == 39
    assert sum(s.startswith("bvh:") for s in specs) == 13
    assert sum(s.startswith("expmap:") for s in specs) == 72  # not the LICENSE .txt beside them
    for spec in specs:
        m = load(spec)
        shortest = 30 if spec.startswith("expmap:") else 100  # short running/jumping clips
        assert m.fps == 25 and m.num_frames > shortest and np.all(np.isfinite(m.positions))
        assert m.metadata["file"] in spec
