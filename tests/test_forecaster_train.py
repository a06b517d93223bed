"""Windows, teacher-student training, checkpoints and evaluation, on tiny real data."""

from __future__ import annotations

import csv
import json
from types import SimpleNamespace

import numpy as np
import pytest
import torch

import forecaster
from forecaster import ForecasterError, checkpoint
from forecaster.data import clip_windows, make_windows, split_role
from forecaster.evaluate import evaluate, format_table, plot_per_joint, write_json
from forecaster.layout import PoseLayout
from forecaster.train import PhaseConfig, TrainConfig, mirror_half, train

torch.set_num_threads(1)


def _motion(seed: int, frames: int = 120, source: str | None = None) -> SimpleNamespace:
    """A smooth synthetic operator (sinusoidal joints), standing in for a Motion."""
    rng = np.random.default_rng(seed)
    t = np.arange(frames)[:, None, None] / 25.0
    base = rng.normal(scale=0.25, size=(15, 3)) + np.array([0.0, 0.0, 1.0])
    base[[1, 4], 1] = [-0.1, 0.1]
    base[[9, 12], 1] = [-0.2, 0.2]
    amp = rng.uniform(0.02, 0.15, size=(15, 3))
    freq = rng.uniform(0.3, 1.0, size=(15, 3))
    phase = rng.uniform(0, 2 * np.pi, size=(15, 3))
    pos = base + amp * np.sin(2 * np.pi * freq * t + phase)
    return SimpleNamespace(positions=pos, valid=np.ones((frames, 15), bool), fps=25.0,
                           source=source or f"synthetic:{seed}", action="wave")


def _procedural_or_synthetic(seeds):
    try:
        from hrc_env import motion

        return [motion.load(f"procedural:{a}:{s}").slice(0, 300)
                for s, a in zip(seeds, ("hammer", "polish", "lift", "span_light"))]
    except Exception:  # procedural source not available: same test on synthetic motion
        return [_motion(s) for s in seeds]


def test_windows_never_cross_clips_or_touch_missing_frames():
    pos = np.arange(60 * 15 * 3, dtype=float).reshape(60, 15, 3)
    valid = np.ones((60, 15), bool)
    valid[:, 2] = False  # a joint the clip never records: kept, masked out
    valid[40, 11] = False  # a recorded joint missing at frame 40
    past, future, mask = clip_windows(pos, valid, stride=1)
    starts = past[:, 0, 0, 0] / 45
    # windows may start at 0..25 (35 frames); those covering frame 40 (starts 6..25) are gone
    np.testing.assert_array_equal(starts, np.arange(0, 6))
    np.testing.assert_array_equal(future[:, 0], pos[starts.astype(int) + 10])
    assert not mask[..., 2].any() and mask[..., 11].all()
    w = make_windows([SimpleNamespace(positions=pos, valid=np.ones((60, 15), bool), fps=25.0,
                                      source="a:1", action=""),
                      SimpleNamespace(positions=pos[:34], valid=np.ones((34, 15), bool),
                                      fps=25.0, source="a:2", action="")])
    assert len(w) == 26 and set(w.clip) == {0}  # a 34-frame clip is too short for a window


def test_split_is_by_clip_and_follows_the_official_subjects():
    assert split_role("chico:/d/S00/hammer") == "val"
    assert split_role("chico:/d/S18/lift") == "test"
    assert split_role("chico:/d/S07/lift") == "train"
    assert split_role("vicon:/m/human-robot-animations/ObjectInspection/6.csv") == "val"
    assert split_role("vicon:/m/human-robot-animations/ObjectInspection/0.csv") == "train"
    assert split_role("bvh:/m/cmu-mocap-subject62/62_13.bvh") == "val"
    assert split_role("procedural:hammer:3") == "train"


def test_mirroring_keeps_the_body_frame():
    past = torch.from_numpy(make_windows([_motion(0)]).body_frame()[0][:8])
    mirrored, _, _ = mirror_half(past, past, torch.ones(8, 25 * 0 + 10, 15),
                                 torch.tensor(TrainConfig().mirror_joints),
                                 torch.Generator().manual_seed(1))
    changed = (mirrored != past).flatten(1).any(1)
    assert 0 < int(changed.sum()) < 8
    # left minus right still points along +y in every mirrored window
    lr = mirrored[changed][:, -1, 4] - mirrored[changed][:, -1, 1]
    assert torch.all(lr[:, 1] > 0)


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("run")
    tw = make_windows(_procedural_or_synthetic([0, 1, 2]), stride=4)
    vw = make_windows(_procedural_or_synthetic([3]), stride=8)
    config = TrainConfig(teacher=PhaseConfig(epochs=3, batch_size=32, lr=0.03),
                         student=PhaseConfig(epochs=2, batch_size=32, lr=0.03), progress=False)
    result = train(tw, vw, out, config, resume=False)
    return out, result, tw, vw, config


