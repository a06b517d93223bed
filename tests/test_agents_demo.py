"""The demo: the same operator with and without a shield, side by side (headless EGL, tiny)."""

from __future__ import annotations

import json

import imageio.v2 as imageio
import numpy as np
import pytest
import torch
from PIL import Image

from agents.demo import (
    ContactBanner,
    DemoConfig,
    _build,
    _Log,
    choose_operator,
    run_demo,
)
from hrc_env.cli import main
from hrc_env.errors import ConfigError

torch.set_num_threads(1)
TOUCH = "procedural:span_heavy:2"  # the hand meets the moving tool at once; also the parked one
SMALL = {"width": 96, "height": 72, "progress": False}


def _frames(path):
    reader = imageio.get_reader(path)
    try:
        frames = [f for f in reader]
    finally:
        reader.close()
    return frames


def test_demo_single_episode(tmp_path, capsys):
    code = main(["demo", "--out", str(tmp_path), "--controller", "fixed_speed:0.5",
                 "--seconds", "0.4", "--motion", "procedural:hammer:2", "--no-progress",
                 "--width", "64", "--height", "48"])
    assert code == 0
    summary = json.loads((tmp_path / "summary.json").read_text())
    run = summary["runs"][0]
    assert run["controller"] == "fixed_speed:speed=0.5" and run["steps"] == 10
    assert run["sim_steps_per_s"] > 0 and run["motion"] == "procedural:hammer:2"
    for key in ("cycles", "collisions", "moving_collisions", "stopped_contacts",
                "min_separation_m", "time_stopped_s"):
        assert key in run
    assert summary["operator"]["chosen_by"] == "motion"
    frames = _frames(tmp_path / "episode.mp4")
    assert len(frames) == 11 and frames[0].shape == (48, 64, 3)  # reset frame + one per step
    assert np.asarray(Image.open(tmp_path / "frame.png")).shape == (48, 64, 3)
    printed = capsys.readouterr().out
    assert "operator: procedural:hammer:2 (chosen by motion)" in printed


def test_demo_compare_side_by_side(tmp_path, capsys):
    result = run_demo(DemoConfig(out=str(tmp_path), seconds=0.2, progress=True, width=96,
                                 height=72, controllers=("full_speed", "fixed_speed:0.2"),
                                 operator=0))
    err = capsys.readouterr().err
    assert "building scene for full_speed..." in err and "simulating episode (5 steps" in err
    assert [r["controller"] for r in result["runs"]] == ["full_speed", "fixed_speed:speed=0.2"]
    assert result["runs"][0]["motion"] == result["runs"][1]["motion"]  # same operator
    assert result["operator"]["test_split_index"] == 0
    both = _frames(tmp_path / "episode.mp4")
    assert len(both) == 6
    run_demo(DemoConfig(out=str(tmp_path / "one"), seconds=0.04, controllers=("full_speed",),
                        **SMALL))
    one = _frames(tmp_path / "one" / "episode.mp4")[0]
    assert both[0].shape == (one.shape[0], 2 * one.shape[1], 3)  # tiled left to right
    left = both[0][:, : one.shape[1]].astype(int)
    assert abs(left - one.astype(int)).mean() < 4  # left view = same first frame (H.264 lossy)


def _banner_colour(panel: np.ndarray) -> np.ndarray:
    """Mean colour of the banner strip at the bottom of a panel."""
    return panel[-6:-2, 4:-4].reshape(-1, 3).mean(axis=0)


