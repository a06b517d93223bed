"""A trained policy on disk: SB3 model, VecNormalize statistics and metadata in one folder.

SB3 does not save ``VecNormalize`` statistics with the model, and a model fed unnormalised
observations acts wrongly without any error. So a policy folder always holds the files below,
:func:`save_policy` writes them together and :func:`load_policy` restores them in one call and
checks that they agree with each other and, on request, with the env they will act in::

    DIR/model.zip          the SB3 PPO model (weights; its pickled fields are never read)
    DIR/vecnormalize.npz   observation (and reward) normalisation statistics, plain arrays
    DIR/spaces.npz         the model's observation and action space bounds, plain arrays
    DIR/policy.json        env id and kwargs, observation layout, training facts

Nothing in a policy folder can run code when loaded. SB3's own formats pickle: ``VecNormalize``
is saved whole with :mod:`pickle`, and ``model.zip`` keeps every attribute JSON cannot hold
(spaces, schedules, the policy class) as a base64 cloudpickle under ``":serialized:"``. Here
the statistics are written as arrays and read with ``allow_pickle=False``; the model is read
with :func:`load_ppo`, which supplies a safe stand-in for every serialized field so SB3 never
unpickles one (its weight files SB3 reads with ``torch.load(weights_only=True)``).
"""

from __future__ import annotations

import inspect
import io
import json
import math
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from hrc_env.errors import ConfigError

MODEL_FILE = "model.zip"
NORMALIZE_FILE = "vecnormalize.npz"
SPACES_FILE = "spaces.npz"
METADATA_FILE = "policy.json"
#: The pickled statistics of format 1 folders: refused, never opened.
LEGACY_NORMALIZE_FILE = "vecnormalize.pkl"
#: Version of the folder layout; a folder written by another version is refused.
FORMAT_VERSION = 2
#: Policy classes a model may name (SB3 aliases); the class itself is never read from the zip.
POLICY_CLASSES = ("MlpPolicy",)
LEGACY_HINT = ("it was written by an older chico-hrc that pickled its VecNormalize statistics, "
               "and a pickle can run code, so it is not read; retrain it with "
               "'chico-hrc train ppo'")


class PolicyError(ConfigError):
    """A policy folder is missing files, or its parts disagree with each other or with the env."""


@dataclass(frozen=True)
class PolicyMetadata:
    """What a policy folder says about the env it was trained on (``policy.json``)."""

    env_id: str
    env_kwargs: dict[str, Any]
    """``gym.make`` kwargs the policy needs (safety mode, forecaster, shield), in the JSON form
    of :func:`encode_kwargs`."""
    observation_shape: tuple[int, ...]
    observation_structure: dict[str, tuple[int, int]]
    """Observation slices by name, ``(start, stop)``, as the env's ``observation_structure``."""
    normalize: bool = True
    """Whether observations go through the saved VecNormalize statistics."""
    train: dict[str, Any] = field(default_factory=dict)
    """Training facts for the record (timesteps, seed, cost weight, ...)."""
    policy_class: str = "MlpPolicy"
    """SB3 policy alias the model was built with (one of :data:`POLICY_CLASSES`)."""

    def to_json(self) -> dict[str, Any]:
        return {
            "format": FORMAT_VERSION, "env_id": self.env_id, "env_kwargs": self.env_kwargs,
            "observation_shape": list(self.observation_shape),
            "observation_structure": {k: list(v) for k, v in self.observation_structure.items()},
            "normalize": self.normalize, "policy_class": self.policy_class, "train": self.train,
        }

    @classmethod
    def from_json(cls, data: dict[str, Any], source: Path) -> "PolicyMetadata":
        if not isinstance(data, dict):
            raise PolicyError(f"{source}: expected a JSON object, got {type(data).__name__}")
        if data.get("format") == 1:
            raise PolicyError(f"{source.parent}: policy format 1; {LEGACY_HINT}")
        if data.get("format") != FORMAT_VERSION:
            raise PolicyError(f"{source}: policy format {data.get('format')!r} is not "
                              f"{FORMAT_VERSION}; retrain or use a matching chico-hrc version")
        try:
            meta = cls(
                env_id=str(data["env_id"]), env_kwargs=dict(data["env_kwargs"]),
                observation_shape=tuple(int(n) for n in data["observation_shape"]),
                observation_structure={k: (int(v[0]), int(v[1]))
                                       for k, v in data["observation_structure"].items()},
                normalize=bool(data.get("normalize", True)), train=dict(data.get("train", {})),
                policy_class=str(data.get("policy_class", "MlpPolicy")),
            )
        except (KeyError, TypeError, ValueError, IndexError, AttributeError) as exc:
            raise PolicyError(f"{source}: malformed policy metadata ({exc!r})") from exc
        if meta.policy_class not in POLICY_CLASSES:
            raise PolicyError(f"{source}: policy class {meta.policy_class!r} is not one of "
                              f"{', '.join(POLICY_CLASSES)}")
        return meta


