"""The folded fast paths (compiled, ONNX Runtime and numpy) reproduce the eager model."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from forecaster.export import FastForecaster, fold, graph_matrix
from forecaster.models import GCNConfig, GCNForecasterNet, GraphForecaster, teacher_masks

torch.set_num_threads(1)


def _net(arch: str, offsets: bool = True) -> GCNForecasterNet:
    torch.manual_seed(3)
    net = GCNForecasterNet(GCNConfig.for_arch(arch, predict_offsets=offsets))
    g = torch.Generator().manual_seed(0)
    with torch.no_grad():  # statistics and slopes as after training
        for m in net.modules():
            if isinstance(m, torch.nn.BatchNorm2d):
                m.running_mean.copy_(torch.rand(m.num_features, generator=g) * 200 - 100)
                m.running_var.copy_(torch.rand(m.num_features, generator=g) * 1e3 + 10)
                m.weight.uniform_(0.5, 1.5)
                m.bias.uniform_(-0.2, 0.2)
            if isinstance(m, torch.nn.PReLU):
                m.weight.uniform_(0.05, 0.4)
    net.set_masks(teacher_masks(net, threshold=0.12))
    assert net.sparse
    return net.eval()


def _past(b: int) -> np.ndarray:
    rng = np.random.default_rng(b)
    pose = rng.normal(scale=0.3, size=(b, 1, 15, 3)) + np.array([0.5, -0.4, 1.0])
    return pose + np.cumsum(rng.normal(scale=0.01, size=(b, 10, 15, 3)), axis=1)


@pytest.mark.parametrize("backend", ["compiled", "onnx", "numpy"])
@pytest.mark.parametrize("arch, offsets", [("sesgcn", True), ("sesgcn", False), ("sts", True)])
def test_fast_path_matches_eager_to_1e5(arch, offsets, backend):
    net = _net(arch, offsets)
    eager = GraphForecaster(net)
    fast = FastForecaster(fold(net), backend=backend)
    for b in (1, 64):
        past = _past(b)
        np.testing.assert_allclose(fast.predict(past), eager.predict(past), atol=1e-5, rtol=0)


def test_graph_matrix_is_the_two_einsums():
    net = _net("sesgcn")
    graph = net.blocks[1].graph
    x = torch.randn(2, 4, 10, 15)
    t, a = graph.effective()
    m = torch.from_numpy(graph_matrix(t.detach().numpy(), a.detach().numpy()))
    expect = graph(x)
    got = (x.reshape(2, 4, 150) @ m).reshape(2, 4, 10, 15)
    torch.testing.assert_close(got, expect, atol=1e-4, rtol=1e-5)


@pytest.mark.parametrize("backend", ["compiled", "onnx", "numpy"])
@pytest.mark.parametrize("arch", ["sesgcn", "sts"])
def test_fully_masked_layers_are_folded_to_constants(arch, backend):
    net = _net(arch)
    graphs = net.graphs()
    with torch.no_grad():  # the teacher's decay can empty whole layers: mask them out entirely
        graphs[2].temporal_mask.zero_()
        graphs[-1].spatial_mask.zero_()
    folded = fold(net)
    assert [b.graph_is_zero for b in folded.blocks].count(True) == 2
    fast = FastForecaster(folded, backend=backend)
    past = _past(4)
    np.testing.assert_allclose(fast.predict(past), GraphForecaster(net).predict(past),
                               atol=1e-5, rtol=0)


@pytest.mark.parametrize("backend", ["compiled", "onnx"])
def test_world_frame_paths_match_numpy_glue_including_degenerate_poses(backend):
    """The ONNX graph's and the compiled function's own body-frame normalisation equal the
    numpy one of layout.py, also for a pose whose left and right joints coincide (the world
    axes are kept)."""
    net = _net("sesgcn")
    onnx_path = FastForecaster(fold(net), backend=backend)
    eager = GraphForecaster(net)
    past = _past(3)
    past[1] = past[1, :, :1]  # every joint on the pelvis: no left/right direction
    np.testing.assert_allclose(onnx_path.predict(past), eager.predict(past), atol=1e-5, rtol=0)
    body = past.astype(np.float32) - past[:, -1:, :1].astype(np.float32)
    np.testing.assert_allclose(onnx_path.predict_body(body),
                               FastForecaster(fold(net), backend="numpy").predict_body(body),
                               atol=1e-5, rtol=0)


def test_backends_are_chosen_by_model_and_named_in_errors():
    from forecaster.errors import ForecasterError
    from forecaster.mlp import DCTMLPNet

    assert FastForecaster(fold(_net("sesgcn"))).backend == "compiled"
    mlp = fold(DCTMLPNet().eval())
    assert FastForecaster(mlp).backend == "onnx"
    with pytest.raises(ForecasterError, match="compiled backend runs graph forecasters only"):
        FastForecaster(mlp, backend="compiled")
    with pytest.raises(ForecasterError, match="unknown backend 'tvm'"):
        FastForecaster(fold(_net("sesgcn")), backend="tvm")


def test_compiled_shipped_student_matches_onnx_and_pickles():
    """The shipped student (two fully masked layers) on the compiled path, also after a round
    trip through pickle (as vector-env workers receive it)."""
    import pickle

    import forecaster

    shipped = forecaster.load_pretrained()
    past = _past(5)
    onnx_path = FastForecaster(shipped.folded, backend="onnx")
    np.testing.assert_allclose(shipped.predict(past), onnx_path.predict(past), atol=1e-5, rtol=0)
    again = pickle.loads(pickle.dumps(shipped))
    np.testing.assert_array_equal(again.predict(past), shipped.predict(past))


def test_compiled_path_runs_scipy_blas_on_one_thread():
    """Side-by-side processes (eval workers) slowed several-fold when OpenBLAS ran the compiled
    path's products on every core; building the path limits the library numba calls."""
    from threadpoolctl import ThreadpoolController

    from forecaster.compiled import one_blas_thread

    files = one_blas_thread()  # which libraries it limits
    libs = [lib for lib in ThreadpoolController().lib_controllers if lib.filepath in files]
    assert libs
    for lib in libs:
        lib.set_num_threads(2)
    FastForecaster(fold(_net("sesgcn")), backend="compiled")
    assert all(lib.get_num_threads() == 1 for lib in libs)
