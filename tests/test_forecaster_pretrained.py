"""The shipped student: loads with no arguments, is small, sparse and fast-path exact."""

from __future__ import annotations

import numpy as np
import torch

import forecaster
from forecaster import checkpoint
from forecaster.export import FastForecaster
from forecaster.pretrained import shipped_path

torch.set_num_threads(1)


def _past() -> np.ndarray:
    rng = np.random.default_rng(0)
    pose = np.array([[0.0, 0.0, 1.0]]) + rng.normal(scale=0.25, size=(15, 3))
    pose[[1, 4], 1], pose[[9, 12], 1] = (-0.1, 0.1), (-0.2, 0.2)
    return pose + np.cumsum(rng.normal(scale=0.01, size=(3, 10, 15, 3)), axis=1)


def test_shipped_student_loads_safely_and_is_small_and_sparse():
    path = shipped_path()
    assert path.stat().st_size < 1_000_000
    ckpt = torch.load(path, weights_only=True)
    assert ckpt["phase"] == "student" and ckpt["config"]["arch"] == "sesgcn"
    net = checkpoint.load_net(path)
    assert net.sparse


def test_load_pretrained_is_the_fast_path_and_matches_eager():
    model = forecaster.load_pretrained()
    assert isinstance(model, FastForecaster) and model.backend == "compiled"
    past = _past()
    out = model.predict(past)
    assert out.shape == (3, 25, 15, 3) and np.all(np.isfinite(out))
    eager = forecaster.load_pretrained(fast=False).predict(past)
    np.testing.assert_allclose(out, eager, atol=1e-5)
    assert model.nonzero < model.parameters


def test_shipped_student_beats_zero_velocity_on_a_held_out_clip(shared_motion):
    from forecaster.data import load_motions, make_windows
    from forecaster.evaluate import evaluate

    clip = shared_motion / "human-robot-animations" / "RobotHumanHandover" / "0.csv"
    windows = make_windows(load_motions([f"vicon:{clip}"]), stride=5)
    report = evaluate({"model": forecaster.load_pretrained(),
                       "zero_velocity": forecaster.make("zero_velocity")}, windows)
    model, zv = report.row("model", "vicon"), report.row("zero_velocity", "vicon")
    assert model.mpjpe_1000ms < zv.mpjpe_1000ms
    assert model.mpjpe_400ms < zv.mpjpe_400ms
