"""Tests for humanoid_pose.robot.pose_repair: the posture changes the balance repair tries."""

from __future__ import annotations

import numpy as np
import pytest

from humanoid_pose.lifting import pa_mpjpe
from humanoid_pose.robot.catalog import posture_keypoints
from humanoid_pose.robot.pose_repair import (
    MAX_REPAIR_DISTANCE,
    RepairStep,
    arms_nearer,
    less_lean,
    narrower_stance,
    repair_steps,
    straighter_knees,
)
from humanoid_pose.skeleton import KEYPOINT_INDEX as I

WARRIOR = posture_keypoints("warrior ii")


def _width(k: np.ndarray) -> float:
    return float(np.linalg.norm(k[I["left_ankle"], :2] - k[I["right_ankle"], :2]))


def _knee_offset(k: np.ndarray, side: str) -> float:
    hip, knee, ankle = (k[I[f"{side}_{n}"]] for n in ("hip", "knee", "ankle"))
    axis = (ankle - hip) / np.linalg.norm(ankle - hip)
    d = knee - hip
    return float(np.linalg.norm(d - (d @ axis) * axis))


def test_narrower_stance_scales_each_legs_reach_and_keeps_heights():
    out = narrower_stance(WARRIOR, 0.5)
    for side in ("left", "right"):
        hip, ankle = I[f"{side}_hip"], I[f"{side}_ankle"]
        np.testing.assert_allclose(
            out[ankle, :2] - out[hip, :2], 0.5 * (WARRIOR[ankle, :2] - WARRIOR[hip, :2])
        )
    np.testing.assert_allclose(out[:, 2], WARRIOR[:, 2])  # Feet stay on the floor.
    assert _width(out) < _width(WARRIOR)
    np.testing.assert_allclose(narrower_stance(WARRIOR, 1.0), WARRIOR, atol=1e-12)


def test_straighter_knees_and_the_identity():
    out = straighter_knees(WARRIOR, 0.0)
    assert max(_knee_offset(out, s) for s in ("left", "right")) < 1e-9
    half = straighter_knees(WARRIOR, 0.5)
    for side in ("left", "right"):
        assert _knee_offset(half, side) == pytest.approx(0.5 * _knee_offset(WARRIOR, side))
    np.testing.assert_allclose(straighter_knees(WARRIOR, 1.0), WARRIOR)


def test_less_lean_turns_the_torso_to_vertical():
    leaning = WARRIOR.copy()
    upper = [i for n, i in I.items() if not n.endswith(("_hip", "_knee", "_ankle"))]
    leaning[upper] += np.array([0.3, 0.0, 0.0])  # The torso leans 0.3 m forward.
    out = less_lean(leaning, 0.0)
    mid = 0.5 * (out[I["left_hip"]] + out[I["right_hip"]])
    axis = out[I["neck"]] - mid
    assert np.degrees(np.arctan2(np.linalg.norm(axis[:2]), axis[2])) < 1e-6
    np.testing.assert_allclose(out[I["left_ankle"]], leaning[I["left_ankle"]])


def test_arms_nearer_lowers_the_arms_and_keeps_their_bones():
    out = arms_nearer(WARRIOR, 0.0)
    for side in ("left", "right"):
        s, e, w = (I[f"{side}_{n}"] for n in ("shoulder", "elbow", "wrist"))
        assert out[e, 2] < WARRIOR[e, 2] and out[w, 2] < out[e, 2]
        for a, b in ((s, e), (e, w)):
            assert np.linalg.norm(out[b] - out[a]) == pytest.approx(
                np.linalg.norm(WARRIOR[b] - WARRIOR[a])
            )


def test_steps_are_in_order_of_preference_and_grow():
    steps = repair_steps()
    assert steps[0] == RepairStep(stance=0.7)
    assert steps[1] == RepairStep(stance=0.5)
    assert steps[-1] == RepairStep(stance=0.5, knees=0.7, lean=0.7, arms=0.7)
    # Each later step changes more of the pose than the one before.
    distances = [pa_mpjpe(s.apply(WARRIOR), WARRIOR) for s in steps]
    assert all(b >= a - 1e-9 for a, b in zip(distances, distances[1:]))
    assert 0 < distances[0] < MAX_REPAIR_DISTANCE
    assert steps[0].describe() == "stance (feet to hips) 30 % less"
    assert RepairStep().describe() == "unchanged"


def test_bad_keypoints_are_refused():
    with pytest.raises(ValueError, match=r"\(14, 3\)"):
        narrower_stance(np.zeros((13, 3)), 0.5)
    bad = WARRIOR.copy()
    bad[0, 0] = np.nan
    with pytest.raises(ValueError, match="finite"):
        RepairStep(stance=0.5).apply(bad)
