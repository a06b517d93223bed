"""Median length of each skeleton bone per motion source (m): where each sensor puts its joints.

    python docs/results/forecaster_loso/bone_lengths.py

Every clip of the three recorded sources in ../shared/motion, and four procedural operators.
"""

import numpy as np

from forecaster.augment import TREE_PARENTS, tree_lengths
from hrc_env import motion

NAMES = ("pelvis", "r_hip", "r_knee", "r_ankle", "l_hip", "l_knee", "l_ankle", "nose", "neck",
         "r_shoulder", "r_elbow", "r_wrist", "l_shoulder", "l_elbow", "l_wrist")
SOURCES = {
    "vicon": motion.expand("../shared/motion/human-robot-animations"),
    "bvh": motion.expand("../shared/motion/cmu-mocap-subject62"),
    "expmap": motion.expand("../shared/motion/cmu-mocap-expmap"),
    "procedural": [f"procedural:{a}:0" for a in ("hammer", "lift", "polish", "place-hp")],
}

medians = {name: np.median(np.concatenate([tree_lengths(motion.load(s).positions)
                                            for s in specs]), axis=0)
           for name, specs in SOURCES.items()}
print("| bone | " + " | ".join(f"{k} ({len(v)} clips)" for k, v in SOURCES.items()) + " |")
print("|---" * (len(SOURCES) + 1) + "|")
for j in range(1, len(NAMES)):
    row = " | ".join(f"{medians[k][j]:.3f}" for k in SOURCES)
    print(f"| {NAMES[TREE_PARENTS[j]]}-{NAMES[j]} | {row} |")
