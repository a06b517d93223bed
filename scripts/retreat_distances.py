"""Contacts with longer back-offs: 12 validation operators at full speed request, the verified
shield with the default back-off distances (up to 0.5 rad of path) and with longer ones (up to
1.6 rad), for the oracle and for constant velocity with clearance margins
(docs/results/clearance.md).

    python scripts/retreat_distances.py
"""
import sys, numpy as np, multiprocessing as mp
from agents.wrappers import split_motion
def run(args):
    name, fc, shield_kw, i = args
    import hrc_env
    from hrc_env.env import ChicoHRCEnv
    from hrc_env.safety.shield import ShieldConfig
    spec = split_motion("validation", i)
    env = ChicoHRCEnv(motion=spec, safety="forecast", forecaster=fc, shield=ShieldConfig(**shield_kw))
    env.reset(seed=i)
    a = np.ones(1, np.float32)
    for _ in range(1500):
        *_, te, tr, info = env.step(a)
        if te or tr: break
    return name, info["collisions"], info["moving_collisions"], info["cycles_completed"]
if __name__ == "__main__":
    long = (0.05, 0.1, 0.2, 0.35, 0.5, 0.8, 1.2, 1.6)
    cfgs = [("oracle settle1", "oracle", dict(settle_s=1.0)),
            ("oracle settle1 long", "oracle", dict(settle_s=1.0, retreat_distances=long)),
            ("cv a05", "const_velocity", dict(margins="clearance", alpha=0.05)),
            ("cv a05 long p0.2", "const_velocity", dict(margins="clearance", alpha=0.05, parked_alpha=0.2, retreat_distances=long)),
            ("cv a05 long settle1", "const_velocity", dict(margins="clearance", alpha=0.05, settle_s=1.0, retreat_distances=long))]
    jobs = [(n, f, k, i) for n, f, k in cfgs for i in range(12)]
    with mp.get_context("forkserver").Pool(2) as pool:
        res = pool.map(run, jobs)
    import collections
    agg = collections.defaultdict(lambda: [0, 0, 0])
    for n, c, m, cy in res:
        agg[n][0] += c; agg[n][1] += m; agg[n][2] += cy
    for n, (c, m, cy) in agg.items(): print(f"{n:25s} contacts {c:3d} moving {m:3d} cycles {cy}")
