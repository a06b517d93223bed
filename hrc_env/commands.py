"""``chico-hrc bench env``: env steps/s against raw ``mj_step``/s of the same scene."""

from __future__ import annotations

import argparse
import json
import time

import numpy as np


_DEFAULT_MOTION = "procedural:span_light:0"
#: Vector steps per timed chunk of ``bench_vector_env`` (vector and loop chunks alternate).
_CHUNK = 10


def bench_env(steps: int = 2000, safety: str = "none", forecaster: str = "sesgcn",
              motion: str = "procedural:span_light:0", seed: int = 0, warmup: int = 50,
              sensor: dict | None = None, lost_frames: str = "restore") -> dict:
    """Time ``steps`` env steps at full speed (one core) and ``mj_step`` of the same model,
    after ``warmup`` untimed steps (first-call costs: kernel compilation, ONNX allocations);
    through ``sensor`` (:class:`hrc_env.sensor.SensorConfig` fields) if given, with the
    shield's ``lost_frames`` setting.

    Returns a dict of env steps/s, mj_step/s, physics-only env-equivalent steps/s and the
    per-stage breakdown in microseconds per env step.
    """
    import gymnasium as gym
    import mujoco
    import torch

    import hrc_env  # noqa: F401  registers the env

    from hrc_env.safety.shield import ShieldConfig

    torch.set_num_threads(1)
    extra = {"sensor": dict(sensor)} if sensor else {}
    if safety == "forecast":
        extra["shield"] = ShieldConfig(lost_frames=lost_frames)
    env = gym.make("CHICO-HRC-v0", safety=safety, forecaster=forecaster, motion=motion,
                   disable_env_checker=True, **extra)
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
        **({"sensor": dict(sensor), "lost_frames": lost_frames} if sensor else {}),
        "steps": done_steps,
        "resets": resets,
        "env_steps_per_s": done_steps / wall,
        "mj_step_per_s": n_phys / phys_wall,
        "physics_only_env_steps_per_s": steps / phys_wall,
        "substeps": core.config.substeps,
        "stage_us_per_step": {k: round(v, 1) for k, v in sorted(stages.items())},
    }


