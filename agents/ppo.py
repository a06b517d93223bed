"""PPO training on CHICO-HRC-v0 with Stable-Baselines3, as a library (no custom PPO).

``train(TrainConfig(out="runs/ppo"))`` builds the vectorised env (for several envs
:class:`agents.vec_env.BatchedVecEnv`, which steps them as one batch in this process; SB3's
SubprocVecEnv or DummyVecEnv on request), wraps it in VecNormalize, trains with checkpoints,
periodic validation and per-episode safety metrics, and writes a policy folder that
:func:`agents.policy.load_policy` restores in one call. Hyperparameters come from an
rl-baselines3-zoo style YAML file (``agents/hyperparams/ppo.yml``), so the zoo trains the same
setup. The run folder::

    OUT/model.zip, spaces.npz, vecnormalize.npz, policy.json   the final policy (agents.policy)
    OUT/checkpoints/ppo_N_steps.zip (+ ppo_vecnormalize_N_steps.npz)   for --resume
    OUT/monitor/*.monitor.csv    one row per episode: reward, length, cost, collisions, ...
    OUT/logs/progress.csv, OUT/logs/events.*   SB3 logger (CSV and TensorBoard; a resume
                                 from step N logs into OUT/logs_resume_N)
    OUT/eval/evaluations.npz     EvalCallback results on validation operators
    OUT/train_config.json, OUT/train_summary.json   settings and measured speed
"""

from __future__ import annotations

import functools
import importlib
import inspect
import json
import math
import os
import re
import time
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field, replace
from importlib import resources
from pathlib import Path
from typing import Any

import yaml

from agents.lagrange import LagrangeConfig, load_lagrange_state
from agents.policy import (
    POLICY_CLASSES,
    PolicyError,
    PolicyMetadata,
    build_normalizer,
    check_ppo_archive,
    encode_kwargs,
    load_ppo,
    read_normalizer,
    save_normalizer,
    save_policy,
)
from agents.wrappers import MONITOR_KEYWORDS, CostPenalty, ProceduralSplit
from hrc_env import ENV_ID
from hrc_env.config import NESTED_CONFIGS, RewardConfig, as_config, nested_config_class
from hrc_env.errors import ConfigError, choices

VEC_ENVS = ("auto", "batched", "sharded", "subproc", "dummy")
#: Keys of a zoo hyperparameter entry that are not PPO constructor arguments.
ZOO_KEYS = ("policy", "n_timesteps", "n_envs", "normalize", "env_kwargs", "env_wrapper",
            "monitor_kwargs")
CHECKPOINT_PREFIX = "ppo"
LAGRANGE_FILE = "lagrange.json"


def default_hyperparams_path() -> Path:
    """The shipped ``agents/hyperparams/ppo.yml``."""
    return Path(str(resources.files("agents") / "hyperparams" / "ppo.yml"))