#: Modules whose dataclass configs may appear in saved env kwargs (decoding imports them).
CONFIG_MODULES = ("hrc_env.config", "hrc_env.safety.detector", "hrc_env.safety.shield",
                  "hrc_env.safety.ssm", "hrc_env.safety.pfl", "hrc_env.contact",
                  "hrc_env.planner", "hrc_env.task", "hrc_env.scene")


def encode_kwargs(env_kwargs: dict[str, Any]) -> dict[str, Any]:
    """JSON form of env kwargs: dataclass configs become ``{"config": class path, "fields"}``."""
    import dataclasses

    out: dict[str, Any] = {}
    for key, value in env_kwargs.items():
        if dataclasses.is_dataclass(value) and not isinstance(value, type):
            cls = type(value)
            if cls.__module__ not in CONFIG_MODULES:
                raise PolicyError(f"env kwarg {key!r}: cannot save a {cls.__qualname__}")
            value = {"config": f"{cls.__module__}.{cls.__qualname__}",
                     "fields": encode_kwargs(dataclasses.asdict(value))}
        else:
            try:
                json.dumps(value)
            except TypeError as exc:
                raise PolicyError(f"env kwarg {key!r}={value!r} cannot be saved with the "
                                  f"policy") from exc
        out[key] = value
    return out


def decode_kwargs(data: dict[str, Any]) -> dict[str, Any]:
    """Inverse of :func:`encode_kwargs`."""
    import importlib

    out: dict[str, Any] = {}
    for key, value in data.items():
        if isinstance(value, dict) and set(value) == {"config", "fields"}:
            module, _, name = str(value["config"]).rpartition(".")
            if module not in CONFIG_MODULES:
                raise PolicyError(f"env kwarg {key!r}: config class {value['config']!r} is not "
                                  f"one of the env's ({', '.join(CONFIG_MODULES)})")
            try:
                value = getattr(importlib.import_module(module), name)(**value["fields"])
            except (AttributeError, TypeError) as exc:
                raise PolicyError(f"env kwarg {key!r}: cannot rebuild {value['config']} "
                                  f"({exc})") from exc
        out[key] = value
    return out


def structure_of(env) -> dict[str, tuple[int, int]]:
    """The env's ``observation_structure`` as ``name -> (start, stop)``."""
    return {k: (int(s.start), int(s.stop))
            for k, s in env.unwrapped.observation_structure.items()}


#: The verified shield's defaults until 2026-12-25, for policy folders that record no shield or
#: one without these fields (``ShieldConfig`` now defaults to clearance margins at 0.07).
OLD_SHIELD_DEFAULTS = {"margins": "fixed", "alpha": 0.1}


def _with_old_shield_defaults(data: dict[str, Any]) -> dict[str, Any]:
    """``env_kwargs`` of a policy folder with the shield fields it leaves out filled in with
    :data:`OLD_SHIELD_DEFAULTS` (training now records the whole resolved shield)."""
    if data.get("safety") != "forecast":
        return data
    shield = data.get("shield")
    if shield is None:
        fields: dict[str, Any] = {}
    elif isinstance(shield, dict) and set(shield) == {"config", "fields"} \
            and isinstance(shield["fields"], dict):
        fields = shield["fields"]
    else:  # a plain value: decode_kwargs passes it on to the env, which checks it
        return data
    from hrc_env.safety.shield import ShieldConfig

    path = f"{ShieldConfig.__module__}.{ShieldConfig.__qualname__}"  # as encode_kwargs writes it
    return {**data, "shield": {"config": path, "fields": {**OLD_SHIELD_DEFAULTS, **fields}}}


