"""``forecaster="dctmlp_gated"``: one forecaster for exact and noisy sensors, chosen per window by
the jitter of the observed frames."""

from __future__ import annotations

import numpy as np
import pytest

import forecaster
from forecaster import ForecasterError, registry
from forecaster.augment import corrupt_windows
from forecaster.gated import GateConfig, SensorGated, observed_jitter


def _walk(n: int = 8, speed: float = 0.5) -> np.ndarray:
    """``(n, 10, 15, 3)`` bodies translating at a constant velocity (no second difference)."""
    rng = np.random.default_rng(0)
    pose = rng.normal(0.0, 0.3, (n, 1, 15, 3))
    steps = np.arange(10)[None, :, None, None] * 0.04 * speed
    return pose + steps * np.array([1.0, 0.5, 0.0])


def test_jitter_is_zero_for_steady_motion_and_about_3_8_noise_stds_for_white_noise():
    steady = _walk(200)
    np.testing.assert_allclose(observed_jitter(steady), 0.0, atol=1e-12)
    noisy = corrupt_windows(steady, np.random.default_rng(1), noise_m=0.01)
    # second differences of noise std s have std s sqrt(6) per axis; their length's median is
    # that times the median of a chi with 3 degrees of freedom (1.538): 3.77 s
    assert np.median(observed_jitter(noisy)) == pytest.approx(0.0377, rel=0.05)
    with pytest.raises(ForecasterError, match="observed_jitter"):
        observed_jitter(steady[:, :2])
    for frames, joints in ((10, 15), (4, 3), (3, 1)):  # even and odd counts of lengths
        x = np.random.default_rng(frames).normal(size=(6, frames, joints, 3))
        second = x[:, 2:] - 2 * x[:, 1:-1] + x[:, :-2]
        lengths = np.linalg.norm(second, axis=-1).reshape(6, -1)
        np.testing.assert_allclose(observed_jitter(x), np.median(lengths, axis=1), rtol=1e-12)


def test_each_window_goes_to_the_net_its_jitter_calls_for_in_batch_order():
    exact, noisy = forecaster.make("zero_velocity"), forecaster.make("const_velocity")
    gate = SensorGated(exact, noisy, GateConfig(threshold_m=0.02))
    steady = _walk(6)
    shaken = steady.copy()
    shaken[[1, 4]] = corrupt_windows(steady[[1, 4]], np.random.default_rng(2), noise_m=0.03)
    out = gate.predict(shaken)
    jittery = np.array([False, True, False, False, True, False])
    np.testing.assert_array_equal(out[~jittery], exact.predict(shaken[~jittery]))
    np.testing.assert_array_equal(out[jittery], noisy.predict(shaken[jittery]))
    assert gate.last_noisy_fraction == pytest.approx(2 / 6)
    np.testing.assert_array_equal(gate.predict(steady), exact.predict(steady))
    assert gate.last_noisy_fraction == 0.0


def test_bad_gates_and_inputs_are_refused():
    exact = forecaster.make("zero_velocity")
    with pytest.raises(ForecasterError, match="threshold_m"):
        GateConfig(threshold_m=0.0)
    with pytest.raises(ForecasterError, match="threshold_m"):
        GateConfig(threshold_m=float("nan"))
    other = forecaster.make("const_velocity", layout=forecaster.PoseLayout(input_frames=5))
    with pytest.raises(ForecasterError, match="different layouts"):
        SensorGated(exact, other)
    past = _walk(2)
    past[1, 3, 2, 0] = np.nan
    with pytest.raises(ForecasterError, match="non-finite"):
        SensorGated(exact, forecaster.make("const_velocity")).predict(past)


def test_dctmlp_gated_is_the_shipped_dctmlp_on_exact_frames_and_the_spread_net_on_noisy_ones():
    """On a procedural operator seen exactly, every window goes to the shipped DCT-MLP (the
    same forecast, bit for bit); through 2 cm of noise every window goes to the noisy-view
    net."""
    pytest.importorskip("hrc_env.motion.procedural")
    from forecaster.data import load_motions, make_windows

    windows = make_windows(load_motions(["procedural:hammer:7"]), stride=10)
    model = registry.resolve("dctmlp_gated")
    assert isinstance(model, SensorGated) and model.name == "dctmlp_gated"
    np.testing.assert_array_equal(model.predict(windows.past),
                                  registry.resolve("dctmlp").predict(windows.past))
    assert model.last_noisy_fraction == 0.0
    seen = corrupt_windows(windows.past, np.random.default_rng(0), noise_m=0.02)
    spread = forecaster.load(registry.weights_path("dctmlp_gated"))
    np.testing.assert_array_equal(model.predict(seen), spread.predict(seen))
    assert model.last_noisy_fraction == 1.0


