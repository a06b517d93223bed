"""The native vector env (hrc_env.vector) and its SB3 adapter (agents.vec_env): the same
episodes as single envs for the same seeds, make_vec, bad num_envs, a tiny PPO run."""

from __future__ import annotations

import subprocess
import sys

import gymnasium as gym
import numpy as np
import pytest
import torch

import hrc_env
from hrc_env.errors import ActionError, ConfigError
from hrc_env.vector import ChicoHRCVectorEnv, check_num_envs

torch.set_num_threads(1)
N = 3
EPISODE = 20  # short episodes: every env autoresets within the test


def _make_vec(safety: str, **kw):
    return gym.make_vec(hrc_env.ENV_ID, num_envs=N, vectorization_mode="vector_entry_point",
                        safety=safety, max_episode_steps=EPISODE, **kw)


def _singles(safety: str, **kw):
    return [gym.make(hrc_env.ENV_ID, safety=safety, max_episode_steps=EPISODE,
                     disable_env_checker=True, **kw) for _ in range(N)]


def _same(a, b) -> bool:
    if isinstance(a, float) and isinstance(b, float) and np.isnan(a) and np.isnan(b):
        return True
    return bool(a == b)


SENSOR = {"latency_s": 0.08, "noise_m": 0.01, "dropout": 0.2, "offset_m": 0.02}


@pytest.mark.parametrize("safety, shield_forecaster, sensor", [
    ("forecast", None, None), ("none", None, None), ("forecast", "const_velocity", None),
    ("forecast", "zero_velocity+const_velocity", None), ("forecast", None, SENSOR),
    ("forecast", None, {"occlusion": 0.3, "noise_m": 0.005})])
def test_same_episodes_as_single_envs(safety, shield_forecaster, sensor):
    """Observations, rewards, ends and every info value of each env equal those of a single
    env reset with seed + i and given the same actions, across a next-step autoreset (also
    with a shield forecaster of its own: two batched forecasts per step; through a noisy,
    late sensor that loses frames; and through one that hides joints)."""
    from hrc_env.safety.shield import ShieldConfig

    kw = {} if shield_forecaster is None else {"shield": ShieldConfig(
        forecaster=shield_forecaster, margins="clearance", alpha=0.05)}
    if sensor is not None:
        kw["sensor"] = sensor
    venv = _make_vec(safety, **kw)
    singles = _singles(safety, **kw)
    obs, info = venv.reset(seed=11)
    assert np.array_equal(obs, np.stack([e.reset(seed=11 + i)[0] for i, e in enumerate(singles)]))
    rng = np.random.default_rng(0)
    resetting = np.zeros(N, dtype=bool)
    modes, resets = set(), 0
    for _ in range(2 * EPISODE + 5):
        actions = rng.uniform(-0.3, 1.0, (N, 1)).astype(np.float32)
        obs, rewards, terminated, truncated, infos = venv.step(actions)
        for i, env in enumerate(singles):
            if resetting[i]:  # next-step autoreset: the vector env returns the reset
                o, inf = env.reset()
                r, te, tr = 0.0, False, False
                resets += 1
            else:
                o, r, te, tr, inf = env.step(actions[i])
            assert np.array_equal(o, obs[i])
            assert r == rewards[i] and te == terminated[i] and tr == truncated[i]
            for key, value in inf.items():
                assert infos[f"_{key}"][i], key
                assert _same(value, infos[key][i]), key
            modes.add(inf["safety_mode"])
        resetting = terminated | truncated
    assert resets >= N  # every env went through an autoreset
    if safety == "forecast" and sensor is None:
        assert modes - {"nominal"}  # the shield acted, so its second check round ran batched


