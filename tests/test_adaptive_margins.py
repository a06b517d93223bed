"""Locally weighted (normalised) split-conformal margins: coverage, growth with motion, the file
format (version 2, old files still load, malformed fields refused) and the shield using the
per-step margins."""

from __future__ import annotations

import json
import warnings
from pathlib import Path

import numpy as np
import pytest

from forecaster import calibration as C
from forecaster.data import ClipInfo, Windows
from hrc_env.errors import ConfigError
from hrc_env.robot import Iiwa14
from hrc_env.safety.failsafe import FailsafeShield
from hrc_env.safety.layer import shield_margin_model
from hrc_env.safety.shield import ShieldConfig
from hrc_env.skeleton import NUM_JOINTS, NUM_LIMBS
from hrc_env.task import RobotProgram
from hrc_env.workcell import DEFAULT_WORKCELL

DT = 0.04
T = 25
TIMES = DT * np.arange(1, T + 1)
ASSETS = Path(__file__).resolve().parents[1] / "assets"


def synthetic(n: int, rng: np.random.Generator):
    """Exchangeable windows whose forecast error grows with the operator's observed speed:
    each window's body moves at a random speed v (0-2 m/s); the forecast holds the last pose
    (zero velocity) and the truth goes on at v plus noise, so the error is about v t."""
    v = rng.uniform(0.0, 2.0, n)
    direction = rng.normal(size=(n, 1, NUM_JOINTS, 3))
    direction /= np.linalg.norm(direction, axis=-1, keepdims=True)
    start = rng.normal(size=(n, 1, NUM_JOINTS, 3))
    past = start + v[:, None, None, None] * direction * (DT * np.arange(-9, 1))[None, :, None,
                                                                                  None]
    now = past[:, -1:]
    drift = v[:, None, None, None] * direction * TIMES[None, :, None, None]
    noise = 0.05 * rng.normal(size=(n, T, NUM_JOINTS, 3)) * TIMES[None, :, None, None] \
        * (0.2 + v[:, None, None, None])
    future = now + drift + noise
    pred = np.repeat(now, T, axis=1)
    return Windows(past, future, np.ones((n, T, NUM_JOINTS), bool), np.zeros(n, int),
                   (ClipInfo("synthetic:0", "synthetic", "reach"),)), pred, v


def make_cal(scale: C.Scale, windows, pred, alphas=(0.1, 0.5)) -> C.Calibration:
    groups = C.GROUPINGS["all"]
    scores, valid = C.group_scores(pred, windows.future, windows.mask, groups)
    radii = C.conformal_radii(scores, alphas, valid)
    q = C.scaled_radii(scale, windows, pred, groups, alphas, dt=DT)
    return C.Calibration(alphas, T, DT, groups, radii, len(pred), scale=scale,
                         scale_quantiles=q)


@pytest.mark.parametrize("scale", [C.Scale("speed", "max", 0.1, 3),
                                   C.Scale("speed", "joint", 0.2, 1),
                                   C.Scale("displacement", "mean", 0.2, 3)])
def test_adaptive_radii_cover_exchangeable_data_and_grow_with_speed(scale):
    rng = np.random.default_rng(7)
    cal_w, cal_pred, _ = synthetic(3000, rng)
    test_w, test_pred, v = synthetic(6000, rng)
    cal = make_cal(scale, cal_w, cal_pred)
    for alpha in (0.1, 0.5):
        radius = cal.adaptive_margins(alpha, test_w.past, test_pred)  # (N, T, 15)
        err = np.linalg.norm(test_pred - test_w.future, axis=-1)
        covered = (err <= radius + 1e-12).all(axis=2).mean(axis=0)  # per frame
        se = np.sqrt(alpha * (1 - alpha) / 6000) + np.sqrt(alpha * (1 - alpha) / 3000)
        if scale.kind == "speed":  # the displacement of a zero-velocity forecast is 0: no info
            assert covered.min() >= 1 - alpha - 3 * se, (alpha, covered.min())
        assert covered.mean() >= 1 - alpha - 3 * se
        assert covered.mean() <= 1 - alpha + 3 * se + 1 / 3001  # not trivially conservative
    report = C.coverage(cal, None, test_w, pred=test_pred)
    assert report["scale"] == scale.to_json()
    cell = report["sources"]["ALL"]["per_alpha"]["0.1"]
    assert min(cell["covered"]) >= 0.9 - 0.03 and "radius_mean_m" in cell
    if scale.kind == "speed":
        # the radius grows with the observed speed: fastest decile far above the slowest
        whole = cal.adaptive_margins(0.1, test_w.past, test_pred)[:, -1].max(axis=1)
        slow, fast = whole[v < np.quantile(v, 0.1)].mean(), whole[v > np.quantile(v, 0.9)].mean()
        assert fast > 3 * slow
        # and is smaller than the unconditional radius for a still operator
        assert slow < cal.radii_m[0, 0, -1]


