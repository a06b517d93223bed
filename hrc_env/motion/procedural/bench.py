"""Generation time and wrist-speed statistics per action
(``python -m hrc_env.motion.procedural``).
"""

from __future__ import annotations

import numpy as np

from hrc_env.motion.procedural.config import ACTIONS, ProceduralConfig
from hrc_env.motion.procedural.generator import generate
from hrc_env.skeleton import JOINT_INDEX


def benchmark(seeds: range = range(5), config: ProceduralConfig | None = None) -> list[dict]:
    """Per action: median generation time and wrist-speed percentiles over ``seeds``.

    Run ``python -m hrc_env.motion.procedural`` to print them as JSON lines.
    """
    from time import perf_counter

    wrists = [JOINT_INDEX["r_wrist"], JOINT_INDEX["l_wrist"]]
    rows = []
    for action in ACTIONS:
        times, speeds = [], []
        for seed in seeds:
            start = perf_counter()
            motion = generate(action, seed, config)
            times.append(perf_counter() - start)
            w = motion.positions[:, wrists]
            speeds.append(np.linalg.norm(np.diff(w, axis=0), axis=-1).ravel() * motion.fps)
        v = np.concatenate(speeds)
        rows.append({
            "action": action, "seeds": len(times), "clip_s": motion.duration,
            "generate_ms_median": round(1e3 * float(np.median(times)), 2),
            "generate_ms_max": round(1e3 * max(times), 2),
            "wrist_speed_p50": round(float(np.percentile(v, 50)), 3),
            "wrist_speed_p99": round(float(np.percentile(v, 99)), 3),
            "wrist_speed_max": round(float(v.max()), 3),
        })
    return rows