class Policy:
    """A loaded policy: ``act(obs, info)`` normalises the observation and returns the action."""

    def __init__(self, model, normalizer, metadata: PolicyMetadata, path: Path) -> None:
        self.model = model
        self.normalizer = normalizer
        self.metadata = metadata
        self.path = path

    def predict(self, obs: np.ndarray, deterministic: bool = True) -> np.ndarray:
        """Action(s) for raw env observation(s) of shape ``(n,)`` or ``(B, n)``."""
        obs = np.asarray(obs, dtype=np.float32)
        if obs.shape[-1:] != self.metadata.observation_shape:
            raise PolicyError(f"observation has shape {obs.shape}, the policy in {self.path} "
                              f"expects {self.metadata.observation_shape}")
        if self.normalizer is not None:
            obs = self.normalizer.normalize_obs(obs)
        action, _ = self.model.predict(obs, deterministic=deterministic)
        return action

    def act(self, obs: np.ndarray, info: dict | None = None) -> np.ndarray:
        return self.predict(obs)

    def env_kwargs(self) -> dict[str, Any]:
        """The ``gym.make`` kwargs the policy was trained with (safety mode, forecaster, ...).
        Folders written before the reverse speed command record no ``action_mode``: they were
        trained with ``"forward"``; folders written before the env chose the brake by safety
        layer record no ``planner``: they were trained with the nominal brake; a forecast
        shield recorded without ``margins`` (or not at all) was the default of before
        2026-12-25, fixed margins at alpha 0.1."""
        kwargs = decode_kwargs(_with_old_shield_defaults(self.metadata.env_kwargs))
        kwargs.setdefault("action_mode", "forward")
        if "planner" not in kwargs:  # written before the brake followed the safety layer
            from hrc_env.planner import PlannerConfig

            kwargs["planner"] = PlannerConfig(stop_limits="nominal")
        return kwargs

    def check_env(self, env) -> None:
        """Raise :class:`PolicyError` unless ``env`` gives the observations the policy expects."""
        shape = tuple(env.observation_space.shape)
        if shape != self.metadata.observation_shape:
            raise PolicyError(
                f"observation-space mismatch: the policy in {self.path} was trained on "
                f"observations of shape {self.metadata.observation_shape}, the env gives {shape} "
                f"(make the env with {self.metadata.env_kwargs})"
            )
        mode = getattr(getattr(env.unwrapped, "config", None), "action_mode", None)
        expected = self.env_kwargs().get("action_mode")
        if mode is not None and mode != expected:
            raise PolicyError(f"action-mode mismatch: the policy in {self.path} was trained with "
                              f"action_mode={expected!r}, the env has {mode!r}")
        structure = structure_of(env)
        if structure != self.metadata.observation_structure:
            diff = sorted(set(structure.items()) ^ set(self.metadata.observation_structure.items()))
            raise PolicyError(f"observation layout mismatch with the policy in {self.path}: "
                              f"differing slices {diff}")


# ---------------------------------------------------------------------- plain-array files
#: Scalar entries of a VecNormalize statistics file, beside the obs/ret running moments.
NORMALIZE_SCALARS = ("clip_obs", "clip_reward", "gamma", "epsilon", "norm_obs", "norm_reward")
NORMALIZE_KEYS = ("obs_mean", "obs_var", "obs_count", "ret_mean", "ret_var", "ret_count",
                  *NORMALIZE_SCALARS)
SPACE_KEYS = ("observation_low", "observation_high", "action_low", "action_high")


def regular_file(file: Path, what: str) -> Path:
    """``file`` if it is a regular file; a pipe or device is refused before anything opens it."""
    from hrc_env.files import regular_file as check

    return check(file, what, PolicyError, missing=f"{file.parent}: {file.name} is missing ({what})")


