"""Training augmentation (forecaster.augment), the benchmark clips' split and per-source ratios."""

from __future__ import annotations

import json
from types import SimpleNamespace

import numpy as np
import pytest
import torch

import forecaster
from forecaster import ForecasterError
from forecaster.augment import (
    BONE_GROUPS,
    NUM_BONE_GROUPS,
    TREE_ORDER,
    TREE_PARENTS,
    AugmentConfig,
    augment_windows,
    extra_frames,
    mirror_poses,
    rotate_z,
    scale_bones,
    time_scale,
    tree_lengths,
)
from forecaster.data import make_windows, split_role
from forecaster.evaluate import evaluate, format_table
from forecaster.layout import PoseLayout
from forecaster.train import PhaseConfig, TrainConfig, _training_data, train
from hrc_env.cli import main

torch.set_num_threads(1)
SWAP = np.array(TrainConfig().mirror_joints)


def _body(n: int = 6, frames: int = 42, seed: int = 0) -> np.ndarray:
    """``(n, frames, 15, 3)`` windows of a rigid tree body whose limbs swing and which walks."""
    rng = np.random.default_rng(seed)
    lengths = np.array([0, 0.1, 0.43, 0.41, 0.1, 0.43, 0.41, 0.2, 0.5, 0.18, 0.28, 0.25, 0.18,
                        0.28, 0.25])
    rest = np.array([[0, 0, 1], [0, -1, 0], [0, 0, -1], [0, 0, -1], [0, 1, 0], [0, 0, -1],
                     [0, 0, -1], [0.3, 0, 1], [0, 0, 1], [0, -1, 0], [0, -0.2, -1], [0.5, 0, -1],
                     [0, 1, 0], [0, 0.2, -1], [0.5, 0, -1]], dtype=float)
    t = np.arange(frames) / 25.0
    out = np.zeros((n, frames, 15, 3))
    for w in range(n):
        swing = rng.uniform(0.3, 1.5, 15)[None, :, None] * np.sin(
            2 * np.pi * rng.uniform(0.5, 1.5) * t)[:, None, None]
        direction = rest[None] + swing * np.array([1.0, 0.3, 0.0])
        direction /= np.linalg.norm(direction, axis=-1, keepdims=True)
        out[w, :, 0] = np.stack([1.2 * t, 0.1 * w + 0 * t, 1.0 + 0.02 * np.sin(6 * t)], -1)
        for j in TREE_ORDER:
            p = TREE_PARENTS[j]
            if p >= 0:
                out[w, :, j] = out[w, :, p] + direction[:, j] * lengths[j]
    return out


def test_mirroring_twice_is_the_identity_and_keeps_bone_lengths():
    poses = _body()
    once = mirror_poses(poses, SWAP)
    np.testing.assert_allclose(mirror_poses(once, SWAP), poses, atol=0)
    np.testing.assert_allclose(tree_lengths(once), tree_lengths(poses)[..., SWAP], atol=1e-12)
    assert not np.allclose(once, poses)
    tensor = torch.from_numpy(poses)
    swap = torch.from_numpy(SWAP)
    assert torch.equal(mirror_poses(mirror_poses(tensor, swap), swap), tensor)


def test_rotation_keeps_pelvis_height_and_bone_lengths():
    poses = _body()
    angles = np.radians([0, 10, -20, 45, 90, 180])
    turned = rotate_z(poses, angles)
    np.testing.assert_allclose(turned[..., 2], poses[..., 2], atol=1e-12)  # pelvis height too
    np.testing.assert_allclose(tree_lengths(turned), tree_lengths(poses), atol=1e-12)
    lat, lat0 = turned[:, 0, 4] - turned[:, 0, 1], poses[:, 0, 4] - poses[:, 0, 1]
    heading = np.arctan2(lat[:, 1], lat[:, 0]) - np.arctan2(lat0[:, 1], lat0[:, 0])
    np.testing.assert_allclose(np.angle(np.exp(1j * (heading - angles))), 0, atol=1e-12)


