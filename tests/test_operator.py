"""The operator's playback: reactive turn-taking at the bay, and scripted playback."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

from hrc_env.errors import ConfigError, MotionError
from hrc_env.motion import Motion
from hrc_env.motion.procedural import generate
from hrc_env.operator import OperatorConfig, OperatorPlayback

DT = 0.04


def clip(turns, frames: int = 60) -> Motion:
    """A clip whose frame k has every joint at (k, 0, 0), with ``turns`` metadata."""
    pos = np.zeros((frames, 15, 3))
    pos[:, :, 0] = np.arange(frames)[:, None]
    return Motion(pos, np.ones((frames, 15), bool), 25.0, "test", None, None,
                  {"turns": turns})


def play(motion, busy, steps: int, **cfg):
    """Clip frames played over ``steps`` steps from frame 9, ``busy(step, t0, t1)`` the robot."""
    op = OperatorPlayback(OperatorConfig(**cfg), DT)
    op.reset(motion, 9)
    played, waiting, asked = [], [], []
    for step in range(steps):
        def robot_in_bay(t0, t1, step=step):
            asked.append((step, t0, t1))
            return busy(step)
        op.advance(robot_in_bay)
        played.append(op.frame)
        waiting.append(op.waiting)
    return op, np.array(played), np.array(waiting), asked


def test_scripted_playback_ignores_turns():
    op, played, waiting, asked = play(clip([[0.8, 0.6, 0.2]]), lambda s: True, 30,
                                      turn_taking="scripted")
    assert played.tolist() == list(range(10, 40)) and not waiting.any() and not asked


def test_no_wait_while_the_robot_is_clear_and_the_check_covers_the_hands_arrival():
    # Turn at 0.8 s = frame 20, reached on step 10; the lead (0.6 s) plus the margin (0.4 s).
    op, played, waiting, asked = play(clip([[0.8, 0.6, 0.2]]), lambda s: False, 30)
    assert played.tolist() == list(range(10, 40)) and not waiting.any()
    assert asked == [(10, 0.6, pytest.approx(1.0))] and op.waits == 0


def test_waits_at_the_turn_while_the_robot_is_in_the_bay_then_reacts():
    # The robot is in the bay until step 19; the reaction is 0.2 s (5 steps) after that.
    op, played, waiting, _ = play(clip([[0.8, 0.6, 0.2]]), lambda s: s < 20, 40)
    held = np.flatnonzero(played == 20)
    assert held[0] == 10 and waiting[10] and op.waits == 1
    # Seen clear from step 20: on the 5th clear step (0.2 s, step 24) the operator moves on.
    assert held[-1] == 23 and played[24] == 21 and not waiting[24:].any()
    assert np.all(np.diff(played[24:]) == 1)


def test_a_robot_that_never_leaves_is_waited_for_at_most_max_wait():
    op, played, waiting, _ = play(clip([[0.8, 0.6, 0.2]]), lambda s: True, 60, max_wait=1.0)
    assert np.sum(played == 20) == 25  # the turn's step and 24 more: 1.0 s
    assert played[-1] > 20 and op.waits == 1


def test_turns_before_the_start_are_skipped_and_each_turn_is_taken_once():
    turns = [[0.2, 0.6, 0.2], [0.8, 0.6, 0.2], [1.2, 0.6, 0.08]]  # frames 5, 20, 30
    # Frame 20 on step 10 (held to step 14), frame 30 on step 24 (held to 25: 0.08 s clear).
    op, played, waiting, asked = play(clip(turns), lambda s: s in (10, 24), 40)
    assert [a[0] for a in asked] == [10, 11, 12, 13, 14, 15, 24, 25, 26]
    assert op.waits == 2 and played[24] == played[25] == 30 and played[26] == 31


def test_past_now_and_future_follow_the_played_frames():
    motion = clip([[0.8, 0.6, 0.2]])
    op = OperatorPlayback(OperatorConfig(), DT)
    op.reset(motion, 9)
    for _ in range(11):  # frame 20, where the robot is in the bay
        op.advance(lambda t0, t1: True)
    assert op.waiting and op.frame == 20
    np.testing.assert_array_equal(op.future(5)[:, 0, 0], [20] * 5)  # keeps still
    op.advance(lambda t0, t1: True)
    np.testing.assert_array_equal(op.past(4)[:, 0, 0], [18, 19, 20, 20])
    np.testing.assert_array_equal(op.now(back=2)[0], [19, 0, 0])
    for _ in range(5):
        op.advance(lambda t0, t1: False)
    assert not op.waiting
    np.testing.assert_array_equal(op.future(3)[:, 0, 0], [22, 23, 24])
    assert op.trajectory().shape == (10 + 17, 15, 3)


def test_the_clip_runs_out_only_when_not_waiting():
    op = OperatorPlayback(OperatorConfig(), DT)
    op.reset(clip([[0.8, 0.6, 1.0]], frames=21), 9)
    for _ in range(11):
        op.advance(lambda t0, t1: True)
    assert op.frame == 20 and op.waiting and not op.finished
    for _ in range(40):
        op.advance(lambda t0, t1: False)
    assert op.finished


@pytest.mark.parametrize("turns", [[[np.nan, 0.6, 0.2]], [[0.8, -0.1, 0.2]], [[0.8, 0.6]],
                                   [["soon", 0.6, 0.2]], [0.8, 0.6, 0.2]])
def test_malformed_turns_are_refused(turns):
    op = OperatorPlayback(OperatorConfig(), DT)
    with pytest.raises(MotionError, match="turns"):
        op.reset(clip(turns), 9)


@pytest.mark.parametrize("kwargs", [{"turn_taking": "polite"}, {"bay_radius": -0.1},
                                    {"max_wait": float("nan")}, {"turn_margin": True}])
def test_bad_operator_config_is_refused(kwargs):
    with pytest.raises(ConfigError, match="OperatorConfig"):
        OperatorConfig(**kwargs)
    with pytest.raises(ConfigError):
        gym.make("hrc_env:CHICO-HRC-v0", operator=kwargs)


def test_procedural_clips_record_their_turns_within_the_clip():
    for action in ("place-lp", "span_light", "lift"):
        motion = generate(action, 3)
        turns = np.asarray(motion.metadata["turns"])
        assert len(turns) >= 3, action
        assert np.all((turns[:, 0] >= 0) & (turns[:, 0] < motion.duration))
        assert np.all(np.diff(turns[:, 0]) > 0) and np.all(turns[:, 2] > 0)
    assert generate("hammer", 3).metadata["turns"] == []  # no bay picks
    # the bay picks that do not wait are recorded apart: about ProceduralConfig.impatience
    clips = [generate("place-lp", seed) for seed in range(20)]
    patient = sum(len(m.metadata["turns"]) for m in clips)
    impatient = sum(len(m.metadata["impatient_reaches"]) for m in clips)
    assert 0.05 < impatient / (patient + impatient) < 0.3
    later = motion.slice(250)  # a slice keeps its turns at the same frames
    assert later.metadata["turns"][0][0] == pytest.approx(turns[turns[:, 0] >= 10.0][0, 0] - 10)


def _stall_in_the_bay(turn_taking: str):
    """Full speed until the tool is in the bay, then a stop there for 12 s: what the operator
    does meanwhile. Returns the env, the played clip frames and the waiting flags."""
    env = gym.make("hrc_env:CHICO-HRC-v0", motion="procedural:place-lp:1",
                   operator={"turn_taking": turn_taking}).unwrapped
    env.reset(seed=0)
    frames, waiting = [], []
    while not env.robot_in_bay(0.0, 0.0):
        _, _, _, _, info = env.step(np.ones(1, np.float32))
    for _ in range(300):
        _, _, _, _, info = env.step(np.zeros(1, np.float32))
        frames.append(info["frame"])
        waiting.append(info["operator_waiting"])
    return env, np.array(frames), np.array(waiting)


def test_a_reactive_operator_waits_for_a_robot_stalled_in_the_bay():
    env, frames, waiting = _stall_in_the_bay("reactive")
    assert waiting.any() and env.operator.waits >= 1
    assert np.all(np.diff(frames)[waiting[1:] & waiting[:-1]] == 0)  # holds still
    _, frames_s, waiting_s = _stall_in_the_bay("scripted")
    assert not waiting_s.any() and np.all(np.diff(frames_s) == 1)
