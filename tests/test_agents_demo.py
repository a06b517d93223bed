"""The demo: one episode to video + summary, and a side-by-side comparison (headless EGL)."""

from __future__ import annotations

import json

import imageio.v2 as imageio
import pytest
import torch

from agents.demo import DemoConfig, run_demo
from hrc_env.cli import main
from hrc_env.errors import ConfigError

torch.set_num_threads(1)


def _frames(path):
    reader = imageio.get_reader(path)
    try:
        frames = [f for f in reader]
    finally:
        reader.close()
    return frames


def test_demo_single_episode(tmp_path, capsys):
    code = main(["demo", "--out", str(tmp_path), "--controller", "fixed_speed:0.5",
                 "--seconds", "0.4", "--motion", "procedural:hammer:2", "--no-progress"])
    assert code == 0
    summary = json.loads((tmp_path / "summary.json").read_text())
    run = summary["runs"][0]
    assert run["controller"] == "fixed_speed:speed=0.5" and run["steps"] == 10
    assert run["sim_steps_per_s"] > 0 and run["motion"] == "procedural:hammer:2"
    for key in ("cycles", "collisions", "min_separation_m", "time_stopped_s"):
        assert key in run
    frames = _frames(tmp_path / "episode.mp4")
    assert len(frames) == 11  # the reset frame and one per step


def test_demo_compare_side_by_side(tmp_path):
    result = run_demo(DemoConfig(out=str(tmp_path), seconds=0.2, progress=False,
                                 controllers=("full_speed", "fixed_speed:0.2")))
    assert [r["controller"] for r in result["runs"]] == ["full_speed", "fixed_speed:speed=0.2"]
    assert result["runs"][0]["motion"] == result["runs"][1]["motion"]  # same operator
    both = _frames(tmp_path / "episode.mp4")
    assert len(both) == 6
    run_demo(DemoConfig(out=str(tmp_path / "one"), seconds=0.04, progress=False,
                        controllers=("full_speed",)))
    one = _frames(tmp_path / "one" / "episode.mp4")[0]
    assert both[0].shape == (one.shape[0], 2 * one.shape[1], 3)  # tiled left to right
    left = both[0][:, : one.shape[1]].astype(int)
    assert abs(left - one.astype(int)).mean() < 4  # left view = same first frame (H.264 lossy)


def test_demo_bad_controller_fails_before_running(tmp_path):
    with pytest.raises(ConfigError, match="unknown controller"):
        run_demo(DemoConfig(out=str(tmp_path / "d"), controllers=("full_speed", "nope")))
    assert not (tmp_path / "d").exists()
