"""The demo: the same operator with and without the forecast shield, side by side on video.

``run_demo(DemoConfig(out="demo"))`` builds one env per controller (default ``full_speed`` on
``safety="none"`` and ``forecast_yield`` on ``safety="forecast"`` with the SeS-GCN forecaster),
chooses an operator by :data:`RULE`, steps the envs in lockstep on that operator with the same
reset seed, and writes to ``out``:

* ``episode.mp4``: the runs tiled left to right. Each panel's overlay reads time, separation,
  cycles, speed, the forecast alarm and the two kinds of contact counted apart: a red banner
  "collision: robot moving" (the robot's joints were turning at the contact's onset: the ones
  ISO/TS 15066 SSM forbids) and an amber "operator touched stopped robot" (the robot had already
  stopped and the operator reached into it);
* ``frame.png``: one frame of that video, picked by :data:`FRAME_RULE` (the README's picture);
* ``summary.json``: the configuration, the chosen operator and every operator the rule examined,
  and per run the episode metrics (:func:`agents.metrics.episode_metrics`: ``collisions``,
  ``moving_collisions``, ``stopped_contacts``, cycles per minute, ...). The simulation rate in it
  times ``env.step`` alone, without the rendering that the video adds.
"""

from __future__ import annotations

import json
import sys
import tempfile
import time
from collections.abc import Callable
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
FRAME_FILE = "frame.png"
DEFAULT_CONTROLLERS = ("full_speed", "forecast_yield")
RULE = ("the first of the first SEARCH operators of the procedural test split (index 0, 1, ...) "
        "on which the first controller has a moving collision and the last controller has none "
        "while completing at least MIN_CYCLES cycles; operator 0 when none qualifies")
FRAME_RULE = ("the step of the first left-panel moving collision; else of the first contact in "
              "any panel; else the middle of the episode")
#: Seconds a contact banner stays up after the contact ends (a touch can last one frame).
BANNER_HOLD_S = 1.0
_RED, _AMBER, _PANEL = (200, 30, 30), (230, 150, 20), (20, 20, 20)


