"""PPO training smoke runs: train a few hundred steps, save, reload with VecNormalize, evaluate;
bad policy folders; interrupt and resume; the Lagrangian multiplier; the zoo YAML."""

from __future__ import annotations

import base64
import io
import json
import pickle
import shutil
import zipfile

import gymnasium as gym
import numpy as np
import pytest
import torch
import yaml

import hrc_env  # noqa: F401
from agents.controllers import from_spec
from agents.lagrange import LagrangeConfig
from agents.policy import PolicyError, load_policy, read_normalizer, save_normalizer
from agents.ppo import (
    TrainConfig,
    default_hyperparams_path,
    latest_checkpoint,
    load_hyperparams,
    train,
)
from hrc_env.errors import ConfigError

torch.set_num_threads(1)
FAST = "const_velocity"  # real forecaster without weights to load: keeps the tests fast


@pytest.fixture(scope="module")
def tiny_yaml(tmp_path_factory):
    """The shipped hyperparameters with rollouts and updates shrunk to test size."""
    data = yaml.safe_load(default_hyperparams_path().read_text())
    data["CHICO-HRC-v0"].update(n_steps=64, batch_size=64, n_epochs=1,
                                policy_kwargs={"net_arch": [32, 32]})
    path = tmp_path_factory.mktemp("hp") / "ppo.yml"
    path.write_text(yaml.safe_dump(data))
    return path


def _cfg(out, tiny_yaml, **kw):
    base = dict(out=str(out), timesteps=256, n_envs=1, config=str(tiny_yaml), episode_steps=48,
                forecaster=FAST, eval_freq=128, eval_episodes=1, checkpoint_freq=128,
                progress_bar=False)
    return TrainConfig(**{**base, **kw})


@pytest.fixture(scope="module")
def trained(tmp_path_factory, tiny_yaml):
    out = tmp_path_factory.mktemp("ppo") / "run"
    return train(_cfg(out, tiny_yaml))


def test_shipped_hyperparams_are_zoo_format():
    hp = load_hyperparams()
    assert hp.policy == "MlpPolicy" and hp.normalize == {"norm_obs": True, "norm_reward": True}
    assert hp.env_kwargs["safety"] == "forecast"
    names = [n for n, _ in hp.env_wrapper]
    assert names == ["agents.wrappers.ProceduralSplit", "agents.wrappers.CostPenalty"]
    assert {"n_steps", "batch_size", "gamma"} <= set(hp.ppo_kwargs)


def test_bad_hyperparams(tmp_path):
    path = tmp_path / "bad.yml"
    path.write_text("CHICO-HRC-v0:\n  n_stepz: 5\n")
    with pytest.raises(ConfigError, match="n_stepz"):
        load_hyperparams(path)
    path.write_text("Other-v0:\n  n_steps: 5\n")
    with pytest.raises(ConfigError, match="Other-v0"):
        load_hyperparams(path)
    with pytest.raises(ConfigError, match="does not exist"):
        load_hyperparams(tmp_path / "missing.yml")


def test_train_writes_a_complete_run(trained):
    out = trained.out
    assert trained.timesteps >= 256 and trained.steps_per_s > 0
    for f in ("model.zip", "vecnormalize.npz", "spaces.npz", "policy.json", "train_summary.json",
              "eval/evaluations.npz", "logs/progress.csv"):
        assert (out / f).is_file(), f
    assert list((out / "logs").glob("events.out.tfevents.*"))
    header = (out / "monitor" / "env0.monitor.csv").read_text().splitlines()[1]
    for key in ("episode_cost", "collisions", "cycles_completed", "episode_min_separation_m"):
        assert key in header
    progress = (out / "logs" / "progress.csv").read_text().splitlines()[0]
    assert "safety/episode_cost" in progress and "time/collect_steps_per_s" in progress
    assert latest_checkpoint(out)[0] >= 128


