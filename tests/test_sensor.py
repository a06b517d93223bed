"""The operator sensor (hrc_env.sensor): latency, noise, lost frames and joint offsets on what
the robot sees, and nothing else."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import hrc_env
from hrc_env.errors import ConfigError
from hrc_env.sensor import CARRIER, CARRY_ORDER, Sensor, SensorConfig


def _env(sensor=None, safety="none", **kw):
    kw = dict(kw, sensor=sensor) if sensor is not None else kw
    return gym.make(hrc_env.ENV_ID, safety=safety, disable_env_checker=True, **kw).unwrapped


def _run(env, steps: int, seed: int = 4, action: float = 1.0):
    """(sensed histories, true played frames, infos) over ``steps`` steps."""
    env.reset(seed=seed)
    seen, infos = [env.operator_past().copy()], []
    for _ in range(steps):
        infos.append(env.step(np.array([action], np.float32))[4])
        seen.append(env.operator_past().copy())
    return seen, env.operator.trajectory(), infos


@pytest.mark.parametrize("field, bad", [("latency_s", -0.1), ("noise_m", float("nan")),
                                        ("dropout", 1.0), ("offset_m", True),
                                        ("noise_m", "a lot")])
def test_bad_sensor_settings_are_refused_with_the_field_named(field, bad):
    with pytest.raises(ConfigError, match=f"SensorConfig.{field}"):
        SensorConfig(**{field: bad})
    with pytest.raises(ConfigError, match=f"sensor.{field}|SensorConfig.{field}"):
        _env(sensor={field: bad})


def test_latency_is_whole_frames_rounded_up():
    assert [SensorConfig(latency_s=s).lag_frames(0.04) for s in (0, 0.04, 0.06, 0.08, 0.081)] \
        == [0, 1, 2, 2, 3]


def test_an_exact_sensor_changes_nothing():
    """The defaults draw nothing and hand the played frames through: the same episode."""
    a, b = _env(), _env(sensor={})
    a.reset(seed=2)
    b.reset(seed=2)
    for _ in range(15):
        oa, ra, *_ = a.step(np.array([1.0], np.float32))
        ob, rb, *_ = b.step(np.array([1.0], np.float32))
        assert np.array_equal(oa, ob) and ra == rb
    assert a.np_random.random() == b.np_random.random()


def test_a_late_sensor_delivers_the_frames_of_two_steps_ago():
    env = _env(sensor={"latency_s": 0.06})  # two frames at 25 fps
    seen, truth, _ = _run(env, 12)
    history = env.config.history
    # at reset the two newest frames are not in yet: the first frame repeats at the start
    for k in range(13):
        np.testing.assert_array_equal(seen[k], truth[np.maximum(np.arange(history) + k - 2, 0)])
    # and the observation carries the sensed history (robot base frame)
    obs = env._observation()[env.observation_structure["operator_history"]]
    base = np.linalg.inv(env._base)
    expected = seen[-1] @ base[:3, :3].T + base[:3, 3]
    np.testing.assert_allclose(obs.reshape(history, 15, 3), expected, atol=1e-5)


def test_noise_is_drawn_once_per_frame_with_its_spread():
    env = _env(sensor={"noise_m": 0.02})
    seen, truth, _ = _run(env, 60)
    # a frame keeps its noise from one step's history to the next
    np.testing.assert_array_equal(seen[5][1:], seen[6][:-1])
    err = np.stack([s[-1] for s in seen]) - truth[env.config.history - 1:]
    assert 0.018 < err.std() < 0.022 and abs(err.mean()) < 0.003
    # and the same seed gives the same noise
    again, _, _ = _run(_env(sensor={"noise_m": 0.02}), 60)
    np.testing.assert_array_equal(np.stack(again), np.stack(seen))


def test_a_lost_frame_repeats_the_last_delivered_one():
    env = _env(sensor={"dropout": 0.5})
    seen, truth, _ = _run(env, 200)
    newest = np.stack([s[-1] for s in seen])
    true_now = truth[env.config.history - 1:]
    delivered = np.all(newest == true_now, axis=(1, 2))
    held = np.all(newest[1:] == newest[:-1], axis=(1, 2))
    moving = np.any(true_now[1:] != true_now[:-1], axis=(1, 2))
    assert 0.35 < 1 - delivered[1:][moving].mean() < 0.65  # about half the moving frames lost
    assert np.all(delivered[1:] | held)  # a frame is either the true one or the previous one


def test_a_joint_offset_is_constant_over_an_episode_and_redrawn_at_reset():
    env = _env(sensor={"offset_m": 0.05})
    seen, truth, _ = _run(env, 30)
    diff = np.stack([s[-1] for s in seen]) - truth[env.config.history - 1:]
    np.testing.assert_allclose(diff, np.broadcast_to(diff[:1], diff.shape), atol=1e-12)
    assert 0.02 < diff[0].std() < 0.08
    seen2, truth2, _ = _run(env, 1, seed=5)
    assert np.abs((seen2[0] - truth2[:env.config.history]) - diff[0]).max() > 1e-3


def test_contacts_and_separations_use_the_true_body():
    """With ``safety="none"`` the robot's motion ignores the operator, so a badly placed
    sensor changes what is observed but not one separation, contact or cost."""
    names = ("min_separation_m", "collisions", "moving_collisions", "cost")
    _, _, exact = _run(_env(), 80)
    seen, truth, off = _run(_env(sensor={"offset_m": 0.3, "latency_s": 0.2}), 80)
    assert [[i[k] for k in names] for i in exact] == [[i[k] for k in names] for i in off]
    assert np.abs(seen[-1] - truth[-10:]).max() > 0.1


def test_the_shield_decides_on_what_the_sensor_sees():
    """The forecast shield checks its plans against the forecast from the sensed frames: a
    late sensor changes the clearance it verifies on the same operator and robot motion."""
    _, _, exact = _run(_env(safety="forecast"), 40, seed=7)
    _, _, late = _run(_env(sensor={"latency_s": 0.2}, safety="forecast"), 40, seed=7)
    assert all(i["safety_mode"] == "nominal" for i in exact + late)  # the same robot motion
    a, b = (np.array([i["safety_clearance_m"] for i in r]) for r in (exact, late))
    finite = np.isfinite(a) & np.isfinite(b)  # inf: nothing near the plan
    assert finite.sum() > 10 and np.abs(a[finite] - b[finite]).max() > 0.01


def test_the_ring_keeps_only_what_it_needs():
    sensor = Sensor(SensorConfig(latency_s=0.04), 0.04, history=3)
    frames = np.arange(5 * 45, dtype=float).reshape(5, 15, 3)
    sensor.reset(frames[:1], np.random.default_rng(0))
    for f in frames[1:]:
        sensor.record(f)
    np.testing.assert_array_equal(sensor.past(3), frames[1:4])
    with pytest.raises(ValueError, match="keeps 3 frames"):
        sensor.past(4)


# -- the shield told the sensor's latency (ShieldConfig.latency_s) ----------------------------

def test_latency_compensation_reads_forecast_and_margins_ahead():
    """Told a 60 ms latency (two frames), the shield's forecast frame k is the model's frame
    k + 2 (the last two hold the horizon's end), and so are its calibrated margins."""
    import copy

    from hrc_env.safety.layer import LatencyAligned

    plain = _env(safety="forecast", forecaster="const_velocity")
    told = _env(safety="forecast", forecaster="const_velocity", shield={"latency_s": 0.06})
    assert isinstance(told.safety.forecaster, LatencyAligned) and told.safety.forecaster.lag == 2
    idx = np.r_[2:25, 24, 24]
    for env in (plain, told):
        env.reset(seed=3)
        for _ in range(6):
            env.step(np.array([1.0], np.float32))
    np.testing.assert_allclose(told.safety.last_forecast, plain.safety.last_forecast[idx])
    np.testing.assert_array_equal(told.safety.failsafe._limb_radii,
                                  plain.safety.failsafe._limb_radii[:, idx])  # moving, parked
    assert copy.deepcopy(told.safety.forecaster).lag == 2  # envs are copied and pickled
    import pickle

    learnt = _env(safety="forecast", shield={"latency_s": 0.06}).safety.forecaster  # SeS-GCN
    for clone in (copy.deepcopy(learnt), pickle.loads(pickle.dumps(learnt))):
        assert isinstance(clone, LatencyAligned) and clone.lag == 2
        past = np.random.default_rng(0).normal(size=(2, 10, 15, 3))
        np.testing.assert_allclose(clone.predict(past), learnt.predict(past))


def test_latency_compensation_leaves_the_oracle_and_refuses_adaptive_margins():
    oracle = _env(safety="forecast", forecaster="oracle", shield={"latency_s": 0.08})
    assert type(oracle.safety.forecaster).__name__ != "LatencyAligned"
    with pytest.raises(ConfigError, match="adaptive"):
        _env(safety="forecast", forecaster="dctmlp",
             shield={"latency_s": 0.08, "margins": "adaptive"})
    for bad in (-0.04, float("nan"), 2.0, True):
        with pytest.raises(ConfigError, match="latency_s"):
            _env(safety="forecast", shield={"latency_s": bad})


def test_the_forecast_yield_controller_passes_the_latency_on():
    from agents.controllers import from_spec

    controller = from_spec("forecast_yield:latency_s=0.08")
    assert controller.env_kwargs()["shield"].latency_s == 0.08
    with pytest.raises(ConfigError, match="latency_s"):
        from_spec("forecast_yield:latency_s=-1")


# -- lost frames put back (ShieldConfig.lost_frames="restore") -------------------------------

def test_the_sensor_says_which_frames_it_lost():
    env = _env(sensor={"dropout": 0.5})
    env.reset(seed=4)
    for _ in range(40):
        env.step(np.array([1.0], np.float32))
        past, flags = env.operator_past(), env.sensor.delivered(env.config.history)
        assert flags.shape == (env.config.history, 15)
        assert np.all(flags.all(axis=1) | ~flags.any(axis=1))  # a frame is lost whole
        delivered = flags.all(axis=1)
        truth = env.operator.past(env.config.history)
        same = np.all(past == truth, axis=(1, 2))
        repeat = np.r_[False, np.all(past[1:] == past[:-1], axis=(1, 2))]
        assert np.all(same[delivered])  # a delivered frame is the true one
        assert np.all(repeat[1:][~delivered[1:]])  # a lost one repeats the frame before
        assert 0 < (~delivered).sum() < env.config.history
    assert _env(sensor={"noise_m": 0.01}).sensor.delivered(10).all()


def test_restore_lost_interpolates_gaps_and_shifts_a_stale_history():
    """Linear motion with frames lost: a gap between delivered frames comes back exactly; the
    frames lost at the end make the history end at the newest delivered frame, k reported."""
    from hrc_env.sensor import read_ahead, restore_lost

    t = np.arange(10, dtype=float)
    true = np.broadcast_to(t[:, None, None] * 0.01 + np.arange(45).reshape(15, 3),
                           (10, 15, 3)).copy()
    delivered = np.array([[1, 1, 0, 0, 1, 1, 1, 1, 1, 1],      # a gap of two
                          [1, 1, 1, 1, 1, 1, 1, 1, 0, 0],      # the newest two lost
                          [0, 1, 1, 1, 1, 1, 1, 1, 1, 1]], bool)  # the first always counts
    seen = np.stack([true] * 3)
    for b in range(3):
        for i in range(1, 10):
            if not delivered[b, i]:
                seen[b, i] = seen[b, i - 1]
    out, k = restore_lost(seen, delivered)
    assert k.tolist() == [0, 2, 0]
    np.testing.assert_allclose(out[0], true)
    np.testing.assert_allclose(out[2], true)
    np.testing.assert_allclose(out[1, 2:], true[:8])  # ends at the newest delivered frame
    np.testing.assert_allclose(out[1, :2], true[[0, 0]])  # the oldest frames repeat the first
    # all delivered: unchanged
    same, k0 = restore_lost(seen[:1], np.ones((1, 10), bool))
    assert k0.tolist() == [0] and np.array_equal(same, seen[:1])
    with pytest.raises(ValueError, match="delivered flags"):
        restore_lost(seen, delivered[:, :5])
    # read ahead: frame j of the result is the forecast's j + k, held at the horizon's end
    f = np.arange(2 * 25, dtype=float).reshape(2, 25, 1, 1) * np.ones((1, 1, 15, 3))
    ahead = read_ahead(f, np.array([0, 3]))
    np.testing.assert_array_equal(ahead[0], f[0])
    np.testing.assert_array_equal(ahead[1, :, 0, 0], f[1, np.r_[3:25, 24, 24, 24], 0, 0])


def _forecast_steps(lost_frames, steps=60, seed=4):
    from hrc_env.safety.shield import ShieldConfig

    env = _env(sensor={"dropout": 0.4}, safety="forecast", forecaster="const_velocity",
               shield=ShieldConfig(lost_frames=lost_frames))
    env.reset(seed=seed)
    out = []
    for _ in range(steps):
        env.step(np.array([1.0], np.float32))
        out.append((env.operator_past().copy(), env.sensor.delivered(10).all(axis=1),
                    env.safety.last_forecast.copy(), env.safety._checked.stale))
    return env, out


def test_the_shield_forecasts_from_the_restored_history():
    """With ``lost_frames="restore"`` (the default) each step's forecast is the model's forecast
    of the restored history read ``k`` frames ahead; with ``"hold"`` that of the frames as
    delivered. The two agree on steps whose frames were all delivered."""
    from hrc_env.safety.shield import ShieldConfig
    from hrc_env.sensor import read_ahead, restore_lost

    assert ShieldConfig().lost_frames == "restore"
    env, restored = _forecast_steps("restore")
    _, held = _forecast_steps("hold")
    model = env.safety.forecaster
    stale_steps = differ = 0
    for (past, delivered, forecast, stale), (past_h, _, forecast_h, stale_h) in zip(restored,
                                                                                   held):
        np.testing.assert_array_equal(past, past_h)  # the same operator and sensor draws
        assert stale_h == 0
        hist, k = restore_lost(past[None], delivered[None])
        assert stale == k[0]
        stale_steps += bool(stale)
        np.testing.assert_allclose(forecast, read_ahead(model.predict(hist), k)[0])
        np.testing.assert_allclose(forecast_h, model.predict(past[None])[0])
        if delivered.all():
            np.testing.assert_allclose(forecast, forecast_h)
        else:
            differ += not np.allclose(forecast, forecast_h)
    assert stale_steps > 5 and differ > 10


def test_a_stale_history_reads_its_margins_ahead(monkeypatch):
    """On a step whose newest frames were lost, the verified shield's margins are read as
    far ahead as the forecast (the fixed ones, moving and parked)."""
    from hrc_env.safety.failsafe import FailsafeShield

    seen = []
    original = FailsafeShield.decide_steps

    def spy(self, forecast, requested, program, margins=None, operator_now=None):
        seen.append(margins)
        return (yield from original(self, forecast, requested, program, margins,
                                    operator_now))

    monkeypatch.setattr(FailsafeShield, "decide_steps", spy)
    env, steps = _forecast_steps("restore", steps=40)
    fs = env.safety.failsafe
    # the margins of step i's decision come from step i - 1's forecast (made after physics)
    for (_, _, _, stale), margins in zip(steps[:-1], seen[1:]):
        if stale == 0:
            assert margins is None
        else:
            ix = np.minimum(np.arange(25) + stale, 24)
            np.testing.assert_array_equal(margins[0], fs.margins[ix])
            np.testing.assert_array_equal(margins[1], fs.parked_margins[ix])
    assert any(s[3] for s in steps[:-1])


def test_lost_frames_setting_is_checked_and_passed_on():
    from agents.controllers import from_spec
    from hrc_env.safety.shield import ShieldConfig

    with pytest.raises(ConfigError, match="lost_frames"):
        ShieldConfig(lost_frames="guess")
    with pytest.raises(ConfigError, match="lost_frames"):
        from_spec("forecast_yield:lost_frames=guess")
    assert from_spec("forecast_yield:lost_frames=hold").env_kwargs()["shield"].lost_frames \
        == "hold"
    assert not _env(safety="forecast", shield=ShieldConfig(lost_frames="hold")).safety \
        .restore_lost


def test_a_hidden_joint_keeps_its_last_delivered_position_for_spells_of_the_set_length():
    """Occlusion: each joint is hidden about ``occlusion`` of the time, in spells of about
    ``occlusion_s``; a hidden joint repeats its last delivered position while the others move
    on, and the sensor flags it. Without occlusion nothing is drawn (episodes unchanged)."""
    cfg = {"occlusion": 0.3, "occlusion_s": 0.2}
    env = _env(sensor=cfg)
    seen, truth, _ = _run(env, 600)
    newest = np.stack([s[-1] for s in seen])
    true_now = truth[env.config.history - 1:]
    delivered = np.all(newest == true_now, axis=2)  # (steps, 15)
    held = np.r_[[np.zeros(15, bool)], np.all(newest[1:] == newest[:-1], axis=2)]
    assert np.all((delivered | held)[1:])  # from the first step on (reset fills the ring)
    hidden = ~delivered[1:]
    assert 0.22 < hidden.mean() < 0.38
    starts = (hidden[1:] & ~hidden[:-1]).sum()
    assert 3.5 < hidden.sum() / max(starts, 1) < 7.0  # spells of about 0.2 s / 0.04 s = 5 frames
    assert (hidden.all(axis=1)).mean() < 0.01  # joints hide on their own, not whole frames
    env2 = _env(sensor=cfg)
    env2.reset(seed=4)
    for _ in range(20):
        env2.step(np.array([1.0], np.float32))
        flags, past = env2.sensor.delivered(10)[-1], env2.operator_past()
        np.testing.assert_array_equal(past[-1][flags], env2.operator.now()[flags])
        np.testing.assert_array_equal(past[-1][~flags], past[-2][~flags])
    a, b = _env(sensor={"occlusion_s": 0.5}), _env()
    assert a.sensor.exact and _run(a, 5)[0][-1].tolist() == _run(b, 5)[0][-1].tolist()
    with pytest.raises(ConfigError, match="occlusion"):
        _env(sensor={"occlusion": 0.95, "occlusion_s": 0.04})
    for bad in ({"occlusion": 1.0}, {"occlusion_s": 0.0}, {"occlusion": -0.1}):
        with pytest.raises(ConfigError, match=next(iter(bad))):
            SensorConfig(**bad)


def test_restore_lost_puts_each_hidden_joint_back_on_its_own():
    """Per-joint flags: a joint hidden between two deliveries is interpolated, one still hidden
    at the end moves on with its parent joint from where it was last seen (the whole body
    translates here, so exactly), and only frames in which no joint arrived make the history
    stale."""
    from hrc_env.sensor import restore_lost

    t = np.arange(10, dtype=float)
    true = t[:, None, None] * 0.01 + np.arange(45, dtype=float).reshape(1, 15, 3)
    flags = np.ones((1, 10, 15), bool)
    flags[0, 3:6, 2] = False  # joint 2 hidden in the middle
    flags[0, 7:, 5] = False  # joint 5 hidden at the end
    seen = true.copy()
    seen[3:6, 2] = true[2, 2]
    seen[7:, 5] = true[6, 5]
    out, k = restore_lost(seen[None], flags)
    assert k.tolist() == [0]
    np.testing.assert_allclose(out[0, :, 2], true[:, 2])
    np.testing.assert_allclose(out[0, :, 5], true[:, 5])  # carried along by its hip
    np.testing.assert_array_equal(out[0, :, 0], true[:, 0])
    whole, lost = flags.copy(), seen.copy()
    whole[0, 8:] = False  # the last two frames lost whole: stale by two
    lost[8:] = lost[7]
    back, k2 = restore_lost(lost[None], whole)
    assert k2.tolist() == [2]
    np.testing.assert_allclose(back[0, 2:], true[:8])
    # a hidden wrist whose elbow stands still stays where it was last seen
    still = true.copy()
    still[:, 10] = true[0, 10]
    still[6:, 11] = still[5, 11]
    hand = np.ones((1, 10, 15), bool)
    hand[0, 6:, 11] = False
    np.testing.assert_allclose(restore_lost(still[None], hand)[0][0, 6:, 11],
                               np.broadcast_to(still[5, 11], (4, 3)))
    with pytest.raises(ValueError, match="delivered flags"):
        restore_lost(seen[None], flags[:, :, :5])


def test_the_shield_restores_hidden_joints_in_single_and_vector_envs():
    """Through an occluding sensor the forecast is made from the restored history, and the
    vector env replays single envs (its batched restoration and forecast)."""
    from hrc_env.sensor import restore_lost

    env = _env(sensor={"occlusion": 0.3}, safety="forecast", forecaster="const_velocity")
    env.reset(seed=2)
    changed = 0
    for _ in range(30):
        env.step(np.array([1.0], np.float32))
        past, flags = env.operator_past(), env.sensor.delivered(10)
        hist, k = restore_lost(past[None], flags[None])
        from hrc_env.sensor import read_ahead

        expected = read_ahead(env.safety.forecaster.predict(hist), k)[0]
        np.testing.assert_allclose(env.safety.last_forecast, expected)
        changed += not np.allclose(hist[0], past)
    assert changed > 10



def test_bench_env_times_the_env_through_a_sensor(capsys):
    """``chico-hrc bench env --sensor ...`` times both runs through the sensor and says so;
    with ``--num-envs`` it is refused, and a bad field is named."""
    import json

    from hrc_env.cli import main

    args = ["bench", "env", "--steps", "20", "--warmup", "0", "--safety", "forecast",
            "--forecaster", "const_velocity", "--sensor", "dropout=0.3", "--lost-frames", "hold"]
    assert main(args) == 0
    rows = [json.loads(line) for line in capsys.readouterr().out.splitlines()]
    assert [r["safety"] for r in rows] == ["none", "forecast"]
    assert all(r["sensor"] == {"dropout": 0.3} and r["lost_frames"] == "hold" for r in rows)
    assert main(["bench", "env", "--num-envs", "2", "--sensor", "dropout=0.3"]) == 2
    assert "--num-envs" in capsys.readouterr().err
    assert main(["bench", "env", "--steps", "5", "--sensor", "bogus=1"]) == 2
    assert "bogus" in capsys.readouterr().err


def test_the_compiled_restore_is_the_numpy_rule_bit_for_bit():
    """``restore_lost`` (one compiled loop) gives exactly what its numpy statement
    ``_restore_lost_numpy`` gives, for per-frame and per-joint flags, stale or not."""
    from hrc_env.sensor import restore_lost

    rng = np.random.default_rng(3)
    for it in range(200):
        b = int(rng.integers(1, 9))
        past = rng.normal(size=(b, 10, 15, 3))
        shape = (b, 10, 15) if it % 2 else (b, 10)
        flags = rng.random(shape) > rng.random()
        expected, k_expected = _restore_lost_numpy(past, flags)
        got, k = restore_lost(past, flags)
        np.testing.assert_array_equal(k, k_expected)
        np.testing.assert_array_equal(got, expected)


def _restore_lost_numpy(past, delivered):
    """:func:`hrc_env.sensor.restore_lost`'s rule stated in numpy, array by array: the
    reference the compiled loop is held to, bit for bit."""
    past = np.asarray(past, dtype=np.float64)
    n, t, v = past.shape[:3]
    fresh = np.array(delivered, dtype=bool, copy=True)
    if fresh.shape == (n, t):
        fresh = np.repeat(fresh[:, :, None], v, axis=2)
    if fresh.shape != (n, t, v):
        raise ValueError(f"delivered flags of shape {np.shape(delivered)} for histories of "
                         f"shape {past.shape}")
    fresh[:, 0] = True
    idx = np.arange(t)[None, :, None]
    before = np.maximum.accumulate(np.where(fresh, idx, 0), axis=1)  # last delivered <= i
    after = np.minimum.accumulate(np.where(fresh, idx, t)[:, ::-1], axis=1)[:, ::-1]
    stale = (t - 1) - before[:, -1].max(axis=1)  # frames since any joint was delivered
    gap = after < t  # lost with a delivered position after them: interpolated
    nxt = np.minimum(after, t - 1)
    w = np.where(gap, (idx - before) / np.maximum(nxt - before, 1), 0.0)
    still = ~gap & (before < idx)  # lost with no delivered position after them
    shift = np.maximum(np.arange(t)[None, :] - stale[:, None], 0)[:, :, None]  # newest: end
    before, nxt, w, still = (np.take_along_axis(x, shift, axis=1)
                             for x in (before, nxt, w, still))
    rows, cols = np.arange(n)[:, None, None], np.arange(v)[None, None, :]
    a, b = past[rows, before, cols], past[rows, nxt, cols]
    out = a + w[..., None] * (b - a)
    if v == len(CARRIER) and still.any():  # joints still hidden move with their parents
        for j in CARRY_ORDER:
            parent = CARRIER[j]
            if not still[:, :, j].any():
                continue
            f = before[:, :, j] + stale[:, None]  # where it was last seen, once shifted
            moved = out[:, :, parent] - out[rows[:, :, 0], f, parent]
            out[:, :, j] = np.where(still[:, :, j, None], out[:, :, j] + moved, out[:, :, j])
    return out, stale