@dataclass(frozen=True)
class DemoConfig:
    """One demo run (defaults: the README's first command)."""

    out: str
    """Output folder for episode.mp4, frame.png and summary.json."""
    controllers: tuple[str, ...] = DEFAULT_CONTROLLERS
    """Controller specs, run on the same operator and shown left to right. The operator rule
    compares the first (the reference) with the last (the shielded one)."""
    motion: str | None = None
    """Operator motion spec; None: a procedural operator of the held-out test split."""
    operator: int | None = None
    """Index of the test-split operator to show; None: chosen by :data:`RULE`."""
    search: int = 20
    """Test-split operators the rule examines (SEARCH in :data:`RULE`)."""
    min_cycles: int = 1
    """Cycles the shielded run must complete for the rule to pick its operator (MIN_CYCLES)."""
    seconds: float = 20.0
    """Episode length, s of operator time."""
    seed: int = 0
    """Reset seed of every env."""
    width: int = 640
    """Width of one panel (pixels)."""
    height: int = 480
    """Height of one panel (pixels)."""
    progress: bool = True
    """Print progress lines and bars (to stderr)."""

    def __post_init__(self) -> None:
        if not self.controllers:
            raise ConfigError("the demo needs at least one controller")
        if not (np.isfinite(self.seconds) and self.seconds > 0):
            raise ConfigError(f"seconds must be > 0, got {self.seconds!r}")
        for name in ("search", "min_cycles", "seed"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 0:
                raise ConfigError(f"{name} must be an integer >= 0, got {value!r}")
        if self.operator is not None and (isinstance(self.operator, bool) or not isinstance(
                self.operator, int) or self.operator < 0):
            raise ConfigError(f"operator must be an integer >= 0, got {self.operator!r}")
        if self.operator is not None and self.motion is not None:
            raise ConfigError("give either motion or operator, not both")
        for name in ("width", "height"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or not 16 <= value <= 4096:
                raise ConfigError(f"{name} must be an integer in [16, 4096], got {value!r}")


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


class _Log:
    """Short progress lines and tqdm bars on stderr (silent without ``progress``)."""

    def __init__(self, enabled: bool) -> None:
        self.enabled = enabled

    def __call__(self, message: str) -> None:
        if self.enabled:
            print(message, file=sys.stderr, flush=True)

    def bar(self, total: int, desc: str):
        from tqdm import tqdm

        return tqdm(total=total, desc=desc, unit="step", disable=not self.enabled, leave=False,
                    file=sys.stderr)


@dataclass
class _Run:
    """One controller and its env."""

    controller: Any
    env: StepTimer
    label: str


def _check_writable(out: Path) -> None:
    """Fail now, not after the episode, if ``out`` cannot hold the results."""
    try:
        out.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=out):
            pass
    except OSError as exc:
        raise ConfigError(f"output folder {str(out)!r} is not writable: "
                          f"{exc.strerror or exc}") from None


def _label(controller, kwargs: dict[str, Any]) -> str:
    """A panel's title: the controller and what guards it."""
    safety = kwargs.get("safety", "none")
    if safety == "forecast":
        forecaster = kwargs.get("forecaster", "sesgcn")
        name = forecaster if isinstance(forecaster, str) else type(forecaster).__name__
        return f"{controller.name}: forecast shield ({name})"
    if safety == "ssm":
        return f"{controller.name}: ISO/TS 15066 SSM"
    return f"{controller.spec}: no safety layer"


def _build(cfg: DemoConfig, steps: int, log: _Log) -> list[_Run]:
    from hrc_env import ENV_ID
    from hrc_env.scene import SceneConfig

    runs = []
    for spec in cfg.controllers:
        controller = from_spec(spec)
        kwargs = controller.env_kwargs()
        if kwargs.get("safety") == "forecast":
            forecaster = kwargs.get("forecaster", "sesgcn")
            log(f"building scene and loading forecaster {forecaster} for {controller.name}...")
        else:
            log(f"building scene for {controller.name}...")
        scene = SceneConfig(render_width=cfg.width, render_height=cfg.height)
        env = StepTimer(gym.make(ENV_ID, render_mode="rgb_array", max_episode_steps=steps,
                                 scene=scene, **kwargs))
        controller.check_env(env)
        runs.append(_Run(controller, env, _label(controller, kwargs)))
    return runs


def _play(run: _Run, motion: str, seed: int, stop: Callable[[dict], bool] | None = None) -> dict:
    """One unrendered episode; ends early when ``stop(info)`` is true. Returns the last info."""
    obs, info = run.env.reset(seed=seed, options={"motion": motion})
    done = False
    while not done and not (stop is not None and stop(info)):
        obs, _, terminated, truncated, info = run.env.step(run.controller.act(obs, info))
        done = terminated or truncated
    return info


def choose_operator(cfg: DemoConfig, runs: list[_Run], log: _Log,
                    candidates: list[str] | None = None) -> tuple[str, int | None, list]:
    """The motion to show, its index among the candidates and what the rule examined (see
    :data:`RULE`; ``candidates`` default to the first ``cfg.search`` test-split operators)."""
    if cfg.motion is not None:
        return cfg.motion, None, []
    if cfg.operator is not None or len(runs) < 2 or cfg.search == 0:
        index = cfg.operator or 0
        return split_motion("test", index), index, []
    if candidates is None:
        candidates = [split_motion("test", index) for index in range(cfg.search)]
    reference, shielded = runs[0], runs[-1]
    examined = []
    log(f"choosing the operator: the first of {len(candidates)} test-split operators where "
        f"{reference.controller.name} has a moving collision and {shielded.controller.name} "
        f"none, with >= {cfg.min_cycles} cycles...")
    for index, motion in enumerate(candidates):
        ref = _play(reference, motion, cfg.seed, stop=lambda i: i["moving_collisions"] > 0)
        row = {"index": index, "motion": motion,
               "reference_moving_collision": ref["moving_collisions"] > 0}
        if row["reference_moving_collision"]:
            shield = _play(shielded, motion, cfg.seed, stop=lambda i: i["moving_collisions"] > 0)
            row.update(shielded_moving_collisions=int(shield["moving_collisions"]),
                       shielded_cycles=int(shield["cycles_completed"]))
            row["accepted"] = (row["shielded_moving_collisions"] == 0
                               and row["shielded_cycles"] >= cfg.min_cycles)
        else:
            row["accepted"] = False
        examined.append(row)
        log(f"  operator {index:2d} {motion}: " + (
            "accepted" if row["accepted"] else
            "no moving collision at full speed" if not row["reference_moving_collision"] else
            f"shielded run: {row['shielded_moving_collisions']} moving collisions, "
            f"{row['shielded_cycles']} cycles"))
        if row["accepted"]:
            return motion, index, examined
    log(f"no operator among the first {len(candidates)} met the rule; showing the first")
    return candidates[0], 0, examined


class ContactBanner:
    """Which kind of contact one panel shows: ``"moving"``, ``"stopped"`` or None.

    A contact event is classified at its onset by the env's counters (``moving_collisions``
    grows with ``collisions`` when the robot was moving); a contact the env does not count as a
    new event (a limb still on the arm within the protective stop) keeps its event's kind, and
    one before any counted event (at reset) is judged by the robot's joint speed. The banner
    stays up :data:`BANNER_HOLD_S` after the contact ends.
    """

    def __init__(self, hold_s: float = BANNER_HOLD_S, moving_speed: float = 0.01) -> None:
        self.hold_s, self.moving_speed = hold_s, moving_speed
        self.kind: str | None = None
        self.collisions = self.moving = 0
        self.left = 0.0

    def update(self, info: dict, joint_speed: float, dt: float) -> str | None:
        if info["collisions"] > self.collisions:
            self.kind = "moving" if info["moving_collisions"] > self.moving else "stopped"
        elif info["collision"] and self.kind is None:
            self.kind = "moving" if joint_speed > self.moving_speed else "stopped"
        self.collisions, self.moving = info["collisions"], info["moving_collisions"]
        if info["collision"]:
            self.left = self.hold_s
        else:
            self.left -= dt
            if self.left <= 0:
                self.kind = None
        return self.kind


def _fonts(height: int):
    from PIL import ImageFont

    return (ImageFont.load_default(size=max(8, height // 32)),
            ImageFont.load_default(size=max(9, height // 20)))


def draw_panel(frame: np.ndarray, label: str, info: dict, time_s: float, banner: str | None,
               fonts) -> np.ndarray:
    """One panel: ``frame`` with the run's label and state on top and a contact banner below."""
    from PIL import Image, ImageDraw

    small, large = fonts
    moving = int(info["moving_collisions"])
    sep = float(info["min_separation_m"])
    lines = [
        label,
        f"t {time_s:5.2f} s   separation " + (f"{100 * sep:5.1f} cm" if sep > 0 else "contact"),
        f"cycles {info['cycles_completed']}   speed {info['speed_scale']:.2f}",
        f"collisions: robot moving {moving} | stopped robot touched "
        f"{int(info['collisions']) - moving}",
    ]
    if "forecast_min_separation_m" in info:
        ttc = info["time_to_collision_s"]
        lines.append(f"forecast alarm {'YES' if info['forecast_alarm'] else 'no'}"
                     + (f", contact in {ttc:.2f} s" if np.isfinite(ttc) else "")
                     + f"   shield: {info['safety_mode']}")
    image = Image.fromarray(np.ascontiguousarray(frame))
    draw = ImageDraw.Draw(image)
    step = getattr(small, "size", 11) + 3
    width = max(draw.textlength(s, font=small) for s in lines) + 10
    draw.rectangle((0, 0, width, step * len(lines) + 6), fill=_PANEL)
    for i, line in enumerate(lines):
        draw.text((5, 3 + step * i), line, fill=(255, 255, 255), font=small)
    if banner is not None:
        text = ("collision: robot moving" if banner == "moving"
                else "operator touched stopped robot")
        h = getattr(large, "size", 11) + 12
        top = image.height - h
        draw.rectangle((0, top, image.width, image.height),
                       fill=_RED if banner == "moving" else _AMBER)
        tw = draw.textlength(text, font=large)
        draw.text(((image.width - tw) / 2, top + 5), text, fill=(255, 255, 255), font=large)
    return np.asarray(image)


def record(cfg: DemoConfig, runs: list[_Run], motion: str, steps: int,
           log: _Log) -> tuple[list[np.ndarray], list[list[dict]], list[int]]:
    """Step every run in lockstep on ``motion``; the tiled frames, every run's infos (reset's
    first) and the frame indices of the left panel's moving-collision onsets."""
    fonts = _fonts(cfg.height)
    dt = runs[0].env.unwrapped.config.frame_dt
    obs, infos, banners, done = [], [], [], []
    for run in runs:
        o, info = run.env.reset(seed=cfg.seed, options={"motion": motion})
        obs.append(o)
        infos.append([info])
        banners.append(ContactBanner())
        done.append(False)
    last_panels = [None] * len(runs)
    frames, onsets = [], []
    bar = log.bar(steps, "simulating")
    for k in range(steps + 1):
        for i, run in enumerate(runs):
            if k > 0 and not done[i]:
                o, _, terminated, truncated, info = run.env.step(
                    run.controller.act(obs[i], infos[i][-1]))
                obs[i] = o
                infos[i].append(info)
                done[i] = terminated or truncated
                if i == 0 and info["moving_collisions"] > infos[0][-2]["moving_collisions"]:
                    onsets.append(k)
            elif k > 0:
                continue  # an ended run holds its last panel
            info = infos[i][-1]
            speed = float(np.max(np.abs(run.env.unwrapped.robot_state()[1])))
            kind = banners[i].update(info, speed, dt)
            last_panels[i] = draw_panel(run.env.render(), run.label, info, k * dt, kind, fonts)
        frames.append(np.concatenate(last_panels, axis=1))
        if k > 0:
            bar.update(1)
        if all(done):
            break
    bar.close()
    return frames, infos, onsets


def pick_frame(infos: list[list[dict]], onsets: list[int], n_frames: int) -> tuple[int, str]:
    """Index of the README frame and why (see :data:`FRAME_RULE`)."""
    if onsets:
        return onsets[0], "first moving collision in the left panel"
    for k in range(n_frames):
        if any(k < len(run) and run[k]["collision"] for run in infos):
            return k, "first contact"
    return n_frames // 2, "middle of the episode"


def run_demo(cfg: DemoConfig) -> dict[str, Any]:
    """Choose the operator, record every controller on it, write the video, frame and summary."""
    from PIL import Image

    from hrc_env.render import write_video

    log = _Log(cfg.progress)
    for spec in cfg.controllers:  # fail on a bad spec before anything is built
        from_spec(spec)
    out = Path(cfg.out)
    _check_writable(out)
    steps = episode_steps(cfg.seconds, from_spec(cfg.controllers[0]).env_kwargs())
    runs = _build(cfg, steps, log)
    try:
        motion, index, examined = choose_operator(cfg, runs, log)
        log(f"simulating episode ({steps} steps, {len(runs)} runs in lockstep) on {motion}...")
        for run in runs:
            run.env.step_seconds, run.env.steps = 0.0, 0
        t0 = time.perf_counter()
        frames, infos, onsets = record(cfg, runs, motion, steps, log)
        wall = time.perf_counter() - t0
        dt = runs[0].env.unwrapped.config.frame_dt
        summaries = []
        for run, run_infos in zip(runs, infos, strict=True):
            env = run.env
            duration = env.steps * dt
            summaries.append({
                "controller": run.controller.spec, "label": run.label, "motion": motion,
                "seed": cfg.seed, "steps": env.steps, **episode_metrics(run_infos[-1], duration),
                "min_separation_m": float(min(i["min_separation_m"] for i in run_infos)),
                "sim_steps_per_s": env.steps / env.step_seconds if env.step_seconds else 0.0,
                "realtime_factor": duration / env.step_seconds if env.step_seconds else 0.0,
                "recording_wall_s": wall,
            })
    finally:
        for run in runs:
            run.env.close()
    log(f"writing {out / VIDEO_FILE}...")
    video = write_video(out / VIDEO_FILE, frames, fps=1.0 / dt)
    frame_index, why = pick_frame(infos, onsets, len(frames))
    Image.fromarray(frames[frame_index]).save(out / FRAME_FILE)
    chosen_by = ("motion" if cfg.motion is not None else "operator" if cfg.operator is not None
                 else "rule" if examined else "default")
    result = {
        "config": asdict(cfg),
        "operator": {"motion": motion, "test_split_index": index, "chosen_by": chosen_by,
                     "rule": RULE.replace("SEARCH", str(cfg.search)).replace(
                         "MIN_CYCLES", str(cfg.min_cycles)), "examined": examined},
        "video": str(video),
        "frame": {"file": str(out / FRAME_FILE), "index": frame_index,
                  "time_s": frame_index * dt, "chosen_by": why, "rule": FRAME_RULE},
        "runs": summaries,
    }
    (out / SUMMARY_FILE).write_text(json.dumps(result, indent=2) + "\n")
    return result