def test_missing_noisy_view_weights_say_how_to_train_them(tmp_path, monkeypatch):
    monkeypatch.setattr(registry, "_asset", lambda filename: tmp_path / filename)
    with pytest.raises(ForecasterError, match="dctmlp_gated_noisy.pt.*--arch dctmlp "
                                              "--sensor-spread"):
        registry.resolve("dctmlp_gated")


# -- the shield's margins follow the net -----------------------------------------------------

def _env(forecaster_name, **kw):
    import gymnasium as gym

    import hrc_env  # noqa: F401  (registers the env)

    return gym.make("CHICO-HRC-v0", safety="forecast", forecaster=forecaster_name,
                    motion="procedural:polish:7", **kw)


def test_the_shield_uses_the_noisy_view_margins_only_on_steps_the_gate_sends_there():
    from hrc_env.safety.layer import GatedMargins

    env = _env("dctmlp_gated")
    layer = env.unwrapped.safety
    assert isinstance(layer.margin_model, GatedMargins)
    noisy = layer.margin_model.noisy
    assert noisy.shape == (2, 25, 17)
    # calibrated through a camera's noise, wider than the exact net's at every look-ahead
    assert (noisy[0] > layer.failsafe.margins).all()
    steady = _walk(1)[0]
    assert layer.margin_model(steady, None) is None
    shaken = corrupt_windows(_walk(1), np.random.default_rng(0), noise_m=0.02)[0]
    assert layer.margin_model(shaken, None) is noisy
    # an explicit calibration serves both nets; other forecasters have no gated margins
    from hrc_env.safety.shield import ShieldConfig

    explicit = _env("dctmlp_gated", shield=ShieldConfig(
        calibration=str(registry.weights_path("dctmlp").with_suffix(".calibration.json"))))
    assert explicit.unwrapped.safety.margin_model is None
    assert _env("dctmlp").unwrapped.safety.margin_model is None


def test_on_exact_frames_an_episode_is_the_dctmlp_one_and_through_noise_its_margins_widen():
    """The same steps, observations and shield decisions as the DCT-MLP on exact frames;
    through 2 cm of noise the shield reports the noisy-view net's margins."""
    runs = {}
    for name in ("dctmlp", "dctmlp_gated"):
        env = _env(name)
        obs, _ = env.reset(seed=3)
        trace = [obs]
        for _ in range(60):
            obs, _, _, _, info = env.step(np.array([1.0], dtype=np.float32))
            trace.append(obs)
        runs[name] = (np.array(trace), info["safety_margin_m"])
    np.testing.assert_array_equal(runs["dctmlp"][0], runs["dctmlp_gated"][0])
    noisy = _env("dctmlp_gated", sensor={"noise_m": 0.02})
    noisy.reset(seed=3)
    for _ in range(5):
        _, _, _, _, info = noisy.step(np.array([1.0], dtype=np.float32))
    expected = float(noisy.unwrapped.safety.margin_model.noisy[0][-1].max())
    assert info["safety_margin_m"] == pytest.approx(expected)
    assert info["safety_margin_m"] > runs["dctmlp"][1]


def test_a_missing_noisy_view_calibration_is_refused_by_name(tmp_path, monkeypatch):
    from forecaster import calibration as cal
    from hrc_env.errors import ConfigError
    from hrc_env.safety.layer import gated_margin_model
    from hrc_env.safety.shield import ShieldConfig

    monkeypatch.setattr(cal, "calibration_path",
                        lambda spec: tmp_path / "missing.calibration.json")
    with pytest.raises(ConfigError, match="missing.calibration.json"):
        gated_margin_model(ShieldConfig(), "dctmlp_gated", 25, 0.04)