def test_policy_reloads_with_its_normalisation_and_acts(trained):
    env = gym.make("CHICO-HRC-v0", motion="procedural:lift:5", max_episode_steps=20,
                   **from_spec(f"ppo:{trained.out}").env_kwargs())
    policy = load_policy(trained.out, env)
    saved = read_normalizer(trained.out / "vecnormalize.npz", env.observation_space.shape)
    np.testing.assert_array_equal(policy.normalizer.obs_rms.mean, saved["obs_mean"])
    assert saved["obs_count"] > 256  # statistics were really collected
    obs, info = env.reset(seed=0)
    clip = float(saved["clip_obs"])
    normalised = np.clip((obs - saved["obs_mean"]) / np.sqrt(saved["obs_var"] + saved["epsilon"]),
                         -clip, clip).astype(np.float32)
    raw = policy.model.predict(normalised, deterministic=True)[0]
    np.testing.assert_array_equal(policy.act(obs, info), raw)
    controller = from_spec(f"ppo:{trained.out}")
    assert controller.env_kwargs()["action_mode"] == "reverse"
    controller.check_env(env)
    done = False
    while not done:
        obs, _, term, trunc, info = env.step(controller.act(obs, info))
        assert -1.0 <= info["speed_command"] <= 1.0  # action_mode="reverse", recorded
        done = term or trunc
    assert info["frame"] > 0


def _copy(trained, tmp_path):
    dst = tmp_path / "policy"
    shutil.copytree(trained.out, dst, ignore=shutil.ignore_patterns("checkpoints", "monitor",
                                                                    "logs", "eval"))
    return dst


def test_missing_vecnormalize_is_a_clear_error(trained, tmp_path):
    dst = _copy(trained, tmp_path)
    (dst / "vecnormalize.npz").unlink()
    with pytest.raises(PolicyError, match="vecnormalize.npz is missing"):
        load_policy(dst)


def test_mismatched_vecnormalize_is_a_clear_error(trained, tmp_path):
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    dst = _copy(trained, tmp_path)
    # statistics of another run: an env without forecast observations
    other = VecNormalize(DummyVecEnv([lambda: gym.make("CHICO-HRC-v0", safety="none")]))
    n = other.observation_space.shape[0]
    save_normalizer(dst / "vecnormalize.npz", other)
    other.close()
    with pytest.raises(PolicyError, match=rf"shape \({n},\).*expects \(1596,\)"):
        load_policy(dst)
    (dst / "vecnormalize.npz").write_bytes(b"not an archive")
    with pytest.raises(PolicyError, match="not a plain-array .npz"):
        load_policy(dst)


def test_observation_space_mismatch_is_a_clear_error(trained):
    env = gym.make("CHICO-HRC-v0", safety="none")
    with pytest.raises(PolicyError, match="observation-space mismatch"):
        load_policy(trained.out, env)
    with pytest.raises(ConfigError):  # PolicyError is a ConfigError
        from_spec(f"ppo:{trained.out}").check_env(env)


def test_observation_layout_mismatch_of_the_same_shape_is_refused(trained, tmp_path):
    """A policy folder whose observation slices differ from the env's (here: two slices of the
    stored layout swapped, same total size) is refused, naming the differing slices."""
    dst = _copy(trained, tmp_path)
    meta = json.loads((dst / "policy.json").read_text())
    layout = meta["observation_structure"]
    ordered = sorted(layout.items(), key=lambda kv: kv[1][0])
    (a, sa), (b, sb) = next((p, q) for p, q in zip(ordered, ordered[1:])
                            if p[1][1] - p[1][0] != q[1][1] - q[1][0])  # adjacent, sizes differ
    cut = sa[0] + sb[1] - sb[0]
    layout[a], layout[b] = [sa[0], cut], [cut, sb[1]]
    (dst / "policy.json").write_text(json.dumps(meta))
    env = gym.make("CHICO-HRC-v0", **load_policy(trained.out).env_kwargs())
    with pytest.raises(PolicyError, match="observation layout mismatch"):
        load_policy(dst, env)
    load_policy(trained.out, env)  # the untouched folder loads


