"""Videos of episodes: frames from the env's camera with a text overlay, written with imageio.

The overlay shows what a viewer wants to read off a frame: time, current separation (red when
in contact), cycles, collisions, the executed speed and, with forecast safety, the alarm.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from hrc_env.errors import ConfigError

VIDEO_SUFFIXES = (".mp4", ".gif")


def overlay(frame: np.ndarray, lines: Sequence[str], alert: bool = False) -> np.ndarray:
    """Draw ``lines`` of text in the top-left corner of an RGB frame (returns a new array)."""
    from PIL import Image, ImageDraw

    image = Image.fromarray(np.ascontiguousarray(frame))
    draw = ImageDraw.Draw(image)
    height = 12 * len(lines) + 6
    width = 8 + 7 * max((len(s) for s in lines), default=0)
    draw.rectangle((0, 0, width, height), fill=(160, 20, 20) if alert else (20, 20, 20))
    for i, line in enumerate(lines):
        draw.text((4, 3 + 12 * i), line, fill=(255, 255, 255))
    return np.asarray(image)


def info_lines(info: dict[str, Any], time_s: float, label: str | None = None) -> list[str]:
    """The overlay text for one step's ``info``."""
    lines = [] if label is None else [label]
    lines += [
        f"t {time_s:5.2f} s   separation {100 * info['min_separation_m']:6.1f} cm",
        f"cycles {info['cycles_completed']}   collisions {info['collisions']}",
        f"speed {info['speed_scale']:.2f} (cmd {info['speed_command']:.2f})",
    ]
    if "forecast_alarm" in info:
        ttc = info["time_to_collision_s"]
        lines.append(f"forecast alarm {'YES' if info['forecast_alarm'] else 'no '}"
                     + (f"  ttc {ttc:.2f} s" if np.isfinite(ttc) else ""))
    return lines


def write_video(path: str | Path, frames: Sequence[np.ndarray], fps: float) -> Path:
    """Write frames to ``.mp4`` (H.264 via imageio-ffmpeg) or ``.gif``, creating the folder."""
    import imageio.v2 as imageio

    path = Path(path)
    if path.suffix not in VIDEO_SUFFIXES:
        raise ConfigError(f"video path must end in one of {VIDEO_SUFFIXES}, got {path.name!r}")
    if len(frames) == 0:
        raise ConfigError("no frames to write")
    path.parent.mkdir(parents=True, exist_ok=True)
    if path.suffix == ".gif":
        imageio.mimsave(path, list(frames), duration=1.0 / fps, loop=0)
    else:
        with imageio.get_writer(path, fps=fps, codec="libx264", quality=7,
                                macro_block_size=1) as writer:
            for f in frames:
                writer.append_data(f)
    return path


def record_episode(
    env, act: Callable[[np.ndarray, dict], np.ndarray], steps: int, seed: int | None = 0,
    label: str | None = None, progress: bool = False, reset_options: dict | None = None,
) -> tuple[list[np.ndarray], list[dict[str, Any]]]:
    """Run one episode of ``env`` (render_mode "rgb_array") with ``act(obs, info)`` and return the
    overlaid frames and every step's info (the first entry is the reset's)."""
    from tqdm import tqdm

    if env.render_mode != "rgb_array":
        raise ConfigError("record_episode needs an env made with render_mode='rgb_array'")
    obs, info = env.reset(seed=seed, options=reset_options)
    dt = env.unwrapped.config.frame_dt
    frames = [overlay(env.render(), info_lines(info, 0.0, label))]
    infos = [info]
    for k in tqdm(range(steps), desc=label or "episode", disable=not progress, unit="step"):
        obs, _, terminated, truncated, info = env.step(act(obs, info))
        infos.append(info)
        frames.append(overlay(env.render(), info_lines(info, (k + 1) * dt, label),
                              alert=info["collision"]))
        if terminated or truncated:
            break
    return frames, infos


def side_by_side(videos: Sequence[Sequence[np.ndarray]]) -> list[np.ndarray]:
    """Tile equally sized frame sequences side by side; shorter ones hold their last frame."""
    if not videos:
        raise ConfigError("side_by_side needs at least one video")
    n = max(len(v) for v in videos)
    return [np.concatenate([v[min(i, len(v) - 1)] for v in videos], axis=1) for i in range(n)]