@dataclass
class TrainConfig:
    """Settings of one training run (``chico-hrc train ppo`` flags map onto these fields)."""

    out: str
    """Run folder; the final policy is written into it."""
    timesteps: int | None = None
    """Total env steps; None: the YAML's ``n_timesteps``."""
    n_envs: int | None = None
    """Parallel envs; None: the YAML's ``n_envs``."""
    cost_weight: float | None = None
    """Weight of ``info["cost"]`` in the reward; None: the YAML's CostPenalty weight."""
    seed: int = 0
    """Seed of PPO and of the training envs' resets (operators come from the train split):
    env i of a run starts from reset seed ``seed * n_envs + i`` (:func:`env_seeds`), so runs
    of seeds 0, 1, 2 draw disjoint operator streams."""
    config: str | None = None
    """rl-baselines3-zoo YAML file; None: :func:`default_hyperparams_path`."""
    resume: bool = False
    """Continue from the newest checkpoint in ``out/checkpoints`` up to ``timesteps``."""
    lagrangian: bool = False
    """Learn the cost weight as a Lagrange multiplier (PPO-Lagrangian) instead of fixing it."""
    lagrange: LagrangeConfig = field(default_factory=LagrangeConfig)
    """Cost limit and multiplier settings for ``lagrangian``."""
    checkpoint_freq: int = 20_000
    """Env steps (all envs together) between checkpoints."""
    eval_freq: int = 50_000
    """Env steps between validation runs; 0 disables them."""
    eval_episodes: int = 2
    """Validation episodes per evaluation."""
    episode_steps: int | None = None
    """Episode length in env steps; None: the registered 1500 (60 s)."""
    motion: tuple[str, ...] | None = None
    """Operator motion specs to train on; None: procedural operators of the train seed split."""
    forecaster: str | None = None
    """Forecaster of the env; None: the YAML's env_kwargs (sesgcn)."""
    shield: bool = True
    """Keep the forecast shield on while training and acting (shielded RL). False: the
    forecast is only observed (a shield that never intervenes) and the policy alone sets the
    speed."""
    shield_config: dict[str, Any] | None = None
    """Fields of the shield's ``ShieldConfig`` while training and acting, e.g.
    ``{"forecaster": "const_velocity", "margins": "clearance", "alpha": 0.05}`` (the shield
    validation chose, under the env's SeS-GCN observation); None: the env's default shield."""
    cost_moving_only: bool = False
    """Charge contacts only while the robot moves (``RewardConfig.cost_moving_only``)."""
    initial_action: float | None = None
    """Start the policy's mean action here (the action head's bias; its weights are near zero
    at initialisation) instead of 0, which with the default ``action_mode="reverse"`` is a
    stop. 1.0 starts from full speed, where the scripted controllers run (the shield then does
    the yielding), so PPO explores around a working policy. None: SB3's 0."""
    vec_env: str = "auto"
    """"batched" (:class:`agents.vec_env.BatchedVecEnv`: all envs in one process, their shield
    checks and forecasts batched), "sharded" (:class:`agents.vec_env.ShardedVecEnv`: one
    batched shard per CPU core, in worker processes), "subproc", "dummy", or "auto" (batched
    for more than one env, dummy for one)."""
    progress_bar: bool = True
    """Show SB3's tqdm/rich progress bar."""
    torch_threads: int = 1
    """Torch threads per process (1 is fastest for small MLPs on CPU)."""
    update_threads: int | None = None
    """Torch threads of the trainer process during each PPO update (back to ``torch_threads``
    for collection); None: ``torch_threads``. The envs wait during an update, so a run alone
    on a machine can give it every core: 2 on the 2-core VM made the update 1.65x faster
    (docs/results/vector_env.md). Runs side by side should keep 1."""
    verbose: int = 0
    """SB3 verbosity (1 also prints the logger table)."""

    def __post_init__(self) -> None:
        if self.vec_env not in VEC_ENVS:
            raise ConfigError(f"unknown vec_env {self.vec_env!r}; valid: {choices(VEC_ENVS)}")
        for name in ("timesteps", "n_envs", "episode_steps"):
            value = getattr(self, name)
            if value is not None and not (isinstance(value, int) and value >= 1):
                raise ConfigError(f"{name} must be a positive integer, got {value!r}")
        if self.cost_weight is not None and not (math.isfinite(self.cost_weight)
                                                 and self.cost_weight >= 0):
            raise ConfigError(f"cost_weight must be a finite number >= 0, got {self.cost_weight!r}")
        if self.initial_action is not None and not (math.isfinite(self.initial_action)
                                                    and -1.0 <= self.initial_action <= 1.0):
            raise ConfigError(f"initial_action must be a number in [-1, 1], got "
                              f"{self.initial_action!r}")
        for name in ("torch_threads", "update_threads"):
            value = getattr(self, name)
            if value is not None and not (isinstance(value, int) and not isinstance(value, bool)
                                          and value >= 1):
                raise ConfigError(f"{name} must be a positive integer, got {value!r}")
        if self.checkpoint_freq < 1 or self.eval_freq < 0 or self.eval_episodes < 1:
            raise ConfigError("checkpoint_freq and eval_episodes must be >= 1, eval_freq >= 0")
        if self.shield_config is not None:
            if not self.shield:
                raise ConfigError("shield_config sets the shield, but shield=False switches it "
                                  "off; give one of them")
            shield_config_from(self.shield_config)  # unknown fields and bad values fail here


