"""The public entry points: :func:`generate` one clip, and the ``procedural:`` spec parser.
"""

from __future__ import annotations

from dataclasses import asdict, fields

import numpy as np

from hrc_env.errors import ConfigError, MotionError, choices
from hrc_env.motion.base import CHICO_FPS, Motion
from hrc_env.motion.procedural.actions import SCRIPTS
from hrc_env.motion.procedural.body import Anthropometry, Body
from hrc_env.motion.procedural.config import ACTIONS, PAPER_NAMES, ProceduralConfig
from hrc_env.motion.procedural.constants import (
    CLEARANCE_RAMP,
    HAND_SWAY,
    HAND_SWAY_FREQ,
    SWAY_FREQ,
    TRUNK_SWAY,
    WRIST_CLEARANCE,
)
from hrc_env.motion.procedural.kinematics import min_jerk, sway
from hrc_env.motion.procedural.posture import fill_rest, pose, solve_posture
from hrc_env.motion.procedural.script import TURN_REACTION, Script
from hrc_env.motion.procedural.sites import Sites
from hrc_env.workcell import DEFAULT_WORKCELL, Workcell

_PHASE_OFFSET = 3.0  # clips start up to this many seconds into the script (s)


def _check_action(action) -> str:
    if action not in PAPER_NAMES:
        raise MotionError(f"unknown procedural action {action!r}; valid: {choices(ACTIONS)}")
    return action


def _check_seed(seed) -> int:
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise MotionError(f"procedural seed must be a non-negative integer, got {seed!r}")
    return int(seed)


def generate(action: str, seed: int = 0, config: ProceduralConfig | None = None,
             workcell: Workcell | None = None) -> Motion:
    """One procedural clip of ``action`` (a CHICO stem) by operator ``seed``, 25 fps, world frame.

    Deterministic in (action, seed, config, workcell). ``metadata`` holds the seed, the
    operator's anthropometry and placement, the tempo, the largest reach shortfall and the
    ``turns``: ``[time, lead, reaction]`` (s) of each bay pick that waits its turn, for the
    reactive playback of :mod:`hrc_env.operator`, and the ``impatient_reaches``: ``[time,
    lead]`` of those that do not wait.
    """
    action = _check_action(action)
    seed = _check_seed(seed)
    cfg = ProceduralConfig() if config is None else config
    if not isinstance(cfg, ProceduralConfig):
        raise ConfigError(f"config must be a ProceduralConfig, got {type(cfg).__name__}")
    cell = DEFAULT_WORKCELL if workcell is None else workcell
    anthro = Anthropometry.sample(np.random.default_rng([seed, 0]), cfg)  # same person per seed
    rng = np.random.default_rng([seed, 1 + ACTIONS.index(action)])
    body = Body.place(anthro, rng, cfg, cell)
    sites = Sites.resolve(cell, cfg.sites, body)
    tempo = cfg.speed_scale * rng.uniform(1 - cfg.tempo_jitter, 1 + cfg.tempo_jitter)
    script = Script(body, sites, cfg, rng, tempo, -rng.uniform(0, _PHASE_OFFSET),
                     np.asarray(cell.robot_base, dtype=float))
    SCRIPTS[action](script)
    key_t, key_hands, key_offsets, key_trunk = script.arrays()
    key_trunk = solve_posture(body, cfg, key_hands, key_trunk)
    key_hands = sites.off_robot_base(fill_rest(body, sites, key_hands, key_offsets, key_trunk))

    t = np.arange(max(int(round(cfg.duration * CHICO_FPS)), 1)) / CHICO_FPS
    trunk = min_jerk(t, key_t, key_trunk) + sway(t, rng, cfg.sway * np.array(TRUNK_SWAY),
                                                   SWAY_FREQ)
    hands = min_jerk(t, key_t, key_hands) + sway(t, rng, np.full((2, 3), cfg.sway * HAND_SWAY),
                                                   HAND_SWAY_FREQ)
    hands = sites.clear_bench(hands, WRIST_CLEARANCE, CLEARANCE_RAMP)
    positions, shortfall = pose(body, trunk, hands)
    # The reaction of each recorded turn, from its own stream: the clip stays as it was.
    turns = [(t0, lead) for t0, lead in script.turns if 0.0 <= t0 < cfg.duration]
    reactions = np.random.default_rng([seed, 100 + ACTIONS.index(action)]).uniform(
        *TURN_REACTION, len(turns)) / tempo
    metadata = {
        "seed": seed,
        "paper_action": PAPER_NAMES[action],
        "anthropometry": asdict(anthro),
        "operator_position": body.base[:2].tolist(),
        "operator_yaw": body.yaw,
        "tempo": float(tempo),
        "reach_shortfall_max": float(shortfall.max()),
        "turns": [[float(t0), float(lead), float(r)] for (t0, lead), r in zip(turns, reactions)],
        "impatient_reaches": [[float(t0), float(lead)] for t0, lead in script.impatient
                              if 0.0 <= t0 < cfg.duration],
        "config": {f.name: getattr(cfg, f.name) for f in fields(cfg) if f.name != "sites"},
    }
    return Motion(positions, np.ones(positions.shape[:2], dtype=bool), CHICO_FPS,
                  f"procedural:{action}:{seed}", action, None, metadata)


def parse_argument(argument: str) -> tuple[str, int]:
    """``"ACTION[:SEED]"`` -> (action, seed); seed 0 when omitted."""
    action, _, seed_text = argument.partition(":")
    if not action:
        raise MotionError(f"procedural spec needs an action: 'procedural:ACTION[:SEED]' with "
                          f"ACTION one of {choices(ACTIONS)}")
    _check_action(action)
    if seed_text == "":
        return action, 0
    if seed_text.isdigit() and seed_text.isascii():
        return action, int(seed_text)
    raise MotionError(f"procedural seed must be a non-negative integer, got {seed_text!r} "
                      f"in 'procedural:{argument}'")


def load_procedural(argument: str) -> Motion:
    """Loader for ``"procedural:<action>[:<seed>]"`` specs, in the default workcell."""
    return generate(*parse_argument(argument))
