"""Online recalibration of the clearance margins (``ShieldConfig(online_rate=...)``): the
tracked margin follows the forecast's real clearance error, scores each forecast frame when it
comes due, ignores operators far from the robot, and reaches the env's shield."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import hrc_env
from agents.controllers import from_spec
from hrc_env.errors import ConfigError
from hrc_env.geometry import min_capsule_distance
from hrc_env.motion import load
from hrc_env.robot import Iiwa14
from hrc_env.safety.online import OnlineMargins
from hrc_env.safety.shield import ShieldConfig
from hrc_env.skeleton import LIMB_RADII, NUM_LIMBS, limb_segments
from hrc_env.workcell import DEFAULT_WORKCELL

H = 25
ROBOT = Iiwa14(DEFAULT_WORKCELL.robot_base_transform())
Q = np.array([0.0, 0.6, 0.0, -1.2, 0.0, 0.8, 0.0])


def _operator_near(distance: float) -> np.ndarray:
    """A recorded-like operator pose (procedural frame) moved so that its nearest limb is
    ``distance`` m from the robot at ``Q``, along the line from the robot's flange to it."""
    pose = load("procedural:polish:0").positions[0].copy()
    caps = ROBOT.link_capsules(Q)
    d = min_capsule_distance(limb_segments(pose), LIMB_RADII, caps, ROBOT.capsule_radii).distance
    away = pose.mean(axis=0) - caps[-1, 1]
    away[2] = 0.0
    away /= np.linalg.norm(away)
    for _ in range(20):  # a few secant steps: distance is monotone along this line
        pose = pose + (distance - d) * away
        d = float(min_capsule_distance(limb_segments(pose), LIMB_RADII, caps,
                                       ROBOT.capsule_radii).distance)
    assert abs(d - distance) < 1e-3
    return pose


def _tracker(base: float = 0.0, rate: float = 0.005, levels=(0.1, 0.5)) -> OnlineMargins:
    margins = np.full((H, NUM_LIMBS), base)
    return OnlineMargins(margins, margins, levels, ROBOT, rate=rate, max_extra=0.3, near_m=0.5)


def test_margin_tracks_an_under_forecast_and_misses_at_the_level():
    """The forecast says the operator is 0.1 m farther from the robot than they come: the
    calibrated margin (0) grows to that error, then misses it about alpha of the time."""
    truth, forecast = _operator_near(0.15), _operator_near(0.25)
    on = _tracker()
    for _ in range(400):
        on.observe(truth, Q, np.repeat(forecast[None], H, axis=0))
    before = on.misses.copy()
    steps = 400
    for _ in range(steps):
        on.observe(truth, Q, np.repeat(forecast[None], H, axis=0))
    moving, parked = on.margins()[:, :, 0]
    assert np.all(np.abs(moving - 0.1) < 0.01)
    assert np.all(np.abs(parked - 0.1) < 0.01)
    share = (on.misses - before) / steps
    assert np.allclose(share[0], 0.1, atol=0.02) and np.allclose(share[1], 0.5, atol=0.02)


def test_margins_never_shrink_below_the_calibration():
    """A forecast 0.05 m closer to the robot than the operator comes: the 0.2 m calibrated
    margin stays as it is (a tracker that also shrank it let more collisions through), and a
    margin raised by a run of misses comes back down to it."""
    truth, closer, farther = _operator_near(0.2), _operator_near(0.15), _operator_near(0.5)
    on = _tracker(base=0.2, rate=0.02)
    for _ in range(300):
        on.observe(truth, Q, np.repeat(closer[None], H, axis=0))
    assert np.all(on.margins() == 0.2) and on.misses.sum() == 0 and on.scored.min() > 250
    for _ in range(30):  # 0.3 m under-forecast: misses raise the margins
        on.observe(truth, Q, np.repeat(farther[None], H, axis=0))
    assert on.margins()[0, 0, 0] > 0.3
    for _ in range(2000):
        on.observe(truth, Q, np.repeat(closer[None], H, axis=0))
    assert np.all(on.margins() == 0.2)


def test_each_frame_is_scored_when_it_comes_due():
    """Only frame 4 (0-based) of the first forecast is wrong: it is scored, as a miss, at the
    fifth observation after that forecast, against frame 4's offset, and no other frame is."""
    truth, far = _operator_near(0.1), _operator_near(0.4)
    on = _tracker(base=0.05)  # exact frames stay covered while the offsets step down
    first = np.repeat(truth[None], H, axis=0)
    first[4] = far
    on.observe(truth, Q, first)
    for step in range(1, 8):
        on.observe(truth, Q, np.repeat(truth[None], H, axis=0))
        assert on.misses[0, 4] == (1 if step >= 5 else 0), step
    assert on.misses[:, np.arange(H) != 4].sum() == 0
    assert on.offsets[0, 4] > 0 and on.offsets[0, 3] == 0


def test_operators_far_from_the_robot_do_not_score():
    truth, forecast = _operator_near(0.8), _operator_near(1.2)
    on = _tracker(base=0.05)
    for _ in range(50):
        on.observe(truth, Q, np.repeat(forecast[None], H, axis=0))
    assert on.scored.sum() == 0 and np.all(on.offsets == 0)
    on.observe(truth, Q, None)  # a step without a forecast: nothing kept for it
    assert not on._filled[50 % H]


@pytest.mark.parametrize("kw, field", [({"online_rate": -0.01}, "online_rate"),
                                       ({"online_rate": float("nan")}, "online_rate"),
                                       ({"online_max_extra": -1.0}, "online_max_extra"),
                                       ({"online_rate": 0.01, "margins": "fixed"}, "online_rate")])
def test_bad_online_settings_are_refused(kw, field):
    with pytest.raises(ConfigError, match=field):
        ShieldConfig(**kw)


def test_online_shield_in_the_env():
    """With a rate the env's shield decides each step on the tracker's margins of that moment
    (the margin it reports), some offset grows, and a reset brings back the calibrated margins;
    with rate 0 they stay calibrated."""
    env = gym.make(hrc_env.ENV_ID, safety="forecast", max_episode_steps=400,
                   shield=ShieldConfig(online_rate=0.02)).unwrapped
    env.reset(seed=2)
    online = env.safety.online
    for _ in range(300):
        before = online.margins()
        reported = env.step(np.ones(1, np.float32))[4]["safety_margin_m"]
        assert reported == pytest.approx(before[0, -1].max())
    assert online.scored.sum() > 0 and online.offsets.max() > 0
    env.reset(seed=2)
    assert np.all(online.offsets == 0)
    static = gym.make(hrc_env.ENV_ID, safety="forecast", max_episode_steps=400).unwrapped
    static.reset(seed=2)
    assert static.safety.online is None
    reported = {static.step(np.ones(1, np.float32))[4]["safety_margin_m"] for _ in range(100)}
    assert reported == {pytest.approx(online.base[0, -1].max())}


def test_controller_spec_reaches_the_shield():
    ctrl = from_spec("forecast_yield:online_rate=0.005")
    assert ctrl.env_kwargs()["shield"].online_rate == 0.005
    with pytest.raises(ConfigError, match="online_rate"):
        from_spec("forecast_yield:online_rate=0.5")
