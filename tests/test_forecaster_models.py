"""SeS-GCN / STS-GCN architecture, the body-frame invariance, masks and input validation."""

from __future__ import annotations

import numpy as np
import pytest
import torch

import forecaster
from forecaster import ForecasterError
from forecaster.models import (
    GCNConfig,
    GCNForecasterNet,
    GraphForecaster,
    count_nonzero,
    count_parameters,
    teacher_masks,
)

torch.set_num_threads(1)


def _clip(n: int = 4, seed: int = 0) -> np.ndarray:
    """(n, 10, 15, 3) plausible standing poses with some motion, in metres."""
    rng = np.random.default_rng(seed)
    base = rng.normal(scale=0.25, size=(15, 3)) + np.array([0.0, 0.0, 1.0])
    base[[1, 4], 1] = [-0.1, 0.1]  # right hip at -y, left hip at +y: facing +x
    base[[9, 12], 1] = [-0.2, 0.2]
    t = np.arange(10)[:, None, None] / 25.0
    vel = rng.normal(scale=0.3, size=(n, 1, 15, 3))
    return base + vel * t[None] + rng.normal(scale=0.01, size=(n, 10, 15, 3))


def _trained_like(net: GCNForecasterNet, seed: int = 0) -> GCNForecasterNet:
    """Give BatchNorm statistics and PReLU slopes non-default values (as training would)."""
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for m in net.modules():
            if isinstance(m, torch.nn.BatchNorm2d):
                m.running_mean.copy_(torch.rand(m.num_features, generator=g) - 0.5)
                m.running_var.copy_(torch.rand(m.num_features, generator=g) + 0.5)
            if isinstance(m, torch.nn.PReLU):
                m.weight.fill_(0.2)
    return net.eval()


def test_sesgcn_parameter_count_matches_official_chico_model():
    net = GCNForecasterNet(GCNConfig.for_arch("sesgcn"))
    # FACTS.md: the official CHICO 10 -> 25 model has 53,591 (53.6k) parameters.
    assert abs(count_parameters(net) - 53_600) <= 0.02 * 53_600
    assert len(net.blocks) == 5
    assert [b.graph.spatial.shape for b in net.blocks] == [torch.Size([10, 15, 15])] * 5
    assert [b.graph.temporal.shape for b in net.blocks] == [torch.Size([15, 10, 10])] * 5


def test_sts_is_the_smaller_four_layer_ablation():
    net = GCNForecasterNet(GCNConfig.for_arch("sts"))
    assert len(net.blocks) == 4
    assert [b.mix[0].out_channels for b in net.blocks] == [64, 32, 64, 3]
    assert count_parameters(net) < count_parameters(GCNForecasterNet())


def test_teacher_masks_keep_exactly_the_weights_above_the_threshold():
    """SeS-GCN's rule, for the temporal and the spatial matrix of every layer alike:
    ``1[|tanh(W)| > threshold]``, with weights on both sides of it in each."""
    torch.manual_seed(0)
    net = GCNForecasterNet()
    with torch.no_grad():
        for graph in net.graphs():
            for w in (graph.temporal, graph.spatial):
                w.uniform_(-0.08, 0.08)
    for threshold in (0.03, 0.05):
        for graph, (mt, ms) in zip(net.graphs(), teacher_masks(net, threshold=threshold)):
            for w, mask in ((graph.temporal, mt), (graph.spatial, ms)):
                expected = (torch.tanh(w).abs() > threshold).float()
                assert torch.equal(mask, expected)
                assert 0 < int(mask.sum()) < mask.numel()


def test_masks_zero_the_masked_entries_exactly():
    torch.manual_seed(0)
    net = GCNForecasterNet()
    masks = teacher_masks(net, threshold=0.1)
    net.set_masks(masks)
    for graph, (mt, ms) in zip(net.graphs(), masks):
        t, a = graph.effective()
        assert torch.all(t[mt == 0] == 0) and torch.all(a[ms == 0] == 0)
        assert torch.equal(t[mt == 1], graph.temporal[mt == 1])
    zeros = sum(int((mt == 0).sum() + (ms == 0).sum()) for mt, ms in masks)
    assert zeros > 0 and count_nonzero(net) == count_parameters(net) - zeros
    assert net.sparse
    # Masked entries get no gradient, so they stay zero while training.
    out = net(torch.from_numpy(_clip().astype(np.float32)))
    out.sum().backward()
    for graph, (mt, ms) in zip(net.graphs(), masks):
        assert torch.all(graph.temporal.grad[mt == 0] == 0)


