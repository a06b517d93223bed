"""Shared by the replay scripts (``contact_modes.py``, ``contact_lateness.py``): their common
arguments, and one controller played over the procedural operators of ``chico-hrc eval
curves`` (operator i of the split, reset seed i), step by step."""

from __future__ import annotations

import argparse

import gymnasium as gym
import torch

from agents.controllers import from_spec
from agents.curves import episode_steps, with_turn_taking
from agents.wrappers import split_motion
from hrc_env import ENV_ID
from hrc_env.operator import TURN_TAKING


def replay_parser(doc: str, example: str) -> argparse.ArgumentParser:
    """A parser with ``controller``, ``episodes`` (default 10), ``--split``, ``--seconds`` and
    ``--turn-taking``; its description the first paragraph of ``doc``."""
    parser = argparse.ArgumentParser(description=doc.split("\n\n")[0])
    parser.add_argument("controller", help=f"controller spec, e.g. {example}")
    parser.add_argument("episodes", type=int, nargs="?", default=10)
    parser.add_argument("--split", default="validation", choices=["validation", "test"])
    parser.add_argument("--seconds", type=float, default=60.0)
    parser.add_argument("--turn-taking", default="reactive", choices=TURN_TAKING)
    return parser


def replay(args: argparse.Namespace):
    """Yield ``(episode, step, env, info)`` for every step of ``args.episodes`` episodes of
    ``args.controller`` (step 0: the reset's info), one torch thread."""
    torch.set_num_threads(1)
    controller = from_spec(args.controller)
    kwargs = with_turn_taking(controller.env_kwargs(), args.turn_taking)
    env = gym.make(ENV_ID, max_episode_steps=episode_steps(args.seconds, kwargs), **kwargs)
    for k in range(args.episodes):
        obs, info = env.reset(seed=k, options={"motion": split_motion(args.split, k)})
        yield k, 0, env, info
        done, step = False, 0
        while not done:
            obs, _, terminated, truncated, info = env.step(controller.act(obs, info))
            step += 1
            done = terminated or truncated
            yield k, step, env, info
