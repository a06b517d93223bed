"""Safety-vs-throughput curves: sweep each controller's knob over held-out operator episodes.

For every controller point (e.g. ``fixed_speed:speed=0.4``) the runner plays the same seeded
episodes: procedural operators from the ``test`` seed split (never used in training, see
:data:`agents.wrappers.SEED_SPLITS`) plus any recorded clips given as motion specs. Each episode
gives a row of ``episodes.csv``; :func:`summarise` turns those into ``curves.csv`` (mean and
percentile-bootstrap 95% CI per point, Pareto front marked) and :func:`plot_curves` draws
``curves.png`` from that file alone, so a figure can always be redrawn from saved results.

Throughput is completed pick-and-place cycles per minute of episode time; collisions per hour
count contact onsets (each one triggers the robot's 1 s protective stop). "Moving" collisions
are the onsets at which the robot was moving: an operator walking into a parked robot counts as
a collision but no controller can avoid it (ISO/TS 15066 permits contact with a stopped robot).
PFL violations are the collisions at which a contact onset transferred more energy than its
body region permits (ISO/TS 15066 power and force limiting, :mod:`hrc_env.contact`).
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
import time
from collections import OrderedDict
from contextlib import contextmanager
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import Any

import numpy as np

from agents.controllers import SCRIPTED, PPOController, controller_class, from_spec, sweep
from agents.distributed import (
    SPECIAL_ADDRESSES,
    JobsFailed,
    Outcome,
    local_map,
    parse_address,
    ray_map,
    ray_session,
)
from agents.metrics import EpisodeTotals, episode_metrics
from agents.stats import bootstrap_ci, pareto_front
from agents.wrappers import split_motion
from hrc_env.errors import ConfigError
from hrc_env.operator import TURN_TAKING

EPISODES_FILE = "episodes.csv"
CURVES_FILE = "curves.csv"
PLOT_FILE = "curves.png"
#: Per-episode metrics summarised per point (mean, CI low, CI high).
METRICS = ("throughput_cpm", "progress_cpm", "collisions_per_hour", "moving_collisions_per_hour",
           "pfl_violations_per_hour", "pfl_robot_violations_per_hour", "min_separation_m",
           "time_stopped_s", "safety_interventions", "episode_cost")
#: Collision rates a curve can be plotted (and its Pareto front computed) against.
Y_METRICS = ("collisions_per_hour", "moving_collisions_per_hour",
             "pfl_violations_per_hour")
#: Envs a worker keeps built (tasks arrive grouped by point, so two avoid most rebuilds).
_ENV_CACHE_SIZE = 2


@dataclass(frozen=True)
class CurveConfig:
    """What to sweep and on which operators."""

    out: str
    """Output folder for episodes.csv, curves.csv and curves.png."""
    episodes: int = 5
    """Procedural operators of ``split`` per point (seeded; the same for every point)."""
    split: str = "test"
    """Seed split of the procedural operators (``agents.wrappers.SEED_SPLITS``): ``"test"`` for
    reported results, ``"validation"`` for choosing a controller or forecaster."""
    motions: tuple[str, ...] = ()
    """Extra operator motion specs (recorded clips), one episode each per point."""
    controllers: tuple[str, ...] = SCRIPTED
    """Controller names (their default sweep) or specs with values (one point each)."""
    policies: tuple[str, ...] = ()
    """PPO policy folders, one point each on the ``ppo`` curve."""
    seconds: float = 60.0
    """Episode length, s of operator time (clips shorter than this end with the clip)."""
    workers: int = 1
    """Episode processes (spawn); 1 runs in this process."""
    seed: int = 0
    """Index of the first operator of the split and first reset seed."""
    forecaster: str | None = None
    """Forecaster of the default ``forecast_yield`` sweep; None: the controller's (sesgcn)."""
    turn_taking: str = "reactive"
    """How the operators take turns with the robot (``OperatorConfig.turn_taking``):
    ``"reactive"`` (they wait for the robot they see) or ``"scripted"`` (paced to the robot's
    nominal cycle: the benchmark before reactive operators)."""
    sensor: tuple[tuple[str, float], ...] = ()
    """``(field, value)`` pairs of :class:`hrc_env.sensor.SensorConfig` for every episode env
    (latency, noise, lost frames, joint offsets of what the robot sees); empty: exact."""
    progress: bool = True
    """Show a tqdm progress bar."""
    ray: str | None = None
    """Run each episode as a Ray task: ``"auto"`` (the running cluster), ``"local"`` (a fresh
    local instance) or a head's ``HOST:PORT``; None: local processes (``workers``).
    See :mod:`agents.distributed`."""
    retries: int = 2
    """Ray retries of an episode task that crashed or raised, before it is reported failed."""

    def __post_init__(self) -> None:
        if self.episodes < 0 or (self.episodes == 0 and not self.motions):
            raise ConfigError("episodes must be >= 1, or 0 with recorded --motion clips")
        if not (math.isfinite(self.seconds) and self.seconds > 0):
            raise ConfigError(f"seconds must be > 0, got {self.seconds!r}")
        if self.workers < 1:
            raise ConfigError(f"workers must be >= 1, got {self.workers!r}")
        if self.split not in ("validation", "test"):
            raise ConfigError(f"split must be 'validation' or 'test', got {self.split!r}")
        if self.retries < 0:
            raise ConfigError(f"retries must be >= 0, got {self.retries!r}")
        if self.turn_taking not in TURN_TAKING:
            raise ConfigError(f"turn_taking must be one of {TURN_TAKING}, got "
                              f"{self.turn_taking!r}")
        sensor_config(self.sensor)  # unknown fields and bad values fail before any episode
        if self.ray is not None and self.ray not in SPECIAL_ADDRESSES:
            parse_address(self.ray)  # a malformed address fails here, before any episode