def test_reset_observations_after_autoreset_match():
    """The observation an env returns on its autoreset step is that of a single env reset."""
    venv = _make_vec("none")
    singles = _singles("none")
    venv.reset(seed=3)
    for i, env in enumerate(singles):
        env.reset(seed=3 + i)
    ones = np.ones((N, 1), dtype=np.float32)
    for _ in range(EPISODE):
        venv.step(ones)
        for env in singles:
            env.step(ones[0])
    obs, rewards, *_ = venv.step(ones)  # the reset step
    assert np.array_equal(obs, np.stack([env.reset()[0] for env in singles]))
    assert not rewards.any()


def test_matches_gymnasium_sync_vector_env_same_step():
    """Same-step autoreset: observations, rewards and infos (keys, masks, dtypes, values,
    final_obs) equal gymnasium's own SyncVectorEnv of the same envs."""
    kw = dict(safety="forecast", forecaster="const_velocity", max_episode_steps=8)
    ours = ChicoHRCVectorEnv(num_envs=2, autoreset_mode="SameStep", **kw)
    ref = gym.vector.SyncVectorEnv(
        [lambda: gym.make(hrc_env.ENV_ID, disable_env_checker=True, **kw)] * 2,
        autoreset_mode="SameStep")
    assert np.array_equal(ours.reset(seed=5)[0], ref.reset(seed=5)[0])
    rng = np.random.default_rng(1)
    finals = 0
    for _ in range(12):
        actions = rng.uniform(-1, 1, (2, 1)).astype(np.float32)
        a, b = ours.step(actions), ref.step(actions)
        for x, y in zip(a[:4], b[:4]):
            assert np.array_equal(x, y)
        assert list(a[4]) == list(b[4])
        for key in b[4]:
            if key == "final_obs":
                finals += 1
                assert all(np.array_equal(x, y) for x, y in zip(a[4][key], b[4][key])
                           if y is not None)
            elif key == "final_info":
                assert list(a[4][key]) == list(b[4][key])
                assert all(np.array_equal(a[4][key][k], b[4][key][k]) for k in b[4][key])
            else:
                assert a[4][key].dtype == b[4][key].dtype, key
                assert np.array_equal(a[4][key], b[4][key]), key
    assert finals == 1  # both envs ended on step 8 and were reset in that step


def test_info_merge_equals_gymnasium():
    """merge_infos builds what gymnasium's per-env _add_info builds (NextStep mode)."""
    kw = dict(safety="none", max_episode_steps=5)
    ours = ChicoHRCVectorEnv(num_envs=2, **kw)
    ref = gym.vector.SyncVectorEnv(
        [lambda: gym.make(hrc_env.ENV_ID, disable_env_checker=True, **kw)] * 2)
    ours.reset(seed=0)
    ref.reset(seed=0)
    for _ in range(7):  # through the autoreset step
        a, b = ours.step(np.ones((2, 1))), ref.step(np.ones((2, 1)))
        assert list(a[4]) == list(b[4])
        for key in b[4]:
            assert a[4][key].dtype == b[4][key].dtype and np.array_equal(a[4][key], b[4][key])


def test_make_vec_builds_the_native_vector_env():
    venv = gym.make_vec(hrc_env.ENV_ID, num_envs=2, vectorization_mode="vector_entry_point",
                        safety="none")
    assert isinstance(venv, ChicoHRCVectorEnv)
    obs, _ = venv.reset(seed=0)
    assert obs.shape == (2, 469) and venv.action_space.shape == (2, 1)
    assert venv.observation_space.contains(obs)
    venv.close()


@pytest.mark.parametrize("bad", [0, -2, 1.5, True, "4"])
def test_bad_num_envs_refused(bad):
    with pytest.raises(ConfigError, match="num_envs must be a positive integer"):
        check_num_envs(bad)
    with pytest.raises(ConfigError, match="num_envs"):
        ChicoHRCVectorEnv(num_envs=bad, safety="none")


def test_bench_env_refuses_zero_envs():
    out = subprocess.run([sys.executable, "-m", "hrc_env.cli", "bench", "env", "--num-envs", "0"],
                         capture_output=True, text=True, timeout=120)
    assert out.returncode != 0
    assert "--num-envs must be >= 1" in out.stderr