def test_missing_folder_or_model(tmp_path):
    with pytest.raises(PolicyError, match="does not exist"):
        load_policy(tmp_path / "nope")
    (tmp_path / "empty").mkdir()
    with pytest.raises(PolicyError, match="model.zip, policy.json"):
        load_policy(tmp_path / "empty")


class _Interrupt:
    """An SB3 callback that presses Ctrl-C once training passes ``at`` steps."""

    def __new__(cls, at):
        from stable_baselines3.common.callbacks import BaseCallback

        class Interrupt(BaseCallback):
            def _on_step(self):
                if self.num_timesteps >= at:
                    raise KeyboardInterrupt
                return True

        return Interrupt()


def test_interrupted_run_keeps_checkpoint_and_resumes(tmp_path, tiny_yaml):
    out = tmp_path / "run"
    with pytest.raises(KeyboardInterrupt):
        train(_cfg(out, tiny_yaml, eval_freq=0, checkpoint_freq=10_000),
              callbacks=(_Interrupt(100),))
    steps, model, stats = latest_checkpoint(out)
    assert steps == 100 and model.is_file() and stats.is_file()
    result = train(_cfg(out, tiny_yaml, eval_freq=0, resume=True, timesteps=192))
    assert result.resumed_from == 100 and result.timesteps >= 192
    assert (out / "logs" / "progress.csv").is_file()  # the first part's log is kept
    assert (out / "logs_resume_100" / "progress.csv").is_file()
    rows = (out / "monitor" / "env0.monitor.csv").read_text().splitlines()[2:]
    assert len(rows) >= 3  # 2 episodes before the interrupt, more after: appended, not replaced
    assert load_policy(out).metadata.train["timesteps"] == result.timesteps
    with pytest.raises(ConfigError, match="nothing to resume"):
        train(_cfg(tmp_path / "fresh", tiny_yaml, resume=True))


def test_lagrangian_multiplier_learns_from_episode_costs(tmp_path, tiny_yaml):
    out = tmp_path / "lag"
    # cost limit 0 and an operator that touches the robot at rest: the multiplier must rise
    result = train(_cfg(out, tiny_yaml, lagrangian=True, eval_freq=0, episode_steps=32,
                        lagrange=LagrangeConfig(cost_limit=0.0, init=0.001, lr=0.05),
                        motion=("procedural:polish:1",)))  # in contact from frame 0
    assert (out / "lagrange.json").is_file()
    assert result.cost_weight > 0.001
    assert load_policy(out).metadata.train["cost_weight"] == pytest.approx(result.cost_weight)


def test_cost_weight_override_reaches_the_env(tmp_path, tiny_yaml):
    from agents.ppo import _env_setup

    hp = load_hyperparams(tiny_yaml)
    _, wrappers = _env_setup(_cfg(tmp_path, tiny_yaml, cost_weight=3.0), hp)
    assert dict(wrappers)["agents.wrappers.CostPenalty"] == {"cost_weight": 3.0}
    _, wrappers = _env_setup(_cfg(tmp_path, tiny_yaml, motion=("procedural:lift:1",)), hp)
    assert "agents.wrappers.ProceduralSplit" not in dict(wrappers)


def test_shield_config_reaches_the_env_and_bad_fields_are_refused(tmp_path, tiny_yaml):
    from agents.cli import _shield_fields
    from agents.ppo import _env_setup

    fields = _shield_fields(["forecaster=const_velocity", "margins=clearance", "alpha=0.05"])
    assert fields == {"forecaster": "const_velocity", "margins": "clearance", "alpha": 0.05}
    kwargs, _ = _env_setup(_cfg(tmp_path, tiny_yaml, shield_config=fields),
                           load_hyperparams(tiny_yaml))
    shield = kwargs["shield"]
    assert (shield.forecaster, shield.margins, shield.alpha) == ("const_velocity", "clearance",
                                                                 0.05)
    kwargs, _ = _env_setup(_cfg(tmp_path, tiny_yaml, shield_config={"alpha": 0.2}),
                           load_hyperparams(tiny_yaml))  # the YAML's shield, alpha replaced
    from hrc_env.safety.shield import ShieldConfig

    yaml_shield = load_hyperparams(tiny_yaml).env_kwargs["shield"]
    assert kwargs["shield"] == ShieldConfig(**{**yaml_shield, "alpha": 0.2})
    with pytest.raises(ConfigError, match="unknown ShieldConfig field.*alfa"):
        _cfg(tmp_path, tiny_yaml, shield_config={"alfa": 0.05})
    with pytest.raises(ConfigError, match="alpha must be in"):
        _cfg(tmp_path, tiny_yaml, shield_config={"alpha": 2.0})
    with pytest.raises(ConfigError, match="shield=False"):
        _cfg(tmp_path, tiny_yaml, shield=False, shield_config={"alpha": 0.05})
    with pytest.raises(ConfigError, match="FIELD=VALUE"):
        _shield_fields(["alpha"])


