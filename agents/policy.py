"""A trained policy on disk: SB3 model, VecNormalize statistics and metadata in one folder.

SB3 does not save ``VecNormalize`` statistics with the model, and a model fed unnormalised
observations acts wrongly without any error. So a policy folder always holds the three files
below, :func:`save_policy` writes them together and :func:`load_policy` restores them in one call
and checks that they agree with each other and, on request, with the env they will act in::

    DIR/model.zip          the SB3 PPO model
    DIR/vecnormalize.pkl   observation (and reward) normalisation statistics
    DIR/policy.json        env id and kwargs, observation layout, training facts
"""

from __future__ import annotations

import json
import pickle
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from hrc_env.errors import ConfigError

MODEL_FILE = "model.zip"
NORMALIZE_FILE = "vecnormalize.pkl"
METADATA_FILE = "policy.json"
#: Version of the ``policy.json`` layout; a folder written by another version is refused.
FORMAT_VERSION = 1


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

    def to_json(self) -> dict[str, Any]:
        return {
            "format": FORMAT_VERSION, "env_id": self.env_id, "env_kwargs": self.env_kwargs,
            "observation_shape": list(self.observation_shape),
            "observation_structure": {k: list(v) for k, v in self.observation_structure.items()},
            "normalize": self.normalize, "train": self.train,
        }

    @classmethod
    def from_json(cls, data: dict[str, Any], source: Path) -> "PolicyMetadata":
        if data.get("format") != FORMAT_VERSION:
            raise PolicyError(f"{source}: policy format {data.get('format')!r} is not "
                              f"{FORMAT_VERSION}; retrain or use a matching chico-hrc version")
        try:
            return cls(
                env_id=str(data["env_id"]), env_kwargs=dict(data["env_kwargs"]),
                observation_shape=tuple(int(n) for n in data["observation_shape"]),
                observation_structure={k: (int(v[0]), int(v[1]))
                                       for k, v in data["observation_structure"].items()},
                normalize=bool(data.get("normalize", True)), train=dict(data.get("train", {})),
            )
        except (KeyError, TypeError, ValueError, IndexError) as exc:
            raise PolicyError(f"{source}: malformed policy metadata ({exc!r})") from exc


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
        """The ``gym.make`` kwargs the policy was trained with (safety mode, forecaster, ...)."""
        return decode_kwargs(self.metadata.env_kwargs)

    def check_env(self, env) -> None:
        """Raise :class:`PolicyError` unless ``env`` gives the observations the policy expects."""
        shape = tuple(env.observation_space.shape)
        if shape != self.metadata.observation_shape:
            raise PolicyError(
                f"observation-space mismatch: the policy in {self.path} was trained on "
                f"observations of shape {self.metadata.observation_shape}, the env gives {shape} "
                f"(make the env with {self.metadata.env_kwargs})"
            )
        structure = structure_of(env)
        if structure != self.metadata.observation_structure:
            diff = sorted(set(structure.items()) ^ set(self.metadata.observation_structure.items()))
            raise PolicyError(f"observation layout mismatch with the policy in {self.path}: "
                              f"differing slices {diff}")


def save_policy(path: str | Path, model, vec_normalize, metadata: PolicyMetadata) -> Path:
    """Write model, VecNormalize statistics (if any) and metadata into folder ``path``."""
    path = Path(path)
    path.mkdir(parents=True, exist_ok=True)
    model.save(path / MODEL_FILE)
    if vec_normalize is not None:
        vec_normalize.save(str(path / NORMALIZE_FILE))
    meta = PolicyMetadata(**{**metadata.__dict__, "normalize": vec_normalize is not None})
    (path / METADATA_FILE).write_text(json.dumps(meta.to_json(), indent=2) + "\n")
    return path


def _load_normalizer(file: Path, metadata: PolicyMetadata):
    from stable_baselines3.common.vec_env import VecNormalize

    if not file.is_file():
        raise PolicyError(f"{file.parent}: {NORMALIZE_FILE} is missing; the policy was trained "
                          f"on normalised observations and cannot act without its statistics")
    try:
        with open(file, "rb") as fh:
            normalizer = pickle.load(fh)  # SB3's own format (VecNormalize.save); trusted input
    except Exception as exc:  # noqa: BLE001 - any unpickling failure means a broken file
        raise PolicyError(f"{file}: cannot read VecNormalize statistics ({exc!r})") from exc
    if not isinstance(normalizer, VecNormalize):
        raise PolicyError(f"{file} holds a {type(normalizer).__name__}, not VecNormalize "
                          f"statistics")
    mean_shape = tuple(np.shape(normalizer.obs_rms.mean))
    if mean_shape != metadata.observation_shape:
        raise PolicyError(f"{file}: VecNormalize statistics are for observations of shape "
                          f"{mean_shape}, the model expects {metadata.observation_shape}")
    normalizer.training = False
    normalizer.norm_reward = False
    return normalizer


def load_policy(path: str | Path, env=None) -> Policy:
    """Restore model, VecNormalize statistics and metadata from ``path``; check ``env`` if given.

    Raises:
        PolicyError: a file is missing or unreadable, the statistics or the model do not match
            the recorded observation shape, or ``env``'s observations differ from the policy's.
    """
    from stable_baselines3 import PPO

    path = Path(path)
    if not path.is_dir():
        raise PolicyError(f"policy folder {str(path)!r} does not exist")
    missing = [f for f in (MODEL_FILE, METADATA_FILE) if not (path / f).is_file()]
    if missing:
        raise PolicyError(f"policy folder {str(path)!r} lacks {', '.join(missing)}; a policy "
                          f"folder holds {MODEL_FILE}, {NORMALIZE_FILE} and {METADATA_FILE} "
                          f"(written by 'chico-hrc train ppo')")
    try:
        data = json.loads((path / METADATA_FILE).read_text())
    except json.JSONDecodeError as exc:
        raise PolicyError(f"{path / METADATA_FILE}: not valid JSON ({exc})") from exc
    metadata = PolicyMetadata.from_json(data, path / METADATA_FILE)
    normalizer = _load_normalizer(path / NORMALIZE_FILE, metadata) if metadata.normalize else None
    try:
        model = PPO.load(path / MODEL_FILE, device="cpu")
    except Exception as exc:  # noqa: BLE001 - SB3 raises many types for a broken zip
        raise PolicyError(f"{path / MODEL_FILE}: cannot load the SB3 model ({exc!r})") from exc
    model_shape = tuple(model.observation_space.shape)
    if model_shape != metadata.observation_shape:
        raise PolicyError(f"{path}: the model takes observations of shape {model_shape} but "
                          f"{METADATA_FILE} records {metadata.observation_shape}")
    policy = Policy(model, normalizer, metadata, path)
    if env is not None:
        policy.check_env(env)
    return policy
