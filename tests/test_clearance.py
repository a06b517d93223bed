"""Clearance margins: scores from real rollouts, conformal radii, files, the shield's use."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from forecaster import calibration as C
from forecaster import clearance
from forecaster.baselines import ZeroVelocity
from forecaster.errors import ForecasterError


def _scores(kinds, forecast, true):
    return clearance.ClearanceScores(np.asarray(kinds), np.asarray(forecast, float),
                                     np.asarray(true, float))


def test_radius_is_the_largest_kind_quantile_of_near_windows_only():
    n = 99  # rank ceil(100 * 0.9) = 90 at alpha 0.1
    rng = np.random.default_rng(0)
    err_rec = rng.permutation(np.arange(1.0, n + 1)) / 1000  # 0.001 .. 0.099 m
    err_proc = rng.permutation(np.arange(1.0, n + 1)) / 2000
    far = np.full(n, 5.0)  # far windows with huge errors: never scored
    forecast = np.concatenate([np.full(n, 0.2), np.full(n, 0.2), far])[:, None].repeat(2, 1)
    errors = np.concatenate([err_rec, err_proc, np.full(n, 3.0)])
    true = forecast - errors[:, None]
    kinds = ["recorded"] * n + ["procedural"] * n + ["recorded"] * n
    r = clearance.clearance_radii(_scores(kinds, forecast, true), [0.1, 0.5], near_m=0.5)
    np.testing.assert_allclose(r[0], [0.090, 0.090])  # the recorded quantile, the larger
    np.testing.assert_allclose(r[1], [0.050, 0.050])  # rank 50 of 99


def test_radii_never_shrink_with_look_ahead_and_are_floored_at_zero():
    n = 50
    forecast = np.full((n, 3), 0.1)
    true = forecast.copy()
    true[:, 0] -= 0.05  # frame 1: the operator came 5 cm closer than forecast
    true[:, 1] += 0.2   # frame 2: always farther (a negative score)
    true[:, 2] -= 0.01
    r = clearance.clearance_radii(_scores(["procedural"] * n, forecast, true), [0.1])
    np.testing.assert_allclose(r[0], [0.05, 0.05, 0.05])
    r1 = clearance.clearance_radii(_scores(["procedural"] * n, forecast[:, 1:], true[:, 1:]),
                                   [0.1])
    np.testing.assert_allclose(r1[0], [0.0, 0.01])


def test_too_few_near_windows_and_bad_near_are_refused():
    s = _scores(["recorded"] * 5, np.full((5, 2), 0.1), np.full((5, 2), 0.1))
    with pytest.raises(ForecasterError, match=r"5 recorded windows.*frame 1.*alpha 0.1"):
        clearance.clearance_radii(s, [0.1])
    for near in (0.0, -1.0, float("nan")):
        with pytest.raises(ForecasterError, match="near_m"):
            clearance.clearance_radii(s, [0.5], near_m=near)


def test_coverage_counts_near_windows_against_the_radius():
    forecast = np.full((4, 1), 0.2)
    true = forecast - np.array([[0.0], [0.01], [0.03], [0.05]])
    s = _scores(["procedural"] * 4, forecast, true)
    rep = clearance.clearance_coverage(s, np.array([[0.02]]), [0.1])
    assert rep["sources"]["procedural"]["per_alpha"]["0.1"]["covered"] == [0.5]
    assert rep["sources"]["ALL"]["near_windows"] == [4]


def test_rollout_scores_are_zero_for_a_still_operator_and_zero_velocity():
    """A standing operator forecast by zero velocity is forecast exactly: every score is 0 (to
    rounding), with the real env, scene and robot motion of a full-speed rollout."""
    from hrc_env.motion import Motion
    from hrc_env.motion import procedural

    moving = procedural.generate("hammer", 3)
    still = Motion(np.repeat(moving.positions[:1], 80, axis=0),
                   np.ones((80, 15), bool), fps=25.0, source="still")
    s = clearance.rollout_scores(ZeroVelocity(), [still], stride=5, seconds=2.0)
    assert s.forecast.shape == s.true.shape and s.forecast.shape[1] == 25 and len(s) > 3
    np.testing.assert_allclose(s.scores, 0.0, atol=1e-9)
    assert (s.true > 0).all() and s.clips == ("still",)
    s2 = clearance.rollout_scores(ZeroVelocity(), [moving], stride=25, seconds=4.0)
    assert np.abs(s2.scores).max() > 0.005 and set(s2.kind) == {"procedural"}


def test_rollout_scores_through_a_late_sensor_score_the_lag():
    """Through a sensor two frames late, zero velocity forecasts a still operator exactly once
    the lag has passed, and a moving one worse than with the exact sensor."""
    from hrc_env.motion import Motion
    from hrc_env.motion import procedural

    moving = procedural.generate("hammer", 3)
    still = Motion(np.repeat(moving.positions[:1], 80, axis=0),
                   np.ones((80, 15), bool), fps=25.0, source="still")
    late = {"latency_s": 0.08}
    s = clearance.rollout_scores(ZeroVelocity(), [still], stride=5, seconds=2.0, sensor=late)
    np.testing.assert_allclose(s.scores, 0.0, atol=1e-9)
    exact = clearance.rollout_scores(ZeroVelocity(), [moving], stride=5, seconds=6.0)
    lagged = clearance.rollout_scores(ZeroVelocity(), [moving], stride=5, seconds=6.0,
                                      sensor=late)
    np.testing.assert_array_equal(exact.true, lagged.true)  # the same robot, the same truth
    assert np.abs(lagged.scores).mean() > np.abs(exact.scores).mean() + 1e-3


# -- files and the shield ----------------------------------------------------------------------

def _cal(clearance_m=None, near=None, alphas=(0.1, 0.5)):
    radii = np.ones((len(alphas), 1, 25)) * 0.3
    return C.Calibration(alphas, 25, 0.04, {"all": tuple(range(15))}, radii, 100, (), "test",
                         clearance_m=clearance_m, clearance_near_m=near)


def test_file_round_trip_and_margins_per_limb(tmp_path):
    table = np.vstack([np.linspace(0.01, 0.2, 25).round(3), np.zeros(25)])
    cal = _cal(table, 0.5)
    path = cal.save(tmp_path / "c.json")
    back = C.load(path, horizon=25)
    assert back == cal and back != _cal()
    assert json.loads(path.read_text())["version"] == 3
    m = back.clearance_margins(0.1)
    assert m.shape == (25, 17)
    np.testing.assert_allclose(m, np.repeat(table[0][:, None], 17, axis=1), atol=1e-6)
    with pytest.raises(C.CalibrationError, match="no clearance radii.*--clearance"):
        _cal().clearance_margins(0.1)
    sensed = dataclasses.replace(cal, clearance_sensor={"noise_m": 0.02})
    back = C.load(sensed.save(tmp_path / "s.json"), horizon=25)
    assert back == sensed and back != cal and back.clearance_sensor == {"noise_m": 0.02}
    old = _cal().to_json() | {"version": 2}  # a file from before clearance radii still loads
    (tmp_path / "v2.json").write_text(json.dumps(old))
    assert C.load(tmp_path / "v2.json").clearance_m is None


def _bad(tmp_path, edit):
    data = _cal(np.full((2, 25), 0.1), 0.5).to_json()
    edit(data)
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(data))
    return path


@pytest.mark.parametrize("edit,field", [
    (lambda d: d["clearance_m"][0].__setitem__(3, -0.1), "clearance_m"),
    (lambda d: d["clearance_m"][0].__setitem__(3, float("nan")), "clearance_m"),
    (lambda d: d["clearance_m"].pop(), "clearance_m"),
    (lambda d: d.pop("clearance_near_m"), "clearance_near_m"),
    (lambda d: d.__setitem__("clearance_near_m", -1.0), "clearance_near_m"),
    (lambda d: d.__setitem__("version", 2), "clearance_m"),
    (lambda d: d.__setitem__("clearance_sensor", {"lag": 2}), "clearance_sensor"),
    (lambda d: d.__setitem__("clearance_sensor", {"noise_m": -0.01}), "clearance_sensor"),
    (lambda d: d.__setitem__("clearance_sensor", [0.08]), "clearance_sensor"),
])
def test_bad_clearance_fields_name_the_file_and_field(tmp_path, edit, field):
    path = _bad(tmp_path, edit)
    with pytest.raises(C.CalibrationError) as info:
        C.load(path)
    assert str(path) in str(info.value) and repr(field) in str(info.value)


def test_env_shield_uses_the_clearance_row_for_every_limb(tmp_path):
    import gymnasium as gym

    from hrc_env.errors import ConfigError
    from hrc_env.safety.shield import ShieldConfig

    table = np.vstack([np.linspace(0.01, 0.2, 25), np.full(25, 0.005)])
    path = _cal(table, 0.5).save(tmp_path / "zv.json")
    env = gym.make("hrc_env:CHICO-HRC-v0", safety="forecast", forecaster="zero_velocity",
                   motion="procedural:hammer:3",
                   shield=ShieldConfig(margins="clearance", alpha=0.1, calibration=str(path)))
    failsafe = env.unwrapped.safety.failsafe
    np.testing.assert_allclose(failsafe.margins, np.repeat(table[0][:, None], 17, axis=1),
                               atol=1e-6)
    env.reset(seed=0)
    _, _, _, _, info = env.step(np.ones(1, np.float32))
    assert info["safety_margin_m"] == pytest.approx(0.2, abs=1e-6)
    plain = _cal().save(tmp_path / "plain.json")
    with pytest.raises(ConfigError, match=r"plain\.json.*'clearance_m' missing"):
        gym.make("hrc_env:CHICO-HRC-v0", safety="forecast", forecaster="zero_velocity",
                 shield=ShieldConfig(margins="clearance", alpha=0.1, calibration=str(plain)))


@pytest.mark.parametrize("name", ["sesgcn", "sts", "dctmlp", "zero_velocity", "const_velocity"])
def test_the_default_shield_finds_its_margins_in_every_shipped_file(name):
    """The default verified shield (clearance margins at alpha 0.07) works with every shipped
    forecaster: its file holds clearance radii at that level (no warning, no error), and they
    are the file's clearance row, narrower than its whole-pose radii."""
    import warnings

    from hrc_env.safety.layer import shield_margins
    from hrc_env.safety.shield import ShieldConfig

    cfg = ShieldConfig()
    assert (cfg.margins, cfg.alpha) == ("clearance", 0.07)
    found = C.calibration_for(name, horizon=25, dt=0.04)
    assert found is not None and 0.07 in found.alphas and found.clearance_m is not None
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        moving, parked = shield_margins(cfg, name, 25, 0.04)
    np.testing.assert_allclose(moving, found.clearance_margins(0.07))
    np.testing.assert_allclose(parked, found.clearance_margins(cfg.parked_alpha))
    fixed = ShieldConfig(margins="fixed", alpha=0.1)
    whole, whole_parked = shield_margins(fixed, name, 25, 0.04)
    assert np.all(moving[-1] < whole[-1])
    np.testing.assert_allclose(whole, found.limb_margins(0.1))
    np.testing.assert_allclose(whole_parked, found.limb_margins(fixed.parked_alpha))
    assert fixed.parked_alpha != fixed.alpha and not np.allclose(whole_parked, whole)


