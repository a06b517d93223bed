"""Forecast collision detector: exact distances, closed-form time to collision, bad input."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hrc_env.errors import ConfigError, ForecastError
from hrc_env.geometry import capsule_distances, segment_distance
from hrc_env.robot import Iiwa14
from hrc_env.safety.detector import (
    CHICO_CHAIN_LINKS,
    DetectorConfig,
    ForecastCollisionDetector,
    chain_capsules,
    frame_separations,
    limb_link_distances,
)
from hrc_env.skeleton import LIMB_NAMES, LIMB_RADII, limb_segments

DT, H = 0.04, 25
FOREARM_R = LIMB_RADII[LIMB_NAMES.index("r_forearm")]


class SphereOnALine:
    """A one-capsule 'robot': a sphere whose x coordinate is joint 0 (the rest is ignored)."""

    capsule_names = ("ball",)

    def __init__(self, radius: float, y: float = 0.0, z: float = 1.4) -> None:
        self.capsule_radii = np.array([radius])
        self.y, self.z = y, z

    def link_capsules(self, q: np.ndarray) -> np.ndarray:
        q = np.asarray(q)
        centre = np.stack([q[..., 0], np.full(q.shape[:-1], self.y), np.full(q.shape[:-1], self.z)],
                          axis=-1)
        return np.repeat(centre[..., None, None, :], 2, axis=-2)


def test_limb_link_distances_match_exact_segment_distance():
    rng = np.random.default_rng(3)
    pos = rng.normal(scale=0.3, size=(3, H, 15, 3))
    caps = rng.normal(scale=0.3, size=(3, H, 6, 2, 3)) + 0.2
    caps[..., 1, 1, :] = caps[..., 1, 0, :]                       # a point-like capsule
    caps[..., 2, 1, :] = caps[..., 2, 0, :] + 2.0 * (pos[..., 10, :] - pos[..., 9, :])  # parallel
    caps[..., 3, :, :] = limb_segments(pos)[..., 12, :, :]      # coincident with a limb axis
    radii = rng.uniform(0.03, 0.1, size=6)
    limbs = limb_segments(pos)
    expected = segment_distance(limbs[..., :, None, 0, :], limbs[..., :, None, 1, :],
                                caps[..., None, :, 0, :], caps[..., None, :, 1, :])
    expected -= LIMB_RADII[:, None] + radii[None, :]
    got = limb_link_distances(pos, caps, radii)
    assert got.shape == (3, H, len(LIMB_NAMES), 6)
    np.testing.assert_allclose(got, expected, rtol=0, atol=1e-7)
    np.testing.assert_allclose(frame_separations(pos, caps, radii), expected.min(axis=(-1, -2)),
                               rtol=0, atol=1e-7)


@pytest.mark.parametrize("speed,start",
                         [(0.5, 1.6), (1.0, 1.85), (0.3, 1.1), (0.1, 1.0), (0.2, 2.0)])
def test_ball_approaching_static_operator_has_closed_form_ttc(speed, start, t_pose):
    radius = 0.05
    det = ForecastCollisionDetector(robot=SphereOnALine(radius))
    times = det.config.times
    plan_q = np.zeros((H, 7))
    plan_q[:, 0] = start - speed * times                     # ball centre x at each forecast frame
    assert plan_q[-1, 0] >= 0.8                              # stays beyond the right wrist
    forecast = np.repeat(t_pose[None], H, axis=0)
    result = det.detect(forecast, plan_q)

    separation = plan_q[:, 0] - 0.8 - FOREARM_R - radius    # ball to the tip of the forearm
    np.testing.assert_allclose(result.per_frame, separation, atol=1e-12)
    # First frame k with start - v (k+1) dt - 0.8 - radii < threshold:
    t_hit = (start - 0.8 - FOREARM_R - radius - 0.13) / speed
    k = max(0, math.floor(t_hit / DT + 1e-9))
    if k < H:
        assert result.alarm
        assert result.time_to_collision == pytest.approx((k + 1) * DT)
        assert result.frame == k
        assert (result.limb, result.link) == ("r_forearm", "ball")
    else:
        assert not result.alarm and result.time_to_collision == math.inf
    assert result.min_separation == pytest.approx(separation.min())
    with pytest.raises(ValueError):
        result.per_frame[0] = 0.0                            # frozen result


def test_far_robot_gives_no_alarm_and_reports_closest_pair(t_pose):
    det = ForecastCollisionDetector(robot=SphereOnALine(0.05))
    plan_q = np.zeros((H, 7))
    plan_q[:, 0] = np.linspace(3.0, 2.0, H)                  # recedes to 2 m, never within 13 cm
    result = det.detect(np.repeat(t_pose[None], H, axis=0), plan_q)
    assert not result.alarm
    assert result.time_to_collision == math.inf
    assert result.frame == H - 1                             # the closest frame
    assert result.limb == "r_forearm"
    assert result.min_separation == pytest.approx(2.0 - 0.8 - FOREARM_R - 0.05)


def test_operator_walking_into_a_static_robot(t_pose):
    """Moving forecast, static robot: frames are checked at their own times."""
    det = ForecastCollisionDetector(robot=SphereOnALine(0.05))
    plan_q = np.zeros((H, 7))
    plan_q[:, 0] = 1.3
    forecast = np.repeat(t_pose[None], H, axis=0)
    forecast[..., 0] += 0.4 * det.config.times[:, None]   # walks +x at 0.4 m/s
    result = det.detect(forecast, plan_q)
    gap0 = 1.3 - 0.8 - FOREARM_R - 0.05 - 0.13
    k = math.floor(gap0 / 0.4 / DT + 1e-9)
    assert 0 < k < H
    assert result.time_to_collision == pytest.approx((k + 1) * DT)


def test_iiwa_plan_matches_brute_force_and_chico_chain(t_pose):
    robot = Iiwa14()
    det = ForecastCollisionDetector()
    rng = np.random.default_rng(0)
    q0 = np.array([0.0, 0.6, 0.0, -1.4, 0.0, 0.9, 0.0])
    plan_q = q0 + np.linspace(0.0, 1.0, H)[:, None] * rng.uniform(-0.5, 0.5, 7)
    # Operator at the bench with the right wrist near the robot's flange at mid-horizon.
    flange = robot.flange_pose(plan_q[12])[:3, 3]
    forecast = np.repeat(t_pose[None], H, axis=0)
    forecast += flange - forecast[0, 11] + np.array([0.0, -0.2, 0.0])
    result = det.detect(forecast, plan_q)
    caps = robot.link_capsules(plan_q)
    brute = capsule_distances(limb_segments(forecast), LIMB_RADII, caps, robot.capsule_radii)
    np.testing.assert_allclose(result.per_frame, brute.min(axis=(1, 2)), atol=1e-9)
    assert result.alarm
    first = int(np.flatnonzero(brute.min(axis=(1, 2)) < 0.13)[0])
    limb, link = np.unravel_index(brute[first].argmin(), brute[first].shape)
    assert (result.limb, result.link) == (LIMB_NAMES[limb], robot.capsule_names[link])

    # The paper's model: 8 cm capsules on the 9-point chain, from the plan or a recording.
    chico = ForecastCollisionDetector(DetectorConfig(geometry="chico"))
    from_plan = chico.detect(forecast, plan_q)
    recorded = det.detect_chain(forecast, robot.chain_points(plan_q))
    np.testing.assert_allclose(recorded.per_frame, from_plan.per_frame, atol=1e-9)
    assert recorded.link in CHICO_CHAIN_LINKS
    assert chain_capsules(robot.chain_points(plan_q)).shape == (H, 8, 2, 3)


def test_bad_forecasts_and_plans_raise_clear_errors(t_pose):
    det = ForecastCollisionDetector(robot=SphereOnALine(0.05))
    plan_q = np.ones((H, 7))
    good = np.repeat(t_pose[None], H, axis=0)
    with pytest.raises(ForecastError, match=r"\(25, 15, 3\)"):
        det.detect(good[:10], plan_q)
    bad = good.copy()
    bad[3, 11, 2] = np.nan
    with pytest.raises(ForecastError, match="frame 3, joint 11"):
        det.detect(bad, plan_q)
    with pytest.raises(ConfigError, match=r"\(25, 7\)"):
        det.detect(good, plan_q[:, :6])
    with pytest.raises(ConfigError, match="robot_points"):
        det.detect_chain(good, np.zeros((H, 8, 3)))


def test_config_validation_and_times():
    np.testing.assert_allclose(DetectorConfig().times, DT * np.arange(1, H + 1))
    with pytest.raises(ConfigError, match="'chico', 'robot'"):
        DetectorConfig(geometry="mesh")
    for bad in ({"threshold": -0.1}, {"horizon": 0}, {"dt": float("nan")},
                {"margin_rate": -0.05}):
        with pytest.raises(ConfigError):
            DetectorConfig(**bad)


def test_margin_rate_alarms_for_far_frames_only(t_pose):
    """A static gap of 0.20 m: no alarm at the fixed 13 cm; with a margin growing by
    (0.20 - 0.13) / 0.5 s (a bit more), frames beyond 0.5 s alarm, and the first one sets the
    time to collision."""
    plan_q = np.zeros((H, 7))
    wrist_tip = 0.8 + FOREARM_R
    plan_q[:, 0] = wrist_tip + 0.05 + 0.20                   # ball surface 0.20 m from the wrist
    forecast = np.repeat(t_pose[None], H, axis=0)
    fixed = ForecastCollisionDetector(robot=SphereOnALine(0.05)).detect(forecast, plan_q)
    assert not fixed.alarm and fixed.min_separation == pytest.approx(0.20)
    rate = (0.20 - 0.13) / 0.5 + 1e-6
    config = DetectorConfig(margin_rate=rate)
    np.testing.assert_allclose(config.thresholds, 0.13 + rate * config.times)
    grown = ForecastCollisionDetector(config, robot=SphereOnALine(0.05)).detect(forecast, plan_q)
    assert grown.alarm
    assert grown.time_to_collision == pytest.approx(0.52)    # frame 13 of 25: the first > 0.5 s


def test_batched_plans_give_the_single_detections(t_pose):
    robot = Iiwa14()
    detector = ForecastCollisionDetector(DetectorConfig(), robot=robot)
    rng = np.random.default_rng(5)
    forecast = np.repeat(t_pose[None], 25, axis=0) + np.array([0.6, 0.2, 0.0])
    plans = np.cumsum(rng.normal(0, 0.02, (4, 25, 7)), axis=1)
    per_frame, alarms = detector.detect_batch(forecast, plans)
    for i, plan in enumerate(plans):
        single = detector.detect(forecast, plan)
        np.testing.assert_allclose(per_frame[i], single.per_frame, atol=1e-9)
        assert alarms[i] == single.alarm
    assert detector.config.alarms(per_frame).tolist() == alarms.tolist()
    with pytest.raises(ConfigError, match=r"\(N, 25, 7\)"):
        detector.detect_batch(forecast, plans[0])
