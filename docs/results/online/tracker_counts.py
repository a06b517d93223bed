"""Share of scored forecast frames that missed each margin of the online tracker, per episode.

Runs only on the code of commit 96b604c (the tracker was reverted after it):

    git worktree add ../online 96b604c && cd ../online
    PYTHONPATH=. python /path/to/docs/results/online/tracker_counts.py

One procedural operator (the env's default motion, reset seed 3, 1,000 steps) and every 4th
Vicon clip (up to 300 steps each), the default shield with ``online_rate=0.02``; prints the
scored frames and the misses of the alpha and parked margins at look-ahead frames 1, 13, 25.
"""

import gymnasium as gym
import numpy as np

import hrc_env
from hrc_env import motion
from hrc_env.safety.shield import ShieldConfig

runs = [(None, 3, 1000)] + [(s, 2, 300) for s in
                            motion.expand("../shared/motion/human-robot-animations")[::4]]
for spec, seed, steps in runs:
    kw = {} if spec is None else {"motion": spec}
    env = gym.make(hrc_env.ENV_ID, safety="forecast", max_episode_steps=2000,
                   shield=ShieldConfig(online_rate=0.02), **kw).unwrapped
    env.reset(seed=seed)
    for _ in range(steps):
        _, _, terminated, truncated, info = env.step(np.ones(1, np.float32))
        if terminated or truncated:
            break
    on = env.safety.online
    frames = [0, 12, 24]
    print(info["motion"], "scored", on.scored[frames], "missed alpha", on.misses[0, frames],
          "missed parked", on.misses[1, frames])
