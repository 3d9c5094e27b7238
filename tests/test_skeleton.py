"""Tests for humanoid_pose.skeleton: Table 1, Table 2, normalization, filter."""

from __future__ import annotations

import numpy as np
import pytest

from humanoid_pose import skeleton
from humanoid_pose.errors import InvalidKeypointsError
from humanoid_pose.skeleton import (
    FEATURE_DIM,
    KEYPOINTS,
    PARTS,
    feature_vector,
    is_plausible,
    mirror,
    normalize,
    part_centres,
)
from tests.utils import STANDING_2D, assert_close, kp


def test_all_names_resolve():
    for name in skeleton.__all__:
        assert hasattr(skeleton, name), name


def test_keypoints_and_parts_follow_table_1():
    assert len(KEYPOINTS) == 14 and KEYPOINTS[:2] == ("head", "neck")
    assert [p.number for p in PARTS] == list(range(1, 11))
    names = [p.name for p in PARTS]
    assert names == [
        "torso",
        "left_upper_arm",
        "right_upper_arm",
        "left_upper_leg",
        "right_upper_leg",
        "left_lower_arm",
        "right_lower_arm",
        "left_lower_leg",
        "right_lower_leg",
        "head",
    ]
    parents = {p.name: p.parent for p in PARTS}
    assert parents["torso"] is None
    assert parents["left_lower_arm"] == "left_upper_arm"
    assert parents["right_lower_leg"] == "right_upper_leg"
    assert parents["head"] == "torso"
    assert PARTS[0].proximal == "neck" and PARTS[0].distal == skeleton.MID_HIP


def test_feature_vector_hand_computed():
    pose = STANDING_2D
    f = feature_vector(pose)
    assert f.shape == (FEATURE_DIM,) == (28,)
    # Torso centre: midpoint of neck (50, 25) and mid-hip (50, 90).
    assert_close(f[0:2], [50.0, 57.5], 1e-12, "torso centre")
    # Left upper arm centre: midpoint of (62, 28) and (65, 55).
    assert_close(f[2:4], [63.5, 41.5], 1e-12, "left upper arm centre")
    # Head centre: midpoint of neck (50, 25) and head (50, 5).
    assert_close(f[18:20], [50.0, 15.0], 1e-12, "head centre")
    # d[2,3]: left upper arm (63.5, 41.5) to right upper arm (36.5, 41.5) = 27.
    assert f[20] == pytest.approx(27.0)
    # d[2,6]: left upper arm centre to left lower arm centre (65.5, 67.5).
    assert f[22] == pytest.approx(np.hypot(2.0, 26.0))
    # d[8,9]: lower legs centres (59.5, 150) and (40.5, 150) = 19.
    assert f[25] == pytest.approx(19.0)


def test_feature_vector_batch_matches_single():
    rng = np.random.default_rng(1)
    batch = STANDING_2D + rng.normal(0, 2.0, size=(5, 14, 2))
    f = feature_vector(batch)
    assert f.shape == (5, 28)
    for i in range(5):
        assert_close(f[i], feature_vector(batch[i]), 1e-12)


def test_normalize_unit_box_keeps_aspect():
    n = normalize(STANDING_2D)
    assert np.nanmin(n[:, 1]) == pytest.approx(0.0) and np.nanmax(n[:, 1]) == pytest.approx(1.0)
    width = n[:, 0].max() - n[:, 0].min()
    assert width == pytest.approx((66 - 34) / 165)  # aspect kept: 32 px wide, 165 px tall
    assert (n[:, 0].max() + n[:, 0].min()) / 2 == pytest.approx(0.5)


@pytest.mark.parametrize("scale", [0.01, 1.0, 7.5])
@pytest.mark.parametrize("shift", [(0, 0), (-300.0, 1e4)])
def test_normalize_invariant_to_scale_and_translation(scale, shift):
    moved = STANDING_2D * scale + np.asarray(shift)
    assert_close(normalize(moved), normalize(STANDING_2D), 1e-9, "normalized pose")
    assert_close(feature_vector(normalize(moved)), feature_vector(normalize(STANDING_2D)), 1e-9)


def test_normalize_leaves_input_unmodified_and_keeps_nan():
    pose = STANDING_2D.copy()
    pose[kp("left_wrist")] = np.nan
    before = pose.copy()
    n = normalize(pose)
    np.testing.assert_array_equal(pose, before)
    assert np.isnan(n[kp("left_wrist")]).all()
    assert np.isfinite(np.delete(n, kp("left_wrist"), axis=0)).all()


def test_plausibility_filter():
    rng = np.random.default_rng(2)
    real = STANDING_2D + rng.normal(0, 1.5, size=(20, 14, 2))
    assert is_plausible(real).all()
    assert is_plausible(STANDING_2D) is True

    stretched = STANDING_2D.copy()
    stretched[kp("left_wrist")] = [400.0, 80.0]  # forearm 330 px long
    nan_pose = STANDING_2D.copy()
    nan_pose[kp("right_knee"), 1] = np.nan
    inf_pose = STANDING_2D.copy()
    inf_pose[kp("head"), 0] = np.inf
    collapsed = np.zeros((14, 2))
    mask = is_plausible(np.stack([STANDING_2D, stretched, nan_pose, inf_pose, collapsed]))
    assert mask.tolist() == [True, False, False, False, False]


def test_plausibility_sigma_is_in_normalized_units():
    # Torso centre to upper leg centre is the largest parent/child gap here.
    gap = np.linalg.norm(
        part_centres(normalize(STANDING_2D))[0] - part_centres(normalize(STANDING_2D))[3]
    )
    assert is_plausible(STANDING_2D, sigma=gap + 1e-6)
    assert not is_plausible(STANDING_2D, sigma=gap - 1e-6)
    assert is_plausible(STANDING_2D * 1000, sigma=gap + 1e-6)


def test_mirror_swaps_sides_and_is_an_involution():
    m = mirror(STANDING_2D, axis_x=50.0)
    # The mirrored left shoulder sits where the right shoulder was reflected.
    assert_close(m[kp("left_shoulder")], [100 - 38.0, 28.0], 1e-12)
    assert_close(mirror(m, axis_x=50.0), STANDING_2D, 1e-12)
    # This pose is symmetric about x = 50: mirroring it changes nothing.
    assert_close(m, STANDING_2D, 1e-12)


@pytest.mark.parametrize(
    "bad",
    [
        np.zeros((13, 2)),
        np.zeros((14, 3)),
        np.zeros((0, 14, 2)),
        np.zeros((2, 2, 14, 2)),
        np.zeros(28),
    ],
)
def test_bad_shapes_raise_value_error(bad):
    with pytest.raises(ValueError, match="shape|empty"):
        feature_vector(bad)
    with pytest.raises(ValueError):
        normalize(bad)


def test_collapsed_pose_cannot_be_normalized():
    with pytest.raises(InvalidKeypointsError, match="collapsed"):
        normalize(np.ones((14, 2)))
    with pytest.raises(InvalidKeypointsError, match="no finite"):
        normalize(np.full((14, 2), np.nan))


@pytest.mark.parametrize("sigma", [0.0, -1.0, np.nan])
def test_bad_sigma(sigma):
    with pytest.raises(ValueError, match="sigma"):
        is_plausible(STANDING_2D, sigma=sigma)