def test_training_lowers_the_loss_and_writes_its_files(tiny_run):
    out, result, *_ = tiny_run
    rows = list(csv.DictReader((out / "log.csv").open()))
    assert [r["phase"] for r in rows] == ["teacher"] * 3 + ["student"] * 2
    teacher = [float(r["train_mpjpe_mm"]) for r in rows if r["phase"] == "teacher"]
    assert teacher[-1] < teacher[0]
    assert result.nonzero < result.parameters  # the student is sparse
    assert json.loads((out / "config.json").read_text())["teacher"]["epochs"] == 3
    for name in ("teacher.pt", "student.pt", "last.pt"):
        ckpt = torch.load(out / name, weights_only=True)  # plain tensors and numbers only
        assert ckpt["config"]["layout"]["output_frames"] == 25


def test_a_finished_run_resumes_without_training_again(tiny_run):
    out, result, tw, vw, config = tiny_run
    again = train(tw, vw, out, config, resume=True)
    assert (again.teacher_epochs, again.student_epochs) == (3, 2)
    assert len(list(csv.DictReader((out / "log.csv").open()))) == 5


def test_checkpoint_round_trip_predicts_the_same(tiny_run):
    out, *_ = tiny_run
    past = make_windows([_motion(7)]).past[:5]
    eager = forecaster.load(out / "student.pt", fast=False)
    fast = forecaster.load(out / "student.pt")
    net = checkpoint.load_net(out / "student.pt")
    assert net.sparse
    np.testing.assert_allclose(fast.predict(past), eager.predict(past), atol=1e-5)
    path = checkpoint.save(out / "copy.pt", net)
    np.testing.assert_allclose(forecaster.load(path, fast=False).predict(past),
                               eager.predict(past), atol=0)


