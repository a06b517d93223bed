"""Latency of one forecast: eager torch vs the exported (folded) paths, on one CPU thread."""

from __future__ import annotations

import os
import platform
import time

import numpy as np

BATCHES = (1, 64)


def _median_us(fn, repeats: int, warmup: int = 10) -> float:
    for _ in range(warmup):
        fn()
    times = np.empty(repeats)
    for i in range(repeats):
        start = time.perf_counter()
        fn()
        times[i] = time.perf_counter() - start
    return float(np.median(times) * 1e6)


def benchmark(checkpoint: str | None = None, repeats: int = 200, seed: int = 0) -> dict:
    """Median ``predict`` latency (microseconds, world-frame input, normalisation included) for
    batch 1 and 64: eager torch, and on the folded model the compiled function (the default
    path of graph forecasters), ONNX Runtime and numpy; each path's speed-up
    over eager in the same run; ONNX Runtime on body-frame input (the network alone, no
    normalisation); plus the largest output difference from eager (metres)."""
    import torch

    from forecaster import checkpoint as ckpt_io
    from forecaster.export import FastForecaster, fold
    from forecaster.models import GCNForecasterNet, GraphForecaster
    from forecaster.pretrained import shipped_path

    torch.set_num_threads(1)
    path = checkpoint or str(shipped_path())
    net = ckpt_io.load_net(path)
    paths = {"eager_torch": GraphForecaster(net)}
    folded = fold(net)
    if isinstance(net, GCNForecasterNet):
        paths["compiled"] = FastForecaster(folded, backend="compiled")
    paths["onnxruntime"] = FastForecaster(folded, backend="onnx", threads=1)
    paths["numpy"] = FastForecaster(folded, backend="numpy")
    rng = np.random.default_rng(seed)
    result = {"checkpoint": str(path), "threads": 1, "repeats": repeats,
              "cpu": platform.processor() or platform.machine(), "cores": os.cpu_count(),
              "latency_us": {}, "speedup_vs_eager": {}, "max_abs_diff_m": {}}
    for b in BATCHES:
        pose = rng.normal(scale=0.3, size=(b, 1, 15, 3)) + np.array([0.4, -0.6, 1.0])
        past = pose + np.cumsum(rng.normal(scale=0.01, size=(b, 10, 15, 3)), axis=1)
        reference = paths["eager_torch"].predict(past)
        for name, model in paths.items():
            result["latency_us"][f"{name}_batch{b}"] = round(
                _median_us(lambda m=model: m.predict(past), repeats), 1)
            if name != "eager_torch":
                diff = float(np.abs(model.predict(past) - reference).max())
                key = f"{name}_batch{b}"
                result["max_abs_diff_m"][key] = diff
        body = past.astype(np.float32)  # any float32 array of the right shape times the network
        result["latency_us"][f"onnxruntime_network_only_batch{b}"] = round(
            _median_us(lambda x=body: paths["onnxruntime"].predict_body(x), repeats), 1)
    eager = {b: result["latency_us"][f"eager_torch_batch{b}"] for b in BATCHES}
    for key, value in result["latency_us"].items():
        if not key.startswith("eager_torch"):
            batch = int(key.rsplit("batch", 1)[1])
            result["speedup_vs_eager"][key] = round(eager[batch] / value, 2)
    return result