#: CurveConfig fields that say how the sweep runs, not what it measures: a resumed run may
#: change them (the episodes are the same for any number of workers, locally or on Ray).
RUN_FIELDS = ("out", "workers", "progress", "ray", "retries")
CONFIG_FILE = "curves_config.json"


@dataclass(frozen=True)
class EpisodeTask:
    """One episode to run (picklable: workers rebuild the controller from its spec)."""

    curve: str
    point: str
    motion: str
    seed: int
    seconds: float
    turn_taking: str = "reactive"
    sensor: tuple[tuple[str, float], ...] = ()


@dataclass(frozen=True)
class EpisodeResult:
    """One row of ``episodes.csv``."""

    curve: str
    point: str
    motion: str
    seed: int
    duration_s: float
    steps: int
    cycles: int
    throughput_cpm: float
    progress_cycles: float
    progress_cpm: float
    collisions: int
    collisions_per_hour: float
    moving_collisions: int
    moving_collisions_per_hour: float
    pfl_violations: int
    pfl_violations_per_hour: float
    pfl_robot_violations: int
    pfl_robot_violations_per_hour: float
    min_separation_m: float
    time_stopped_s: float
    safety_interventions: int
    episode_cost: float
    sim_steps_per_s: float


def points(cfg: CurveConfig) -> list[tuple[str, str]]:
    """``(curve, point spec)`` of every point to evaluate."""
    out = []
    for item in cfg.controllers:
        name = item.partition(":")[0]
        controller_class(name)  # unknown names fail here, before any episode runs
        if ":" in item:
            controller = from_spec(item)
            out.append((controller.curve, controller.spec))
        elif name == "ppo":
            raise ConfigError("give PPO policies as --policy DIR (or a controller 'ppo:DIR')")
        elif name == "forecast_yield" and cfg.forecaster is not None:
            out += [(name, from_spec(f"{c.spec},forecaster={cfg.forecaster}").spec)
                    for c in sweep(name)]
        else:
            out += [(name, c.spec) for c in sweep(name)]
    out += [("ppo", PPOController(path=p).spec) for p in cfg.policies]
    return out