def test_wrapper_changing_actions_is_refused():
    from hrc_env.vector import step_batch

    env = gym.make(hrc_env.ENV_ID, safety="none", disable_env_checker=True)
    env.reset(seed=0)
    step_batch([env], [np.ones(1, dtype=np.float32)])
    with pytest.raises(ActionError, match="changed the action"):
        env.step(np.zeros(1, dtype=np.float32))


def test_bad_action_raises_before_any_env_moves():
    venv = ChicoHRCVectorEnv(num_envs=2, safety="none")
    venv.reset(seed=0)
    before = [e.unwrapped.scene.robot_q.copy() for e in venv.envs]
    from hrc_env.vector import step_batch

    with pytest.raises(ActionError):
        step_batch(venv.envs, [np.ones(1), np.array(["fast"])])
    assert all(np.array_equal(b, e.unwrapped.scene.robot_q) for b, e in zip(before, venv.envs))
    assert all(e.unwrapped._prepared is None for e in venv.envs)


def test_check_batch_equals_separate_checks():
    """The verified shield's batched check of several envs' candidate sets equals each check."""
    from hrc_env.safety.failsafe import check_batch

    venv = ChicoHRCVectorEnv(num_envs=2, safety="forecast", forecaster="const_velocity",
                             shield={"margins": "fixed", "alpha": 0.1})
    venv.reset(seed=2)
    for _ in range(5):
        venv.step(np.ones((2, 1)))
    requests = []
    for env, n in zip(venv.envs, (1, 4)):
        core = env.unwrapped
        fs = core.safety.failsafe
        plans = np.stack([fs._go_then_brake(core.program, s) for s in np.linspace(0, 1, n)])
        requests.append((fs, core.safety.last_forecast, plans))
    batched = check_batch(requests)
    for (fs, forecast, plans), got in zip(requests, batched):
        alone = check_batch([(fs, forecast, plans)])[0]
        for field in ("clearance", "parked", "settle"):
            assert np.array_equal(getattr(got, field), getattr(alone, field))
        assert got.limb == alone.limb and got.link == alone.link
    assert len(batched[1].clearance) == 4
    # Per-request radii: the fixed ones give the same verdict, wider ones less clearance.
    fs, forecast, plans = requests[1]
    same, wide = check_batch([(fs, forecast, plans, fs._limb_radii),
                              (fs, forecast, plans, fs._limb_radii + 0.05)])
    assert np.array_equal(same.clearance, batched[1].clearance)
    moves = np.isfinite(same.clearance)  # the speed-0 candidate never moves
    assert moves.sum() == 3 and np.all(wide.clearance[moves] < same.clearance[moves])
    assert np.all(wide.parked < same.parked)


# ---------------------------------------------------------------------- SB3 adapter
def _sb3_factory(i: int, safety: str = "forecast"):
    from stable_baselines3.common.monitor import Monitor

    from agents.wrappers import CostPenalty

    env = gym.make(hrc_env.ENV_ID, safety=safety, forecaster="const_velocity",
                   max_episode_steps=10, disable_env_checker=True)
    return Monitor(CostPenalty(env, cost_weight=0.5))


