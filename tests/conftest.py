"""Shared fixtures: a T-pose operator, and paths to the development data in ../shared (never
copied into the repo)."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

os.environ.setdefault("MUJOCO_GL", "egl")

REPO = Path(__file__).resolve().parents[1]
SHARED = REPO.parent / "shared"
MOTION = SHARED / "motion"
MENAGERIE = SHARED / "menagerie"


@pytest.fixture(scope="session")
def shared_motion() -> Path:
    if not MOTION.is_dir():
        pytest.skip("../shared/motion is not available")
    return MOTION


@pytest.fixture(scope="session")
def menagerie_root() -> Path:
    if not (MENAGERIE / "kuka_iiwa_14").is_dir():
        pytest.skip("../shared/menagerie is not available")
    return MENAGERIE


#: A standing operator (m, CHICO joint order), arms stretched sideways along x: pelvis at
#: (0, 0, 1.0), shoulders at x = +-0.2, right wrist at (0.8, 0, 1.4), feet on z = 0.1.
T_POSE = np.array([
    [0.0, 0.0, 1.0], [-0.09, 0.0, 0.92], [-0.09, 0.0, 0.5], [-0.09, 0.0, 0.1],
    [0.09, 0.0, 0.92], [0.09, 0.0, 0.5], [0.09, 0.0, 0.1], [0.0, 0.1, 1.62],
    [0.0, 0.0, 1.45], [0.2, 0.0, 1.4], [0.5, 0.0, 1.4], [0.8, 0.0, 1.4],
    [-0.2, 0.0, 1.4], [-0.5, 0.0, 1.4], [-0.8, 0.0, 1.4],
])


@pytest.fixture
def t_pose() -> np.ndarray:
    """``(15, 3)`` T-pose operator (a fresh copy of :data:`T_POSE` per test)."""
    return T_POSE.copy()
