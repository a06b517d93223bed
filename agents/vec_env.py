"""Stable-Baselines3 ``VecEnv``s that step CHICO-HRC envs in batches (:mod:`hrc_env.vector`).

:class:`BatchedVecEnv` is SB3's ``DummyVecEnv`` (same reset, seeding, autoreset with
``terminal_observation``, ``get_attr``/``env_method``), whose ``step_wait`` first runs
:func:`hrc_env.vector.step_batch` on all its envs: one batched shield check, separation and
forecast call for all of them. Each env's wrapper chain (Monitor, the cost wrapper, the
procedural split, the time limit) then steps as usual and receives its core's result, so
training logs, costs and episodes are those of N single envs.

:class:`ShardedVecEnv` splits the envs into contiguous shards, one :class:`BatchedVecEnv` per
worker process (one per core): batching inside each process, cores side by side. Env ``i`` gets
the same seed and actions as env ``i`` of one ``BatchedVecEnv``, so the episodes are the same.
"""

from __future__ import annotations

import multiprocessing as mp
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
from stable_baselines3.common.vec_env import DummyVecEnv, VecEnv
from stable_baselines3.common.vec_env.base_vec_env import CloudpickleWrapper, VecEnvStepReturn

from hrc_env.errors import ConfigError
from hrc_env.vector import check_num_envs, step_batch


class BatchedVecEnv(DummyVecEnv):
    """``DummyVecEnv`` of CHICO-HRC envs built from one config, stepped as one batch.

    Args:
        env_fns: callables each returning a wrapped ``CHICO-HRC-v0`` env (all with the same
            env keywords; the wrappers must not change actions).
    """

    def __init__(self, env_fns) -> None:
        check_num_envs(len(env_fns))
        super().__init__(env_fns)

    def step_wait(self) -> VecEnvStepReturn:
        step_batch(self.envs, [self.actions[i] for i in range(self.num_envs)])
        return super().step_wait()


def _shard_worker(remote, parent_remote, fns: CloudpickleWrapper) -> None:
    """One worker process: a :class:`BatchedVecEnv` of its shard, driven over ``remote``."""
    parent_remote.close()
    venv = BatchedVecEnv(fns.var)
    while True:
        try:
            cmd, data = remote.recv()
        except EOFError:
            break
        try:
            if cmd == "step":
                remote.send(("ok", venv.step(data)))
            elif cmd == "reset":
                venv._seeds, venv._options = data
                obs = venv.reset()
                remote.send(("ok", (obs, venv.reset_infos)))
            elif cmd == "spaces":
                remote.send(("ok", (venv.observation_space, venv.action_space)))
            elif cmd == "call":
                name, args, kwargs = data
                remote.send(("ok", getattr(venv, name)(*args, **kwargs)))
            elif cmd == "close":
                venv.close()
                remote.send(("ok", None))
                break
            else:
                raise ValueError(f"unknown command {cmd!r}")
        except Exception as exc:  # noqa: BLE001 - reported in the main process, named
            remote.send(("error", f"{type(exc).__name__}: {exc}"))
    remote.close()


