"""``inspect_motion`` / ``inspect_path`` and the ``chico-hrc data inspect`` command."""

from __future__ import annotations

import json
import pickle

import numpy as np
import pytest

from hrc_env.cli import main
from hrc_env.errors import MotionError
from hrc_env.motion import Motion
from hrc_env.motion.inspect import inspect_motion, inspect_path
from hrc_env.skeleton import EDGES, JOINT_INDEX


def _walking(pose: np.ndarray, num_frames: int = 50, speed: float = 1.0) -> Motion:
    """The rigid skeleton ``pose`` (the T-pose of conftest) translating along +y at ``speed``
    m/s, 25 fps."""
    t = np.arange(num_frames) / 25.0
    pos = pose[None] + (speed * t)[:, None, None] * np.array([0.0, 1.0, 0.0])
    return Motion(pos, np.ones((num_frames, 15), dtype=bool), 25.0, "test:walk")


def test_inspect_motion_known_answers(t_pose):
    report = inspect_motion(_walking(t_pose, 50, 1.0))
    assert report.frames == 50 and report.duration == pytest.approx(2.0) and report.fps == 25
    assert all(c == 1.0 for c in report.joint_coverage.values())
    assert len(report.bones) == len(EDGES)
    thigh = next(b for b in report.bones if b.name == "r_hip-r_knee")
    assert thigh.mean == pytest.approx(0.42) and thigh.std == pytest.approx(0.0, abs=1e-12)
    assert report.max_bone_relative_std == pytest.approx(0.0, abs=1e-9)
    w = report.wrist_speed
    assert (w.p50, w.p99, w.max) == pytest.approx((1.0, 1.0, 1.0)) and w.samples == 2 * 49
    # the wrists pass the robot base (0.38, 0, 0.85) at 0.55 m height difference and 0.42 m in x
    reach = report.wrist_to_robot_base
    assert reach.min == pytest.approx(np.hypot(0.42, 0.55), abs=0.02)
    assert reach.min <= reach.p5 <= reach.p50


def test_inspect_motion_respects_the_valid_mask(t_pose):
    m = _walking(t_pose, 20)
    pos = m.positions.copy()
    pos[10, JOINT_INDEX["r_wrist"]] += (0.0, 0.0, 0.5)   # a glitch ...
    valid = m.valid.copy()
    valid[10, JOINT_INDEX["r_wrist"]] = False           # ... marked invalid
    valid[:, JOINT_INDEX["l_ankle"]] = False
    report = inspect_motion(Motion(pos, valid, 25.0, "test:glitch"))
    assert report.wrist_speed.max == pytest.approx(1.0)
    assert report.joint_coverage["r_wrist"] == pytest.approx(0.95)
    assert report.joint_coverage["l_ankle"] == 0.0
    shank = next(b for b in report.bones if b.name == "l_knee-l_ankle")
    assert shank.mean is None and shank.frames == 0
    forearm = next(b for b in report.bones if b.name == "r_elbow-r_wrist")
    assert forearm.frames == 19 and forearm.std == pytest.approx(0.0, abs=1e-12)
    # the unmasked glitch would show
    loud = inspect_motion(Motion(pos, m.valid, 25.0, "test:glitch"))
    assert loud.wrist_speed.max > 10 and loud.max_bone_relative_std > 0.1


def _chico_file(pose, path, frames=30):
    rng = np.random.default_rng(0)
    human = (pose + rng.normal(scale=1e-3, size=(frames, 15, 3))) * 1000
    robot = np.linspace([0, 0, 0], [0, 0, 900.0], 9)[None].repeat(frames, 0)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(pickle.dumps([[h.tolist(), r.tolist()] for h, r in zip(human, robot,
                                                                             strict=True)]))


@pytest.fixture
def folder(tmp_path, t_pose):
    _chico_file(t_pose, tmp_path / "S02" / "hammer.pkl")
    _chico_file(t_pose, tmp_path / "S03" / "lift.pkl", 20)
    (tmp_path / "S03" / "polish.pkl").write_bytes(b"\x80\x04broken")
    return tmp_path


def test_inspect_path_collects_failures(folder):
    result = inspect_path(str(folder))
    assert len(result.reports) == 2 and not result.ok
    assert [s for s, _ in result.errors] == [f"chico:{folder}/S03/polish.pkl"]
    assert "pickle" in result.errors[0][1]
    assert result.total_duration == pytest.approx(2.0)
    assert all(r.has_robot and r.load_seconds > 0 for r in result.reports)
    good = inspect_path(str(folder / "S02" / "hammer.pkl"))
    assert good.ok and good.reports[0].frames == 30
    with pytest.raises(MotionError):
        inspect_path(str(folder / "missing"))