def bench_vector_env(num_envs: int, steps: int = 2000, safety: str = "none",
                     forecaster: str = "sesgcn", seed: int = 0, warmup: int = 50,
                     motion: str | None = None) -> dict:
    """Env steps/s of ``num_envs`` envs in the batched vector env
    (:class:`hrc_env.vector.ChicoHRCVectorEnv`) beside the same number of single envs stepped
    one after another in a loop, in the same process on one core, each for about ``steps`` env
    steps in all (after ``warmup`` untimed steps per env), timed in alternating chunks of 10
    steps per env so that a change in the machine's load falls on both.

    Both run the same episodes (seeds ``seed + i``, the same actions: a random speed command
    per env and step, so that the shield slows, stops and backs off as in training); the
    motions are the env's default procedural operators unless ``motion`` is given. Returns a
    dict with both rates and ``ratio`` (vector / loop).
    """
    import gymnasium as gym
    import torch

    import hrc_env  # noqa: F401  registers the env
    from hrc_env.vector import check_num_envs

    num_envs = check_num_envs(num_envs)
    torch.set_num_threads(1)
    kwargs = {"safety": safety, "forecaster": forecaster}
    if motion is not None:
        kwargs["motion"] = motion
    rounds = max(1, steps // num_envs)
    actions = np.random.default_rng(seed).uniform(-0.2, 1.0, (warmup + rounds, num_envs, 1))
    actions = actions.astype(np.float32)

    venv = gym.make_vec(hrc_env.ENV_ID, num_envs=num_envs,
                        vectorization_mode="vector_entry_point", **kwargs)
    envs = [gym.make(hrc_env.ENV_ID, disable_env_checker=True, **kwargs)
            for _ in range(num_envs)]
    venv.reset(seed=seed)
    done = np.zeros(num_envs, dtype=bool)
    for i, env in enumerate(envs):
        env.reset(seed=seed + i)

    def vector(k: int) -> None:
        venv.step(actions[k])

    def loop(k: int) -> None:
        for i, env in enumerate(envs):  # next-step autoreset, as the vector env
            if done[i]:
                env.reset()
                done[i] = False
            else:
                _, _, terminated, truncated, _ = env.step(actions[k, i])
                done[i] = terminated or truncated

    for k in range(warmup):
        vector(k)
        loop(k)
    # Alternate chunks of both, so that both see the same machine load.
    walls = {vector: 0.0, loop: 0.0}
    for start in range(warmup, warmup + rounds, _CHUNK):
        for run in (vector, loop):
            t0 = time.perf_counter()
            for k in range(start, min(start + _CHUNK, warmup + rounds)):
                run(k)
            walls[run] += time.perf_counter() - t0
    vector_wall, loop_wall = walls[vector], walls[loop]
    venv.close()
    for env in envs:
        env.close()
    total = rounds * num_envs
    return {
        "benchmark": "vector_env",
        "safety": safety,
        "forecaster": forecaster if safety == "forecast" else None,
        "num_envs": num_envs,
        "steps": total,
        "vector_env_steps_per_s": total / vector_wall,
        "loop_env_steps_per_s": total / loop_wall,
        "ratio": round(loop_wall / vector_wall, 3),
    }


def _bench_env_command(args: argparse.Namespace) -> int:
    from hrc_env.errors import ConfigError

    if args.steps < 1 or args.warmup < 0:
        raise ConfigError(f"--steps must be >= 1 and --warmup >= 0, got {args.steps}, "
                          f"{args.warmup}")
    from hrc_env.config import field_words

    sensor = field_words(args.sensor, "--sensor")
    if args.num_envs is not None:
        if sensor:
            raise ConfigError("--sensor times one env; leave out --num-envs")
        if args.num_envs < 1:
            raise ConfigError(f"--num-envs must be >= 1 (the number of envs stepped together), "
                              f"got {args.num_envs}")
        motion = None if args.motion == _DEFAULT_MOTION else args.motion
        print(json.dumps(bench_vector_env(args.num_envs, args.steps, args.safety,
                                          args.forecaster, args.seed, args.warmup, motion)))
        return 0
    safeties = ["none", args.safety] if args.safety != "none" else ["none"]
    baseline = None
    for safety in safeties:
        result = bench_env(args.steps, safety, args.forecaster, args.motion, args.seed,
                           args.warmup, sensor, args.lost_frames)
        if baseline is None:
            baseline = result["env_steps_per_s"]
        result["ratio_to_none"] = round(result["env_steps_per_s"] / baseline, 3)
        print(json.dumps(result))
    return 0


def register(groups) -> None:
    """Add ``bench env``."""
    from hrc_env.config import SAFETY_MODES

    p = groups["bench"].add_parser(
        "env", help="env steps/s and raw mj_step/s (one JSON line per safety mode)",
        description="Benchmark CHICO-HRC-v0 on one core. With --safety other than none, the "
                    "safety='none' baseline is run first in the same process.",
    )
    p.add_argument("--steps", type=int, default=2000, help="env steps to time (default 2000)")
    p.add_argument("--safety", default="none", choices=list(SAFETY_MODES),
                   help="safety layer to benchmark (default none)")
    p.add_argument("--forecaster", default="sesgcn",
                   help="forecaster for --safety forecast: a name of forecaster.registry or a "
                        "checkpoint path (default sesgcn)")
    p.add_argument("--motion", default=_DEFAULT_MOTION,
                   help=f"operator motion spec (default {_DEFAULT_MOTION}; with --num-envs: the "
                        f"env's own procedural operators unless given)")
    p.add_argument("--seed", type=int, default=0, help="reset seed (default 0)")
    p.add_argument("--warmup", type=int, default=50,
                   help="untimed steps first (kernel compilation, ONNX allocations; default 50)")
    p.add_argument("--num-envs", type=int, default=None,
                   help="time the batched vector env of N envs (hrc_env.vector) beside N single "
                        "envs stepped in a loop, in the same run; prints both rates and the ratio")
    p.add_argument("--sensor", nargs="+", metavar="FIELD=VALUE",
                   help="see the operator through this sensor (hrc_env.sensor.SensorConfig "
                        "fields, e.g. dropout=0.3 occlusion=0.3), in both runs")
    p.add_argument("--lost-frames", default="restore", choices=["restore", "hold"],
                   help="with --safety forecast and --sensor: the shield's ShieldConfig."
                        "lost_frames (default restore)")
    p.set_defaults(func=_bench_env_command)
