"""Collision-detection benchmark: labels in closed form, perfect forecasters, CHICO files, CLI."""

from __future__ import annotations

import json
import math
import pickle

import numpy as np
import pytest

from hrc_env.cli import main
from hrc_env.errors import ConfigError, MotionError
from hrc_env.motion import Motion
from hrc_env.safety.evaluate import (
    CollisionEvalConfig,
    evaluate_collisions,
    load_windows,
    make_windows,
    resolve_forecaster,
    score_forecaster,
)
from hrc_env.skeleton import LIMB_NAMES, LIMB_RADII

FOREARM_R = LIMB_RADII[LIMB_NAMES.index("r_forearm")]
BALL_R = 0.05


def ball_robot(x: np.ndarray) -> np.ndarray:
    """``(T, 1, 2, 3)`` capsules of a ball of radius BALL_R at ``(x, 0, 1.4)``."""
    centre = np.stack([x, np.zeros_like(x), np.full_like(x, 1.4)], axis=-1)
    return np.repeat(centre[:, None, None, :], 2, axis=2)


def static_operator(pose: np.ndarray, n_frames: int, velocity=(0.0, 0.0, 0.0)) -> Motion:
    t = np.arange(n_frames) / 25.0
    pos = pose[None] + t[:, None, None] * np.asarray(velocity)
    return Motion(pos, np.ones(pos.shape[:2], bool), source="test:pose")


def test_labels_follow_closed_form_separation(t_pose):
    """A ball oscillating along x in front of a static operator: a window is positive exactly
    when the ball's future comes within 13 cm of the forearm tip."""
    n = 400
    cfg = CollisionEvalConfig()
    x = 1.3 + 0.3 * np.cos(2 * np.pi * np.arange(n) / 25.0 / 4.0)   # 1.0 .. 1.6 m, 4 s period
    w = make_windows(static_operator(t_pose, n), ball_robot(x), np.array([BALL_R]), cfg)
    starts = np.arange(0, n - 35 + 1, 10)
    assert w.count == starts.size
    gap = x - 0.8 - FOREARM_R - BALL_R
    expected = np.array([gap[s + 10:s + 35].min() for s in starts])
    np.testing.assert_allclose(w.true_separation, expected, atol=1e-9)
    np.testing.assert_array_equal(w.labels, expected < 0.13)
    assert 0 < w.labels.sum() < w.count                               # both kinds occur


def test_perfect_forecasters_score_one_and_const_velocity_is_exact_for_linear_motion(t_pose):
    n = 300
    cfg = CollisionEvalConfig(timing_repeats=2)
    x = 1.3 + 0.3 * np.cos(2 * np.pi * np.arange(n) / 25.0 / 4.0)
    static = make_windows(static_operator(t_pose, n), ball_robot(x), np.array([BALL_R]), cfg,
                          spec="procedural:static")
    for name in ("oracle", "zero_velocity", "const_velocity"):
        (row,) = score_forecaster(name, resolve_forecaster(name), [static], cfg)
        assert (row.precision, row.recall, row.f1) == (1.0, 1.0, 1.0), name
        assert row.source == "procedural" and row.positives == static.labels.sum()
    # The operator walks at 0.3 m/s towards a parked ball: constant velocity is exact, zero
    # velocity predicts too late (misses windows whose truth comes close).
    walk = make_windows(static_operator(t_pose, n, (0.3, 0.0, 0.0)), ball_robot(np.full(n, 3.5)),
                        np.array([BALL_R]), cfg, spec="procedural:walk")
    assert walk.labels.any()
    cv = score_forecaster("const_velocity", resolve_forecaster("const_velocity"), [walk], cfg)[0]
    zv = score_forecaster("zero_velocity", resolve_forecaster("zero_velocity"), [walk], cfg)[0]
    assert cv.f1 == 1.0
    assert zv.recall < 1.0 and zv.precision == 1.0


def test_unmeasured_limbs_are_left_out(t_pose):
    n = 60
    motion = static_operator(t_pose, n)
    valid = np.ones((n, 15), bool)
    valid[:, 11] = False                       # right wrist never measured
    masked = Motion(motion.positions, valid, source="test:pose")
    x = np.full(n, 0.8 + FOREARM_R + BALL_R + 0.05)   # 5 cm from the forearm tip
    cfg = CollisionEvalConfig()
    w_all = make_windows(motion, ball_robot(x), np.array([BALL_R]), cfg)
    w_masked = make_windows(masked, ball_robot(x), np.array([BALL_R]), cfg)
    assert w_all.labels.all() and not w_masked.labels.any()
    assert not w_masked.limb_mask[:, LIMB_NAMES.index("r_forearm")].any()


def test_too_short_and_bad_arguments(t_pose):
    cfg = CollisionEvalConfig()
    with pytest.raises(MotionError, match="34 frames.*needs 35"):
        make_windows(static_operator(t_pose, 34), ball_robot(np.ones(34)), np.array([BALL_R]), cfg)
    with pytest.raises(ConfigError, match="'chico', 'robot'"):
        CollisionEvalConfig(geometry="mesh")
    with pytest.raises(ConfigError, match="oracle"):
        evaluate_collisions(["procedural:hammer:0"], ["magic"])
    with pytest.raises(ConfigError, match="margin_rate"):
        CollisionEvalConfig(margin_rate=-0.1)