def test_checkpoint_from_another_configuration_is_refused(tiny_run, tmp_path):
    out, *_ = tiny_run
    ckpt = checkpoint.read(out / "student.pt")
    ckpt["config"]["layout"]["output_frames"] = 10
    torch.save(ckpt, tmp_path / "other.pt")
    with pytest.raises(ForecasterError, match="trained for 10 -> 10 frames"):
        forecaster.load(tmp_path / "other.pt")
    torch.save({"weights": torch.zeros(3)}, tmp_path / "foreign.pt")
    with pytest.raises(ForecasterError, match="not a chico-hrc-forecaster checkpoint"):
        forecaster.load(tmp_path / "foreign.pt")
    (tmp_path / "junk.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(ForecasterError, match=r"not a chico-hrc-forecaster checkpoint \(refused "
                                              r"by the safe unpickler") as info:
        forecaster.load(tmp_path / "junk.pt")
    assert "weights_only" not in str(info.value)
    with pytest.raises(ForecasterError, match="does not exist"):
        forecaster.load(tmp_path / "missing.pt")


def test_evaluation_of_constant_velocity_motion_is_exact(tmp_path):
    t = np.arange(80, dtype=float)[:, None, None]
    pose = _motion(0).positions[0]
    line = SimpleNamespace(positions=pose + 0.004 * t * np.array([1.0, -0.5, 0.2]),
                           valid=np.ones((80, 15), bool), fps=25.0, source="vicon:/x/line.csv",
                           action="walk")
    still = SimpleNamespace(positions=np.repeat(pose[None], 60, axis=0),
                            valid=np.ones((60, 15), bool), fps=25.0, source="bvh:/x/still.bvh",
                            action="stand")
    w = make_windows([line, still])
    report = evaluate({"zero_velocity": forecaster.make("zero_velocity"),
                       "const_velocity": forecaster.make("const_velocity")}, w)
    cv_line = report.row("const_velocity", "vicon", "x/line.csv")
    assert cv_line.windows == 46 and cv_line.mpjpe_1000ms == pytest.approx(0.0, abs=1e-9)
    assert report.row("zero_velocity", "bvh").mpjpe_mean == pytest.approx(0.0, abs=1e-9)
    # zero velocity is off by the distance travelled: 25 frames x 4 mm x |(1, -0.5, 0.2)|
    expect = 25 * 4.0 * np.linalg.norm([1.0, -0.5, 0.2])
    assert report.row("zero_velocity", "vicon").mpjpe_1000ms == pytest.approx(expect)
    assert "source: vicon" in format_table(report)
    data = json.loads(write_json(report, tmp_path / "r.json").read_text())
    assert {"model", "source", "clip", "windows", "mpjpe_400ms", "mpjpe_1000ms",
            "mpjpe_mean"} <= set(data["results"][0])
    assert plot_per_joint(report, tmp_path / "joints.png").stat().st_size > 1000


def test_windows_reject_other_frame_rates_and_layouts():
    m = _motion(0)
    m.fps = 100.0
    with pytest.raises(ForecasterError, match="100.0 fps"):
        make_windows([m])
    with pytest.raises(ForecasterError, match="expected \\(17, 3\\)"):
        make_windows([_motion(1)], layout=PoseLayout(num_joints=17))


def _teacher_student(tw, vw, out, **overrides):
    config = TrainConfig(teacher=PhaseConfig(epochs=2, batch_size=32, lr=0.03),
                         student=PhaseConfig(epochs=4, batch_size=32, lr=0.01), progress=False,
                         **overrides)
    train(tw, vw, out, config, resume=False)
    return checkpoint.load_net(out / "teacher.pt"), checkpoint.load_net(out / "student.pt")


def test_distillation_pulls_the_student_towards_its_teacher(tiny_run, tmp_path):
    _, _, tw, vw, _ = tiny_run
    past = torch.from_numpy(vw.body_frame()[0])
    gaps = {}
    for w in (0.0, 0.9):
        teacher, student = _teacher_student(tw, vw, tmp_path / str(w), distill=w)
        with torch.no_grad():
            gaps[w] = float((student(past) - teacher(past)).norm(dim=-1).mean())
    assert gaps[0.9] < 0.8 * gaps[0.0]
    with pytest.raises(ForecasterError, match="distill weight must be in \\[0, 1\\), got 1.0"):
        train(tw, vw, tmp_path / "bad", TrainConfig(distill=1.0, progress=False))
    assert not (tmp_path / "bad").exists()


def test_distill_from_another_forecaster_while_fine_tuning(tiny_run, tmp_path):
    """--distill-from: another trained model (a DCT-MLP, here a poor one, far from the truth)
    is the fine-tuned student's second target; there is no teacher phase. The training loss
    then measures the distance to that model too, so it is far above the plain fine-tune's."""
    out, _, tw, vw, _ = tiny_run
    mlp = TrainConfig.for_arch("dctmlp", mlp_hidden=32, mlp_blocks=1, progress=False,
                               student=PhaseConfig(epochs=1, batch_size=32, lr=0.1))
    train(tw, vw, tmp_path / "mlp", mlp, resume=False)
    loss = {}
    for w in (0.0, 0.9):
        config = TrainConfig(student=PhaseConfig(epochs=1, batch_size=32, lr=0.01),
                             init_student=str(out / "student.pt"), distill=w, progress=False,
                             distill_from=str(tmp_path / "mlp" / "student.pt") if w else None)
        result = train(tw, vw, tmp_path / str(w), config, resume=False)
        assert result.teacher_epochs == 0 and result.nonzero < result.parameters
        rows = list(csv.DictReader((tmp_path / str(w) / "log.csv").open()))
        loss[w] = float(rows[0]["train_mpjpe_mm"])
    assert loss[0.9] > 2.0 * loss[0.0]
    with pytest.raises(ForecasterError, match="--distill-from needs a --distill weight"):
        train(tw, vw, tmp_path / "bad", TrainConfig(distill_from=str(out / "student.pt"),
                                                    progress=False))
    with pytest.raises(ForecasterError, match="nope.pt"):  # before any training
        train(tw, vw, tmp_path / "bad", TrainConfig(distill_from=str(tmp_path / "nope.pt"),
                                                    distill=0.5, progress=False))
    assert not (tmp_path / "bad").exists()


def test_adjacency_decay_can_be_switched_off_per_phase(tiny_run, tmp_path):
    _, _, tw, vw, _ = tiny_run
    norms = {}
    for decay in (True, False):
        phase = PhaseConfig(epochs=1, batch_size=32, lr=0.03, weight_decay=1.0,
                            decay_adjacency=decay)
        config = TrainConfig(teacher=phase, student=PhaseConfig(epochs=1, batch_size=32),
                             progress=False)
        train(tw, vw, tmp_path / str(decay), config, resume=False)
        teacher = checkpoint.load_net(tmp_path / str(decay) / "teacher.pt")
        norms[decay] = float(sum(g.temporal.detach().abs().mean() +
                                 g.spatial.detach().abs().mean() for g in teacher.graphs()))
    assert norms[True] < 0.5 * norms[False]


def test_time_budget_bounds_the_whole_run(tiny_run, tmp_path, monkeypatch):
    """On a clock where every epoch takes 1 s (and everything else 1 ms a call), no epoch
    starts that would end past its phase's share, and the run, setup included, ends within the
    budget."""
    from types import SimpleNamespace as NS

    import forecaster.train as train_module

    _, _, tw, vw, _ = tiny_run
    clock = NS(now=0.0)

    def perf_counter() -> float:
        clock.now += 1e-3
        return clock.now

    def slow_validate(net, data):
        clock.now += 1.0
        return real_validate(net, data)

    real_validate = train_module.validate
    monkeypatch.setattr(train_module, "time", NS(perf_counter=perf_counter))
    monkeypatch.setattr(train_module, "validate", slow_validate)
    config = TrainConfig(teacher=PhaseConfig(epochs=100, batch_size=64),
                         student=PhaseConfig(epochs=100, batch_size=64), progress=False,
                         time_budget_s=13.0)
    result = train(tw, vw, tmp_path, config, resume=False, setup_s=1.0)
    # teacher: (13 - 1 s of setup) / 2 = 6 s, so 5 epochs (a sixth would end after 6 s);
    # student: what is left, 13 - 1 - 5 = 7 s, so 6 epochs
    assert (result.teacher_epochs, result.student_epochs) == (5, 6)
    assert 11.0 < result.wall_s <= 13.0