def test_bone_scaling_scales_each_bone_exactly_and_symmetrically():
    poses = _body()
    factors = np.random.default_rng(1).uniform(0.95, 1.05, (len(poses), NUM_BONE_GROUPS))
    scaled = scale_bones(poses, factors)
    per_joint = factors[:, np.maximum(BONE_GROUPS, 0)]
    ratio = tree_lengths(scaled)[..., 1:] / tree_lengths(poses)[..., 1:]
    np.testing.assert_allclose(ratio, np.broadcast_to(per_joint[:, None, 1:], ratio.shape),
                               rtol=1e-12)
    np.testing.assert_allclose(ratio[..., SWAP[1:] - 1], ratio, rtol=1e-12)  # left = right
    np.testing.assert_allclose(scaled[:, :, 0], poses[:, :, 0], atol=0)     # pelvis kept
    # bone directions are kept
    bones = poses[:, :, 1:] - poses[:, :, list(TREE_PARENTS[1:])]
    new = scaled[:, :, 1:] - scaled[:, :, list(TREE_PARENTS[1:])]
    cos = (bones * new).sum(-1) / np.linalg.norm(bones, axis=-1) / np.linalg.norm(new, axis=-1)
    np.testing.assert_allclose(cos, 1.0, atol=1e-12)


def test_time_scaling_changes_speed_and_keeps_bone_lengths():
    poses = _body(frames=43)
    valid = np.ones(poses.shape[:3], bool)
    same, ok = time_scale(poses, valid, np.ones(len(poses)), 35)
    np.testing.assert_allclose(same, poses[:, :35], atol=1e-12)
    scales = np.array([0.8, 0.9, 1.0, 1.1, 1.2, 1.2])
    fast, ok = time_scale(poses, valid, scales, 35)
    assert fast.shape == (6, 35, 15, 3) and ok.all()
    # the pelvis walks at 1.2 m/s along x: its speed scales exactly
    speed = np.diff(fast[:, :, 0, 0], axis=1) * 25.0
    np.testing.assert_allclose(speed, 1.2 * scales[:, None] * np.ones_like(speed), rtol=1e-9)
    # the body stays rigid although the limbs swing between samples
    np.testing.assert_allclose(tree_lengths(fast), tree_lengths(poses)[:, :35], atol=1e-12)
    valid[0, 20, 3] = False  # missing in the source: outputs read from it are too (s = 0.8:
    _, ok = time_scale(poses, valid, scales, 35)  # t = 19.2, 20, 20.8 for k = 24, 25, 26)
    assert not ok[0, 24:27, 3].any() and ok[0, [23, 27], 3].all() and ok[1:].all()
    with pytest.raises(ForecasterError, match="time scale 1.300 needs"):
        time_scale(poses, valid, np.full(6, 1.3), 35)
    assert extra_frames(AugmentConfig(time_scale=(0.8, 1.2))) == 7
    assert extra_frames(AugmentConfig(time_scale=(0.8, 1.0))) == 0


def test_augment_config_is_checked():
    for bad in ({"time_scale": (1.2, 0.8)}, {"time_scale": (0.0, 1.0)}, {"bone_scale": 0.6},
                {"rotate_deg": -1.0}):
        with pytest.raises(ForecasterError):
            AugmentConfig(**bad)
    assert not AugmentConfig().active and AugmentConfig(rotate_deg=5).active


def test_augmented_windows_are_in_the_body_frame_and_reproducible():
    poses = _body(frames=42)
    mask = np.ones((6, 32, 15), bool)
    mask[:, :, 2] = False  # a joint the clip never records stays masked after time scaling
    config = AugmentConfig(rotate_deg=15, time_scale=(0.8, 1.2), bone_scale=0.05)
    a = augment_windows(poses[:, :10], poses[:, 10:], mask, config, np.random.default_rng(3))
    b = augment_windows(poses[:, :10], poses[:, 10:], mask, config, np.random.default_rng(3))
    c = augment_windows(poses[:, :10], poses[:, 10:], mask, config, np.random.default_rng(4))
    assert [x.shape for x in a] == [(6, 10, 15, 3), (6, 25, 15, 3), (6, 25, 15)]
    assert all(np.array_equal(x, y) for x, y in zip(a, b, strict=True))
    assert not np.array_equal(a[1], c[1])
    np.testing.assert_allclose(a[0][:, -1, 0], 0.0, atol=1e-6)  # last observed pelvis: origin
    assert not a[2][..., 2].any() and a[2][..., 3].all()


