"""The DCT-MLP forecaster: its trajectory basis, fast paths, checkpoints, training and CLI."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest
import torch

import forecaster
from forecaster import ForecasterError, checkpoint
from forecaster.data import make_windows
from forecaster.export import FastForecaster, fold
from forecaster.mlp import DCTMLPNet, MLPConfig, dct_basis
from forecaster.models import GraphForecaster
from forecaster.train import PhaseConfig, TrainConfig, train
from tests.test_forecaster_train import _motion, _procedural_or_synthetic

torch.set_num_threads(1)


def _random_net(seed: int = 0, **config) -> DCTMLPNet:
    """A DCT-MLP with every weight drawn at random (a fresh net's output layer is zero)."""
    torch.manual_seed(seed)
    net = DCTMLPNet(MLPConfig(hidden=48, blocks=2, **config))
    with torch.no_grad():
        for p in net.parameters():
            p.normal_(std=0.1)
    return net.eval()


def _past(seed: int = 0, batch: int = 6) -> np.ndarray:
    rng = np.random.default_rng(seed)
    pose = rng.normal(scale=0.3, size=(batch, 1, 15, 3)) + np.array([0.8, -1.2, 1.0])
    return pose + np.cumsum(rng.normal(scale=0.02, size=(batch, 10, 15, 3)), axis=1)


def test_dct_basis_is_orthonormal_and_its_first_column_constant():
    b = dct_basis(25, 25)
    np.testing.assert_allclose(b.T @ b, np.eye(25), atol=1e-12)
    np.testing.assert_allclose(b[:, 0], 1 / np.sqrt(25))
    # the coefficients of a sampled cosine of frequency 3 are one spike at index 3
    c = b.T @ np.cos(np.pi * (np.arange(25) + 0.5) * 3 / 25)
    assert np.argmax(np.abs(c)) == 3 and np.abs(np.delete(c, 3)).max() < 1e-12


def test_one_coefficient_forecasts_one_constant_displacement():
    """K = 1 keeps only the DCT's constant term: every forecast frame is the same pose."""
    net = _random_net(dct_coefficients=1)
    out = GraphForecaster(net).predict(_past())
    np.testing.assert_allclose(out, np.broadcast_to(out[:, :1], out.shape), atol=1e-6)
    assert np.abs(out[:, 0] - _past()[:, -1]).max() > 1e-3  # but not the last pose


@pytest.mark.parametrize("backend", ["onnx", "numpy"])
def test_fast_paths_match_eager_in_the_world_frame(backend):
    net = _random_net()
    past = _past()
    eager = GraphForecaster(net).predict(past)
    fast = FastForecaster(fold(net), backend=backend, name="dctmlp")
    np.testing.assert_allclose(fast.predict(past), eager, atol=2e-5)
    # and under a turn of the operator about z the forecast turns with them
    c, s = np.cos(0.7), np.sin(0.7)
    rot = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])
    np.testing.assert_allclose(fast.predict(past @ rot.T), eager @ rot.T, atol=2e-5)


@pytest.mark.parametrize("weight", [0.0, 0.3])
def test_a_pose_weight_is_folded_into_the_fast_paths(weight):
    net = _random_net(pose_weight=weight)
    past = _past()
    eager = GraphForecaster(net).predict(past)
    np.testing.assert_allclose(FastForecaster(fold(net), backend="numpy").predict(past), eager,
                               atol=2e-5)
    assert np.abs(eager - GraphForecaster(_random_net()).predict(past)).max() > 1e-3


def test_without_the_pose_a_constant_joint_offset_moves_the_forecast_with_it():
    """With ``pose_weight=0`` the net sees only motion: a sensor that puts each joint a fixed
    distance elsewhere (in the body frame) gets the same forecast, moved by the same offsets."""
    past = torch.tensor(_past() - _past()[:, -1:, :1], dtype=torch.float32)  # body-frame-like
    offset = torch.tensor(np.random.default_rng(1).normal(scale=0.1, size=(1, 1, 15, 3)),
                          dtype=torch.float32)
    with torch.no_grad():
        motion_only = _random_net(pose_weight=0.0)
        np.testing.assert_allclose(motion_only(past + offset), motion_only(past) + offset,
                                   atol=1e-5)
        with_pose = _random_net()
        assert (with_pose(past + offset) - with_pose(past) - offset).abs().max() > 1e-2


def test_fold_counts_parameters_like_torch():
    net = _random_net()
    assert fold(net).parameters == sum(p.numel() for p in net.parameters())


def test_bad_configurations_are_refused_with_the_field_named():
    with pytest.raises(ForecasterError, match="dct_coefficients"):
        MLPConfig(dct_coefficients=30)
    with pytest.raises(ForecasterError, match="hidden"):
        MLPConfig(hidden=0)
    for bad in (-0.5, float("nan"), float("inf")):
        with pytest.raises(ForecasterError, match="pose_weight"):
            MLPConfig(pose_weight=bad)


def test_checkpoint_round_trip_and_a_malformed_config(tmp_path):
    net = _random_net(seed=3)
    path = checkpoint.save(tmp_path / "mlp.pt", net, {"phase": "student"})
    loaded = forecaster.load(path)
    assert loaded.name == "dctmlp_student"
    np.testing.assert_allclose(loaded.predict(_past()), GraphForecaster(net).predict(_past()),
                               atol=2e-5)
    ckpt = checkpoint.read(path)
    ckpt["config"]["dct_coefficients"] = 0
    torch.save(ckpt, tmp_path / "bad.pt")
    with pytest.raises(ForecasterError, match="malformed config.*dct_coefficients"):
        forecaster.load(tmp_path / "bad.pt")
    ckpt = checkpoint.read(path)
    ckpt["config"]["hidden"] = 64  # weights of a 48-wide net
    torch.save(ckpt, tmp_path / "wide.pt")
    with pytest.raises(ForecasterError, match="do not fit a dctmlp model"):
        forecaster.load(tmp_path / "wide.pt")


