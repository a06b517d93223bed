"""``python -m hrc_env.motion.procedural``: per-action generation time and wrist speeds as JSON."""

import json

from hrc_env.motion.procedural.bench import benchmark
from hrc_env.motion.procedural.config import ACTIONS
from hrc_env.motion.procedural.generator import generate

generate(ACTIONS[0], 0)  # warm up imports and caches before timing
for row in benchmark(range(10)):
    print(json.dumps(row))