def test_learnt_forecasters_default_to_the_shipped_weights(t_pose):
    """Like the env's forecaster= names, "sts" loads the shipped STS-GCN without --checkpoint."""
    sts = resolve_forecaster("sts")
    assert sts.predict(np.repeat(t_pose[None, None], 10, axis=1)).shape == (1, 25, 15, 3)


def write_chico(path, human_mm: np.ndarray, robot_mm: np.ndarray) -> None:
    frames = [[h.tolist(), r.tolist()] for h, r in zip(human_mm, robot_mm)]
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(pickle.dumps(frames))


def test_chico_crash_files_use_the_recorded_robot(tmp_path, t_pose):
    """A CHICO root: the recorded 9-point chain is the robot; folders give *_CRASH files only."""
    n = 80
    robot = np.zeros((n, 9, 3))
    robot[:, :, 2] = np.linspace(0.9, 1.7, 9)                       # vertical chain at x
    robot[:, :, 0] = (1.5 - 0.2 * np.arange(n) / 25.0)[:, None]      # approaching at 0.2 m/s
    human = np.repeat(t_pose[None], n, axis=0)
    write_chico(tmp_path / "S02" / "place-hp_CRASH.pkl", 1e3 * human, 1e3 * robot)
    write_chico(tmp_path / "S02" / "place-hp.pkl", 1e3 * human, 1e3 * robot)
    cfg = CollisionEvalConfig()
    (w,) = load_windows([f"chico:{tmp_path}/S02/place-hp_CRASH?placement=none"], cfg)
    # Closest: the chain's vertical segment at z 1.3..1.4 to the right forearm's tip.
    gap = robot[:, 0, 0] - 0.8 - FOREARM_R - 0.04
    starts = np.arange(0, n - 35 + 1, 10)
    expected = np.array([gap[s + 10:s + 35].min() for s in starts])
    np.testing.assert_allclose(w.true_separation, expected, atol=1e-6)
    assert w.source == "chico" and w.radii.tolist() == [0.04] * 8
    assert 0 < w.labels.sum() < w.count
    from_folder = load_windows([str(tmp_path)], cfg)
    assert [x.spec.endswith("place-hp_CRASH.pkl") for x in from_folder] == [True]
    np.testing.assert_array_equal(from_folder[0].labels, w.labels)  # rigid placement


def test_cli_writes_the_json_schema(tmp_path, shared_motion, capsys):
    out = tmp_path / "collisions.json"
    clips = [str(shared_motion / "human-robot-animations" / "CollaborativeHammering" / "2.csv"),
             str(shared_motion / "cmu-mocap-subject62" / "62_18.bvh")]
    rc = main(["eval", "collisions", "--data", "procedural:polish:0", *clips, "--json", str(out),
               "--forecasters", "zero_velocity", "const_velocity", "oracle", "--limit", "6"])
    assert rc == 0
    table = capsys.readouterr().out
    assert "precision" in table or "prec" in table
    rows = json.loads(out.read_text())["results"]
    keys = {"forecaster", "source", "windows", "positives", "precision", "recall", "f1",
            "inference_ms", "margin_rate_m_per_s"}
    assert all(set(r) == keys for r in rows)
    assert all(r["margin_rate_m_per_s"] == 0.0 for r in rows)
    assert {(r["forecaster"], r["source"]) for r in rows} >= {
        ("oracle", "procedural"), ("oracle", "vicon"), ("oracle", "bvh"), ("oracle", "all")}
    for r in rows:
        assert 0 <= r["precision"] <= 1 and 0 <= r["recall"] <= 1 and math.isfinite(r["f1"])
        if r["forecaster"] == "oracle" and r["positives"]:
            assert r["f1"] == 1.0
    assert sum(r["windows"] for r in rows if r["forecaster"] == "oracle"
               and r["source"] != "all") == 18


def test_bench_detector_prints_json_lines(capsys):
    assert main(["bench", "detector", "--geometry", "chico", "--repeats", "2", "--blocks", "1"]) == 0
    row = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert row["bench"] == "detector" and row["links"] == 8 and row["pairs"] == 25 * 17 * 8
    assert row["detect_us"] > 0 and row["detect_capsules_us"] > 0


def test_split_keeps_held_out_clips_only(shared_motion):
    held_out = str(shared_motion / "human-robot-animations" / "CollaborativeHammering" / "4.csv")
    trained = str(shared_motion / "human-robot-animations" / "CollaborativeHammering" / "2.csv")
    cfg = CollisionEvalConfig(split="val", limit=2)
    (w,) = load_windows([held_out, trained], cfg)
    assert w.spec.endswith("CollaborativeHammering/4.csv")
    with pytest.raises(MotionError, match="'val' split"):
        load_windows([trained], cfg)
    with pytest.raises(ConfigError, match="'test', 'train', 'val'"):
        CollisionEvalConfig(split="holdout")