def test_sb3_batched_vec_env_equals_dummy_vec_env():
    """BatchedVecEnv gives DummyVecEnv's observations, rewards, dones and infos (with
    terminal_observation and the Monitor's episode entries) for the same seeds and actions."""
    import functools

    from stable_baselines3.common.vec_env import DummyVecEnv

    from agents.vec_env import BatchedVecEnv

    fns = [functools.partial(_sb3_factory, i) for i in range(2)]
    ours, ref = BatchedVecEnv(fns), DummyVecEnv(fns)
    ours.seed(4)
    ref.seed(4)
    assert np.array_equal(ours.reset(), ref.reset())
    rng = np.random.default_rng(2)
    episodes = 0
    for _ in range(23):
        actions = rng.uniform(-1, 1, (2, 1)).astype(np.float32)
        a, b = ours.step(actions), ref.step(actions)
        for x, y in zip(a[:3], b[:3]):
            assert np.array_equal(x, y)
        for ia, ib in zip(a[3], b[3]):
            assert ia.keys() == ib.keys()
            if "terminal_observation" in ib:
                assert np.array_equal(ia.pop("terminal_observation"),
                                      ib.pop("terminal_observation"))
            if "episode" in ib:
                episodes += 1
                assert ia.pop("episode")["r"] == ib.pop("episode")["r"]
            assert all(_same(ia[k], ib[k]) for k in ib)
    assert episodes == 4
    assert ours.get_attr("cost_weight") == [0.5, 0.5]


def test_sb3_env_checker_and_tiny_ppo_learn():
    import functools

    from stable_baselines3 import PPO
    from stable_baselines3.common.env_checker import check_env

    from agents.vec_env import BatchedVecEnv

    check_env(_sb3_factory(0).unwrapped, warn=False)
    venv = BatchedVecEnv([functools.partial(_sb3_factory, i) for i in range(2)])
    model = PPO("MlpPolicy", venv, n_steps=16, batch_size=16, n_epochs=1, seed=0,
                policy_kwargs={"net_arch": [16]}, device="cpu")
    model.learn(total_timesteps=32)
    assert model.num_timesteps == 32
    with pytest.raises(ConfigError, match="num_envs"):
        BatchedVecEnv([])


def test_train_ppo_uses_the_batched_vec_env(tmp_path):
    from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

    from agents.ppo import TrainConfig, _vec_env
    from agents.vec_env import BatchedVecEnv

    fn = _none_factory
    kinds = {"auto": BatchedVecEnv, "batched": BatchedVecEnv, "dummy": DummyVecEnv}
    for kind, cls in kinds.items():
        venv = _vec_env(TrainConfig(out=str(tmp_path), vec_env=kind), 2, fn)
        assert type(venv) is cls
        venv.close()
    assert SubprocVecEnv  # still reachable with vec_env="subproc"
    venv = _vec_env(TrainConfig(out=str(tmp_path)), 1, fn)
    assert type(venv) is DummyVecEnv
    venv.close()


def _none_factory(i: int):
    return _sb3_factory(i, safety="none")


def test_train_ppo_runs_on_two_batched_envs(tmp_path):
    """`train ppo` with two envs (auto: BatchedVecEnv) through the training wrappers: the
    procedural split, the cost wrapper and Monitor, whose CSVs log each env's episodes."""
    import yaml

    from agents.ppo import TrainConfig, default_hyperparams_path, train

    data = yaml.safe_load(default_hyperparams_path().read_text())
    data["CHICO-HRC-v0"].update(n_steps=32, batch_size=32, n_epochs=1,
                                policy_kwargs={"net_arch": [16]})
    path = tmp_path / "ppo.yml"
    path.write_text(yaml.safe_dump(data))
    out = tmp_path / "run"
    result = train(TrainConfig(out=str(out), timesteps=64, n_envs=2, config=str(path),
                               episode_steps=20, forecaster="const_velocity", eval_freq=0,
                               checkpoint_freq=1000, progress_bar=False))
    assert result.timesteps == 64
    for i in range(2):
        rows = (out / "monitor" / f"env{i}.monitor.csv").read_text().splitlines()
        assert len(rows) == 2 + 1  # header lines, then the one 20-step episode in 32 steps
        assert rows[2].split(",")[1] == "20"