def test_adaptive_margins_depend_on_the_observed_past():
    """sigma uses the last ``frames`` observed frames: a still history gives the floor."""
    scale = C.Scale("speed", "joint", 0.25, 3)
    still = np.zeros((10, NUM_JOINTS, 3))
    moving = still.copy()
    moving[:, 11, 0] = 0.04 * np.arange(10)  # right wrist at 1 m/s
    pred = np.zeros((T, NUM_JOINTS, 3))
    s_still, s_moving = scale.sigma(still, pred, DT), scale.sigma(moving, pred, DT)
    np.testing.assert_allclose(s_still, 0.25 * TIMES[:, None] * np.ones(NUM_JOINTS))
    np.testing.assert_allclose(s_moving[:, 11], 1.25 * TIMES)
    np.testing.assert_allclose(s_moving[:, 0], s_still[:, 0])
    body = C.Scale("speed", "max", 0.25, 3).sigma(moving, pred, DT)
    np.testing.assert_allclose(body[:, 0], 1.25 * TIMES)  # every joint gets the body's largest


def test_scaled_calibration_round_trips_and_old_files_still_load(tmp_path):
    rng = np.random.default_rng(0)
    w, pred, _ = synthetic(500, rng)
    cal = make_cal(C.Scale("speed", "max", 0.2, 3), w, pred)
    path = cal.save(tmp_path / "x.calibration.json")
    back = C.load(path, horizon=T, dt=DT)
    assert back.scale == cal.scale and json.loads(path.read_text())["version"] == C.VERSION == 3
    assert np.all(back.scale_quantiles >= cal.scale_quantiles)  # rounded up, never down
    np.testing.assert_allclose(back.scale_quantiles, cal.scale_quantiles, atol=1e-6)
    # a version-1 file (no scale) still loads, with unconditional radii only
    old = json.loads(path.read_text())
    old["version"] = 1
    del old["scale"], old["scale_quantiles"]
    (tmp_path / "old.json").write_text(json.dumps(old))
    v1 = C.load(tmp_path / "old.json")
    assert v1.scale is None and v1.scale_quantiles is None
    with pytest.raises(C.CalibrationError, match="no observed scale"):
        v1.joint_quantiles(0.1)


def _broken(tmp_path, cal, edit) -> Path:
    data = cal.to_json()
    edit(data)
    p = tmp_path / "bad.json"
    p.write_text(json.dumps(data))
    return p


@pytest.mark.parametrize("edit,field", [
    (lambda d: d["scale"].update(kind="jerk"), "scale.kind"),
    (lambda d: d["scale"].update(reduce="median"), "scale.reduce"),
    (lambda d: d["scale"].update(floor_mps=-0.1), "scale.floor_mps"),
    (lambda d: d["scale"].update(floor_mps="fast"), "scale.floor_mps"),
    (lambda d: d["scale"].update(frames=0), "scale.frames"),
    (lambda d: d["scale"].pop("frames"), "scale"),
    (lambda d: d["scale"].update(extra=1), "scale"),
    (lambda d: d.update(scale=[0.2]), "scale"),
    (lambda d: d.pop("scale"), "scale"),
    (lambda d: d.pop("scale_quantiles"), "scale_quantiles"),
    (lambda d: d.update(scale_quantiles=[[[1.0] * 25]]), "scale_quantiles"),
    (lambda d: d["scale_quantiles"][0][0].__setitem__(3, -1.0), "scale_quantiles"),
    (lambda d: d["scale_quantiles"][0][0].__setitem__(3, float("nan")), "scale_quantiles"),
    (lambda d: d.update(scale_quantiles="big"), "scale_quantiles"),
    (lambda d: d.update(version=1), "scale"),
])
def test_malformed_scale_fields_are_refused_naming_file_and_field(tmp_path, edit, field):
    rng = np.random.default_rng(1)
    w, pred, _ = synthetic(300, rng)
    cal = make_cal(C.Scale(), w, pred)
    path = _broken(tmp_path, cal, edit)
    with pytest.raises(C.CalibrationError) as err:
        C.load(path)
    assert "bad.json" in str(err.value) and f"'{field}" in str(err.value), str(err.value)


def test_the_shipped_files_load_with_their_fixed_radii():
    for name in C.SHIPPED_FILES:
        cal = C.calibration_for(name, horizon=T, dt=DT)
        assert cal is not None and cal.limb_margins(0.1).shape == (T, NUM_LIMBS)


# ------------------------------------------------------------------------------ the shield
def _shield_and_program():
    robot = Iiwa14(DEFAULT_WORKCELL.robot_base_transform())
    program = RobotProgram(robot=robot)
    return FailsafeShield(ShieldConfig(), robot, TIMES, np.zeros((T, NUM_LIMBS))), program, robot