class ShardedVecEnv(VecEnv):
    """CHICO-HRC envs in ``workers`` processes, each stepping its shard as one batch.

    Args:
        env_fns: callables each returning a wrapped ``CHICO-HRC-v0`` env (picklable, as for
            SB3's ``SubprocVecEnv``).
        workers: processes (at most one per env; 2 on a 2-core machine). Shard sizes differ
            by at most one env.
        start_method: ``multiprocessing`` start method (default: forkserver where available,
            else spawn, as ``SubprocVecEnv``).
    """

    def __init__(self, env_fns: Sequence[Callable], workers: int = 2,
                 start_method: str | None = None) -> None:
        n = len(env_fns)
        check_num_envs(n)
        if not (isinstance(workers, int) and 1 <= workers):
            raise ConfigError(f"workers must be a whole number >= 1, got {workers!r}")
        workers = min(workers, n)
        bounds = np.linspace(0, n, workers + 1).round().astype(int)
        self._slices = [slice(int(a), int(b)) for a, b in zip(bounds[:-1], bounds[1:])]
        if start_method is None:
            start_method = "forkserver" if "forkserver" in mp.get_all_start_methods() \
                else "spawn"
        ctx = mp.get_context(start_method)
        self._remotes, self._processes = [], []
        for part in self._slices:
            remote, work = ctx.Pipe()
            proc = ctx.Process(target=_shard_worker,
                               args=(work, remote, CloudpickleWrapper(list(env_fns[part]))),
                               daemon=True)
            proc.start()
            work.close()
            self._remotes.append(remote)
            self._processes.append(proc)
        self.closed = False
        obs_space, act_space = self._ask(0, "spaces", None)
        super().__init__(n, obs_space, act_space)

    # -- plumbing ----------------------------------------------------------------------------
    def _ask(self, w: int, cmd: str, data) -> Any:
        self._remotes[w].send((cmd, data))
        return self._answer(w)

    def _answer(self, w: int) -> Any:
        try:
            status, value = self._remotes[w].recv()
        except (EOFError, ConnectionError) as exc:
            raise RuntimeError(f"worker {w} (envs {self._slices[w].start}.."
                               f"{self._slices[w].stop - 1}) exited ({type(exc).__name__}); "
                               "its envs cannot be stepped") from None
        if status != "ok":
            raise RuntimeError(f"worker {w} (envs {self._slices[w].start}.."
                               f"{self._slices[w].stop - 1}) failed: {value}")
        return value

    def _workers_of(self, indices) -> list[tuple[int, list[int], list[int]]]:
        """``(worker, local indices, positions in indices)`` of the envs ``indices``."""
        wanted = list(self._get_indices(indices))
        out = []
        for w, part in enumerate(self._slices):
            pos = [k for k, i in enumerate(wanted) if part.start <= i < part.stop]
            if pos:
                out.append((w, [wanted[k] - part.start for k in pos], pos))
        return out

    def _call(self, name: str, *args, indices=None, **kwargs) -> list:
        """``BatchedVecEnv.name(*args, indices=..., **kwargs)`` on the workers owning
        ``indices``; results in the order of ``indices``."""
        found = self._workers_of(indices)
        results: list = [None] * sum(len(p) for _, _, p in found)
        for w, local, pos in found:
            values = self._ask(w, "call", (name, args, {**kwargs, "indices": local}))
            for k, value in zip(pos, values if values is not None else [None] * len(pos)):
                results[k] = value
        return results

    # -- VecEnv ------------------------------------------------------------------------------
    def reset(self):
        for w, part in enumerate(self._slices):
            self._remotes[w].send(("reset", (self._seeds[part], self._options[part])))
        parts = [self._answer(w) for w in range(len(self._slices))]
        self.reset_infos = [info for _, infos in parts for info in infos]
        self._reset_seeds()
        self._reset_options()
        return np.concatenate([obs for obs, _ in parts])

    def step_async(self, actions: np.ndarray) -> None:
        for w, part in enumerate(self._slices):
            self._remotes[w].send(("step", actions[part]))

    def step_wait(self) -> VecEnvStepReturn:
        parts = [self._answer(w) for w in range(len(self._slices))]
        obs, rews, dones, infos = zip(*parts)
        return (np.concatenate(obs), np.concatenate(rews), np.concatenate(dones),
                [info for shard in infos for info in shard])

    def get_attr(self, attr_name: str, indices=None) -> list:
        return self._call("get_attr", attr_name, indices=indices)

    def set_attr(self, attr_name: str, value, indices=None) -> None:
        self._call("set_attr", attr_name, value, indices=indices)

    def env_method(self, method_name: str, *method_args, indices=None, **method_kwargs) -> list:
        return self._call("env_method", method_name, *method_args, indices=indices,
                          **method_kwargs)

    def env_is_wrapped(self, wrapper_class, indices=None) -> list[bool]:
        return self._call("env_is_wrapped", wrapper_class, indices=indices)

    def get_images(self):
        return [image for w in range(len(self._slices))
                for image in self._ask(w, "call", ("get_images", (), {}))]

    def close(self) -> None:
        if self.closed:
            return
        for w in range(len(self._remotes)):
            try:
                self._ask(w, "close", None)
            except (EOFError, BrokenPipeError, RuntimeError):
                pass
        for proc in self._processes:
            proc.join(timeout=10)
        self.closed = True


__all__ = ["BatchedVecEnv", "ShardedVecEnv"]