def test_cli_calibrate_clearance_then_coverage(tmp_path, capsys):
    from hrc_env.cli import main

    out = tmp_path / "zv.calibration.json"
    data = ["--data", "operators:validation:2", "--source-stride", "procedural=20"]
    rc = main(["forecaster", "calibrate", "--checkpoint", "zero_velocity", *data, "--alpha",
               "0.1", "0.5", "--clearance", "--clearance-stride", "4", "--out", str(out),
               "--no-progress"])
    assert rc == 0
    summary = json.loads(capsys.readouterr().out)
    cal = C.load(out, horizon=25)
    assert cal.clearance_m.shape == (2, 25) and cal.clearance_near_m == clearance.DEFAULT_NEAR_M
    assert np.all(np.diff(cal.clearance_m, axis=1) >= 0) and cal.clearance_m[0, -1] > 0.01
    assert np.all(cal.clearance_m[0] >= cal.clearance_m[1])  # smaller alpha, larger radius
    # zero velocity's clearance radius is a fraction of its whole-pose radius
    assert summary["radii_m_at_alpha_0.1"]["clearance"]["1 s"] < \
        0.6 * summary["radii_m_at_alpha_0.1"]["all"]["1 s"]
    report_path = tmp_path / "cov.json"
    rc = main(["eval", "coverage", "--calibration", str(out), "--checkpoint", "zero_velocity",
               *data, "--clearance", "--clearance-stride", "4", "--json", str(report_path),
               "--no-progress"])
    assert rc == 0
    assert "clearance coverage" in capsys.readouterr().out
    cell = json.loads(report_path.read_text())["clearance"]["sources"]["procedural"]
    assert min(cell["per_alpha"]["0.1"]["covered"]) >= 0.9  # in-sample: at least rank / n
    rc = main(["eval", "coverage", "--calibration", str(out), "--checkpoint", "zero_velocity",
               *data, "--clearance", "--leave-one-clip-out", "--no-progress"])
    assert rc == 2 and "does not combine" in capsys.readouterr().err
    rc = main(["forecaster", "calibrate", "--checkpoint", "zero_velocity", *data, "--clearance",
               "--clearance-near", "-1", "--out", str(tmp_path / "x.json"), "--no-progress"])
    assert rc == 2 and "near_m" in capsys.readouterr().err and not (tmp_path / "x.json").exists()
    # calibrated through a noisy sensor: larger radii, and the file says which sensor
    noisy = tmp_path / "noisy.json"
    rc = main(["forecaster", "calibrate", "--checkpoint", "zero_velocity", *data, "--alpha",
               "0.1", "0.5", "--clearance", "--clearance-stride", "4", "--sensor",
               "noise_m=0.05", "--out", str(noisy), "--no-progress"])
    assert rc == 0 and json.loads(capsys.readouterr().out)["clearance_sensor"] == {
        "noise_m": 0.05}
    sensed = C.load(noisy, horizon=25)
    assert sensed.clearance_sensor == {"noise_m": 0.05}
    assert sensed.clearance_m[0, 0] > cal.clearance_m[0, 0] + 0.01
    for bad, why in ((["--sensor", "noise_m=0.1"], "add --clearance"),
                     (["--clearance", "--sensor", "lag=2"], "unknown SensorConfig field"),
                     (["--clearance", "--sensor", "noise_m"], "FIELD=NUMBER"),
                     (["--clearance", "--sensor", "dropout=2"], "dropout"),
                     (["--clearance", "--sensor", "latency_s=0.08"], "ShieldConfig(latency_s")):
        rc = main(["forecaster", "calibrate", "--checkpoint", "zero_velocity", *data, *bad,
                   "--out", str(tmp_path / "y.json"), "--no-progress"])
        assert rc == 2 and why in capsys.readouterr().err and not (tmp_path / "y.json").exists()