@dataclass(frozen=True)
class Hyperparams:
    """One entry of a zoo hyperparameter file, split into what the trainer does with it."""

    policy: str
    n_timesteps: int
    n_envs: int
    normalize: dict[str, Any] | None
    env_kwargs: dict[str, Any]
    env_wrapper: tuple[tuple[str, dict[str, Any]], ...]
    ppo_kwargs: dict[str, Any]


def env_seeds(seed: int, n_envs: int) -> list[int]:
    """First reset seeds of the ``n_envs`` training envs of the run with ``seed``: ``seed *
    n_envs + i``, disjoint between the runs of different seeds (with the same ``n_envs``)."""
    return [seed * n_envs + i for i in range(n_envs)]


def load_hyperparams(path: str | Path | None = None, env_id: str = ENV_ID) -> Hyperparams:
    """Read the ``env_id`` entry of a zoo-format YAML file and check its PPO arguments."""
    from stable_baselines3 import PPO

    path = Path(path) if path is not None else default_hyperparams_path()
    if not path.is_file():
        raise ConfigError(f"hyperparameter file {str(path)!r} does not exist")
    try:
        data = yaml.safe_load(path.read_text())
    except yaml.YAMLError as exc:
        raise ConfigError(f"{path}: not valid YAML ({exc})") from exc
    if not isinstance(data, dict) or env_id not in data:
        keys = list(data) if isinstance(data, dict) else []
        raise ConfigError(f"{path} has no entry {env_id!r}; entries: {choices(keys) or 'none'}")
    entry = dict(data[env_id])
    ppo_kwargs = {k: v for k, v in entry.items() if k not in ZOO_KEYS}
    valid = set(inspect.signature(PPO.__init__).parameters) - {"self", "policy", "env"}
    unknown = set(ppo_kwargs) - valid
    if unknown:
        raise ConfigError(f"{path}: unknown PPO argument(s) {choices(unknown)}; valid: "
                          f"{choices(valid | set(ZOO_KEYS))}")
    for key in ("learning_rate", "clip_range"):
        if isinstance(ppo_kwargs.get(key), str):
            ppo_kwargs[key] = _schedule(ppo_kwargs[key], path)
    policy = str(entry.get("policy", "MlpPolicy"))
    if policy not in POLICY_CLASSES:
        raise ConfigError(f"{path}: policy {policy!r} is not one of {choices(POLICY_CLASSES)} "
                          f"(the env's observations are one vector)")
    normalize = entry.get("normalize", False)
    if normalize is True:
        normalize = {}
    elif normalize is False or normalize is None:
        normalize = None
    elif not isinstance(normalize, dict):
        raise ConfigError(f"{path}: 'normalize' must be true/false or a mapping of VecNormalize "
                          f"arguments, got {normalize!r}")
    try:
        return Hyperparams(
            policy=policy,
            n_timesteps=int(float(entry.get("n_timesteps", 1_000_000))),
            n_envs=int(entry.get("n_envs", 1)), normalize=normalize,
            env_kwargs=dict(entry.get("env_kwargs") or {}),
            env_wrapper=_wrapper_specs(entry.get("env_wrapper"), path), ppo_kwargs=ppo_kwargs,
        )
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"{path}: malformed entry {env_id!r} ({exc})") from exc


def _schedule(value: str, path: Path):
    """The zoo's ``lin_<x>`` learning-rate/clip schedule: linear from x to 0."""
    match = re.fullmatch(r"lin_([0-9.eE+-]+)", value)
    if not match:
        raise ConfigError(f"{path}: schedule {value!r} is not a number or 'lin_<number>'")
    start = float(match.group(1))
    return functools.partial(_linear, start)


def _linear(start: float, progress_remaining: float) -> float:
    return progress_remaining * start


def _wrapper_specs(spec, path: Path) -> tuple[tuple[str, dict[str, Any]], ...]:
    """Normalise the zoo's ``env_wrapper`` (a name, or a list of names / ``{name: kwargs}``)."""
    if spec is None:
        return ()
    items = spec if isinstance(spec, list) else [spec]
    out = []
    for item in items:
        if isinstance(item, str):
            out.append((item, {}))
        elif isinstance(item, dict) and len(item) == 1:
            name, kwargs = next(iter(item.items()))
            out.append((name, dict(kwargs or {})))
        else:
            raise ConfigError(f"{path}: env_wrapper entries are 'module.Class' or "
                              f"{{'module.Class': {{kwargs}}}}, got {item!r}")
    return tuple(out)