def tasks(cfg: CurveConfig) -> list[EpisodeTask]:
    """Every episode of the sweep, grouped by point."""
    from hrc_env.motion import expand

    motions = [split_motion(cfg.split, cfg.seed + i) for i in range(cfg.episodes)]
    motions += [spec for m in cfg.motions for spec in expand(m)]
    sensor = tuple((str(k), float(v)) for k, v in cfg.sensor)
    return [EpisodeTask(curve, point, motion, cfg.seed + i, cfg.seconds, cfg.turn_taking, sensor)
            for curve, point in points(cfg) for i, motion in enumerate(motions)]


def sensor_config(pairs) -> "SensorConfig":
    """The :class:`hrc_env.sensor.SensorConfig` of ``(field, value)`` pairs; an unknown field
    or a bad value is a ConfigError naming it."""
    from hrc_env.config import as_config
    from hrc_env.sensor import SensorConfig

    return as_config(SensorConfig, dict(pairs), "--sensor")


def episode_steps(seconds: float, env_kwargs: dict[str, Any]) -> int:
    """Env steps in ``seconds`` of operator time for an env made with ``env_kwargs``."""
    from hrc_env.config import EnvConfig

    return max(int(round(seconds / env_kwargs.get("frame_dt", EnvConfig.frame_dt))), 1)


def with_turn_taking(env_kwargs: dict[str, Any], turn_taking: str) -> dict[str, Any]:
    """``env_kwargs`` with the operator's ``turn_taking`` set (other operator fields kept)."""
    from dataclasses import replace

    from hrc_env.operator import OperatorConfig

    given = env_kwargs.get("operator") or OperatorConfig()
    if isinstance(given, dict):
        given = OperatorConfig(**given)
    return {**env_kwargs, "operator": asdict(replace(given, turn_taking=turn_taking))}


_WORKER_ENVS: OrderedDict = OrderedDict()


def _worker_init() -> None:
    os.environ.setdefault("MUJOCO_GL", "egl")
    import torch

    torch.set_num_threads(1)


def _env_for(point: str, seconds: float, turn_taking: str = "reactive", sensor=()):
    """The (controller, env) for a point, built once per worker and kept in a small cache."""
    import gymnasium as gym

    from hrc_env import ENV_ID

    key = (point, seconds, turn_taking, sensor)
    if key not in _WORKER_ENVS:
        controller = from_spec(point)
        kwargs = with_turn_taking(controller.env_kwargs(), turn_taking)
        if sensor:
            kwargs["sensor"] = asdict(sensor_config(sensor))
        env = gym.make(ENV_ID, max_episode_steps=episode_steps(seconds, kwargs), **kwargs)
        controller.check_env(env)
        _WORKER_ENVS[key] = (controller, env)
        while len(_WORKER_ENVS) > _ENV_CACHE_SIZE:
            _WORKER_ENVS.popitem(last=False)[1][1].close()
    _WORKER_ENVS.move_to_end(key)
    return _WORKER_ENVS[key]


def run_episode(task: EpisodeTask) -> EpisodeResult:
    """Play one episode and measure it (called in worker processes)."""
    controller, env = _env_for(task.point, task.seconds, task.turn_taking, task.sensor)
    obs, info = env.reset(seed=task.seed, options={"motion": task.motion})
    totals, step_time = EpisodeTotals(), 0.0
    totals.reset(info)
    done = False
    while not done:
        action = controller.act(obs, info)
        t0 = time.perf_counter()
        obs, _, terminated, truncated, info = env.step(action)
        step_time += time.perf_counter() - t0
        totals.add(info)
        done = terminated or truncated
    steps = totals.steps
    m = episode_metrics(info, steps * env.unwrapped.config.frame_dt, totals)
    return EpisodeResult(
        curve=task.curve, point=task.point, motion=task.motion, seed=task.seed,
        steps=steps, sim_steps_per_s=steps / step_time if step_time > 0 else 0.0,
        **{f.name: m[f.name] for f in fields(EpisodeResult) if f.name in m},
    )