def test_the_failsafe_shield_uses_the_per_step_margins():
    """Same forecast, same robot: zero fixed margins let the request run; per-step margins
    that reach the robot stop it, and the fixed form is unchanged after that step."""
    shield, program, robot = _shield_and_program()
    program.advance(1.0, 20 * 50)
    tip = robot.flange_pose(program.q)[:3, 3]
    ahead = robot.flange_pose(program.preview([0.5], 1.0)[0])[:3, 3]
    away = tip - 0.7 * (ahead - tip) / np.linalg.norm(ahead - tip)  # behind the motion
    forecast = np.broadcast_to(away, (T, NUM_JOINTS, 3)).copy()
    assert shield.decide(forecast, 1.0, program).mode == "nominal"
    small = np.full((2, T, NUM_LIMBS), 0.01)
    assert shield.decide(forecast, 1.0, program, margins=small).mode == "nominal"
    big = np.full((2, T, NUM_LIMBS), 0.8)
    cmd = shield.decide(forecast, 1.0, program, margins=(big[0], big[1]))
    assert cmd.mode != "nominal" and cmd.margin == pytest.approx(0.8)
    assert cmd.mode == "retreat" or cmd.speed_cap < 1.0  # backs off along its path, or slows
    assert shield.decide(forecast, 1.0, program).mode == "nominal"
    with pytest.raises(ValueError, match="per-step margins"):
        shield.decide(forecast, 1.0, program, margins=np.zeros((T, NUM_LIMBS)))
    with pytest.raises(ValueError, match="per-step margins"):
        shield.decide(forecast, 1.0, program, margins=np.full((2, T, NUM_LIMBS), np.nan))


def test_the_env_passes_adaptive_margins_from_the_observed_motion(tmp_path):
    """ShieldConfig(margins="adaptive"): the layer computes the margins from each step's
    operator past; quantiles large enough to reach the robot make it intervene where the same
    file's fixed (zero) radii do not, and a file without a scale is refused by name."""
    from hrc_env.env import ChicoHRCEnv

    groups = C.GROUPINGS["all"]
    zero = np.zeros((2, 1, T))
    big = np.full((2, 1, T), 40.0)  # x (body speed + 0.2 m/s) x look-ahead
    scaled = C.Calibration((0.1, 0.5), T, DT, groups, zero, 100, forecaster="zero_velocity",
                           scale=C.Scale("speed", "max", 0.2, 3), scale_quantiles=big)
    path = scaled.save(tmp_path / "big.calibration.json")

    def stopped_steps(margins: str) -> int:
        env = ChicoHRCEnv(motion="procedural:hammer:5", safety="forecast",
                          forecaster="zero_velocity",
                          shield=ShieldConfig(margins=margins, alpha=0.1, calibration=str(path)))
        env.reset(seed=0)
        modes = [env.step(np.ones(1, np.float32))[4]["safety_mode"] for _ in range(30)]
        env.close()
        return sum(m != "nominal" for m in modes)

    assert stopped_steps("fixed") == 0
    assert stopped_steps("adaptive") > 20
    model = shield_margin_model(ShieldConfig(margins="adaptive", alpha=0.1,
                                             calibration=str(path)), "zero_velocity", T, DT)
    past = np.zeros((10, NUM_JOINTS, 3))
    out = model(past, np.zeros((T, NUM_JOINTS, 3)))
    np.testing.assert_allclose(out[0, :, 0], 40.0 * 0.2 * TIMES)
    fixed = C.Calibration((0.1, 0.5), T, DT, groups, zero, 100)
    fixed_path = fixed.save(tmp_path / "fixed.calibration.json")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with pytest.raises(ConfigError, match="fixed.calibration.json.*'scale'"):
            shield_margin_model(ShieldConfig(margins="adaptive", alpha=0.1,
                                             calibration=str(fixed_path)), "zero_velocity", T, DT)
    with pytest.raises(ConfigError, match="margins"):
        ShieldConfig(margins="wide")


@pytest.mark.parametrize("kind", C.SCALE_KINDS)
@pytest.mark.parametrize("reduce", C.SCALE_REDUCE)
@pytest.mark.parametrize("grouping", ["all", "arms_body"])
def test_the_hot_path_margins_equal_the_limb_margins_of_the_joint_radii(kind, reduce, grouping):
    rng = np.random.default_rng(3)
    groups = C.GROUPINGS[grouping]
    q = rng.uniform(0.5, 2.0, (2, len(groups), T))
    cal = C.Calibration((0.1, 0.5), T, DT, groups, np.zeros((2, len(groups), T)), 10,
                        scale=C.Scale(kind, reduce, 0.15, 4), scale_quantiles=q)
    model = cal.margin_model((0.1, 0.5))
    past, pred = rng.normal(size=(10, NUM_JOINTS, 3)), rng.normal(size=(T, NUM_JOINTS, 3))
    expect = np.stack([C.joint_to_limb_margins(cal.adaptive_margins(a, past, pred))
                       for a in (0.1, 0.5)])
    np.testing.assert_allclose(model(past, pred), expect, rtol=1e-12)