def _read_npz(file: Path, keys: tuple[str, ...], what: str) -> dict[str, np.ndarray]:
    """The arrays ``keys`` of an ``.npz`` read without pickle; anything else is a PolicyError."""
    regular_file(file, what)
    try:
        with np.load(file, allow_pickle=False) as archive:
            missing = [k for k in keys if k not in archive.files]
            if missing:
                raise PolicyError(f"{file}: missing array(s) {', '.join(missing)} ({what})")
            arrays = {k: archive[k] for k in keys}
    except PolicyError:
        raise
    except Exception as exc:  # noqa: BLE001 - numpy raises many types for a broken archive
        raise PolicyError(f"{file}: not a plain-array .npz file ({what}): {exc}") from None
    for key, value in arrays.items():
        if value.dtype.kind not in "biuf":
            raise PolicyError(f"{file}: array {key!r} has dtype {value.dtype}, not numbers")
    return arrays


def normalizer_arrays(vec_normalize) -> dict[str, np.ndarray]:
    """The statistics and settings of an SB3 ``VecNormalize`` as plain arrays."""
    obs_rms = getattr(vec_normalize, "obs_rms", None)
    if isinstance(obs_rms, dict):
        raise PolicyError("VecNormalize of a Dict observation space cannot be saved")
    shape = vec_normalize.observation_space.shape
    return {
        "obs_mean": np.asarray(obs_rms.mean if obs_rms is not None else np.zeros(shape)),
        "obs_var": np.asarray(obs_rms.var if obs_rms is not None else np.ones(shape)),
        "obs_count": np.asarray(obs_rms.count if obs_rms is not None else 0.0, np.float64),
        "ret_mean": np.asarray(vec_normalize.ret_rms.mean, np.float64),
        "ret_var": np.asarray(vec_normalize.ret_rms.var, np.float64),
        "ret_count": np.asarray(vec_normalize.ret_rms.count, np.float64),
        **{k: np.asarray(getattr(vec_normalize, k)) for k in NORMALIZE_SCALARS},
    }


def save_normalizer(file: str | Path, vec_normalize) -> Path:
    """Write ``vec_normalize``'s statistics to ``file`` (an ``.npz`` of plain arrays)."""
    file = Path(file)
    with open(file, "wb") as fh:  # a file object: numpy would otherwise append ".npz"
        np.savez(fh, **normalizer_arrays(vec_normalize))
    return file


def read_normalizer(file: str | Path,
                    observation_shape: tuple[int, ...] | None) -> dict[str, np.ndarray]:
    """Validated statistics from ``file`` (:func:`save_normalizer`) for observations of
    ``observation_shape`` (None: any one shape)."""
    file = Path(file)
    arrays = _read_npz(file, NORMALIZE_KEYS, "VecNormalize statistics")
    mean_shape = tuple(arrays["obs_mean"].shape)
    if observation_shape is None:
        observation_shape = mean_shape
    if mean_shape != tuple(observation_shape) or arrays["obs_var"].shape != mean_shape:
        raise PolicyError(f"{file}: VecNormalize statistics are for observations of shape "
                          f"{mean_shape}, the model expects {tuple(observation_shape)}")
    for key in NORMALIZE_KEYS:
        if key not in ("obs_mean", "obs_var") and arrays[key].shape != ():
            raise PolicyError(f"{file}: {key!r} must be a single number, got shape "
                              f"{arrays[key].shape}")
        if not np.all(np.isfinite(arrays[key])):
            raise PolicyError(f"{file}: {key!r} holds non-finite values")
    if (arrays["obs_var"] < 0).any() or arrays["ret_var"] < 0 or arrays["epsilon"] <= 0:
        raise PolicyError(f"{file}: negative variance or non-positive epsilon")
    return arrays