def run_curves(cfg: CurveConfig) -> Path:
    """Run every episode of the sweep, write episodes.csv, curves.csv and curves.png.

    Each finished episode is appended to ``episodes.csv`` at once (flushed), so an interrupted
    or partly failed run keeps what it finished; running the same sweep into the same ``out``
    again plays only the missing episodes (see :func:`finished_episodes`). At the end the file
    is rewritten in task order, so it is the same however the episodes were scheduled.

    Raises:
        JobsFailed: episodes that failed (after ``retries`` on Ray); the others are kept in
            ``episodes.csv`` and a re-run retries only the failed ones.
    """
    from tqdm import tqdm

    todo = tasks(cfg)
    for point in dict.fromkeys(t.point for t in todo if t.curve == "ppo"):
        from_spec(point).policy  # a broken policy folder fails here, before any episode
    out = Path(cfg.out)
    with _scheduler(cfg) as schedule:  # an unreachable --ray fails before any file is written
        out.mkdir(parents=True, exist_ok=True)
        done = finished_episodes(cfg, todo)
        (out / CONFIG_FILE).write_text(json.dumps(asdict(cfg), indent=2) + "\n")
        remaining = [t for t in todo if _task_key(t) not in done]
        bar = tqdm(total=len(todo), initial=len(todo) - len(remaining), desc="episodes",
                   unit="ep", disable=not cfg.progress)
        failed: list[Outcome] = []
        names = [f.name for f in fields(EpisodeResult)]
        with bar, open(out / EPISODES_FILE, "a", newline="") as fh:
            writer = csv.DictWriter(fh, fieldnames=names)
            if fh.tell() == 0:
                writer.writeheader()
            for outcome in schedule(remaining):
                if outcome.ok:
                    row = {k: str(v) for k, v in asdict(outcome.result).items()}
                    writer.writerow(row)
                    fh.flush()
                    done[_task_key(outcome.job)] = row
                else:
                    failed.append(outcome)
                    bar.set_postfix(failed=len(failed))
                bar.update()
    _write_rows(out / EPISODES_FILE, [done[_task_key(t)] for t in todo if _task_key(t) in done])
    if failed:
        raise JobsFailed(_failure_report(failed, len(todo), cfg, out))
    summarise(out)
    for y in Y_METRICS:
        plot_curves(out, y)
    return out


@contextmanager
def _scheduler(cfg: CurveConfig):
    """A function that runs episode tasks and yields their outcomes as they finish: Ray
    tasks (connected for the block) or local processes."""
    if cfg.ray is None:
        yield lambda todo: local_map(run_episode, todo, workers=cfg.workers,
                                     initializer=_worker_init)
        return
    with ray_session(cfg.ray, num_cpus=cfg.workers if cfg.workers > 1 else None):
        yield lambda todo: ray_map(run_episode, todo, retries=cfg.retries, setup=_worker_init)


def _task_key(task: EpisodeTask) -> tuple[str, str, str]:
    return task.point, task.motion, str(task.seed)


def _row_key(row: dict[str, str]) -> tuple[str, str, str]:
    return row["point"], row["motion"], row["seed"]


def _failure_report(failed: list[Outcome], total: int, cfg: CurveConfig, out: Path) -> str:
    tries = f" after {cfg.retries} retries" if cfg.ray is not None else ""
    lines = [f"{t.job.point} on {t.job.motion} (seed {t.job.seed}): {t.error}"
             for t in failed[:10]]
    more = f"\n  ... and {len(failed) - 10} more" if len(failed) > 10 else ""
    return (f"{len(failed)} of {total} episodes failed{tries}; the {total - len(failed)} "
            f"finished are in {out / EPISODES_FILE} (re-run the same command to retry only "
            f"the failed ones):\n  " + "\n  ".join(lines) + more)


def _identity(cfg: CurveConfig) -> dict[str, Any]:
    """The config fields that decide the episodes, as JSON would store them."""
    return json.loads(json.dumps({k: v for k, v in asdict(cfg).items() if k not in RUN_FIELDS}))