def _import_wrapper(name: str):
    module, _, cls = name.rpartition(".")
    try:
        return getattr(importlib.import_module(module), cls)
    except (ImportError, AttributeError, ValueError) as exc:
        raise ConfigError(f"cannot import env wrapper {name!r} ({exc})") from exc


# ---------------------------------------------------------------------- envs
def make_env(env_kwargs: dict[str, Any], wrappers: tuple, monitor_file: str | None,
             episode_steps: int | None = None, torch_threads: int = 1, append: bool = False):
    """Build one wrapped training env (module-level so SubprocVecEnv can pickle the factory)."""
    import gymnasium as gym
    import torch
    from stable_baselines3.common.monitor import Monitor

    import hrc_env  # noqa: F401  registers CHICO-HRC-v0 in this process

    torch.set_num_threads(torch_threads)
    extra = {} if episode_steps is None else {"max_episode_steps": episode_steps}
    env = gym.make(ENV_ID, **env_kwargs, **extra)
    for name, kwargs in wrappers:
        env = _import_wrapper(name)(env, **kwargs)
    return Monitor(env, filename=monitor_file, info_keywords=MONITOR_KEYWORDS,
                   override_existing=not append)


def _env_setup(cfg: TrainConfig, hp: Hyperparams) -> tuple[dict[str, Any], list]:
    """The env kwargs and wrapper list of a run: YAML, then the config's overrides."""
    env_kwargs = dict(hp.env_kwargs)
    env_kwargs.setdefault("action_mode", "reverse")  # recorded in the policy folder
    # The YAML's nested configs as dataclasses, so the policy folder records every field.
    for name in ("reward", *NESTED_CONFIGS):
        if isinstance(env_kwargs.get(name), Mapping):
            cls = RewardConfig if name == "reward" else nested_config_class(name)
            env_kwargs[name] = as_config(cls, env_kwargs[name], f"env_kwargs.{name}")
    if cfg.forecaster is not None:
        env_kwargs["forecaster"] = cfg.forecaster
    if not cfg.shield:
        from hrc_env.safety.shield import ShieldConfig

        env_kwargs["shield"] = ShieldConfig(kind="threshold", stop_ttc=0.0,
                                             slow_ttc=0.0)  # alarms never act
    elif cfg.shield_config is not None:  # on top of the YAML's shield, if it has one
        base = env_kwargs.get("shield")
        env_kwargs["shield"] = shield_config_from(
            {**({} if base is None else asdict(base)), **cfg.shield_config})
    if cfg.cost_moving_only:  # on top of the YAML's reward terms (env_kwargs: reward: {...})
        env_kwargs["reward"] = replace(env_kwargs.get("reward") or RewardConfig(),
                                       cost_moving_only=True)
    wrappers = [(n, dict(k)) for n, k in hp.env_wrapper]
    if cfg.motion is not None:
        env_kwargs["motion"] = list(cfg.motion)
        wrappers = [(n, k) for n, k in wrappers if _import_wrapper(n) is not ProceduralSplit]
    penalties = [k for n, k in wrappers if _import_wrapper(n) is CostPenalty]
    if not penalties:
        wrappers.append(("agents.wrappers.CostPenalty", {"cost_weight": 0.0}))
        penalties = [wrappers[-1][1]]
    if cfg.lagrangian:
        penalties[-1]["cost_weight"] = cfg.lagrange.init
    elif cfg.cost_weight is not None:
        penalties[-1]["cost_weight"] = cfg.cost_weight
    return env_kwargs, wrappers


def _validation_wrappers(wrappers: list) -> tuple:
    return tuple((n, {**k, "split": "validation"}) if _import_wrapper(n) is ProceduralSplit
                 else (n, k) for n, k in wrappers)