def _clip(seed, source):
    poses = _body(n=1, frames=90, seed=seed)[0]
    return SimpleNamespace(positions=poses, valid=np.ones((90, 15), bool), fps=25.0,
                           source=source, action="walking")


def test_training_draws_fresh_augmented_data_each_epoch(tmp_path):
    config = TrainConfig(teacher=PhaseConfig(epochs=2, batch_size=16, lr=0.01),
                         student=PhaseConfig(epochs=1, batch_size=16, lr=0.01), progress=False,
                         rotate_deg=10, time_scale=(0.8, 1.2), bone_scale=0.05)
    long = PoseLayout(output_frames=25 + extra_frames(config.augment))
    tw = make_windows([_clip(0, "a:0"), _clip(1, "a:1")], long, stride=3)
    vw = make_windows([_clip(2, "a:2")], stride=5)
    draw = _training_data(tw, vw, config, "teacher")
    rows = torch.arange(len(tw))
    first, again, second = draw(0).take(rows), draw(0).take(rows), draw(1).take(rows)
    assert torch.equal(first[1], again[1]) and not torch.equal(first[1], second[1])
    assert first[1].shape[1] == 25 and len(draw(0)) == len(tw)
    # a batch is drawn from its own windows
    np.testing.assert_allclose(draw(0).take(rows[:3])[0].numpy()[:, -1, 0], 0.0, atol=1e-6)
    result = train(tw, vw, tmp_path, config, resume=False)
    assert result.teacher_epochs == 2
    saved = json.loads((tmp_path / "config.json").read_text())
    assert saved["time_scale"] == [0.8, 1.2] and saved["bone_scale"] == 0.05
    short = make_windows([_clip(0, "a:0")], stride=3)
    with pytest.raises(ForecasterError, match="needs 32"):
        _training_data(short, vw, config, "teacher")
    plain = _training_data(tw, vw, TrainConfig(), "teacher")  # off: longer windows are cut
    assert plain(0) is plain(1) and plain(0).take(rows)[1].shape[1] == 25


def test_cli_augmentation_options_reach_the_config(tmp_path):
    pytest.importorskip("hrc_env.motion.procedural")
    rc = main(["forecaster", "train", "--data", "procedural:hammer:0", "--val",
               "procedural:polish:2", "--out", str(tmp_path), "--teacher-epochs", "1",
               "--student-epochs", "1", "--stride", "25", "--no-progress", "--rotate", "12",
               "--time-scale", "1.2", "0.8", "--bone-scale", "0.04", "--joint-offset", "0.02",
               "--input-noise", "0.01", "--input-dropout", "0.05", "--sensor-spread",
               "--sensor-clean", "0.25"])
    assert rc == 0
    config = json.loads((tmp_path / "config.json").read_text())
    assert (config["rotate_deg"], config["time_scale"], config["bone_scale"],
            config["joint_offset"], config["input_noise"], config["input_dropout"],
            config["sensor_spread"], config["sensor_clean"]) == (
        12.0, [0.8, 1.2], 0.04, 0.02, 0.01, 0.05, True, 0.25)


def test_joint_offsets_move_each_joint_by_one_constant_and_keep_the_pelvis():
    """Each window's joints but the pelvis move by one offset over all its frames, with about
    the configured spread; the draws before it are those of a run without offsets."""
    poses = _body(n=400, frames=35)
    mask = np.ones((400, 25, 15), bool)
    base = AugmentConfig(rotate_deg=10, bone_scale=0.05)
    plain = augment_windows(poses[:, :10], poses[:, 10:], mask, base, np.random.default_rng(2))
    moved = augment_windows(poses[:, :10], poses[:, 10:], mask,
                            AugmentConfig(rotate_deg=10, bone_scale=0.05, joint_offset=0.04),
                            np.random.default_rng(2))
    delta = np.concatenate([moved[0] - plain[0], moved[1] - plain[1]], axis=1)
    np.testing.assert_allclose(delta[:, :, 0], 0.0, atol=1e-6)
    np.testing.assert_allclose(delta, np.broadcast_to(delta[:, :1], delta.shape), atol=1e-5)
    assert np.std(delta[:, 0, 1:]) == pytest.approx(0.04, rel=0.05)
    with pytest.raises(ForecasterError, match="joint_offset"):
        AugmentConfig(joint_offset=-0.01)
    assert AugmentConfig(joint_offset=0.01).active


