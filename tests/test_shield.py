"""Shield: mode by time to collision, hold-time hysteresis, counters, forecast guards."""

from __future__ import annotations

import math

import numpy as np
import pytest

import forecaster
from hrc_env.errors import ConfigError, ForecastError, MotionError
from hrc_env.safety.detector import Detection, ForecastCollisionDetector
from hrc_env.safety.shield import (
    ForecastShield,
    SafetyCommand,
    Shield,
    ShieldConfig,
    checked_forecast,
    effective_speed,
)
from hrc_env.safety.ssm import SSMMonitor

H, DT = 25, 0.04


def detection(ttc: float | None) -> Detection:
    """A detector result whose first alarm frame lies ``ttc`` s ahead (None: no alarm)."""
    per_frame = np.full(H, 0.5)
    frame = H - 1
    if ttc is not None:
        frame = round(ttc / DT) - 1
        per_frame[frame:] = 0.05
    return Detection(alarm=ttc is not None, time_to_collision=math.inf if ttc is None else ttc,
                     limb="r_wrist", link="link7", min_separation=float(per_frame.min()),
                     per_frame=per_frame, frame=frame)


def test_mode_is_chosen_by_time_to_collision():
    shield = Shield(ShieldConfig(stop_ttc=0.4, slow_ttc=0.8, hold_time=0.0))
    cmd = shield.from_detection(detection(0.2))
    assert (cmd.speed_cap, cmd.mode) == (0.0, "stop")
    assert shield.from_detection(detection(0.4)).mode == "stop"      # boundary is inclusive
    assert shield.from_detection(detection(0.6)).speed_cap == 0.3
    assert shield.from_detection(detection(0.6)).mode == "slow"
    assert shield.from_detection(detection(0.96)).mode == "nominal"  # alarm beyond slow_ttc
    assert shield.from_detection(detection(None)).speed_cap == 1.0
    assert "r_wrist" in shield.from_detection(detection(0.2)).reason


def test_resume_only_after_hold_time_clear():
    shield = Shield(ShieldConfig(hold_time=0.4))             # 10 steps of 40 ms
    assert shield.from_detection(detection(0.2)).mode == "stop"
    modes = [shield.from_detection(detection(None)).mode for _ in range(12)]
    assert modes == ["stop"] * 9 + ["nominal"] * 3
    # A flickering forecast (alarm every 5th step) never lets it resume.
    shield.reset()
    modes = [shield.from_detection(detection(0.2 if i % 5 == 0 else None)).mode
             for i in range(40)]
    assert set(modes) == {"stop"}
    assert shield.stats.interventions == 1 and shield.stats.stops == 1
    assert shield.stats.time_stopped == pytest.approx(40 * DT)


def test_relaxes_through_the_strictest_pending_request():
    shield = Shield(ShieldConfig(hold_time=0.12))            # 3 steps
    shield.from_detection(detection(0.2))                    # stop
    seq = [detection(0.8), detection(None), detection(None),  # slow pending -> slow after 3
           detection(None), detection(None), detection(None)]  # then 3 clear -> nominal
    assert [shield.from_detection(d).mode for d in seq] == [
        "stop", "stop", "slow", "slow", "slow", "nominal"]
    # A stricter request applies at once, from any mode.
    assert shield.from_detection(detection(0.8)).mode == "slow"
    assert shield.from_detection(detection(0.2)).mode == "stop"


def test_counters_count_interventions_and_time():
    shield = Shield(ShieldConfig(hold_time=0.0))
    pattern = [0.2, 0.2, None, None, 0.8, 0.2, None, 0.8, None]
    for ttc in pattern:
        shield.from_detection(detection(ttc))
    stats = shield.stats
    assert stats.interventions == 3                          # three departures from nominal
    assert stats.stops == 2                                  # entered stop twice
    assert stats.time_stopped == pytest.approx(3 * DT)
    assert stats.time_slowed == pytest.approx(2 * DT)
    shield.reset()
    assert shield.stats.interventions == 0 and shield.mode == "nominal"


def test_ssm_verdicts_and_faults_drive_the_shield():
    monitor = SSMMonitor()
    shield = Shield(ShieldConfig(hold_time=0.0))
    assert shield.from_ssm(monitor.check(0.1, 0.5, 0.3)).mode == "stop"
    assert shield.from_ssm(monitor.check(0.9, 0.5, 0.3)).mode == "slow"
    assert shield.from_ssm(monitor.check(2.0, 0.5, 0.3)).mode == "nominal"
    cmd = shield.fault("forecast has NaN")
    assert cmd.speed_cap == 0.0 and "forecast has NaN" in cmd.reason


