"""Where the vector env's time goes: cProfile of N batched envs beside N single envs, and the
forecaster's cost per history at growing batch sizes; prints JSON lines.

    python scripts/profile_vector_env.py [--num-envs 16] [--steps 40] [--top 25]

One process, one torch/ONNX thread. Both runs use the same seeds and speed commands (random in
[-0.2, 1]) after 20 warm-up steps. The profile lines give, per function, the cumulative seconds
in the vector env and in the loop of single envs (``docs/results/vector_env.md``).
"""

from __future__ import annotations

import argparse
import cProfile
import json
import pstats
import time

import gymnasium as gym
import numpy as np
import torch

import hrc_env

#: Functions whose cumulative time the report compares (substring of "file:function").
WATCH = ("onnxruntime_pybind11_state", "mj_step", "check_batch", "detect_many",
         "measure_separations", "sample", "_closest_pairs_kernel", "_observation", "follow",
         "merge_infos")


def _profile(run) -> tuple[dict[str, float], float]:
    prof = cProfile.Profile()
    prof.enable()
    run()
    prof.disable()
    stats = pstats.Stats(prof)
    out: dict[str, float] = {}
    for (path, _, name), row in stats.stats.items():
        key = f"{path.rsplit('/', 1)[-1]}:{name}"
        out[key] = out.get(key, 0.0) + row[3]
    return out, stats.total_tt


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--num-envs", type=int, default=16)
    parser.add_argument("--steps", type=int, default=40, help="profiled steps per env")
    parser.add_argument("--top", type=int, default=25)
    args = parser.parse_args()
    torch.set_num_threads(1)
    n = args.num_envs
    venv = gym.make_vec(hrc_env.ENV_ID, num_envs=n, vectorization_mode="vector_entry_point",
                        safety="forecast")
    envs = [gym.make(hrc_env.ENV_ID, safety="forecast", disable_env_checker=True)
            for _ in range(n)]
    venv.reset(seed=0)
    for i, env in enumerate(envs):
        env.reset(seed=i)
    actions = np.random.default_rng(0).uniform(-0.2, 1.0, (20 + args.steps, n, 1))
    actions = actions.astype(np.float32)
    for k in range(20):
        venv.step(actions[k])
        for i, env in enumerate(envs):
            env.step(actions[k, i])
    steps = range(20, 20 + args.steps)
    vec, vec_total = _profile(lambda: [venv.step(actions[k]) for k in steps])
    loop, loop_total = _profile(lambda: [[env.step(actions[k, i]) for i, env in enumerate(envs)]
                                         for k in steps])
    print(json.dumps({"num_envs": n, "steps_per_env": args.steps, "vector_s": round(vec_total, 3),
                      "loop_s": round(loop_total, 3),
                      "ratio": round(loop_total / vec_total, 3)}))
    for key in sorted(set(vec) | set(loop), key=lambda k: -max(vec.get(k, 0), loop.get(k, 0))):
        if any(w in key for w in WATCH):
            print(json.dumps({"function": key, "vector_cum_s": round(vec.get(key, 0.0), 3),
                              "loop_cum_s": round(loop.get(key, 0.0), 3)}))
    model = envs[0].unwrapped.safety.forecaster
    past = np.stack([envs[0].unwrapped.operator_past()] * n)
    for batch in sorted({1, 2, 4, 8, n}):
        t0 = time.perf_counter()
        for _ in range(100):
            model.predict(past[:batch])
        per = (time.perf_counter() - t0) / 100 / batch
        print(json.dumps({"forecast_batch": batch, "us_per_history": round(1e6 * per, 1)}))


if __name__ == "__main__":
    main()
