"""The velocity anchor: the same blend towards constant velocity on every inference path, and
the ``forecaster anchor`` command that writes an anchored copy of a checkpoint."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from forecaster import checkpoint
from forecaster.baselines import ConstantVelocity
from forecaster.errors import ForecasterError
from forecaster.export import FastForecaster, fold
from forecaster.layout import CHICO_LAYOUT, velocity_anchor
from forecaster.models import GCNConfig, GCNForecasterNet, GraphForecaster
from tests.test_forecaster_export import _net, _past

torch.set_num_threads(1)


def _anchored(net: GCNForecasterNet, seconds: float) -> GCNForecasterNet:
    out = GCNForecasterNet(dataclasses.replace(net.config, velocity_anchor_s=seconds))
    out.load_state_dict(net.state_dict())
    return out.eval()


def test_weights_hand_over_from_constant_velocity_to_the_model():
    keep, slope = velocity_anchor(CHICO_LAYOUT, 0.1)
    w = 1.0 - keep
    np.testing.assert_allclose(w[0], np.exp(-0.4), rtol=1e-6)  # 40 ms / 0.1 s
    assert np.all(np.diff(w) < 0) and w[-1] < 1e-4
    np.testing.assert_allclose(slope, np.arange(1, 26) * w, rtol=1e-5, atol=1e-6)
    keep0, slope0 = velocity_anchor(CHICO_LAYOUT, 0.0)
    assert np.all(keep0 == 1.0) and np.all(slope0 == 0.0)
    for bad in (-0.1, float("nan"), float("inf")):
        with pytest.raises(ForecasterError, match="velocity anchor"):
            velocity_anchor(CHICO_LAYOUT, bad)
    with pytest.raises(ForecasterError, match="velocity anchor"):
        GCNConfig(velocity_anchor_s=-1.0)


@pytest.mark.parametrize("offsets", [True, False])
def test_every_path_blends_the_forecast_towards_constant_velocity(offsets):
    """eager torch, the compiled path, folded numpy and the ONNX graph (world and body frame) all
    give
    ``(1 - w) model + w const_velocity``, per look-ahead frame."""
    net = _net("sesgcn", offsets)
    anchored = _anchored(net, 0.12)
    past = _past(16)
    plain = GraphForecaster(net).predict(past)
    w = 1.0 - velocity_anchor(CHICO_LAYOUT, 0.12)[0][None, :, None, None]
    expect = (1.0 - w) * plain + w * ConstantVelocity().predict(past)
    assert np.abs(expect - plain)[:, 0].max() > 1e-3  # the anchor changes the first frame
    paths = {"eager": GraphForecaster(anchored),
             "compiled": FastForecaster(fold(anchored), backend="compiled"),
             "onnx": FastForecaster(fold(anchored), backend="onnx"),
             "numpy": FastForecaster(fold(anchored), backend="numpy")}
    for name, model in paths.items():
        np.testing.assert_allclose(model.predict(past), expect, atol=1e-5, rtol=0, err_msg=name)
    body = past.astype(np.float32) - past[:, -1:, :1].astype(np.float32)
    np.testing.assert_allclose(paths["onnx"].predict_body(body),
                               paths["numpy"].predict_body(body), atol=1e-5, rtol=0)


def test_anchor_command_writes_a_new_checkpoint_and_keeps_the_rest(tmp_path):
    net = _net("sesgcn")
    src = checkpoint.save(tmp_path / "student.pt", net, {"val_mm": 123.0})
    before = src.read_bytes()
    out = checkpoint.anchor(src, 0.1, tmp_path / "anchored.pt")
    assert src.read_bytes() == before
    ckpt = checkpoint.read(out)
    assert ckpt["config"]["velocity_anchor_s"] == 0.1 and ckpt["val_mm"] == 123.0
    assert ckpt["anchored_from"] == {"file": "student.pt", "velocity_anchor_s": 0.0}
    loaded = checkpoint.load_net(out)
    past = _past(4)
    np.testing.assert_allclose(GraphForecaster(loaded).predict(past),
                               GraphForecaster(_anchored(net, 0.1)).predict(past), atol=1e-6)
    # back to 0: the original forecast again
    back = checkpoint.anchor(out, 0.0, tmp_path / "plain.pt")
    np.testing.assert_allclose(GraphForecaster(checkpoint.load_net(back)).predict(past),
                               GraphForecaster(net).predict(past), atol=1e-6)


def test_anchor_command_refuses_bad_requests_and_overwrites_nothing(tmp_path):
    from forecaster.mlp import DCTMLPNet, MLPConfig

    src = checkpoint.save(tmp_path / "student.pt", _net("sesgcn"))
    taken = tmp_path / "taken.pt"
    taken.write_bytes(b"keep me")
    with pytest.raises(ForecasterError, match="exists"):
        checkpoint.anchor(src, 0.1, taken)
    assert taken.read_bytes() == b"keep me"
    with pytest.raises(ForecasterError, match="the checkpoint itself"):
        checkpoint.anchor(src, 0.1, src, overwrite=True)
    with pytest.raises(ForecasterError, match="velocity anchor"):
        checkpoint.anchor(src, -0.5, tmp_path / "neg.pt")
    assert not (tmp_path / "neg.pt").exists()
    mlp = checkpoint.save(tmp_path / "mlp.pt", DCTMLPNet(MLPConfig()))
    with pytest.raises(ForecasterError, match="DCT-MLP"):
        checkpoint.anchor(mlp, 0.1, tmp_path / "mlp_anchored.pt")
    checkpoint.anchor(src, 0.1, taken, overwrite=True)
    assert checkpoint.read(taken)["config"]["velocity_anchor_s"] == 0.1