def test_safety_layer_can_only_slow():
    assert effective_speed(0.8, SafetyCommand(0.3, "slow")) == 0.3
    assert effective_speed(0.2, SafetyCommand(0.3, "slow")) == 0.2
    assert effective_speed(0.5, SafetyCommand(1.0, "nominal")) == 0.5


def test_checked_forecast_turns_bad_output_into_a_stop():
    good = np.zeros((H, 15, 3))
    assert checked_forecast(good).ok and checked_forecast(good[None]).ok
    for bad, words in [(good[:24], "shape"), (np.full((H, 15, 3), np.nan), "non-finite"),
                       (np.zeros((2, H, 15, 3)), "shape"), ("junk", "numeric")]:
        result = checked_forecast(bad)
        assert not result.ok and words in result.reason
        assert result.command.speed_cap == 0.0 and result.command.mode == "stop"


class Broken:
    """Wraps a forecaster and spoils its output from call ``after`` on."""

    def __init__(self, spoil, after: int = 0):
        self.inner, self.spoil, self.after, self.calls = forecaster.make("const_velocity"), spoil, \
            after, 0

    def predict(self, past):
        self.calls += 1
        out = self.inner.predict(past)
        return self.spoil(out) if self.calls > self.after else out


class SphereAt:
    capsule_names = ("ball",)
    capsule_radii = np.array([0.05])

    def link_capsules(self, q):
        centre = np.stack([q[..., 0], q[..., 1], q[..., 2]], axis=-1)
        return np.repeat(centre[..., None, None, :], 2, axis=-2)


def history(x_speed: float = 0.0) -> np.ndarray:
    """12 frames of a standing operator (right wrist at (0.8, 0, 1.4)) walking along +x."""
    pose = np.array([
        [0.0, 0.0, 1.0], [-0.09, 0.0, 0.92], [-0.09, 0.0, 0.5], [-0.09, 0.0, 0.1],
        [0.09, 0.0, 0.92], [0.09, 0.0, 0.5], [0.09, 0.0, 0.1], [0.0, 0.1, 1.62],
        [0.0, 0.0, 1.45], [0.2, 0.0, 1.4], [0.5, 0.0, 1.4], [0.8, 0.0, 1.4],
        [-0.2, 0.0, 1.4], [-0.5, 0.0, 1.4], [-0.8, 0.0, 1.4],
    ])
    frames = np.repeat(pose[None], 12, axis=0)
    frames[..., 0] += x_speed * DT * np.arange(12)[:, None]
    return frames


def test_forecast_shield_checks_at_construction_and_stops_at_run_time():
    det = ForecastCollisionDetector(robot=SphereAt())
    with pytest.raises(ForecastError, match="non-finite"):
        ForecastShield(Broken(lambda out: out * np.nan), det)
    with pytest.raises(ForecastError, match=r"expected \(1, 25, 15, 3\)"):
        ForecastShield(Broken(lambda out: out[:, :20]), det)
    with pytest.raises(ForecastError, match="predict"):
        ForecastShield(object(), det)

    guard = ForecastShield(Broken(lambda out: out * np.nan, after=4), det,  # probe + 3 steps
                           Shield(ShieldConfig(hold_time=0.0)))
    plan_q = np.zeros((H, 7))
    plan_q[:, :3] = [2.0, 0.0, 1.4]                          # ball 1.2 m beyond the right wrist
    assert guard.step(history(), plan_q=plan_q).mode == "nominal"
    # The operator walks towards the ball at 1 m/s: forecast alarm within the horizon.
    cmd = guard.step(history(x_speed=1.0), plan_q=plan_q)
    assert cmd.mode in ("slow", "stop") and guard.last_detection.alarm
    assert guard.step(history(), plan_q=plan_q).mode == "nominal"
    cmd = guard.step(history(), plan_q=plan_q)               # 4th step: NaN forecast
    assert cmd.mode == "stop" and "non-finite" in cmd.reason and guard.last_forecast is None
    with pytest.raises(MotionError, match="10"):
        guard.step(history()[:9], plan_q=plan_q)
    with pytest.raises(ConfigError, match="exactly one"):
        guard.step(history())


def test_shield_config_validation():
    with pytest.raises(ConfigError, match="slow_ttc"):
        ShieldConfig(stop_ttc=0.8, slow_ttc=0.5)
    with pytest.raises(ConfigError, match="slow_cap"):
        ShieldConfig(slow_cap=1.5)
    with pytest.raises(ConfigError, match="'nominal', 'slow', 'stop'"):
        Shield().request("brake")