def test_cli_text_json_and_exit_codes(folder, capsys):
    assert main(["data", "inspect", str(folder / "S02" / "hammer.pkl")]) == 0
    out = capsys.readouterr().out
    assert "frames 30, 1.20 s at 25 fps" in out and "wrist speed m/s p50" in out
    assert "r_hip-r_knee 0.420/" in out and "1 motions, 1.2 s, 0 errors" in out
    assert main(["data", "inspect", str(folder), "--json"]) == 1
    data = json.loads(capsys.readouterr().out)
    assert data["ok"] is False and data["motions"] == 2 and len(data["errors"]) == 1
    report = data["reports"][0]
    assert set(report) >= {"frames", "duration", "fps", "joint_coverage", "bones", "wrist_speed",
                           "max_bone_relative_std"}
    assert report["bones"][0]["name"] == "pelvis-r_hip"
    assert main(["data", "inspect", str(folder / "nothing")]) == 2
    assert "neither an existing file" in capsys.readouterr().err


def test_cli_on_real_clips(shared_motion, capsys):
    clip = shared_motion / "cmu-mocap-subject62" / "62_18.bvh"
    assert main(["data", "inspect", str(clip), "--json"]) == 0
    report = json.loads(capsys.readouterr().out)["reports"][0]
    limbs = {"r_hip-r_knee", "r_knee-r_ankle", "r_shoulder-r_elbow", "r_elbow-r_wrist"}
    assert all(b["std"] < 1e-3 for b in report["bones"] if b["name"] in limbs)
    assert report["fps"] == 25 and report["source_fps"] == pytest.approx(120)
    assert 0 < report["wrist_speed"]["p50"] < report["wrist_speed"]["p99"] < 3.5
    csv = shared_motion / "human-robot-animations" / "ObjectInspection" / "0.csv"
    assert main(["data", "inspect", str(csv), "--json"]) == 0
    report = json.loads(capsys.readouterr().out)["reports"][0]
    assert report["joint_coverage"]["r_knee"] == 0.0 and report["joint_coverage"]["neck"] == 1.0
    assert "r_knee" in report["synthetic_joints"]


def test_plausible_bodies_have_no_problems(t_pose):
    report = inspect_motion(_walking(t_pose, 50, 1.0))
    assert report.problems == ()
    # the widest pair: the two wrists of the T-pose
    assert report.body_extent == pytest.approx(np.linalg.norm(t_pose[11] - t_pose[14]), rel=1e-9)
    assert report.max_sustained_speed == pytest.approx(1.0)
    # a one-frame tracking jump that returns is not a sustained speed
    pos = _walking(t_pose, 50, 1.0).positions.copy()
    pos[20, JOINT_INDEX["r_wrist"]] += (0.0, 0.0, 0.6)
    jumpy = inspect_motion(Motion(pos, np.ones((50, 15), bool), 25.0, "test:jump"))
    assert jumpy.wrist_speed.max > 14 and jumpy.problems == ()


def test_coordinates_scaled_by_a_million_are_an_error(t_pose):
    m = _walking(t_pose, 50, 1.0)
    report = inspect_motion(Motion(m.positions * 1e6, m.valid, 25.0, "test:km"))
    text = " | ".join(report.problems)
    assert "bones longer than 0.7 m" in text and "body extent" in text and "m/s" in text
    # units too small (metres read as millimetres) are as wrong
    tiny = inspect_motion(Motion(m.positions * 1e-3, m.valid, 25.0, "test:mm"))
    assert any("body extent" in p for p in tiny.problems)


def test_too_fast_and_too_short_clips_are_errors(t_pose):
    from hrc_env.config import EnvConfig

    fast = inspect_motion(_walking(t_pose, 50, 15.0))
    assert len(fast.problems) == 1 and "15 m/s" in fast.problems[0]
    need = EnvConfig().min_motion_frames
    short = inspect_motion(_walking(t_pose, 5))
    assert short.problems == (f"5 frames at 25 fps; the env needs at least {need}",)
    assert inspect_motion(_walking(t_pose, need)).problems == ()
    assert inspect_motion(_walking(t_pose, need - 1)).problems != ()


def test_cli_counts_implausible_clips_as_errors(tmp_path, capsys, t_pose):
    _chico_file(t_pose, tmp_path / "ok" / "hammer.pkl")
    _chico_file(t_pose, tmp_path / "short" / "hammer.pkl", frames=5)
    assert main(["data", "inspect", str(tmp_path / "ok")]) == 0
    capsys.readouterr()
    assert main(["data", "inspect", str(tmp_path / "short")]) == 1
    out = capsys.readouterr().out
    assert "ERROR 5 frames at 25 fps; the env needs at least 11" in out
    assert "1 motions, 0.2 s, 1 errors" in out
    assert main(["data", "inspect", str(tmp_path), "--json"]) == 1
    data = json.loads(capsys.readouterr().out)
    assert data["ok"] is False and data["error_count"] == 1 and data["errors"] == []
    assert [bool(r["problems"]) for r in data["reports"]] == [False, True]


def test_cli_flags_a_scaled_chico_file(tmp_path, capsys, t_pose):
    path = tmp_path / "S02" / "hammer.pkl"
    _chico_file(t_pose, path)
    frames = pickle.loads(path.read_bytes())
    scaled = [[(np.asarray(h) * 1e6).tolist(), r] for h, r in frames]
    path.write_bytes(pickle.dumps(scaled))
    assert main(["data", "inspect", str(path)]) == 1
    out = capsys.readouterr().out
    assert "ERROR" in out and "bones longer than 0.7 m" in out and "1 errors" in out