def test_sensor_corruption_loses_frames_and_adds_noise_to_the_observed_frames_only():
    from forecaster.augment import _corrupt

    poses = _body(n=400, frames=35).astype(np.float32)
    lossy = _corrupt(poses[:, :10], AugmentConfig(input_dropout=0.3), np.random.default_rng(0))
    same = np.all(lossy == poses[:, :10], axis=(2, 3))
    held = np.all(lossy[:, 1:] == lossy[:, :-1], axis=(2, 3))
    assert same[:, 0].all() and np.all(same[:, 1:] | held)
    assert 1 - same[:, 1:].mean() == pytest.approx(0.3, abs=0.03)
    noisy = _corrupt(poses[:, :10], AugmentConfig(input_noise=0.02), np.random.default_rng(0))
    assert np.std(noisy - poses[:, :10]) == pytest.approx(0.02, rel=0.05)
    # in a training draw the future keeps its shape (only the body frame moves it): the
    # distances between its joints are those of the clean draw; the observed ones are not
    mask = np.ones((400, 25, 15), bool)
    plain = augment_windows(poses[:, :10], poses[:, 10:], mask, AugmentConfig(),
                            np.random.default_rng(2))
    cfg = AugmentConfig(input_noise=0.02, input_dropout=0.1)
    seen = augment_windows(poses[:, :10], poses[:, 10:], mask, cfg, np.random.default_rng(2))

    def spans(x):
        return np.linalg.norm(x[:, :, :, None] - x[:, :, None], axis=-1)

    np.testing.assert_allclose(spans(seen[1]), spans(plain[1]), atol=1e-4)
    assert np.abs(spans(seen[0]) - spans(plain[0])).max() > 0.01
    assert cfg.active
    for bad in ({"input_noise": -0.01}, {"input_noise": 0.5}, {"input_dropout": 1.0}):
        with pytest.raises(ForecasterError, match=next(iter(bad))):
            AugmentConfig(**bad)


def test_sensor_spread_draws_one_noise_level_and_loss_rate_per_window():
    """With ``sensor_spread`` each window's noise std is uniform in [0, input_noise] (so some
    windows stay nearly exact and none is noisier than the bound), and its loss rate uniform in
    [0, input_dropout]; without it every window gets the full level."""
    from forecaster.augment import _corrupt

    poses = _body(n=2000, frames=35).astype(np.float32)[:, :10]
    spread = AugmentConfig(input_noise=0.04, sensor_spread=True)
    per_window = np.std(_corrupt(poses, spread, np.random.default_rng(0)) - poses, axis=(1, 2, 3))
    assert per_window.max() < 0.04 * 1.1 and np.quantile(per_window, 0.1) < 0.006
    assert np.mean(per_window) == pytest.approx(0.02, rel=0.05)
    flat = np.std(_corrupt(poses, AugmentConfig(input_noise=0.04), np.random.default_rng(0))
                  - poses, axis=(1, 2, 3))
    assert flat.min() > 0.04 * 0.85
    lossy = _corrupt(poses, AugmentConfig(input_dropout=0.4, sensor_spread=True),
                     np.random.default_rng(1))
    lost = 1 - np.all(lossy[:, 1:] == poses[:, 1:], axis=(2, 3)).mean(axis=1)
    assert lost.mean() == pytest.approx(0.2, abs=0.02) and np.quantile(lost, 0.2) < 0.1
    with pytest.raises(ForecasterError, match="sensor_spread"):
        AugmentConfig(sensor_spread=True)