@pytest.mark.parametrize("name", ["sesgcn", "dctmlp", "sts", "zero_velocity", "const_velocity"])
def test_shipped_forecasters_ship_clearance_radii(name):
    cal = C.calibration_for(name, horizon=25)
    assert cal.clearance_m.shape == (len(cal.alphas), 25)
    # at the same alpha, a fraction of the whole-pose radius (the point of the score)
    assert np.all(cal.clearance_m[cal.alpha_index(0.1)] < 0.5 * cal.radii_m[cal.alpha_index(0.1),
                                                                            0] + 0.01)
    import gymnasium as gym

    from hrc_env.safety.shield import ShieldConfig

    env = gym.make("hrc_env:CHICO-HRC-v0", safety="forecast", forecaster=name,
                   shield=ShieldConfig(margins="clearance", alpha=0.02))
    np.testing.assert_allclose(env.unwrapped.safety.failsafe.margins[:, 0],
                               cal.clearance_m[cal.alpha_index(0.02)])


def test_rollout_scores_through_a_lossy_sensor_put_lost_frames_back():
    """Through a sensor that loses frames the model forecasts, by default, from the histories
    with their lost frames put back, as the shield does: no repeated frame is left past the
    front padding of a stale history, and histories with every frame delivered are those of
    ``lost_frames="hold"``; the truth is the same either way."""
    from hrc_env.motion import procedural

    class Spy(ZeroVelocity):
        def __init__(self):
            super().__init__()
            self.pasts = []

        def predict(self, past):
            self.pasts.append(np.array(past))
            return super().predict(past)

    moving = [procedural.generate("hammer", 3)]
    runs = {}
    for mode in ("restore", "hold"):
        spy = Spy()
        runs[mode] = clearance.rollout_scores(spy, moving, stride=5, seconds=6.0,
                                              sensor={"dropout": 0.3}, lost_frames=mode), \
            np.concatenate(spy.pasts)
    (restored, r_past), (held, h_past) = runs["restore"], runs["hold"]
    np.testing.assert_array_equal(restored.true, held.true)
    repeats = np.all(h_past[:, 1:] == h_past[:, :-1], axis=(2, 3))
    assert repeats.any()
    clean = ~repeats.any(axis=1)
    np.testing.assert_array_equal(r_past[clean], h_past[clean])
    r_repeats = np.all(r_past[:, 1:] == r_past[:, :-1], axis=(2, 3))
    for row in r_repeats:  # repeats only in the front padding of a shifted history
        k = int(np.argmin(row)) if row.any() else 0
        assert not row[k:].any()
    assert not np.array_equal(r_past, h_past)