def test_yaml_nested_configs_reach_the_env_as_dataclasses(tmp_path, tiny_yaml):
    """The YAML's ``env_kwargs: shield/reward`` dicts become configs (recorded whole in the
    policy folder); ``--cost-moving-only`` keeps the YAML's other reward terms."""
    from agents.ppo import _env_setup
    from hrc_env.config import RewardConfig
    from hrc_env.safety.shield import ShieldConfig

    data = yaml.safe_load(tiny_yaml.read_text())
    env_kwargs = data["CHICO-HRC-v0"]["env_kwargs"]
    env_kwargs.update(shield={"alpha": 0.07, "margins": "clearance"},
                      reward={"near_contact_cost": 0.02})
    path = tmp_path / "nested.yml"
    path.write_text(yaml.safe_dump(data))
    kwargs, _ = _env_setup(_cfg(tmp_path, path, cost_moving_only=True), load_hyperparams(path))
    assert kwargs["shield"] == ShieldConfig(alpha=0.07, margins="clearance")
    assert kwargs["reward"] == RewardConfig(near_contact_cost=0.02, cost_moving_only=True)
    env_kwargs["shield"] = {"alfa": 0.05}
    path.write_text(yaml.safe_dump(data))
    with pytest.raises(ConfigError, match="env_kwargs.shield.*alfa"):
        _env_setup(_cfg(tmp_path, path), load_hyperparams(path))


def test_rl_zoo_trains_from_the_shipped_yaml(tmp_path):
    """The documented zoo command runs (a few steps, fast forecaster)."""
    import subprocess
    import sys

    pytest.importorskip("rl_zoo3")
    cmd = [sys.executable, "-m", "rl_zoo3.train", "--algo", "ppo", "--env", "CHICO-HRC-v0",
           "--gym-packages", "hrc_env", "--conf-file", str(default_hyperparams_path()),
           "-n", "128", "--eval-freq", "-1", "-f", str(tmp_path), "--env-kwargs",
           f"forecaster:'{FAST}'", "--hyperparams", "n_envs:1", "n_steps:64", "batch_size:64",
           "n_epochs:1"]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    run = tmp_path / "ppo" / "CHICO-HRC-v0_1"
    assert (run / "CHICO-HRC-v0.zip").is_file()
    assert (run / "CHICO-HRC-v0" / "vecnormalize.pkl").is_file()
    assert "collisions" in (run / "0.monitor.csv").read_text().splitlines()[1]


def test_env_kwargs_with_configs_round_trip_through_json():
    import json

    from agents.policy import decode_kwargs, encode_kwargs
    from hrc_env.config import RewardConfig
    from hrc_env.safety.detector import DetectorConfig
    from hrc_env.safety.shield import ShieldConfig

    kwargs = {"safety": "forecast", "reward": RewardConfig(cost_weight=2.0),
              "detector": DetectorConfig(threshold=0.2), "shield": ShieldConfig(slow_cap=0.1)}
    assert decode_kwargs(json.loads(json.dumps(encode_kwargs(kwargs)))) == kwargs
    with pytest.raises(PolicyError, match="not one of the env's"):
        decode_kwargs({"x": {"config": "os.system", "fields": {}}})