def build_normalizer(arrays: dict[str, np.ndarray], observation_space, action_space, venv=None,
                     training: bool = False):
    """An SB3 ``VecNormalize`` rebuilt from :func:`read_normalizer` arrays.

    With ``venv`` it wraps that env (to continue training); without, it only normalises
    (``normalize_obs``), as ``VecNormalize.load`` leaves it before ``set_venv``.
    """
    from stable_baselines3.common.running_mean_std import RunningMeanStd
    from stable_baselines3.common.vec_env import VecNormalize

    def rms(prefix: str, shape) -> RunningMeanStd:
        moments = RunningMeanStd(shape=shape)
        moments.mean = np.array(arrays[f"{prefix}_mean"], np.float64)
        moments.var = np.array(arrays[f"{prefix}_var"], np.float64)
        moments.count = float(arrays[f"{prefix}_count"])
        return moments

    settings = {"norm_obs": bool(arrays["norm_obs"]), "norm_reward": bool(arrays["norm_reward"]),
                "clip_obs": float(arrays["clip_obs"]), "clip_reward": float(arrays["clip_reward"]),
                "gamma": float(arrays["gamma"]), "epsilon": float(arrays["epsilon"])}
    if venv is not None:
        normalizer = VecNormalize(venv, training=training, **settings)
    else:
        normalizer = VecNormalize.__new__(VecNormalize)
        normalizer.__setstate__({
            "observation_space": observation_space, "action_space": action_space,
            "num_envs": 1, "render_mode": None, "metadata": {}, "norm_obs_keys": None,
            "training": training, "old_obs": np.array([]), "old_reward": np.array([]),
            **settings,
        })
    normalizer.obs_rms = rms("obs", observation_space.shape)
    normalizer.ret_rms = rms("ret", ())
    return normalizer


def save_spaces(file: str | Path, observation_space, action_space) -> Path:
    """Write the bounds (and dtypes) of two ``Box`` spaces to ``file`` as plain arrays."""
    from gymnasium import spaces

    for space in (observation_space, action_space):
        if not isinstance(space, spaces.Box):
            raise PolicyError(f"only Box spaces can be saved with a policy, got {space}")
    file = Path(file)
    with open(file, "wb") as fh:
        np.savez(fh, observation_low=observation_space.low, observation_high=observation_space.high,
                 action_low=action_space.low, action_high=action_space.high)
    return file


def read_spaces(file: str | Path):
    """``(observation_space, action_space)`` rebuilt from :func:`save_spaces` arrays."""
    from gymnasium import spaces

    file = Path(file)
    arrays = _read_npz(file, SPACE_KEYS, "observation and action spaces")
    out = []
    for name in ("observation", "action"):
        low, high = arrays[f"{name}_low"], arrays[f"{name}_high"]
        if low.shape != high.shape or low.dtype != high.dtype or low.ndim != 1:
            raise PolicyError(f"{file}: {name} bounds must be two vectors of one shape and "
                              f"dtype, got {low.shape} {low.dtype} and {high.shape} {high.dtype}")
        if np.isnan(low).any() or np.isnan(high).any() or (low > high).any():
            raise PolicyError(f"{file}: {name} bounds are NaN or low > high")
        out.append(spaces.Box(low, high, dtype=low.dtype))
    return tuple(out)


# ---------------------------------------------------------------------- the SB3 model
#: ``model.zip`` fields SB3 may store pickled that the loaded model can do without (state of
#: an interrupted rollout, episode buffers, class choices with a default): set to None.
NONE_FIELDS = ("_last_obs", "_last_episode_starts", "_last_original_obs", "ep_info_buffer",
               "ep_success_buffer", "rollout_buffer_class", "action_noise", "env",
               "_vec_normalize_env", "_logger", "_custom_logger")
#: Training settings that may be stored pickled (schedules); replaced by the caller's values
#: or PPO's defaults.
SCHEDULE_FIELDS = ("learning_rate", "lr_schedule", "clip_range", "clip_range_vf")


def _schedule(value):
    """SB3's float-or-schedule wrapper (``FloatSchedule`` in SB3 >= 2.6)."""
    try:
        from stable_baselines3.common.utils import FloatSchedule
    except ImportError:  # older SB3
        from stable_baselines3.common.utils import get_schedule_fn as FloatSchedule
    return FloatSchedule(value)


