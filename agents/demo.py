"""One demo episode (or several side by side) as a video, with a summary of what happened.

``run_demo(DemoConfig(out="demo", controllers=("full_speed", "forecast_yield")))`` plays the
same operator motion and reset seed for every controller, writes ``episode.mp4`` (the runs tiled
left to right, overlay from :mod:`hrc_env.render`) and ``summary.json``. The simulation rate in
the summary times ``env.step`` alone, without the rendering that the video adds.
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from agents.controllers import from_spec
from agents.curves import episode_steps
from agents.metrics import episode_metrics
from agents.wrappers import split_motion
from hrc_env.errors import ConfigError

VIDEO_FILE = "episode.mp4"
SUMMARY_FILE = "summary.json"


@dataclass(frozen=True)
class DemoConfig:
    """One demo run."""

    out: str
    """Output folder for episode.mp4 and summary.json."""
    controllers: tuple[str, ...] = ("forecast_yield",)
    """Controller specs; several are run on the same operator and shown side by side."""
    motion: str | None = None
    """Operator motion spec; None: a procedural operator of the held-out test split."""
    seconds: float = 20.0
    """Episode length, s of operator time."""
    seed: int = 0
    """Reset seed (and test-split operator index when ``motion`` is None)."""
    progress: bool = True

    def __post_init__(self) -> None:
        if not self.controllers:
            raise ConfigError("the demo needs at least one controller")
        if not (np.isfinite(self.seconds) and self.seconds > 0):
            raise ConfigError(f"seconds must be > 0, got {self.seconds!r}")


class StepTimer(gym.Wrapper):
    """Accumulates the wall-clock time spent inside ``env.step`` (rendering excluded)."""

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        self.step_seconds = 0.0
        self.steps = 0

    def step(self, action):
        t0 = time.perf_counter()
        result = self.env.step(action)
        self.step_seconds += time.perf_counter() - t0
        self.steps += 1
        return result


def run_controller(spec: str, motion: str, seconds: float, seed: int,
                   progress: bool = False) -> tuple[list[np.ndarray], dict[str, Any]]:
    """Record one episode of controller ``spec``; returns its frames and summary."""
    from hrc_env import ENV_ID
    from hrc_env.render import record_episode

    controller = from_spec(spec)
    kwargs = controller.env_kwargs()
    steps = episode_steps(seconds, kwargs)
    env = StepTimer(gym.make(ENV_ID, render_mode="rgb_array", max_episode_steps=steps, **kwargs))
    try:
        controller.check_env(env)
        t0 = time.perf_counter()
        frames, infos = record_episode(env, controller.act, steps, seed=seed, label=controller.spec,
                                       progress=progress, reset_options={"motion": motion})
        wall = time.perf_counter() - t0
        frame_dt = env.unwrapped.config.frame_dt
    finally:
        env.close()
    last = infos[-1]
    duration = env.steps * frame_dt
    summary = {
        "controller": controller.spec, "motion": motion, "seed": seed, "steps": env.steps,
        **episode_metrics(last, duration),
        "min_separation_m": float(min(i["min_separation_m"] for i in infos)),
        "sim_steps_per_s": env.steps / env.step_seconds if env.step_seconds else 0.0,
        "realtime_factor": (duration / env.step_seconds) if env.step_seconds else 0.0,
        "recording_wall_s": wall,
    }
    return frames, summary


def run_demo(cfg: DemoConfig) -> dict[str, Any]:
    """Run every controller on the same operator; write the video and summary.json."""
    from hrc_env.render import side_by_side, write_video

    for spec in cfg.controllers:  # fail on a bad spec before any episode runs
        from_spec(spec)
    motion = cfg.motion or split_motion("test", cfg.seed)
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    videos, runs = [], []
    for spec in cfg.controllers:
        frames, summary = run_controller(spec, motion, cfg.seconds, cfg.seed, cfg.progress)
        videos.append(frames)
        runs.append(summary)
    fps = 1.0 / (runs[0]["duration_s"] / runs[0]["steps"]) if runs[0]["steps"] else 25.0
    video = write_video(out / VIDEO_FILE, side_by_side(videos), fps=fps)
    result = {"config": asdict(cfg), "video": str(video), "runs": runs}
    (out / SUMMARY_FILE).write_text(json.dumps(result, indent=2) + "\n")
    return result