def test_unshielded_policy_remembers_its_shield(tmp_path, tiny_yaml):
    out = tmp_path / "free"
    train(_cfg(out, tiny_yaml, shield=False, timesteps=64, eval_freq=0))
    kwargs = load_policy(out).env_kwargs()
    assert kwargs["shield"].stop_ttc == 0.0 and kwargs["shield"].slow_ttc == 0.0
    env = gym.make("CHICO-HRC-v0", motion="procedural:polish:1", **kwargs)
    env.reset(seed=0)
    alarms = 0
    for _ in range(10):
        _, _, _, _, info = env.step(np.ones(1, np.float32))
        assert info["safety_mode"] == "nominal"  # observed forecast, never acted upon
        alarms += info["forecast_alarm"]
    assert alarms > 0  # this operator touches the robot: a shield would have intervened


# ---------------------------------------------------------------------- trust: nothing runs
class _Payload:
    """Unpickling this creates ``marker``: the proof that a loader ran code from a file."""

    def __init__(self, marker):
        self.marker = str(marker)

    def __reduce__(self):
        return (open, (self.marker, "w"))


def _with_data(src, dst, edit):
    """Copy SB3 zip ``src`` to ``dst`` with its ``data`` JSON passed through ``edit``."""
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dst, "w") as zout:
        for item in zin.infolist():
            body = zin.read(item.filename)
            if item.filename == "data":
                body = json.dumps(edit(json.loads(body))).encode()
            zout.writestr(item, body)


def _serialized(obj) -> dict:
    return {":type:": "<class 'object'>",
            ":serialized:": base64.b64encode(pickle.dumps(obj)).decode()}


def test_a_hostile_vecnormalize_pickle_is_refused_unopened(trained, tmp_path):
    marker = tmp_path / "ran"
    dst = _copy(trained, tmp_path)
    (dst / "vecnormalize.npz").unlink()
    (dst / "vecnormalize.pkl").write_bytes(pickle.dumps(_Payload(marker)))
    with pytest.raises(PolicyError, match="pickle can run code.*retrain"):
        load_policy(dst)
    (dst / "vecnormalize.pkl").unlink()
    meta = json.loads((dst / "policy.json").read_text())
    (dst / "policy.json").write_text(json.dumps({**meta, "format": 1}))
    with pytest.raises(PolicyError, match="policy format 1.*retrain it"):
        load_policy(dst)
    assert not marker.exists()
    pickle.loads(pickle.dumps(_Payload(marker)))  # the payload is live: it does create it
    assert marker.exists()


def test_an_npz_holding_pickled_objects_is_refused(trained, tmp_path):
    marker = tmp_path / "ran"
    dst = _copy(trained, tmp_path)
    arrays = dict(np.load(dst / "vecnormalize.npz"))
    arrays["obs_mean"] = np.array([_Payload(marker)], dtype=object)
    np.savez(dst / "vecnormalize.npz", **arrays)
    with pytest.raises(PolicyError, match="not a plain-array .npz"):
        load_policy(dst)
    spaces = dict(np.load(dst / "spaces.npz"))
    spaces["action_low"] = np.array([_Payload(marker)], dtype=object)
    np.savez(dst / "spaces.npz", **spaces)
    with pytest.raises(PolicyError, match="not a plain-array .npz"):
        load_policy(dst)
    assert not marker.exists()