def test_sensor_clean_leaves_that_share_of_windows_exact_and_corrupts_the_rest_as_before():
    """``sensor_clean`` keeps about that fraction of windows exactly as recorded; the others get
    the full corruption (with a spread, up to the bounds), never a partial one."""
    from forecaster.augment import _corrupt

    poses = _body(n=2000, frames=35).astype(np.float32)[:, :10]
    cfg = AugmentConfig(input_noise=0.02, input_dropout=0.2, sensor_clean=0.3)
    seen = _corrupt(poses, cfg, np.random.default_rng(0))
    exact = np.all(seen == poses, axis=(1, 2, 3))
    assert exact.mean() == pytest.approx(0.3, abs=0.03)
    noise = np.std((seen - poses)[~exact], axis=(1, 2, 3))
    assert noise.min() > 0.015  # every corrupted window carries the whole noise level
    spread = AugmentConfig(input_noise=0.02, sensor_spread=True, sensor_clean=0.5)
    assert np.all(_corrupt(poses, spread, np.random.default_rng(1)) == poses,
                  axis=(1, 2, 3)).mean() == pytest.approx(0.5, abs=0.03)
    for bad in ({"input_noise": 0.02, "sensor_clean": 1.0},
                {"input_noise": 0.02, "sensor_clean": -0.1}, {"sensor_clean": 0.5}):
        with pytest.raises(ForecasterError, match="sensor_clean"):
            AugmentConfig(**bad)


def test_sensor_offsets_are_one_constant_per_joint_and_window():
    """``corrupt_windows(offset_m=...)`` moves each joint of a window by one offset, the same in
    every observed frame (a sensor's body model, not noise), drawn anew for each window and
    joint with the given std; with noise off nothing else changes."""
    from forecaster.augment import corrupt_windows

    poses = _body(n=400, frames=10).astype(np.float32)
    shift = corrupt_windows(poses, np.random.default_rng(0), offset_m=0.03) - poses
    np.testing.assert_allclose(shift, np.broadcast_to(shift[:, :1], shift.shape), atol=1e-5)
    per_joint = shift[:, 0]                                   # (windows, joints, 3)
    assert np.std(per_joint) == pytest.approx(0.03, rel=0.05)
    assert np.abs(np.corrcoef(per_joint[:, 3, 0], per_joint[:, 4, 0])[0, 1]) < 0.15
    assert not np.allclose(per_joint[0], per_joint[1])


def test_benchmark_clips_split_by_number_with_walking_everywhere():
    roles = {n: split_role(f"expmap:/m/cmu-mocap-expmap/walking_extra/walking_{n}.txt")
             for n in list(range(1, 6)) + list(range(13, 53))}
    assert {n for n, r in roles.items() if r == "val"} == {2, 17, 22, 27, 32, 37, 42, 47, 52}
    assert {n for n, r in roles.items() if r == "test"} == {4, 14, 24, 34, 44}
    assert split_role("expmap:/m/jumping/jumping_3.txt?placement=none") == "train"
    assert split_role("expmap:/m/soccer/soccer_2.txt") == "val"


def test_per_source_summary_gives_ratios_to_both_baselines():
    clips = [_clip(0, "expmap:/m/walking/walking_2.txt"), _clip(1, "vicon:/m/T/6.csv")]
    clips[1].action = "T"
    w = make_windows(clips, stride=5)
    assert [c.label for c in w.clips] == ["expmap/walking", "vicon"]
    models = {m: forecaster.make(m) for m in ("zero_velocity", "const_velocity")}
    report = evaluate(models, w)
    entries = report.per_source()
    assert {e["source"] for e in entries} == {"expmap/walking", "vicon"}
    for e in entries:
        own = e[f"ratio_to_{e['model']}"]
        assert own == pytest.approx(1.0)
        ref = report.row("zero_velocity", e["source"])
        assert e["ratio_to_zero_velocity"] == pytest.approx(
            e["mpjpe_mm"] / getattr(ref, f"mpjpe_{e['horizon_ms']}ms"))
    assert {e["horizon_ms"] for e in entries} == {400, 1000}
    assert "per source: MPJPE mm (x zero velocity, x constant velocity)" in format_table(report)
    assert "per_source" in report.to_json()