@pytest.mark.parametrize("name", ["sesgcn", "sts"])
def test_forecast_moves_with_the_operator(name):
    """Translating and rotating (about z) the observed clip moves the forecast the same way."""
    torch.manual_seed(1)
    model = GraphForecaster(_trained_like(GCNForecasterNet(GCNConfig.for_arch(name))))
    past = _clip()
    yaw = 1.1
    rot = np.array([[np.cos(yaw), -np.sin(yaw), 0], [np.sin(yaw), np.cos(yaw), 0], [0, 0, 1]])
    shift = np.array([2.0, -1.5, 0.3])
    moved = model.predict(past @ rot.T + shift)
    expected = model.predict(past) @ rot.T + shift
    assert moved.shape == (4, 25, 15, 3)
    np.testing.assert_allclose(moved, expected, atol=1e-5)
    # ...and the forecast is not simply the input (the network does something).
    assert np.abs(model.predict(past) - past[:, -1:]).max() > 1e-3


@pytest.mark.parametrize("name", forecaster.NAMES)
def test_every_model_has_the_same_interface(name):
    model = forecaster.make(name)
    out = model.predict(_clip(2))
    assert isinstance(out, np.ndarray) and out.shape == (2, 25, 15, 3)
    assert np.all(np.isfinite(out))


@pytest.mark.parametrize("bad, words", [
    (np.zeros((10, 15, 3)), "shape (B, 10, 15, 3)"),
    (np.zeros((1, 9, 15, 3)), "got (1, 9, 15, 3)"),
    (np.zeros((1, 10, 17, 3)), "15 joints"),
    (np.zeros((0, 10, 15, 3)), "B >= 1"),
    ("poses", "numeric"),
])
@pytest.mark.parametrize("name", ["sesgcn", "const_velocity"])
def test_bad_input_gets_a_clear_error(name, bad, words):
    with pytest.raises(ForecasterError, match=None) as info:
        forecaster.make(name).predict(bad)
    assert words in str(info.value)


def test_nan_input_names_window_frame_and_joint():
    past = _clip(2)
    past[1, 3, 11, 0] = np.nan
    with pytest.raises(ForecasterError, match="window 1, frame 3, joint 11"):
        forecaster.make("sesgcn").predict(past)


def test_unknown_name_lists_the_choices():
    with pytest.raises(ForecasterError, match="'const_velocity'.*'zero_velocity'"):
        forecaster.make("lstm")


def test_baselines_are_exact_on_their_own_motion():
    past = _clip(3)
    zv = forecaster.make("zero_velocity").predict(past)
    np.testing.assert_array_equal(zv, np.repeat(past[:, -1:], 25, axis=1))
    # A joint moving at constant velocity is extrapolated exactly.
    t = np.arange(35, dtype=float)
    line = np.zeros((1, 35, 15, 3))
    line[..., 0] = 0.01 * t[None, :, None]
    cv = forecaster.make("const_velocity").predict(line[:, :10])
    np.testing.assert_allclose(cv, line[:, 10:], atol=1e-12)


def _line_windows(n: int = 40, seed: int = 0):
    """Windows of operators moving every joint at their own constant velocity (with rotation
    of the heading left fixed), and a mask with joint 3 never recorded."""
    from forecaster.data import ClipInfo, Windows

    rng = np.random.default_rng(seed)
    base = _clip(n, seed)[:, :1]  # (n, 1, 15, 3)
    vel = rng.normal(scale=0.02, size=(n, 1, 15, 3))
    vel[..., [1, 4, 9, 12], 1] = vel[..., [1, 4, 9, 12], 1].mean(axis=-1, keepdims=True)
    t = np.arange(35, dtype=float)[None, :, None, None]
    seq = base + vel * t
    mask = np.ones((n, 25, 15), bool)
    mask[:, :, 3] = False
    seq[:, 10:, 3] = 99.0  # garbage where unrecorded: must not train the fit
    return Windows(seq[:, :10], seq[:, 10:], mask, np.zeros(n, np.int64),
                   (ClipInfo("synthetic:lines", "synthetic", ""),))


def test_linear_baseline_fits_linear_motion_and_ignores_unrecorded_joints():
    from forecaster.baselines import LinearRegression

    w = _line_windows()
    model = LinearRegression(ridge=1e-9).fit(w)
    pred = model.predict(w.past)
    recorded = np.ones(15, bool)
    recorded[3] = False
    np.testing.assert_allclose(pred[:, :, recorded], w.future[:, :, recorded], atol=1e-4)
    # joint 3 was never recorded: it keeps its last observed position instead of learning 99 m
    np.testing.assert_allclose(pred[:, :, 3], np.repeat(w.past[:, -1:, 3], 25, axis=1), atol=1e-6)
    assert model.parameters == (10 * 15 * 3 + 1) * 25 * 15 * 3


def test_linear_baseline_refuses_bad_use():
    from forecaster.baselines import LinearRegression

    with pytest.raises(ForecasterError, match="not fitted yet"):
        LinearRegression().predict(_clip(1))
    for ridge in (-1.0, float("nan")):
        with pytest.raises(ForecasterError, match="ridge penalty must be >= 0"):
            LinearRegression(ridge=ridge)
    with pytest.raises(ForecasterError, match="zero windows"):
        LinearRegression().fit(_line_windows().select(np.zeros(0, np.int64)))
