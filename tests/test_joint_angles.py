"""Tests of the consensus set's joint-angle check (humanoid_pose.consensus.joint_angles).

Known answers on hand-made 3D poses (a straight leg is pi, a knee bent square pi/2),
invariances (a reflection changes no angle, only the sides' names; scale and
translation change none), and the outlier rule on sets whose deviations are set by
hand. The check on real photos (a contaminated warrior II set) is in
test_real_postures.py; on the rendered library in test_consensus.py.
"""

from __future__ import annotations

import numpy as np
import pytest

from humanoid_pose.consensus.joint_angles import (
    ANGLES,
    MIN_ANGLE_DEVIATION,
    angle_outliers,
    joint_angles,
)
from humanoid_pose.errors import InvalidKeypointsError
from humanoid_pose.skeleton import KEYPOINT_INDEX as I

KNEE_L, KNEE_R, HIP_L, HIP_R = 0, 1, 4, 5  # Columns of ANGLES.


def _standing() -> np.ndarray:
    """A stick figure standing straight, arms hanging, x forward, y left, z up [m]."""
    k = np.zeros((14, 3))
    for side, y in (("left", 0.1), ("right", -0.1)):
        k[I[f"{side}_hip"]] = (0.0, y, 0.9)
        k[I[f"{side}_knee"]] = (0.0, y, 0.5)
        k[I[f"{side}_ankle"]] = (0.0, y, 0.1)
        # Shoulders over the hips, so that the hip angle (shoulder-hip-knee) is pi.
        k[I[f"{side}_shoulder"]] = (0.0, y, 1.4)
        k[I[f"{side}_elbow"]] = (0.0, y, 1.1)
        k[I[f"{side}_wrist"]] = (0.0, y, 0.8)
    k[I["neck"]] = (0.0, 0.0, 1.45)
    k[I["head"]] = (0.0, 0.0, 1.6)
    return k


def _left_knee_square(k: np.ndarray) -> np.ndarray:
    out = k.copy()
    out[I["left_ankle"]] = out[I["left_knee"]] + (-0.4, 0.0, 0.0)  # Shin straight back.
    return out


def test_known_angles_of_a_stick_figure():
    stand = _standing()
    a = joint_angles(np.stack([stand, _left_knee_square(stand)]))
    assert a.shape == (2, len(ANGLES))
    np.testing.assert_allclose(a[0], np.pi, atol=1e-12)  # Every joint straight.
    assert a[1, KNEE_L] == pytest.approx(np.pi / 2, abs=1e-12)
    assert a[1, KNEE_R] == pytest.approx(np.pi, abs=1e-12)


def test_reflection_scale_and_translation_change_no_angle():
    k = _left_knee_square(_standing())
    k[I["right_elbow"]] += (0.2, 0.0, 0.1)  # Something asymmetric in the arms too.
    reflected = k * np.array([1.0, -1.0, 1.0])  # A mirror image: same labels, y negated.
    moved = 1.7 * k + np.array([3.0, -2.0, 0.5])
    a = joint_angles(np.stack([k, reflected, moved]))
    np.testing.assert_allclose(a[1], a[0], atol=1e-12)
    np.testing.assert_allclose(a[2], a[0], atol=1e-12)
    # Relabelled, the left knee's angle is the right knee's.
    b = joint_angles(k[None], relabel=[True])
    assert b[0, KNEE_R] == pytest.approx(a[0, KNEE_L]) and b[0, KNEE_L] == pytest.approx(np.pi)


def test_missing_keypoints_give_nan_angles_only_where_they_count():
    k = _standing()
    k[I["left_ankle"]] = np.nan
    k[I["right_knee"]] = k[I["right_hip"]]  # A thigh of no length.
    a = joint_angles(k[None])[0]
    assert np.isnan(a[KNEE_L]) and np.isnan(a[KNEE_R])
    assert np.isnan(a[HIP_R]) and np.isfinite(np.delete(a, [KNEE_L, KNEE_R, HIP_R])).all()


def test_bad_shapes_are_clear_errors():
    with pytest.raises(InvalidKeypointsError, match=r"\(N, 14, 3\)"):
        joint_angles(np.zeros((3, 14, 2)))
    with pytest.raises(ValueError, match="relabel"):
        joint_angles(np.zeros((3, 14, 3)), relabel=[True])
    with pytest.raises(ValueError, match="limit"):
        angle_outliers(np.zeros((3, 6)), [0, 1, 2], limit=0.0)
    with pytest.raises(ValueError, match="min_angles"):
        angle_outliers(np.zeros((3, 6)), [0, 1, 2], min_angles=0)


def test_a_member_that_bends_a_joint_unlike_the_set_is_an_outlier():
    rng = np.random.default_rng(0)
    angles = np.pi - np.abs(rng.normal(0.0, np.deg2rad(15.0), size=(40, 6)))
    angles[7, [KNEE_L, HIP_L, 2]] = np.pi / 2  # Goddess's back leg and arm among warriors.
    angles[8, [KNEE_L, HIP_L]] = np.pi / 2  # Two joints: most often the estimator's miss.
    out = angle_outliers(angles, np.arange(40))
    assert out[7] and out.sum() == 1, np.flatnonzero(out)
    assert angle_outliers(angles, np.arange(40), min_angles=2)[[7, 8]].all()
    # Judged among the rows asked about, the answer aligned with them.
    members = np.arange(5, 40)
    np.testing.assert_array_equal(np.flatnonzero(angle_outliers(angles, members)), [2])
    assert not angle_outliers(angles, np.arange(40), limit=100.0).any()


def test_the_least_deviation_keeps_estimator_noise_in():
    """A set holding a joint exactly alike has no deviation; a member 30 deg off (under
    4 x the 10 deg floor) is not an outlier, one 50 deg off is."""
    angles = np.full((20, 6), np.pi)
    angles[0, KNEE_L] -= np.deg2rad(30.0)
    angles[1, KNEE_R] -= np.deg2rad(50.0)
    out = angle_outliers(angles, np.arange(20), limit=4.0, min_angles=1)  # 4 x 10 deg.
    assert not out[0] and out[1] and out.sum() == 1
    assert MIN_ANGLE_DEVIATION == pytest.approx(np.deg2rad(10.0))


def test_missing_angles_do_not_count_against_a_member():
    angles = np.full((10, 6), np.pi)
    angles[0, :] = np.nan  # Nothing known: kept.
    angles[1:4, KNEE_L] = np.nan
    angles[4, KNEE_L] = np.pi / 3  # Judged by the 6 members that have the angle.
    out = angle_outliers(angles, np.arange(10), min_angles=1)
    np.testing.assert_array_equal(np.flatnonzero(out), [4])
    angles[:6, KNEE_R] = np.nan  # Fewer than half have it: that angle is not judged.
    angles[7, KNEE_R] = 0.0
    assert not angle_outliers(angles, np.arange(10), min_angles=1)[7]