def serialized_fields(file: str | Path, raw: bytes | None = None) -> tuple[dict, list[str]]:
    """The ``data`` JSON of an SB3 ``model.zip`` and the keys SB3 would unpickle from it."""
    file = Path(file)
    try:
        with zipfile.ZipFile(io.BytesIO(raw if raw is not None else file.read_bytes())) as zf:
            data = json.loads(zf.read("data").decode("utf-8"))
    except (zipfile.BadZipFile, KeyError, UnicodeDecodeError, json.JSONDecodeError,
            RecursionError, EOFError, ValueError) as exc:
        raise PolicyError(f"{file}: not an SB3 model archive ({type(exc).__name__}: "
                          f"{exc})") from None
    if not isinstance(data, dict):
        raise PolicyError(f"{file}: the model's 'data' entry is not a JSON object")
    keys = [k for k, v in data.items() if isinstance(v, dict) and ":serialized:" in v]
    return data, keys


#: ``data`` entries every SB3 PPO model has (and other algorithms lack together).
PPO_KEYS = ("n_steps", "n_epochs", "batch_size", "gae_lambda", "clip_range")


def check_ppo_archive(file: str | Path) -> None:
    """Check that ``file`` is a complete SB3 PPO archive without building the model: its
    ``data`` JSON parses and names PPO's settings, and its weights load (``weights_only``).

    Raises:
        PolicyError: what is wrong with the file.
    """
    from stable_baselines3.common.save_util import load_from_zip_file

    from forecaster.checkpoint import load_failure

    file = regular_file(Path(file), "the SB3 model")
    raw = file.read_bytes()
    data, _ = serialized_fields(file, raw)
    missing = [k for k in PPO_KEYS if k not in data]
    if missing:
        raise PolicyError(f"{file}: not a PPO model (its data lacks {', '.join(missing)})")
    try:
        _, params, _ = load_from_zip_file(io.BytesIO(raw), load_data=False, device="cpu")
    except Exception as exc:  # noqa: BLE001 - torch and zipfile raise many types
        raise PolicyError(f"{file}: the model's weights cannot be read "
                          f"({load_failure(exc)})") from None
    if "policy" not in params:
        raise PolicyError(f"{file}: the archive holds no policy weights (policy.pth)")


def load_ppo(file: str | Path, observation_space, action_space, policy_class: str = "MlpPolicy",
             env=None, settings: dict[str, Any] | None = None):
    """An SB3 PPO model from ``file`` with nothing unpickled.

    SB3 unpickles every ``":serialized:"`` field of the zip's ``data`` JSON unless
    ``custom_objects`` names it. This passes a stand-in for each one found (and always for the
    policy class and the spaces): the spaces given, the policy class by its alias, PPO's
    defaults or ``settings`` (e.g. the run's ``learning_rate`` and ``clip_range``) for the
    schedules, and None for rollout state. A serialized field with no known stand-in is
    refused. The bytes are read once, so the checked archive is the one SB3 loads.

    Raises:
        PolicyError: the file is not an SB3 archive, has an unknown pickled field, or SB3
            cannot rebuild the model from it.
    """
    from stable_baselines3 import PPO

    from forecaster.checkpoint import load_failure

    file = regular_file(Path(file), "the SB3 model")
    if policy_class not in POLICY_CLASSES:
        raise PolicyError(f"policy class {policy_class!r} is not one of "
                          f"{', '.join(POLICY_CLASSES)}")
    raw = file.read_bytes()
    data, pickled = serialized_fields(file, raw)
    defaults = {k: p.default for k, p in inspect.signature(PPO.__init__).parameters.items()}
    chosen = {k: (settings or {}).get(k, defaults.get(k)) for k in SCHEDULE_FIELDS}
    for key in SCHEDULE_FIELDS:  # a plain number stored in the zip is the run's own value
        value = data.get(key)
        if key not in (settings or {}) and isinstance(value, (int, float)) \
                and not isinstance(value, bool) and math.isfinite(value):
            chosen[key] = value
    chosen["lr_schedule"] = _schedule(chosen["learning_rate"])
    custom = {"policy_class": PPO.policy_aliases[policy_class],
              "observation_space": observation_space, "action_space": action_space}
    custom.update({k: chosen[k] for k in SCHEDULE_FIELDS if k in (settings or {})})
    for key in pickled:
        if key in custom:
            continue
        if key in SCHEDULE_FIELDS:
            custom[key] = chosen[key]
        elif key in NONE_FIELDS:
            custom[key] = None
        else:
            raise PolicyError(f"{file}: field {key!r} holds a pickled "
                              f"{str(data[key].get(':type:', 'object'))[:80]}; chico-hrc never "
                              f"unpickles model files and has no safe stand-in for it")
    try:
        return PPO.load(io.BytesIO(raw), env=env, device="cpu", custom_objects=custom)
    except Exception as exc:  # noqa: BLE001 - SB3 raises many types for a broken zip
        raise PolicyError(f"{file}: cannot load the SB3 model ({load_failure(exc)})") from None


