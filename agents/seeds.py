"""Several PPO training runs that differ only in their seed, one sub-folder each.

``chico-hrc train ppo --seeds 0,1,2 --out runs/ppo`` trains ``runs/ppo/seed_0``, ``seed_1`` and
``seed_2`` with the same settings: one after another in this process by default (each run
already uses ``n_envs`` processes), or as one Ray task per run with ``--ray`` (see
:mod:`agents.distributed`), where a run's task asks Ray for ``n_envs`` CPUs. A run that fails
is reported with its error and the others are kept; with ``resume`` a run that finished is
skipped and one with a checkpoint continues from it, so re-running an interrupted sweep with
``--resume`` loses no finished run and no checkpointed step.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, replace
from pathlib import Path

from agents.distributed import Outcome, local_map, ray_map, ray_session
from agents.ppo import TrainConfig, TrainResult, latest_checkpoint, load_hyperparams, train
from hrc_env.errors import ConfigError

SUMMARY_FILE = "train_summary.json"


@dataclass(frozen=True)
class SeedRun:
    """One seed's run: its folder and result, or the error it failed with."""

    seed: int
    out: Path
    result: TrainResult | None = None
    error: str | None = None
    skipped: bool = False
    """The run had already finished (``resume``) and was not trained again."""


def seed_dir(out: str | Path, seed: int) -> Path:
    """The sub-folder of ``out`` that the run with ``seed`` trains into."""
    return Path(out) / f"seed_{seed}"


def parse_seeds(text: str) -> tuple[int, ...]:
    """``"0,1,2"`` -> ``(0, 1, 2)``; ConfigError on anything else or a repeated seed."""
    try:
        seeds = tuple(int(s) for s in text.split(",") if s.strip())
    except ValueError:
        raise ConfigError(f"--seeds must be comma-separated integers such as 0,1,2, got "
                          f"{text!r}") from None
    if not seeds or len(set(seeds)) != len(seeds) or min(seeds) < 0:
        raise ConfigError(f"--seeds must list distinct integers >= 0, got {text!r}")
    return seeds


def _finished(out: Path, total: int) -> TrainResult | None:
    """The summary of a run in ``out`` that reached ``total`` steps, if there is one."""
    try:
        data = json.loads((out / SUMMARY_FILE).read_text())
        done = int(data["timesteps"]) >= total and (out / "model.zip").is_file()
        return TrainResult(**{**data, "out": Path(data["out"])}) if done else None
    except (OSError, ValueError, KeyError, TypeError):
        return None


def _train_run(cfg: TrainConfig) -> TrainResult:
    return train(cfg)


def train_seeds(cfg: TrainConfig, seeds: tuple[int, ...], ray: str | None = None,
                retries: int = 1, on_done=None) -> list[SeedRun]:
    """Train one run of ``cfg`` per seed into ``cfg.out/seed_<seed>``; the runs in seed order.

    ``ray``: a :mod:`agents.distributed` address to run each training as a Ray task (retried
    ``retries`` times); None: in this process, one after another. ``on_done(SeedRun)`` is
    called as each run finishes (progress). Failed runs come back with ``error`` set.
    """
    if not seeds:
        raise ConfigError("seeds must name at least one seed")
    if retries < 0:
        raise ConfigError(f"retries must be >= 0, got {retries!r}")
    hp = load_hyperparams(cfg.config)  # a broken YAML fails before any run starts
    total = cfg.timesteps or hp.n_timesteps
    runs: dict[int, SeedRun] = {}
    todo = []
    for seed in seeds:
        out = seed_dir(cfg.out, seed)
        done = _finished(out, total) if cfg.resume else None
        if done is not None:
            runs[seed] = SeedRun(seed, out, done, skipped=True)
            continue
        resume = cfg.resume and latest_checkpoint(out) is not None
        todo.append(replace(cfg, out=str(out), seed=seed, resume=resume,
                            progress_bar=cfg.progress_bar and ray is None))
    for run in runs.values():
        if on_done is not None:
            on_done(run)

    def collect(outcomes) -> None:
        for o in outcomes:
            run = _seed_run(o)
            runs[run.seed] = run
            if on_done is not None:
                on_done(run)

    if ray is None:
        collect(local_map(_train_run, todo))
    else:
        from agents.curves import _worker_init

        n_envs = cfg.n_envs or hp.n_envs
        with ray_session(ray) as ray_mod:
            cpus = max((n.get("Resources", {}).get("CPU", 0) for n in ray_mod.nodes()
                        if n.get("Alive")), default=1)
            collect(ray_map(_train_run, todo, retries=retries,
                            num_cpus=max(min(n_envs, cpus), 1), setup=_worker_init))
    return [runs[s] for s in seeds]


def _seed_run(outcome: Outcome) -> SeedRun:
    cfg: TrainConfig = outcome.job
    return SeedRun(cfg.seed, Path(cfg.out), outcome.result, outcome.error)
