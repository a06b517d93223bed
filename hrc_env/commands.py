"""``chico-hrc bench env``: env steps/s against raw ``mj_step``/s of the same scene."""

from __future__ import annotations

import argparse
import json
import time

import numpy as np


def bench_env(steps: int = 2000, safety: str = "none", forecaster: str = "sesgcn",
              motion: str = "procedural:span_light:0", seed: int = 0, warmup: int = 50) -> dict:
    """Time ``steps`` env steps at full speed (one core) and ``mj_step`` of the same model,
    after ``warmup`` untimed steps (first-call costs: kernel compilation, ONNX allocations).

    Returns a dict of env steps/s, mj_step/s, physics-only env-equivalent steps/s and the
    per-stage breakdown in microseconds per env step.
    """
    import gymnasium as gym
    import mujoco
    import torch

    import hrc_env  # noqa: F401  registers the env

    torch.set_num_threads(1)
    env = gym.make("CHICO-HRC-v0", safety=safety, forecaster=forecaster, motion=motion,
                   disable_env_checker=True)
    core = env.unwrapped
    core.clock.enabled = True
    action = np.ones(1, dtype=np.float32)
    obs, info = env.reset(seed=seed)
    for _ in range(warmup):
        env.step(action)
    obs, info = env.reset(seed=seed)
    done_steps, resets = 0, 0
    core.clock.reset()
    t0 = time.perf_counter()
    while done_steps < steps:
        obs, _, terminated, truncated, info = env.step(action)
        done_steps += 1
        if terminated or truncated:
            env.reset()
            resets += 1
    wall = time.perf_counter() - t0
    stages = core.clock.per_step_us(done_steps)
    # Raw physics of the same model and data, same number of substeps.
    model, data = core.scene.model, core.scene.data
    n_phys = steps * core.config.substeps
    t1 = time.perf_counter()
    for _ in range(n_phys):
        mujoco.mj_step(model, data)
    phys_wall = time.perf_counter() - t1
    env.close()
    return {
        "benchmark": "env",
        "safety": safety,
        "forecaster": forecaster if safety == "forecast" else None,
        "steps": done_steps,
        "resets": resets,
        "env_steps_per_s": done_steps / wall,
        "mj_step_per_s": n_phys / phys_wall,
        "physics_only_env_steps_per_s": steps / phys_wall,
        "substeps": core.config.substeps,
        "stage_us_per_step": {k: round(v, 1) for k, v in sorted(stages.items())},
    }


def _bench_env_command(args: argparse.Namespace) -> int:
    from hrc_env.errors import ConfigError

    if args.steps < 1 or args.warmup < 0:
        raise ConfigError(f"--steps must be >= 1 and --warmup >= 0, got {args.steps}, "
                          f"{args.warmup}")
    safeties = ["none", args.safety] if args.safety != "none" else ["none"]
    baseline = None
    for safety in safeties:
        result = bench_env(args.steps, safety, args.forecaster, args.motion, args.seed,
                           args.warmup)
        if baseline is None:
            baseline = result["env_steps_per_s"]
        result["ratio_to_none"] = round(result["env_steps_per_s"] / baseline, 3)
        print(json.dumps(result))
    return 0


def register(groups) -> None:
    """Add ``bench env``."""
    p = groups["bench"].add_parser(
        "env", help="env steps/s and raw mj_step/s (one JSON line per safety mode)",
        description="Benchmark CHICO-HRC-v0 on one core. With --safety other than none, the "
                    "safety='none' baseline is run first in the same process.",
    )
    p.add_argument("--steps", type=int, default=2000, help="env steps to time (default 2000)")
    p.add_argument("--safety", default="none", choices=["none", "ssm", "forecast"],
                   help="safety layer to benchmark (default none)")
    p.add_argument("--forecaster", default="sesgcn",
                   help="forecaster for --safety forecast: a name of forecaster.registry or a "
                        "checkpoint path (default sesgcn)")
    p.add_argument("--motion", default="procedural:span_light:0",
                   help="operator motion spec (default procedural:span_light:0)")
    p.add_argument("--seed", type=int, default=0, help="reset seed (default 0)")
    p.add_argument("--warmup", type=int, default=50,
                   help="untimed steps first (kernel compilation, ONNX allocations; default 50)")
    p.set_defaults(func=_bench_env_command)
