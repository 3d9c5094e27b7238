"""Tolerance helpers shared by the tests (after mink's tests/utils.py)."""

from __future__ import annotations

import os

import numpy as np
import pytest

from humanoid_pose.skeleton import KEYPOINT_INDEX

# A hand-made frontal standing pose in [px], image y down, about 170 px tall.
STANDING_2D = np.array(
    [
        [50.0, 5.0],  # head
        [50.0, 25.0],  # neck
        [62.0, 28.0],  # left shoulder (person's left is image right in a frontal view)
        [38.0, 28.0],  # right shoulder
        [65.0, 55.0],  # left elbow
        [35.0, 55.0],  # right elbow
        [66.0, 80.0],  # left wrist
        [34.0, 80.0],  # right wrist
        [58.0, 90.0],  # left hip
        [42.0, 90.0],  # right hip
        [59.0, 130.0],  # left knee
        [41.0, 130.0],  # right knee
        [60.0, 170.0],  # left ankle
        [40.0, 170.0],  # right ankle
    ]
)


def assert_close(actual, desired, atol: float, what: str = "") -> None:
    """Assert arrays agree within ``atol`` (absolute), with the worst error in the message."""
    actual = np.asarray(actual, dtype=float)
    desired = np.asarray(desired, dtype=float)
    err = np.max(np.abs(actual - desired)) if actual.size else 0.0
    assert actual.shape == desired.shape, f"{what}: shape {actual.shape} != {desired.shape}"
    assert err <= atol, f"{what}: max abs error {err:.3g} > tolerance {atol:.3g}"


def kp(name: str) -> int:
    return KEYPOINT_INDEX[name]


# Off-screen rendering. Where there is no OpenGL these tests skip, except where the
# environment requires GL (CI sets HUMANOID_POSE_REQUIRE_GL=1): there they run and
# fail, so no rendering test can vanish into the skip summary.
GL_REQUIRED = bool(os.environ.get("HUMANOID_POSE_REQUIRE_GL"))


def _gl_missing() -> str | None:
    from humanoid_pose.pictures import render

    return None if render.GL_BACKEND is not None else f"No OpenGL backend: {render.GL_PROBE_ERRORS}"


needs_gl = pytest.mark.skipif(
    _gl_missing() is not None and not GL_REQUIRED, reason=str(_gl_missing())
)


def skip_or_fail_without_gl(reason: str) -> None:
    """Skip a test that found no GL, or fail it where GL is required."""
    if GL_REQUIRED:
        pytest.fail(f"OpenGL is required here: {reason}")
    pytest.skip(reason)