def test_bench_vector_env_reports_both_rates():
    from hrc_env.commands import bench_vector_env

    result = bench_vector_env(2, steps=8, safety="none", warmup=1)
    assert result["steps"] == 8 and result["num_envs"] == 2
    assert result["vector_env_steps_per_s"] > 0 and result["loop_env_steps_per_s"] > 0
    ratio = result["vector_env_steps_per_s"] / result["loop_env_steps_per_s"]
    assert result["ratio"] == pytest.approx(ratio, abs=1e-3)


class _BatchShy:
    """Zero velocity for one history; raises for a batch (the vector env must fall back to one
    call per env) and returns NaN for an operator whose head is 1.5-1.6 m high (that env
    stops)."""

    def predict(self, past):
        past = np.asarray(past)
        if len(past) > 1:
            raise RuntimeError("one history at a time")
        out = np.repeat(past[:, -1:], 25, axis=1)
        if 1.5 < past[0, -1, 7, 2] < 1.6:
            out[:, 3] = np.nan
        return out


@pytest.mark.filterwarnings("ignore:forecaster")
@pytest.mark.parametrize("kw", [
    {"safety": "forecast", "forecaster": "oracle"},  # the true future: one call per env
    {"safety": "forecast", "shield": {"kind": "threshold"}},  # no verified-shield checks
    {"safety": "forecast", "forecaster": _BatchShy()},  # a batch fails: per-env fallback
    {"safety": "ssm"},
    # the sensor gate: at 1.3 cm of noise some histories go to each net (mixed batches), and
    # the shield's margins follow each env's net
    {"safety": "forecast", "forecaster": "dctmlp_gated", "sensor": {"noise_m": 0.013}},
    # PFL contacts judged per env inside the batched check; this operator makes them pass
    {"safety": "forecast", "shield": {"contact": "pfl", "margins": "fixed", "alpha": 0.1},
     "motion": ["procedural:span_light:1", "procedural:place-lp:101"]},
])
def test_same_episodes_for_other_layers(kw):
    venv = gym.make_vec(hrc_env.ENV_ID, num_envs=2, vectorization_mode="vector_entry_point",
                        max_episode_steps=EPISODE, **kw)
    singles = [gym.make(hrc_env.ENV_ID, max_episode_steps=EPISODE, disable_env_checker=True,
                        **kw) for _ in range(2)]
    obs, _ = venv.reset(seed=21)
    for i, env in enumerate(singles):
        assert np.array_equal(env.reset(seed=21 + i)[0], obs[i])
    rng = np.random.default_rng(3)
    for _ in range(EPISODE - 1):
        actions = rng.uniform(-0.3, 1.0, (2, 1)).astype(np.float32)
        obs, rewards, _, _, infos = venv.step(actions)
        for i, env in enumerate(singles):
            o, r, _, _, inf = env.step(actions[i])
            assert np.array_equal(o, obs[i]) and r == rewards[i]
            assert all(_same(v, infos[k][i]) for k, v in inf.items())
    if kw.get("shield", {}).get("contact") == "pfl":  # two operators, both with PFL passes:
        assert len(set(infos["motion"])) == 2  # each env's contacts were judged on its own
        assert infos["safety_pfl_passes"].min() > 0  # forecast in the batched check


def test_merge_infos_with_differing_keys_equals_gymnasium():
    from gymnasium.vector import VectorEnv

    from hrc_env.vector import merge_infos

    infos = [(0, {"a": 1.0, "b": "x", "c": {"d": True}}), (2, {"b": "y", "a": 2.5, "e": 3}),
             (1, {"c": {"d": False}, "f": np.arange(2)})]
    ref = VectorEnv()
    ref.num_envs = 3
    expected: dict = {}
    for i, info in infos:
        expected = ref._add_info(expected, info, i)
    got = merge_infos(3, infos)
    assert list(got) == list(expected)
    for key, value in expected.items():
        if isinstance(value, dict):
            assert all(np.array_equal(got[key][k], v) for k, v in value.items())
        else:
            assert got[key].dtype == value.dtype and np.array_equal(got[key], value), key
