"""Hash of env rollouts under random speed commands: run it with two versions of the code
(``PYTHONPATH=<checkout>``) to check that a change keeps every observation and reward.

    python scripts/hash_rollouts.py [--steps 700]

Three procedural operators, ``safety="forecast"``, speed commands uniform in [-1, 1]; prints the
hash and the count of each safety mode.
"""

from __future__ import annotations

import argparse
import collections
import hashlib

import gymnasium as gym
import numpy as np

import hrc_env  # noqa: F401  registers the env

CASES = (("procedural:place-hp:3", 0), ("procedural:lift:7", 1), ("procedural:polish:2", 2))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=700)
    args = ap.parse_args()
    digest, modes = hashlib.sha256(), collections.Counter()
    for motion, seed in CASES:
        env = gym.make("CHICO-HRC-v0", safety="forecast", motion=motion,
                       disable_env_checker=True)
        env.reset(seed=seed)
        rng = np.random.default_rng(seed)
        for _ in range(args.steps):
            obs, reward, terminated, truncated, info = env.step(
                rng.uniform(-1, 1, 1).astype(np.float32))
            digest.update(obs.tobytes())
            digest.update(np.float64(reward).tobytes())
            modes[info["safety_mode"]] += 1
            if terminated or truncated:
                env.reset()
    print(digest.hexdigest()[:16], dict(modes))


if __name__ == "__main__":
    main()
