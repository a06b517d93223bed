"""Per-step cost of the PFL judgement: the contact-free and the PFL verified shield on the same
operators (the arguments, motion specs; 750 steps each), stepped alternately in one process so
both see the same machine load.

    PYTHONPATH=. python scripts/bench_pfl_shield.py [MOTION ...]
"""
import sys
import time

import numpy as np
from hrc_env.env import ChicoHRCEnv
from agents.controllers import from_spec

motions = sys.argv[1:] or ["procedural:place-hp:1382241861", "procedural:place-lp:1082897243"]
a = np.ones(1, np.float32)
tot = {"none": 0.0, "pfl": 0.0}
steps = 0
for motion in motions:
    envs = {}
    for c in ("none", "pfl"):
        spec = f"forecast_yield:margins=fixed,alpha=0.1,contact={c}"
        env = ChicoHRCEnv(motion=motion, **from_spec(spec).env_kwargs())
        env.reset(seed=0)
        envs[c] = env
    for _ in range(750):
        for c, env in envs.items():
            t0 = time.perf_counter()
            env.step(a)
            tot[c] += time.perf_counter() - t0
        steps += 1
print({c: round(1e3 * t / steps, 3) for c, t in tot.items()}, "ms/step over", steps, "steps; ratio",
      round(tot["pfl"] / tot["none"], 3))
