"""Shared test setup.

``MUJOCO_GL`` is read once, when mujoco is first imported, so it is set here,
before any test module imports mujoco.
"""

from __future__ import annotations

import os
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("PYOPENGL_PLATFORM", os.environ["MUJOCO_GL"])

import numpy as np  # noqa: E402
import pytest  # noqa: E402

REPO_DIR = Path(__file__).resolve().parents[1]
REAL_PEOPLE_DIR = Path(
    os.environ.get("HUMANOID_POSE_REAL_PEOPLE", REPO_DIR.parent / "shared" / "data" / "real_people")
)


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(0)


@pytest.fixture(scope="session")
def real_people_dir() -> Path:
    """The folder of real photographs; missing data fails in CI instead of skipping."""
    if not any(REAL_PEOPLE_DIR.glob("*.jpg")):
        if os.environ.get("HUMANOID_POSE_REQUIRE_DATA"):
            pytest.fail(f"No real photographs under {REAL_PEOPLE_DIR}.")
        pytest.skip(f"No real photographs under {REAL_PEOPLE_DIR}.")
    return REAL_PEOPLE_DIR