def test_pickled_fields_of_model_zip_are_never_unpickled(trained, tmp_path):
    marker = tmp_path / "ran"
    dst = _copy(trained, tmp_path)
    model = dst / "model.zip"
    original = tmp_path / "original.zip"
    shutil.copy(model, original)
    # every field SB3 stores pickled, replaced by the payload: the loader overrides them all
    _with_data(original, model, lambda d: {k: _serialized(_Payload(marker))
                                           if isinstance(v, dict) and ":serialized:" in v else v
                                           for k, v in d.items()})
    policy = load_policy(dst)
    assert not marker.exists()
    obs = np.zeros(policy.metadata.observation_shape, np.float32)
    assert policy.predict(obs).shape == (1,)
    # a pickled field the loader has no stand-in for is refused, not run
    _with_data(original, model, lambda d: {**d, "gamma": _serialized(_Payload(marker))})
    with pytest.raises(PolicyError, match="'gamma' holds a pickled.*never unpickles"):
        load_policy(dst)
    assert not marker.exists()
    # weights that are a pickle with code: SB3 reads them with weights_only, and the message
    # says so without torch's advice to turn that off
    with zipfile.ZipFile(original) as zin, zipfile.ZipFile(model, "w") as zout:
        for item in zin.infolist():
            body = zin.read(item.filename)
            if item.filename == "policy.pth":
                buffer = io.BytesIO()
                torch.save({"weight": _Payload(marker)}, buffer)
                body = buffer.getvalue()
            zout.writestr(item, body)
    with pytest.raises(PolicyError, match="refused by the safe unpickler") as info:
        load_policy(dst)
    assert "weights_only" not in str(info.value) and not marker.exists()
    model.write_bytes(b"PK\x03\x04 not really a zip")
    with pytest.raises(PolicyError, match="not an SB3 model archive"):
        load_policy(dst)


def test_saved_policy_acts_like_the_trained_model(tmp_path, tiny_yaml):
    """Round trip: the loaded folder gives the in-memory model's actions on real observations."""
    from stable_baselines3.common.callbacks import BaseCallback

    class Keep(BaseCallback):
        def _on_step(self):
            return True

    keep = Keep()
    result = train(_cfg(tmp_path / "run", tiny_yaml, eval_freq=0), callbacks=(keep,))
    model, vec = keep.model, keep.model.get_vec_normalize_env()
    policy = load_policy(result.out)
    env = gym.make("CHICO-HRC-v0", motion="procedural:lift:5", **policy.env_kwargs())
    obs, _ = env.reset(seed=3)
    batch = [obs]
    for _ in range(30):
        obs, *_ = env.step(np.array([0.3], np.float32))
        batch.append(obs)
    batch = np.asarray(batch, np.float32)
    expected = model.predict(vec.normalize_obs(batch), deterministic=True)[0]
    np.testing.assert_array_equal(policy.predict(batch), expected)
    assert len(np.unique(expected)) > 1  # a real policy, not a constant output
    np.testing.assert_array_equal(policy.normalizer.obs_rms.var, vec.obs_rms.var)
    assert policy.normalizer.clip_obs == vec.clip_obs and policy.normalizer.epsilon == vec.epsilon