def test_moving_collision_and_touching_a_stopped_robot_are_told_apart(tmp_path):
    """Full speed hits the operator's hand (red banner); a parked robot is touched (amber)."""
    result = run_demo(DemoConfig(out=str(tmp_path), seconds=0.4, motion=TOUCH,
                                 controllers=("full_speed", "fixed_speed:0.0"), **SMALL))
    moving, parked = result["runs"]
    assert moving["moving_collisions"] >= 1
    assert parked["moving_collisions"] == 0 and parked["stopped_contacts"] >= 1
    assert parked["collisions"] == parked["stopped_contacts"]
    assert result["frame"]["chosen_by"] == "first moving collision in the left panel"
    frame = np.asarray(Image.open(tmp_path / "frame.png")).astype(float)
    assert frame.shape == (72, 192, 3)
    red, amber = _banner_colour(frame[:, :96]), _banner_colour(frame[:, 96:])
    assert red[0] > 150 and red[1] < 80 and red[2] < 80, red
    assert amber[0] > 180 and 110 < amber[1] < 190 and amber[2] < 80, amber


def test_contact_banner_classifies_events_by_the_env_counters():
    banner = ContactBanner(hold_s=0.1)
    calm = {"collision": False, "collisions": 0, "moving_collisions": 0}
    assert banner.update(calm, 0.5, 0.04) is None
    # touching at reset, before the env counts anything: judged by joint speed
    assert banner.update({**calm, "collision": True}, 0.0, 0.04) == "stopped"
    assert banner.update(calm, 0.0, 0.04) == "stopped"  # held for hold_s ...
    assert banner.update(calm, 0.0, 0.04) == "stopped"
    assert banner.update(calm, 0.0, 0.04) is None  # ... then gone
    hit = {"collision": True, "collisions": 1, "moving_collisions": 1}
    assert banner.update(hit, 0.0, 0.04) == "moving"  # the counter decides, not the speed now
    assert banner.update({**hit}, 0.0, 0.04) == "moving"  # same event while the limb stays
    for _ in range(3):
        banner.update({**hit, "collision": False}, 0.0, 0.04)
    touch = {"collision": True, "collisions": 2, "moving_collisions": 1}
    assert banner.update(touch, 0.3, 0.04) == "stopped"


def test_operator_rule_takes_the_first_operator_where_the_shield_avoids_the_collision():
    cfg = DemoConfig(out="unused", controllers=("full_speed", "fixed_speed:0.0"), seconds=1.0,
                     min_cycles=0, **SMALL)
    runs = _build(cfg, 25, _Log(False))
    try:
        quiet = "procedural:span_light:1687556863"  # no contact at full speed in its first 1 s
        motion, index, examined = choose_operator(cfg, runs, _Log(False), [quiet, TOUCH])
        assert (motion, index) == (TOUCH, 1)
        assert [row["accepted"] for row in examined] == [False, True]
        assert examined[0]["reference_moving_collision"] is False
        assert examined[1]["shielded_moving_collisions"] == 0
        # with min_cycles 1 the parked robot never qualifies: the first candidate is shown
        strict = DemoConfig(**{**cfg.__dict__, "min_cycles": 1})
        motion, index, examined = choose_operator(strict, runs, _Log(False), [quiet, TOUCH])
        assert (motion, index) == (quiet, 0) and examined[1]["shielded_cycles"] == 0
        # a "shield" that also runs at full speed collides too: rejected
        runs[1] = runs[0]
        assert choose_operator(cfg, runs, _Log(False), [TOUCH])[2][0]["accepted"] is False
    finally:
        for run in runs:
            run.env.close()


def test_demo_bad_config_fails_before_running(tmp_path):
    with pytest.raises(ConfigError, match="unknown controller"):
        run_demo(DemoConfig(out=str(tmp_path / "d"), controllers=("full_speed", "nope")))
    assert not (tmp_path / "d").exists()
    blocker = tmp_path / "file"
    blocker.write_text("x")
    with pytest.raises(ConfigError, match="not writable"):
        run_demo(DemoConfig(out=str(blocker), controllers=("full_speed",), **SMALL))
    for bad in ({"search": -1}, {"width": 8}, {"operator": 1, "motion": TOUCH},
                {"seconds": 0.0}, {"controllers": ()}):
        with pytest.raises(ConfigError):
            DemoConfig(out=str(tmp_path), **bad)