# ---------------------------------------------------------------------- policy folders
def save_policy(path: str | Path, model, vec_normalize, metadata: PolicyMetadata) -> Path:
    """Write model, spaces, VecNormalize statistics (if any) and metadata into folder ``path``."""
    path = Path(path)
    path.mkdir(parents=True, exist_ok=True)
    model.save(path / MODEL_FILE)
    save_spaces(path / SPACES_FILE, model.observation_space, model.action_space)
    if vec_normalize is not None:
        save_normalizer(path / NORMALIZE_FILE, vec_normalize)
    (path / LEGACY_NORMALIZE_FILE).unlink(missing_ok=True)  # a stale pickle beside it
    meta = PolicyMetadata(**{**metadata.__dict__, "normalize": vec_normalize is not None})
    (path / METADATA_FILE).write_text(json.dumps(meta.to_json(), indent=2) + "\n")
    return path


def load_policy(path: str | Path, env=None) -> Policy:
    """Restore model, VecNormalize statistics and metadata from ``path``; check ``env`` if given.

    Nothing is unpickled (see the module docstring), so a folder from anyone is safe to load.

    Raises:
        PolicyError: a file is missing or unreadable, the statistics or the model do not match
            the recorded observation shape, or ``env``'s observations differ from the policy's.
    """
    path = Path(path)
    if not path.is_dir():
        raise PolicyError(f"policy folder {str(path)!r} does not exist")
    if (path / LEGACY_NORMALIZE_FILE).exists() and not (path / NORMALIZE_FILE).exists():
        raise PolicyError(f"{path} holds {LEGACY_NORMALIZE_FILE}: {LEGACY_HINT}")
    missing = [f for f in (MODEL_FILE, METADATA_FILE) if not (path / f).exists()]
    if missing:
        raise PolicyError(f"policy folder {str(path)!r} lacks {', '.join(missing)}; a policy "
                          f"folder holds {MODEL_FILE}, {SPACES_FILE}, {NORMALIZE_FILE} and "
                          f"{METADATA_FILE} (written by 'chico-hrc train ppo')")
    try:
        data = json.loads(regular_file(path / METADATA_FILE, "policy metadata").read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise PolicyError(f"{path / METADATA_FILE}: not valid JSON ({exc})") from exc
    metadata = PolicyMetadata.from_json(data, path / METADATA_FILE)
    observation_space, action_space = read_spaces(path / SPACES_FILE)
    if tuple(observation_space.shape) != metadata.observation_shape:
        raise PolicyError(f"{path}: {SPACES_FILE} has observations of shape "
                          f"{observation_space.shape} but {METADATA_FILE} records "
                          f"{metadata.observation_shape}")
    normalizer = None
    if metadata.normalize:
        if not (path / NORMALIZE_FILE).exists():
            raise PolicyError(f"{path}: {NORMALIZE_FILE} is missing; the policy was trained "
                              f"on normalised observations and cannot act without its "
                              f"statistics")
        arrays = read_normalizer(path / NORMALIZE_FILE, metadata.observation_shape)
        normalizer = build_normalizer(arrays, observation_space, action_space)
    model = load_ppo(path / MODEL_FILE, observation_space, action_space, metadata.policy_class)
    policy = Policy(model, normalizer, metadata, path)
    if env is not None:
        policy.check_env(env)
    return policy
