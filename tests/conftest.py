"""Shared fixtures: paths to the development data in ../shared (never copied into the repo)."""

from __future__ import annotations

import os
from pathlib import Path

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
