"""A native vector env for ``CHICO-HRC-v0``: N cells stepped in one process, batched.

``gymnasium.make_vec("CHICO-HRC-v0", num_envs=N, vectorization_mode="vector_entry_point")``
builds :class:`ChicoHRCVectorEnv`. Each step runs the phases of
:meth:`hrc_env.env.ChicoHRCEnv.step` for all N envs, with the costly geometry and the forecast
batched across them (:func:`step_batch`):

1. decide: the verified shield's candidate checks of all envs in one forward-kinematics and one
   distance call per round (:func:`hrc_env.safety.failsafe.check_batch`; at most three rounds);
2. act: planner and MuJoCo physics, per env;
3. separation: one distance call for all envs;
4. observe: one forecaster call for all N histories and one detector call;
5. finish: contact bookkeeping, reward, observation and info, per env.

Every phase is the env's own code and every batched call computes each env's numbers as a call
of its own would (the distance kernels work frame by frame; the shipped SeS-GCN's ONNX session
gives the same bits for a batch as for one history), so a vector env gives the same episodes
as N single envs reset with the same seeds (tested).

The envs are ordinary ``gymnasium.make`` envs (wrapper chains around the core env): a batched
step leaves each core's result waiting, and the vector env then calls each chain's ``step``,
which returns it through the wrappers (time limit, and in training Monitor and the cost
wrapper). Wrappers must therefore pass actions through unchanged (a changed action raises
:class:`~hrc_env.errors.ActionError`). :class:`agents.vec_env.BatchedVecEnv` is the same for
Stable-Baselines3.
"""

from __future__ import annotations

import functools
from copy import deepcopy
from typing import Any, Sequence

import numpy as np
from gymnasium.vector import AutoresetMode, SyncVectorEnv
from gymnasium.vector.utils import concatenate, iterate

from hrc_env.errors import ConfigError


def check_num_envs(num_envs) -> int:
    """``num_envs`` as an int >= 1; :class:`ConfigError` otherwise."""
    if isinstance(num_envs, bool) or not isinstance(num_envs, (int, np.integer)) or num_envs < 1:
        raise ConfigError(f"num_envs must be a positive integer (the number of envs stepped "
                          f"together), got {num_envs!r}")
    return int(num_envs)


def step_batch(envs: Sequence, actions: Sequence) -> None:
    """Step the core envs of ``envs`` (ChicoHRCEnv instances or wrapper chains around them,
    built from one config) by ``actions`` together; each core keeps its step's result, which
    the next ``env.step(action)`` with the same action returns.

    Raises:
        ActionError: an action is not one real number (before any env has moved).
    """
    from hrc_env.env import measure_separations

    if not envs:
        return
    cores = [env.unwrapped for env in envs]
    requests = [core.speed_command(a) for core, a in zip(cores, actions)]  # parsed before moving
    commands = _decide_all(cores, [speed for speed, _ in requests])  # 1. decide
    for core, command, (speed, _) in zip(cores, commands, requests):  # 2. act
        core.act(command, speed)
    for core, sep in zip(cores, measure_separations(cores)):  # 3. separation
        core._separation = sep
    _observe_all(cores)  # 4. observe
    for core, action, (speed, invalid) in zip(cores, actions, requests):  # 5. finish
        core.prepare_result(action, core.finish_step(speed, invalid))


def _decide_all(cores, speeds) -> list:
    """Every core's safety command for its requested speed; the verified shield's geometry
    checks of all cores are answered together, one :func:`check_batch` per round."""
    from hrc_env.safety.failsafe import check_batch

    commands: list[Any] = [None] * len(cores)
    running = {}
    for i, (core, speed) in enumerate(zip(cores, speeds)):
        inp = core.decision_input(speed)
        steps = getattr(core.safety, "decide_steps", None)
        if steps is None:
            commands[i] = core.safety.decide(inp)
        else:
            running[i] = steps(inp)
    pending: dict = {}
    for i, gen in running.items():
        _advance(gen, None, i, pending, commands)
    while pending:
        order = list(pending)
        verdicts = check_batch([pending[i] for i in order])
        pending = {}
        for i, verdict in zip(order, verdicts):
            _advance(running[i], verdict, i, pending, commands)
    return commands


def _observe_all(cores) -> None:
    """The post-physics safety input of every core, observed by its layer: one forecast and
    one detector call for all when every layer forecasts."""
    from hrc_env.safety.layer import ForecastSafety, observe_batch

    inputs = []
    for core in cores:
        core._inp = core._safety_input()
        inputs.append(core._inp)
    layers = [core.safety for core in cores]
    if all(type(layer) is ForecastSafety for layer in layers):
        observe_batch(layers, inputs)
    else:
        for layer, inp in zip(layers, inputs):
            layer.observe(inp)


def _advance(gen, verdict, i: int, pending: dict, commands: list) -> None:
    """Send ``verdict`` to a decision generator (None: start it); its next check request goes
    to ``pending``, its command (when it returns) to ``commands``."""
    try:
        pending[i] = next(gen) if verdict is None else gen.send(verdict)
    except StopIteration as done:
        commands[i] = done.value