def test_resume_from_a_truncated_checkpoint_writes_nothing(trained, tmp_path, tiny_yaml):
    out = tmp_path / "run"
    shutil.copytree(trained.out, out)
    steps, model, _ = latest_checkpoint(out)
    model.write_bytes(model.read_bytes()[: model.stat().st_size // 2])
    before = {p: p.read_bytes() for p in out.rglob("*") if p.is_file()}
    with pytest.raises(PolicyError, match=rf"cannot resume from step {steps}: .*not an SB3 model "
                                          r"archive.*delete"):
        train(_cfg(out, tiny_yaml, resume=True, timesteps=512))
    after = {p: p.read_bytes() for p in out.rglob("*") if p.is_file()}
    assert after == before  # train_config.json and everything else untouched
    np.savez(model.with_name(model.name.replace("ppo_", "ppo_vecnormalize_").replace(".zip",
                                                                                     ".npz")),
             nothing=np.zeros(1))
    shutil.copy(trained.out / "model.zip", model)  # a sound model, broken statistics
    with pytest.raises(PolicyError, match="missing array"):
        train(_cfg(out, tiny_yaml, resume=True, timesteps=512))
    assert (out / "train_config.json").read_bytes() == before[out / "train_config.json"]


def test_no_loader_in_the_package_unpickles():
    """The trust model: no module of the package calls pickle.load(s); the CHICO loader's
    restricted Unpickler resolves no global."""
    import re
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    calls = re.compile(r"\bpickle\.loads?\(")
    offenders = [str(f.relative_to(root)) for pkg in ("hrc_env", "agents", "forecaster")
                 for f in (root / pkg).rglob("*.py") if calls.search(f.read_text())]
    assert offenders == []


def test_a_folder_from_before_the_reverse_command_loads_with_the_forward_mapping(trained,
                                                                                tmp_path):
    dst = _copy(trained, tmp_path)
    meta = json.loads((dst / "policy.json").read_text())
    assert meta["env_kwargs"]["action_mode"] == "reverse"  # what training records now
    del meta["env_kwargs"]["action_mode"]
    (dst / "policy.json").write_text(json.dumps(meta))
    controller = from_spec(f"ppo:{dst}")
    assert controller.env_kwargs()["action_mode"] == "forward"
    with pytest.raises(PolicyError, match="action-mode mismatch"):
        controller.check_env(gym.make("CHICO-HRC-v0", safety="forecast"))
    controller.check_env(gym.make("CHICO-HRC-v0", **controller.env_kwargs()))


def test_initial_action_starts_the_policy_at_the_requested_speed(trained, tmp_path, tiny_yaml):
    env = gym.make("CHICO-HRC-v0", safety="forecast", forecaster=FAST)
    obs, info = env.reset(seed=0)
    default = load_policy(trained.out, env)
    assert abs(float(default.act(obs, info)[0])) < 0.3  # SB3's start: about 0, a stop
    train(_cfg(tmp_path / "fast", tiny_yaml, initial_action=0.8, eval_freq=0))
    started = load_policy(tmp_path / "fast", env)
    assert float(started.act(obs, info)[0]) == pytest.approx(0.8, abs=0.15)
    with pytest.raises(ConfigError, match="initial_action"):
        _cfg(tmp_path / "bad", tiny_yaml, initial_action=1.5)


def test_train_plot_draws_the_logged_curves_and_refuses_other_folders(trained, tmp_path):
    from agents.training_curves import plot_training, read_progress

    series = read_progress(trained.out)
    assert series["rollout/ep_rew_mean"], "no return logged"
    steps = [s for s, _ in series["rollout/ep_rew_mean"]]
    assert steps == sorted(steps) and steps[-1] <= 256
    out = plot_training([trained.out, trained.out], tmp_path / "curves.png")
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    with pytest.raises(ConfigError, match="progress.csv"):
        plot_training([tmp_path], tmp_path / "x.png")


def test_update_threads_apply_during_updates_only(tmp_path, tiny_yaml, monkeypatch):
    """update_threads=2: each PPO update runs with 2 torch threads, collection with
    torch_threads (1), and the trainer ends with 1 again."""
    from stable_baselines3 import PPO
    from stable_baselines3.common.callbacks import BaseCallback

    seen = {"update": [], "collect": []}
    original = PPO.train

    def recording_train(self):
        seen["update"].append(torch.get_num_threads())
        return original(self)

    class Collect(BaseCallback):
        def _on_step(self):
            seen["collect"].append(torch.get_num_threads())
            return True

    monkeypatch.setattr(PPO, "train", recording_train)
    train(_cfg(tmp_path / "run", tiny_yaml, update_threads=2, eval_freq=0, timesteps=192),
          callbacks=(Collect(),))
    assert seen["update"] and set(seen["update"]) == {2}
    assert seen["collect"] and set(seen["collect"]) == {1}
    assert torch.get_num_threads() == 1
    for bad in (0, -1, 1.5, True):
        with pytest.raises(ConfigError, match="update_threads must be a positive integer"):
            _cfg(tmp_path / "bad", tiny_yaml, update_threads=bad)


def test_runs_of_different_seeds_train_on_disjoint_operator_streams(tmp_path, tiny_yaml):
    """Env i of the run with seed s starts from reset seed s * n_envs + i: the first
    operators of seeds 0 and 1 are those of reset seeds 0, 1 and 2, 3 (SB3 alone gives
    s + i, which shares env streams between consecutive seeds)."""
    from stable_baselines3.common.callbacks import BaseCallback

    from agents.ppo import env_seeds
    from agents.wrappers import ProceduralSplit

    class FirstMotions(BaseCallback):
        def __init__(self):
            super().__init__()
            self.motions = None

        def _on_step(self):
            if self.motions is None:
                self.motions = [info["motion"] for info in self.locals["infos"]]
            return True

    def first_operators(reset_seeds):
        env = ProceduralSplit(gym.make("CHICO-HRC-v0", forecaster=FAST), split="train")
        return [env.reset(seed=s)[1]["motion"] for s in reset_seeds]

    assert env_seeds(0, 2) == [0, 1] and env_seeds(1, 2) == [2, 3]
    seen = {}
    for seed in (0, 1):
        probe = FirstMotions()
        train(_cfg(tmp_path / f"s{seed}", tiny_yaml, seed=seed, n_envs=2, timesteps=128,
                   eval_freq=0), callbacks=(probe,))
        seen[seed] = probe.motions
        assert probe.motions == first_operators(env_seeds(seed, 2))
    assert not set(seen[0]) & set(seen[1])


def test_a_folder_from_before_the_brake_choice_loads_with_the_nominal_brake(trained, tmp_path):
    """Training records the planner the env resolved (the shipped YAML: the protective brake
    the reported points were trained with); a folder without one predates the protective brake
    of the verified shield, so it is evaluated with the nominal brake it was trained with."""
    meta = json.loads((trained.out / "policy.json").read_text())
    assert meta["env_kwargs"]["planner"]["fields"]["stop_limits"] == "protective"
    dst = _copy(trained, tmp_path)
    del meta["env_kwargs"]["planner"]
    (dst / "policy.json").write_text(json.dumps(meta))
    kwargs = from_spec(f"ppo:{dst}").env_kwargs()
    assert kwargs["planner"].stop_limits == "nominal"
    env = gym.make("CHICO-HRC-v0", **kwargs)
    assert env.unwrapped.program.planner.config.stop_limits == "nominal"


def test_a_folder_keeps_its_shield_when_the_default_changes(tmp_path, tiny_yaml, trained):
    """Training records the whole resolved shield, also when the config names none; a folder
    that records none, or one without ``margins``, was trained with the default of before
    2026-12-25 (fixed margins at alpha 0.1) and is evaluated with it."""
    from hrc_env.safety.shield import ShieldConfig

    data = yaml.safe_load(tiny_yaml.read_text())
    del data["CHICO-HRC-v0"]["env_kwargs"]["shield"]  # the env's default shield
    bare = tmp_path / "bare.yml"
    bare.write_text(yaml.safe_dump(data))
    run = train(_cfg(tmp_path / "run", bare, timesteps=64, eval_freq=0, checkpoint_freq=10_000))
    meta = json.loads((run.out / "policy.json").read_text())
    fields = meta["env_kwargs"]["shield"]["fields"]
    assert (fields["margins"], fields["alpha"]) == ("clearance", 0.07)
    assert from_spec(f"ppo:{run.out}").env_kwargs()["shield"] == ShieldConfig(step_time=0.04)
    meta = json.loads((trained.out / "policy.json").read_text())
    for edit in ("no shield", "no margins"):
        dst = _copy(trained, tmp_path / edit.replace(" ", "_"))
        old = json.loads(json.dumps(meta))
        if edit == "no shield":
            del old["env_kwargs"]["shield"]
        else:
            del old["env_kwargs"]["shield"]["fields"]["margins"]
            del old["env_kwargs"]["shield"]["fields"]["alpha"]
        (dst / "policy.json").write_text(json.dumps(old))
        shield = from_spec(f"ppo:{dst}").env_kwargs()["shield"]
        assert (shield.margins, shield.alpha) == ("fixed", 0.1), edit
        env = gym.make("CHICO-HRC-v0", **from_spec(f"ppo:{dst}").env_kwargs())
        assert env.unwrapped.safety.failsafe.config.margins == "fixed"
        env.close()