def finished_episodes(cfg: CurveConfig, todo: list[EpisodeTask]) -> dict:
    """Rows of ``cfg.out/episodes.csv`` already finished for this sweep, by task.

    A resume must be the same sweep: the stored ``curves_config.json`` must match ``cfg`` in
    every field but :data:`RUN_FIELDS`, and the file must have this version's columns and only
    this sweep's episodes; otherwise ConfigError (finished results are never overwritten). A
    torn last line (the process killed mid-write) is dropped and the file rewritten without it.
    """
    out = Path(cfg.out)
    path = out / EPISODES_FILE
    if not path.is_file() or path.stat().st_size == 0:
        return {}
    hint = "re-run with the settings stored there to resume, or choose a new --out"
    try:
        stored = json.loads((out / CONFIG_FILE).read_text())
    except (OSError, ValueError) as exc:
        raise ConfigError(f"{path} exists but {out / CONFIG_FILE} cannot be read ({exc}), so "
                          f"a resume cannot check it is the same sweep; choose a new "
                          f"--out") from None
    mine = _identity(cfg)
    if isinstance(stored, dict):
        stored.setdefault("turn_taking", "scripted")  # sweeps from before reactive operators
        stored.setdefault("sensor", [])  # and before the sensor model
    changed = [k for k in mine if stored.get(k) != mine[k]] if isinstance(stored, dict) \
        else list(mine)
    if changed:
        diff = "; ".join(f"{k}: {stored.get(k)!r} there, {mine[k]!r} now" for k in changed
                         if isinstance(stored, dict))
        raise ConfigError(f"{out} holds episodes of a different sweep ({diff or 'unreadable'}"
                          f"); {hint}")
    names = [f.name for f in fields(EpisodeResult)]
    with open(path, newline="") as fh:
        text = fh.read()
    if "\n" not in text:  # killed while writing the header: no episode finished
        _write_rows(path, [])
        return {}
    reader = csv.DictReader(io.StringIO(text, newline=""))
    if reader.fieldnames != names:
        raise ConfigError(f"{path} has columns {reader.fieldnames} but this version writes "
                          f"{names}; choose a new --out")
    rows = list(reader)
    torn = not text.endswith("\n")  # every finished row ends its line
    if torn and rows:
        rows.pop()
    wanted = {_task_key(t) for t in todo}
    done: dict = {}
    for row in rows:
        if None in row or any(v is None for v in row.values()) or _row_key(row) not in wanted:
            raise ConfigError(f"{path} holds a row that is not an episode of this sweep "
                              f"({row.get('point')!r} on {row.get('motion')!r}); {hint}")
        done.setdefault(_row_key(row), row)
    if torn or len(done) != len(rows):
        _write_rows(path, list(done.values()))
    return done


def _write_rows(path: Path, rows: list[dict[str, str]]) -> None:
    """Replace ``path`` by these episode rows in one step (a crash leaves old or new file)."""
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=[f.name for f in fields(EpisodeResult)])
        writer.writeheader()
        writer.writerows(rows)
    os.replace(tmp, path)


def write_episodes(path: Path, results: list[EpisodeResult]) -> None:
    _write_rows(path, [{k: str(v) for k, v in asdict(r).items()} for r in results])