def shield_config_from(fields: dict[str, Any]):
    """``ShieldConfig`` of ``fields`` (:func:`hrc_env.config.as_config`: unknown names and
    values of the wrong type are refused by name)."""
    return as_config(nested_config_class("shield"), fields, "shield_config")


def _vec_env(cfg: TrainConfig, n_envs: int, factory):
    from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

    from agents.vec_env import BatchedVecEnv, ShardedVecEnv

    kind = cfg.vec_env if cfg.vec_env != "auto" else ("batched" if n_envs > 1 else "dummy")
    thunks = [functools.partial(factory, i) for i in range(n_envs)]
    classes = {"batched": BatchedVecEnv, "subproc": SubprocVecEnv, "dummy": DummyVecEnv,
               "sharded": functools.partial(ShardedVecEnv, workers=os.cpu_count() or 1)}
    return classes[kind](thunks)


def _indexed(i: int, env_kwargs, wrappers, monitor_dir, episode_steps, torch_threads, append):
    monitor_file = None if monitor_dir is None else str(Path(monitor_dir) / f"env{i}")
    return make_env(env_kwargs, wrappers, monitor_file, episode_steps, torch_threads, append)


def latest_checkpoint(out: str | Path) -> tuple[int, Path, Path] | None:
    """Newest ``(steps, model.zip, vecnormalize.npz)`` in ``out/checkpoints`` with both files."""
    folder = Path(out) / "checkpoints"
    found = []
    for model in folder.glob(f"{CHECKPOINT_PREFIX}_*_steps.zip"):
        match = re.fullmatch(rf"{CHECKPOINT_PREFIX}_(\d+)_steps\.zip", model.name)
        stats = folder / f"{CHECKPOINT_PREFIX}_vecnormalize_{match.group(1)}_steps.npz" \
            if match else None
        if match and stats.is_file():
            found.append((int(match.group(1)), model, stats))
    return max(found) if found else None


# ---------------------------------------------------------------------- training
@dataclass(frozen=True)
class TrainResult:
    """What a run did and how fast (env steps per wall-clock second)."""

    out: Path
    timesteps: int
    resumed_from: int
    wall_s: float
    steps_per_s: float
    """Env steps of this invocation per second, updates included."""
    collect_steps_per_s: float
    """Env steps per second of rollout collection alone."""
    cost_weight: float