class ChicoHRCVectorEnv(SyncVectorEnv):
    """``num_envs`` CHICO-HRC cells stepped together in one process (see the module doc).

    Observations ``(num_envs, n)`` float32, actions ``(num_envs, 1)``, rewards, terminations and
    truncations ``(num_envs,)``; infos are Gymnasium's vector dict (``info[key]`` an array over
    envs, ``info["_" + key]`` the mask of envs that set it). ``reset(seed=s)`` seeds env i with
    ``s + i``, like :class:`gymnasium.vector.SyncVectorEnv`, so env i replays
    ``gymnasium.make("CHICO-HRC-v0", ...).reset(seed=s + i)``.

    Autoreset (``autoreset_mode``): ``"NextStep"`` (Gymnasium's default) resets an env that
    ended on the step after its end, returning the reset observation with reward 0 (that env is
    left out of the batch on that step); ``"SameStep"`` resets it in the same step and puts the
    last observation and info in ``info["final_obs"]`` / ``info["final_info"]``; ``"Disabled"``
    leaves resets to the caller (``reset(options={"reset_mask": mask})``).

    Args:
        num_envs: number of cells (>= 1).
        max_episode_steps: episode length (Gymnasium's TimeLimit in every env); default: the
            registered 1500 steps.
        autoreset_mode: see above.
        render_mode: each env's render mode; ``render()`` returns one frame per env.
        **kwargs: the env's keywords (:class:`hrc_env.config.EnvConfig` fields), the same for
            every env.
    """

    def __init__(self, num_envs: int = 1, max_episode_steps: int | None = None,
                 autoreset_mode: str | AutoresetMode = AutoresetMode.NEXT_STEP,
                 render_mode: str | None = None, **kwargs: Any) -> None:
        import gymnasium as gym

        from hrc_env import ENV_ID, MAX_EPISODE_STEPS

        num_envs = check_num_envs(num_envs)
        steps = MAX_EPISODE_STEPS if max_episode_steps is None else max_episode_steps
        make = functools.partial(gym.make, ENV_ID, max_episode_steps=steps,
                                 render_mode=render_mode, disable_env_checker=True, **kwargs)
        super().__init__([make] * num_envs, autoreset_mode=autoreset_mode)
        self.render_mode = render_mode

    def step(self, actions):
        actions = list(iterate(self.action_space, actions))
        if self.autoreset_mode == AutoresetMode.SAME_STEP:  # every env steps, then resets
            step_batch(self.envs, actions)
            return super().step(np.stack(actions))
        if self.autoreset_mode == AutoresetMode.DISABLED:
            assert not self._autoreset_envs.any(), f"{self._autoreset_envs=}"
        resetting = self._autoreset_envs.copy()
        active = np.flatnonzero(~resetting)
        step_batch([self.envs[i] for i in active], [actions[i] for i in active])
        infos = []
        for i, env in enumerate(self.envs):
            if resetting[i]:  # next-step autoreset: this step is the reset
                self._env_obs[i], info = env.reset()
                self._rewards[i] = 0.0
                self._terminations[i] = self._truncations[i] = False
            else:
                (self._env_obs[i], self._rewards[i], self._terminations[i],
                 self._truncations[i], info) = env.step(actions[i])
            infos.append(info)
        self._observations = concatenate(self.single_observation_space, self._env_obs,
                                         self._observations)
        self._autoreset_envs = np.logical_or(self._terminations, self._truncations)
        return (deepcopy(self._observations) if self.copy else self._observations,
                np.copy(self._rewards), np.copy(self._terminations), np.copy(self._truncations),
                merge_infos(self.num_envs, list(enumerate(infos))))


def merge_infos(num_envs: int, items) -> dict[str, Any]:
    """Gymnasium's vector info dict of ``(env index, info)`` pairs: what
    ``VectorEnv._add_info`` builds one env at a time (same keys, order, dtypes and masks), one
    array per key at once (that per-env merge costs a fifth of a batched step here)."""
    items = list(items)
    first_keys = items[0][1].keys() if items else ()
    found: dict[str, list] = {}
    if all(info.keys() == first_keys for _, info in items):  # the usual case: one key set
        for key in first_keys:
            found[key] = [(i, info[key]) for i, info in items]
    else:
        for i, info in items:
            for key, value in info.items():
                found.setdefault(key, []).append((i, value))
    out: dict[str, Any] = {}
    for key, pairs in found.items():
        first = pairs[0][1]
        if key != "final_obs" and isinstance(first, dict):
            array = merge_infos(num_envs, pairs)
        else:
            kind = type(first)
            if key == "final_obs" or not (kind in (int, float, bool) or
                                          issubclass(kind, (np.number, np.ndarray))):
                array = np.full(num_envs, fill_value=None, dtype=object)
            elif isinstance(first, np.ndarray):
                array = np.zeros((num_envs, *first.shape), dtype=first.dtype)
            else:
                array = np.zeros(num_envs, dtype=kind)
            if len(pairs) == num_envs and array.dtype != object:  # every env: one assignment
                array[:] = [value for _, value in pairs]
            else:
                for i, value in pairs:
                    array[i] = value
        mask = np.zeros(num_envs, dtype=np.bool_)
        mask[[i for i, _ in pairs]] = True
        out[key], out[f"_{key}"] = array, mask
    return out


__all__ = ["ChicoHRCVectorEnv", "check_num_envs", "merge_infos", "step_batch"]