def read_csv(path: Path) -> list[dict[str, str]]:
    if not path.is_file():
        raise ConfigError(f"{path} does not exist; run 'chico-hrc eval curves' first")
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def summarise(out: str | Path) -> list[dict[str, Any]]:
    """Per-point means and bootstrap CIs from ``out/episodes.csv``, written to ``curves.csv``."""
    out = Path(out)
    rows = read_csv(out / EPISODES_FILE)
    if not rows:
        raise ConfigError(f"{out / EPISODES_FILE} holds no episodes")
    groups: OrderedDict[tuple[str, str], list[dict[str, str]]] = OrderedDict()
    for row in rows:
        groups.setdefault((row["curve"], row["point"]), []).append(row)
    summary = []
    for (curve, point), members in groups.items():
        entry: dict[str, Any] = {"curve": curve, "point": point, "episodes": len(members),
                                 "hours": sum(float(m["duration_s"]) for m in members) / 3600.0}
        for metric in (m for m in METRICS if m in members[0]):  # older files lack the PFL ones
            est = bootstrap_ci([float(m[metric]) for m in members])
            entry[metric], entry[f"{metric}_low"], entry[f"{metric}_high"] = \
                est.mean, est.low, est.high
        summary.append(entry)
    for y in (y for y in Y_METRICS if y in summary[0]):
        front = pareto_front([s["throughput_cpm"] for s in summary], [s[y] for s in summary])
        for entry, on_front in zip(summary, front):
            entry[_pareto_key(y)] = bool(on_front)
    with open(out / CURVES_FILE, "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(summary[0]))
        writer.writeheader()
        writer.writerows(summary)
    return summary


def _pareto_key(y: str) -> str:
    return "pareto" if y == "collisions_per_hour" else f"pareto_{y.removesuffix('_per_hour')}"


def plot_curves(out: str | Path, y: str = "collisions_per_hour") -> Path:
    """Draw ``out/curves.png`` from ``out/curves.csv``: collision rate ``y`` vs throughput.

    ``y`` is one of :data:`Y_METRICS`; other than the default, the file is ``curves_<y>.png``.
    """
    if y not in Y_METRICS:
        raise ConfigError(f"unknown y metric {y!r}; valid: {', '.join(map(repr, Y_METRICS))}")
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out)
    rows = read_csv(out / CURVES_FILE)
    if not rows:
        raise ConfigError(f"{out / CURVES_FILE} holds no points")
    if y not in rows[0]:
        raise ConfigError(f"{out / CURVES_FILE} has no {y!r} column (written before it "
                          "existed); rerun the curves to plot it")
    val = {k: np.array([float(r[k]) for r in rows])
           for k in ("throughput_cpm", "throughput_cpm_low", "throughput_cpm_high",
                     y, f"{y}_low", f"{y}_high")}
    curves = np.array([r["curve"] for r in rows])
    pareto = np.array([r[_pareto_key(y)] == "True" for r in rows])
    fig, ax = plt.subplots(figsize=(9, 5), dpi=120)
    names = list(dict.fromkeys(curves))
    colours = plt.get_cmap("tab10" if len(names) <= 10 else "tab20").colors  # no repeats
    for curve, colour in zip(names, colours * (len(names) // len(colours) + 1)):
        idx = np.flatnonzero(curves == curve)
        idx = idx[np.argsort(val["throughput_cpm"][idx])]
        px, py = val["throughput_cpm"][idx], val[y][idx]
        xerr = np.stack([px - val["throughput_cpm_low"][idx],
                         val["throughput_cpm_high"][idx] - px])
        yerr = np.stack([py - val[f"{y}_low"][idx], val[f"{y}_high"][idx] - py])
        ax.errorbar(px, py, xerr=xerr, yerr=yerr, marker="o", capsize=3, label=curve,
                    color=colour)
    front = np.flatnonzero(pareto)
    front = front[np.argsort(val["throughput_cpm"][front])]
    ax.plot(val["throughput_cpm"][front], val[y][front], "k--", lw=1, zorder=0,
            label="Pareto front")
    ax.scatter(val["throughput_cpm"][front], val[y][front], s=160, facecolors="none",
               edgecolors="k", zorder=3)
    ax.set_xlabel("throughput (cycles per minute)")
    ax.set_ylabel(y.replace("_", " ").replace("per hour", "per hour (contact onsets)"))
    # Linear up to one event per hour, logarithmic above: the safe end of a curve (0-10/h)
    # stays readable beside an unshielded point at 100/h or more.
    ax.set_yscale("symlog", linthresh=1.0)
    ax.set_ylim(bottom=-0.2)
    ax.set_title("CHICO-HRC-v0: safety vs throughput (mean, 95% bootstrap CI)")
    ax.grid(alpha=0.3, which="both")
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize="small")  # beside the axes
    fig.tight_layout()
    path = out / (PLOT_FILE if y == "collisions_per_hour" else f"curves_{y}.png")
    fig.savefig(path)
    plt.close(fig)
    return path