@pytest.fixture(scope="module")
def mlp_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("mlp")
    tw = make_windows(_procedural_or_synthetic([0, 1, 2]), stride=4)
    vw = make_windows(_procedural_or_synthetic([3]), stride=8)
    config = TrainConfig.for_arch("dctmlp", mlp_hidden=64, mlp_blocks=1, progress=False,
                                  student=PhaseConfig(epochs=4, batch_size=32, lr=3e-3,
                                                                    milestones=()))
    return out, train(tw, vw, out, config, resume=False), tw, vw, config


def test_training_is_one_phase_without_a_teacher(mlp_run):
    out, result, *_ = mlp_run
    rows = list(csv.DictReader((out / "log.csv").open()))
    assert [r["phase"] for r in rows] == ["student"] * 4
    losses = [float(r["train_mpjpe_mm"]) for r in rows]
    assert losses[-1] < losses[0]
    assert result.teacher_path is None and not (out / "teacher.pt").exists()
    assert result.nonzero == result.parameters
    saved = json.loads((out / "config.json").read_text())
    assert saved["arch"] == "dctmlp" and saved["mlp_hidden"] == 64
    assert isinstance(checkpoint.load_net(out / "student.pt"), DCTMLPNet)


def test_a_finished_mlp_run_resumes_without_training_again(mlp_run):
    out, _, tw, vw, config = mlp_run
    again = train(tw, vw, out, config, resume=True)
    assert again.student_epochs == 4
    assert len(list(csv.DictReader((out / "log.csv").open()))) == 4


def test_the_saved_mlp_forecasts_its_training_windows_better_than_zero_velocity(mlp_run):
    """A fresh net is zero velocity; four epochs on a few hundred windows fit them better
    (through the saved checkpoint's fast path)."""
    out, _, tw, _, _ = mlp_run
    model = forecaster.load(out / "student.pt")
    truth = tw.future
    err = np.linalg.norm(model.predict(tw.past) - truth, axis=-1).mean()
    zero = np.linalg.norm(forecaster.make("zero_velocity").predict(tw.past) - truth,
                          axis=-1).mean()
    assert err < zero


def test_mlp_runs_refuse_distillation_and_graph_models_refuse_mlp_options(tmp_path, capsys):
    tw = make_windows([_motion(0)], stride=8)
    with pytest.raises(ForecasterError, match="nothing to distil"):
        train(tw, tw, tmp_path / "d", TrainConfig.for_arch("dctmlp", distill=0.5,
                                                          progress=False))
    from hrc_env.cli import main

    for out, args, message in (
            ("x", ["--hidden", "64"], "--hidden"),  # graph models refuse MLP options
            ("y", ["--arch", "dctmlp", "--dct-coefficients", "40"],
             "dct_coefficients must be in [1, 25]"),
            ("z", ["--pose-weight", "0"], "--pose-weight"),
            ("w", ["--arch", "dctmlp", "--pose-weight", "-1"],
             "pose_weight must be finite and >= 0")):
        assert main(["forecaster", "train", "--data", "procedural:hammer:0", "--out",
                     str(tmp_path / out), *args]) == 2
        assert message in capsys.readouterr().err
    assert not any((tmp_path / d / "log.csv").exists() for d in "xyzw")


def test_make_builds_an_untrained_mlp_with_the_predict_interface():
    model = forecaster.make("dctmlp", hidden=32, blocks=1)
    past = _past(batch=2)
    out = model.predict(past)
    assert out.shape == (2, 25, 15, 3)
    # a fresh net's output and skip layers are zero: it starts as zero velocity
    np.testing.assert_allclose(out, np.repeat(past[:, -1:], 25, axis=1), atol=1e-6)


def test_the_shipped_dctmlp_loads_by_name_with_its_calibration():
    import warnings

    from forecaster import calibration, registry
    from hrc_env.safety.layer import shield_margins
    from hrc_env.safety.shield import ShieldConfig

    model = registry.resolve("dctmlp")
    assert isinstance(model, FastForecaster) and model.name == "dctmlp_student"
    past = _past()
    out = model.predict(past)
    assert out.shape == (6, 25, 15, 3)
    # a trained forecaster: better than zero velocity at 1 s on a steadily walking body
    walk = np.cumsum(np.full((1, 35, 15, 3), [0.04, 0.0, 0.0]), axis=1) + _past(batch=1)[:, -1:]
    err = np.linalg.norm(model.predict(walk[:, :10])[0, -1] - walk[0, -1], axis=-1).mean()
    assert err < np.linalg.norm(walk[0, 9] - walk[0, -1], axis=-1).mean() / 2
    cal = calibration.calibration_for("dctmlp", horizon=25, dt=0.04)
    assert cal is not None and cal.forecaster == "dctmlp.pt"
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a forecaster without a calibration would warn
        moving, parked = shield_margins(ShieldConfig(margins="fixed"), "dctmlp", 25, 0.04)
    sesgcn, _ = shield_margins(ShieldConfig(margins="fixed"), "sesgcn", 25, 0.04)
    assert moving.shape == (25, 17) and (moving[-1] < sesgcn[-1]).all()
