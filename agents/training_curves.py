"""Training curves of PPO runs: return, cost, throughput and moving collisions against env steps.

Reads each run's ``logs/progress.csv`` (written by SB3's logger during ``chico-hrc train ppo``;
the same numbers are in the run's TensorBoard files) and draws one panel per quantity with one
line per run, so the spread of several seeds is visible at a glance.
"""

from __future__ import annotations

import csv
import math
from pathlib import Path

from hrc_env.errors import ConfigError

#: (progress.csv column, panel title) drawn against ``time/total_timesteps``.
PANELS: tuple[tuple[str, str], ...] = (
    ("rollout/ep_rew_mean", "episode return"),
    ("safety/episode_cost", "episode cost"),
    ("safety/cycles_per_min", "cycles / min"),
    ("safety/moving_collisions_per_hour", "moving collisions / h"),
)
STEPS = "time/total_timesteps"


def read_progress(run: str | Path) -> dict[str, list[tuple[float, float]]]:
    """``{column: [(steps, value), ...]}`` for the panel columns of ``run/logs/progress.csv``
    (rows where a column is empty are skipped; a run resumed into ``logs_resume_N`` adds its
    rows too)."""
    run = Path(run)
    files = sorted(run.glob("logs*/progress.csv"))
    if not files:
        raise ConfigError(f"{run}: no logs/progress.csv (is this a `chico-hrc train ppo` folder?)")
    series: dict[str, list[tuple[float, float]]] = {name: [] for name, _ in PANELS}
    for path in files:
        with open(path, newline="") as f:
            for row in csv.DictReader(f):
                try:
                    steps = float(row.get(STEPS) or "nan")
                except ValueError:
                    raise ConfigError(f"{path}: {STEPS} is not a number: {row.get(STEPS)!r}") \
                        from None
                for name in series:
                    text = row.get(name) or ""
                    try:
                        value = float(text)
                    except ValueError:
                        continue
                    if math.isfinite(steps) and math.isfinite(value):
                        series[name].append((steps, value))
    for name in series:
        series[name].sort()
    return series


def plot_training(runs: list[str | Path], out: str | Path) -> Path:
    """Draw the training curves of ``runs`` into the PNG ``out``; returns its path."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import EngFormatter

    if not runs:
        raise ConfigError("plot_training needs at least one run folder")
    data = {str(r): read_progress(r) for r in runs}
    fig, axes = plt.subplots(1, len(PANELS), figsize=(4.2 * len(PANELS), 3.4))
    for ax, (name, title) in zip(axes, PANELS):
        for label, series in data.items():
            points = series[name]
            if points:
                ax.plot([p[0] for p in points], [p[1] for p in points], label=Path(label).name)
        ax.set_title(title)
        ax.set_xlabel("env steps")
        ax.xaxis.set_major_formatter(EngFormatter(sep=""))
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize="small")
    fig.tight_layout()
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


__all__ = ["PANELS", "plot_training", "read_progress"]