def train(cfg: TrainConfig, callbacks: tuple = ()) -> TrainResult:
    """Train PPO per ``cfg``; extra SB3 ``callbacks`` run after the built-in ones.

    Interrupting (Ctrl-C) saves a checkpoint at the current step before re-raising, so
    ``resume=True`` continues from there.
    """
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.callbacks import EvalCallback
    from stable_baselines3.common.logger import configure
    from stable_baselines3.common.vec_env import VecNormalize

    from agents.callbacks import EpisodeMetricsCallback, LagrangianCallback, UpdateThreads

    torch.set_num_threads(cfg.torch_threads)
    hp = load_hyperparams(cfg.config)
    out = Path(cfg.out)
    total = cfg.timesteps or hp.n_timesteps
    n_envs = cfg.n_envs or hp.n_envs
    env_kwargs, wrappers = _env_setup(cfg, hp)
    checkpoint = latest_checkpoint(out) if cfg.resume else None
    if cfg.resume and checkpoint is None:
        raise ConfigError(f"nothing to resume: no {CHECKPOINT_PREFIX}_N_steps.zip with its "
                          f"VecNormalize file in {out / 'checkpoints'}")
    if checkpoint is not None:
        _check_checkpoint(checkpoint, hp)  # before anything in the run folder is written
    for sub in ("checkpoints", "monitor", "logs", "eval"):
        (out / sub).mkdir(parents=True, exist_ok=True)
    factory = functools.partial(_indexed, env_kwargs=env_kwargs, wrappers=tuple(wrappers),
                                monitor_dir=str(out / "monitor"),
                                episode_steps=cfg.episode_steps, torch_threads=cfg.torch_threads,
                                append=checkpoint is not None)
    venv = _vec_env(cfg, n_envs, factory)
    if checkpoint is not None:
        try:
            if hp.normalize is not None:
                stats = read_normalizer(checkpoint[2], venv.observation_space.shape)
                venv = build_normalizer(stats, venv.observation_space, venv.action_space, venv,
                                        training=True)
            model = load_ppo(checkpoint[1], venv.observation_space, venv.action_space,
                             hp.policy, env=venv, settings=_schedules(hp))
        except PolicyError as exc:
            venv.close()
            raise PolicyError(f"cannot resume from {checkpoint[1].name}: {exc}") from None
    else:
        if hp.normalize is not None:
            gamma = hp.ppo_kwargs.get("gamma", 0.99)
            venv = VecNormalize(venv, **{"gamma": gamma, **hp.normalize})
        model = PPO(hp.policy, venv, seed=cfg.seed, device="cpu", verbose=cfg.verbose,
                    **hp.ppo_kwargs)
        if cfg.initial_action is not None:
            with torch.no_grad():
                model.policy.action_net.bias.fill_(cfg.initial_action)
        # SB3 seeds env i with seed + i, so the runs of seeds 0, 1 and 2 would share most of
        # their envs' operator streams; these are disjoint (seed 0 keeps SB3's 0, 1, ...).
        venv.seed(env_seeds(cfg.seed, n_envs)[0])
    _write_json(out / "train_config.json", {
        "train": asdict(cfg), "env_kwargs": env_kwargs, "env_wrapper": wrappers,
        "hyperparams": {**asdict(hp), "ppo_kwargs": {k: repr(v) if callable(v) else v
                                                     for k, v in hp.ppo_kwargs.items()}},
    })
    formats = ["csv", "tensorboard"] + (["stdout"] if cfg.verbose else [])
    logs = out / "logs" if checkpoint is None else out / f"logs_resume_{checkpoint[0]}"
    model.set_logger(configure(str(logs), formats))  # a resume keeps the earlier progress.csv

    frame_dt = float(venv.get_attr("config", indices=0)[0].frame_dt)
    metrics = EpisodeMetricsCallback(MONITOR_KEYWORDS, frame_dt)
    chain = [metrics, _checkpoint_callback(max(cfg.checkpoint_freq // n_envs, 1),
                                           out / "checkpoints")]
    if cfg.update_threads not in (None, cfg.torch_threads):
        chain.append(UpdateThreads(cfg.torch_threads, cfg.update_threads))
    if cfg.lagrangian:
        state = load_lagrange_state(out / LAGRANGE_FILE) if checkpoint is not None else None
        chain.append(LagrangianCallback(cfg.lagrange, out / LAGRANGE_FILE, state))
    eval_env = None
    if cfg.eval_freq > 0:
        eval_env = _eval_env(cfg, env_kwargs, wrappers, venv)
        chain.append(EvalCallback(eval_env, n_eval_episodes=cfg.eval_episodes,
                                  eval_freq=max(cfg.eval_freq // n_envs, 1),
                                  log_path=str(out / "eval"), deterministic=True, verbose=0))
    chain.extend(callbacks)

    start_steps = int(model.num_timesteps)
    t0 = time.perf_counter()
    try:
        model.learn(total_timesteps=max(total - start_steps, 0), callback=chain,
                    reset_num_timesteps=checkpoint is None, progress_bar=cfg.progress_bar)
    except KeyboardInterrupt:
        _save_checkpoint(model, out)
        raise
    finally:
        if eval_env is not None:
            eval_env.close()
    wall = time.perf_counter() - t0
    weight = float(venv.get_attr("cost_weight", indices=0)[0])
    structure = venv.get_attr("observation_structure", indices=0)[0]
    # The planner as the env resolved it (its brake follows the safety layer), and the shield,
    # so that the policy is evaluated with the brake and the shield it was trained with, even
    # after a default changes.
    resolved = venv.get_attr("config", indices=0)[0]
    kept = {"planner": resolved.planner, **env_kwargs}
    if resolved.safety == "forecast" and kept.get("shield") is None:
        from hrc_env.safety.layer import resolved_shield_config

        kept["shield"] = resolved_shield_config(resolved)
    metadata = PolicyMetadata(
        env_id=ENV_ID, env_kwargs=encode_kwargs({k: v for k, v in kept.items()
                                                 if k != "motion"}),  # motion: the eval's
        observation_shape=tuple(venv.observation_space.shape),
        observation_structure={k: (s.start, s.stop) for k, s in structure.items()},
        policy_class=hp.policy,
        train={"timesteps": int(model.num_timesteps), "seed": cfg.seed, "n_envs": n_envs,
               "cost_weight": weight, "lagrangian": cfg.lagrangian,
               "episode_steps": cfg.episode_steps, "motion": list(cfg.motion or ()),
               "wrappers": [n for n, _ in wrappers]},
    )
    save_policy(out, model, venv if hp.normalize is not None else None, metadata)
    venv.close()
    steps = int(model.num_timesteps) - start_steps
    result = TrainResult(
        out=out, timesteps=int(model.num_timesteps), resumed_from=start_steps, wall_s=wall,
        steps_per_s=steps / wall if wall > 0 else 0.0,
        collect_steps_per_s=(metrics.collect_steps / metrics.collect_seconds
                             if metrics.collect_seconds > 0 else 0.0),
        cost_weight=weight,
    )
    _write_json(out / "train_summary.json", {**asdict(result), "out": str(out)})
    return result


def _eval_env(cfg: TrainConfig, env_kwargs, wrappers, venv):
    """One validation env whose VecNormalize statistics EvalCallback syncs from training."""
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    thunk = functools.partial(make_env, env_kwargs, _validation_wrappers(wrappers), None,
                              cfg.episode_steps, cfg.torch_threads)
    eval_env = DummyVecEnv([thunk])
    eval_env.seed(cfg.seed + 10_000)
    if isinstance(venv, VecNormalize):
        eval_env = VecNormalize(eval_env, training=False, norm_reward=False,
                                norm_obs=venv.norm_obs, clip_obs=venv.clip_obs)
    return eval_env


def _save_checkpoint(model, out: Path) -> Path:
    folder = out / "checkpoints"
    n = int(model.num_timesteps)
    path = folder / f"{CHECKPOINT_PREFIX}_{n}_steps.zip"
    model.save(path)
    vec = model.get_vec_normalize_env()
    if vec is not None:
        save_normalizer(folder / f"{CHECKPOINT_PREFIX}_vecnormalize_{n}_steps.npz", vec)
    return path


def _check_checkpoint(checkpoint: tuple[int, Path, Path], hp: Hyperparams) -> None:
    """Raise PolicyError unless the resume checkpoint's model and statistics both load."""
    steps, model, stats = checkpoint
    hint = (f"; delete {model.name} and {stats.name} from {model.parent} to resume from the "
            f"previous checkpoint, or train into a new --out")
    try:
        check_ppo_archive(model)
        if hp.normalize is not None:
            read_normalizer(stats, None)
    except PolicyError as exc:
        raise PolicyError(f"cannot resume from step {steps}: {exc}{hint}") from None


def _schedules(hp: Hyperparams) -> dict[str, Any]:
    """The run's learning-rate and clip settings, which a resumed model gets back (the zip
    stores schedules as pickles, which are not read)."""
    return {k: hp.ppo_kwargs[k] for k in ("learning_rate", "clip_range", "clip_range_vf")
            if k in hp.ppo_kwargs}


def _checkpoint_callback(save_freq: int, folder: Path):
    """SB3's CheckpointCallback, with the VecNormalize statistics saved as plain arrays
    (:func:`agents.policy.save_normalizer`) instead of SB3's pickle."""
    from stable_baselines3.common.callbacks import CheckpointCallback

    class ArrayCheckpoint(CheckpointCallback):
        def _on_step(self) -> bool:
            keep_going = super()._on_step()
            vec = self.model.get_vec_normalize_env()
            if self.n_calls % self.save_freq == 0 and vec is not None:
                save_normalizer(self._checkpoint_path("vecnormalize_", extension="npz"), vec)
            return keep_going

    return ArrayCheckpoint(save_freq, str(folder), CHECKPOINT_PREFIX, save_vecnormalize=False)


def _write_json(path: Path, data: dict) -> None:
    path.write_text(json.dumps(data, indent=2, default=str) + "\n")