def test_fused_augmentation_equals_its_steps_in_turn():
    from forecaster.layout import body_frame, to_body

    poses = _body(frames=42)
    mask = np.ones((6, 32, 15), bool)
    config = AugmentConfig(rotate_deg=20, time_scale=(0.8, 1.2), bone_scale=0.05)
    past, future, _ = augment_windows(poses[:, :10], poses[:, 10:], mask, config,
                                      np.random.default_rng(5))
    rng = np.random.default_rng(5)
    scales, factors = rng.uniform(0.8, 1.2, 6), rng.uniform(0.95, 1.05, (6, NUM_BONE_GROUPS))
    angles = np.radians(rng.uniform(-20, 20, 6))
    seq, _ = time_scale(poses, np.ones(poses.shape[:3], bool), scales, 35)
    seq = scale_bones(seq, factors)
    origin, rot = body_frame(seq[:, :10], PoseLayout())
    body = rotate_z(to_body(seq, origin, rot), angles)
    np.testing.assert_allclose(np.concatenate([past, future], 1), body, atol=2e-5)


def test_fine_tuning_a_student_keeps_its_masks(tmp_path):
    tw = make_windows([_clip(0, "a:0"), _clip(1, "a:1")], stride=3)
    vw = make_windows([_clip(2, "a:2")], stride=5)
    base = TrainConfig(teacher=PhaseConfig(epochs=2, batch_size=16, lr=0.01),
                       student=PhaseConfig(epochs=1, batch_size=16, lr=0.01), progress=False)
    first = train(tw, vw, tmp_path / "first", base, resume=False)
    init = forecaster.checkpoint.load_net(first.student_path)
    tuned_config = TrainConfig(student=PhaseConfig(epochs=2, batch_size=16, lr=0.01),
                               progress=False, init_student=str(first.student_path),
                               bone_scale=0.05)
    tuned = train(tw, vw, tmp_path / "tuned", tuned_config, resume=False)
    assert tuned.teacher_epochs == 0 and tuned.student_epochs == 2
    assert not (tmp_path / "tuned" / "teacher.pt").exists()
    net = forecaster.checkpoint.load_net(tuned.student_path)
    for (a, b), (c, d) in zip([(g.temporal_mask, g.spatial_mask) for g in init.graphs()],
                              [(g.temporal_mask, g.spatial_mask) for g in net.graphs()],
                              strict=True):
        assert torch.equal(a, c) and torch.equal(b, d)  # the same sparsity
    assert any(float(g.spatial_mask.min()) == 0.0 for g in init.graphs())  # (some masked)
    changed = [not torch.equal(p, q) for p, q in zip(init.parameters(), net.parameters(),
                                                       strict=True)]
    assert any(changed)                                # but trained further
    with pytest.raises(ForecasterError, match="nothing to distil"):
        train(tw, vw, tmp_path / "x", TrainConfig(init_student=str(first.student_path),
                                                  distill=0.5, progress=False))
    with pytest.raises(ForecasterError, match="this run trains"):
        train(tw, vw, tmp_path / "y", TrainConfig(init_student=str(first.student_path),
                                                  arch="sts", progress=False))


def test_sensor_occlusion_hides_joints_in_spells_and_flags_them():
    """``corrupt_windows(occlusion=...)``: each joint of each window is hidden about that
    fraction of the frames (not the first), keeps its last delivered position while hidden,
    and the delivered flags say which; with no occlusion nothing more is drawn."""
    from forecaster.augment import corrupt_windows

    poses = _body(n=600, frames=10).astype(np.float32)
    seen, flags = corrupt_windows(poses, np.random.default_rng(0), occlusion=0.3,
                                  return_delivered=True)
    assert flags.shape == poses.shape[:3] and flags[:, 0].all()
    np.testing.assert_array_equal(seen[flags], poses[flags])
    lost = ~flags
    prev = np.concatenate([seen[:, :1], seen[:, :-1]], axis=1)
    np.testing.assert_array_equal(seen[lost], prev[lost])
    assert 0.25 < lost[:, 1:].mean() < 0.35
    plain = corrupt_windows(poses, np.random.default_rng(0), noise_m=0.01)
    again = corrupt_windows(poses, np.random.default_rng(0), noise_m=0.01, occlusion_s=0.5)
    np.testing.assert_array_equal(plain, again)
