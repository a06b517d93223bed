"""chico-hrc: a KUKA iiwa 14 cobot beside a recorded human operator, as a Gymnasium env.

Importing this package registers ``CHICO-HRC-v0``; ``gymnasium.make("hrc_env:CHICO-HRC-v0")``
imports it for you. Heavy modules (MuJoCo scene, torch forecaster) load on first use.
"""

from __future__ import annotations

import gymnasium

__version__ = "0.1.0"

ENV_ID = "CHICO-HRC-v0"
#: Episode length in env steps (40 ms each): 60 s of operator time.
MAX_EPISODE_STEPS = 1500

if ENV_ID not in gymnasium.registry:
    gymnasium.register(
        id=ENV_ID,
        entry_point="hrc_env.env:ChicoHRCEnv",
        max_episode_steps=MAX_EPISODE_STEPS,
        # gymnasium.make_vec(..., vectorization_mode="vector_entry_point"): N envs batched
        vector_entry_point="hrc_env.vector:ChicoHRCVectorEnv",
    )


def __getattr__(name: str):
    # Lazy attribute so that `import hrc_env` stays cheap: hrc_env.ChicoHRCEnv imports the env.
    if name == "ChicoHRCEnv":
        from hrc_env.env import ChicoHRCEnv

        return ChicoHRCEnv
    raise AttributeError(f"module 'hrc_env' has no attribute {name!r}")
