"""Tests for humanoid_pose.lifting.views: one 3D pose from many member photos.

Ground truth: catalog postures of the humanoid seen by known scaled orthographic
cameras (azimuth within +-45 deg of the front, elevation -10 to +20 deg, upright),
every view normalized to the unit box as the clustering does.
"""

from __future__ import annotations

import numpy as np
import pytest

from humanoid_pose.catalog import posture_keypoints
from humanoid_pose.errors import InvalidKeypointsError
from humanoid_pose.lifting import (
    Pose3D,
    canonicalize,
    lift_views,
    mirror_3d,
    pa_mpjpe,
)
from humanoid_pose.lifting.camera import upright_rotation, view_angles
from humanoid_pose.skeleton import MIRROR_PERMUTATION, mirror, normalize
from tests.utils import kp


def _views(pose, n, rng, spread=45.0, noise=0.0):
    """(n, 14, 2) box-normalized views of a body-frame pose, with their angles."""
    az = rng.uniform(-spread, spread, n)
    el = rng.uniform(-10.0, 20.0, n)
    out = []
    for a, e in zip(az, el):
        uv = pose @ upright_rotation(a, e)[:2].T
        out.append(uv + rng.normal(0.0, noise * np.ptp(uv, axis=0).max(), uv.shape))
    return normalize(np.array(out)), az, el


@pytest.fixture(scope="module")
def tree():
    return canonicalize(posture_keypoints("tree pose"))[0]


@pytest.fixture(scope="module")
def exact_tree(tree):
    rng = np.random.default_rng(0)
    u, az, el = _views(tree, 12, rng)
    return u, az, el, lift_views(u, noise=0.0)


@pytest.mark.parametrize("posture", ["tree pose", "lunge"])
def test_exact_views_recover_the_pose(posture, exact_tree):
    # Measured 0.2 mm (tree) and 0.1 mm (lunge); the bound leaves room for the solver.
    if posture == "tree pose":
        gt, res = canonicalize(posture_keypoints(posture))[0], exact_tree[3]
    else:
        gt = canonicalize(posture_keypoints(posture))[0]
        res = lift_views(_views(gt, 12, np.random.default_rng(1))[0], noise=0.0)
    assert isinstance(res, Pose3D) and res.method == "views"
    assert pa_mpjpe(res.keypoints, gt) < 0.005
    # The depth reflection is the rival candidate, and it is far worse.
    assert len(res.candidates) == 2 and res.candidates[0].score < res.candidates[1].score
    assert pa_mpjpe(res.candidates[1].keypoints, gt) > 0.05


def test_planar_posture_is_recovered_within_its_ambiguity():
    # A standing body is nearly planar: views that turn about the vertical leave its
    # width against their obliqueness to the priors. Measured 5.0 mm; flat guess 12.6.
    gt = canonicalize(posture_keypoints("standing"))[0]
    res = lift_views(_views(gt, 12, np.random.default_rng(2))[0], noise=0.0)
    assert pa_mpjpe(res.keypoints, gt) < 0.010


def test_member_cameras_are_where_the_photos_were_taken(exact_tree):
    u, az, el, res = exact_tree
    m = res.members
    assert len(m) == len(u) and m.inlier.all() and not m.swapped.any()
    assert np.abs(m.azimuth - az).max() < 2.0, (m.azimuth - az).round(1)
    assert np.abs(m.elevation - el).max() < 2.0, (m.elevation - el).round(1)
    # Each member camera reprojects the pose onto its member.
    for i, cam in enumerate(m.cameras):
        assert np.abs(cam.project(res.keypoints) - u[i]).max() < 2e-3
    assert res.reprojection_error_normalized < 1e-3


def test_result_does_not_depend_on_member_order(exact_tree):
    u, _, _, res = exact_tree
    order = np.random.default_rng(5).permutation(len(u))
    again = lift_views(u[order], noise=0.0)
    assert np.abs(again.keypoints - res.keypoints).max() < 1e-3
    assert np.abs(again.members.azimuth - res.members.azimuth[order]).max() < 0.1


def test_mirrored_members_give_the_mirrored_pose(exact_tree):
    u, az, _, res = exact_tree
    mirrored = lift_views(mirror(u, axis_x=0.5), noise=0.0)
    assert np.abs(mirrored.keypoints - mirror_3d(res.keypoints)).max() < 5e-3
    assert np.abs(mirrored.members.azimuth + res.members.azimuth).max() < 1.0


def test_another_posture_is_flagged_not_averaged_in(tree):
    rng = np.random.default_rng(3)
    u, _, _ = _views(tree, 16, rng, noise=0.01)
    squat = canonicalize(posture_keypoints("squat"))[0]
    others, _, _ = _views(squat, 2, rng, noise=0.01)
    res = lift_views(np.concatenate([u, others]), noise=0.01)
    assert not res.members.inlier[-2:].any()
    assert res.members.inlier[:-2].mean() >= 0.9
    assert res.members.weight[-2:].max() < 0.2 * res.members.weight[:-2].min()
    # Measured 9 mm; with the two squats averaged in, the approximate pose is off.
    assert pa_mpjpe(res.keypoints, tree) < 0.02


def test_swapped_labels_are_swapped_back(tree):
    rng = np.random.default_rng(4)
    u, _, _ = _views(tree, 14, rng, noise=0.005)
    u[3] = u[3][MIRROR_PERMUTATION]  # The detector called the left side right.
    res = lift_views(u, noise=0.005)
    assert res.members.swapped[3] and res.members.inlier[3]
    assert res.members.swapped.sum() == 1
    assert pa_mpjpe(res.keypoints, tree) < 0.015


def test_missing_keypoints_are_skipped(tree):
    rng = np.random.default_rng(6)
    u, _, _ = _views(tree, 12, rng, noise=0.005)
    u[0, kp("left_wrist")] = np.nan
    u[1, [kp("head"), kp("right_ankle")]] = np.nan
    u[2, :8] = np.nan  # Six left: too few, skipped.
    res = lift_views(u, noise=0.005)
    assert res.members.cameras[2] is None and not res.members.inlier[2]
    assert np.isnan(res.members.azimuth[2])
    assert res.members.inlier[[0, 1]].all()
    assert pa_mpjpe(res.keypoints, tree) < 0.015


def test_input_is_left_unmodified(exact_tree):
    u = exact_tree[0][:4].copy()
    before = u.copy()
    lift_views(u, noise=0.0)
    np.testing.assert_array_equal(u, before)


@pytest.mark.parametrize(
    "poses",
    [
        np.zeros((3, 14, 3)),  # wrong shape
        np.zeros((14, 2)),  # one pose, not a stack
        np.full((3, 14, 2), np.nan),  # nothing visible
    ],
)
def test_bad_shapes_are_clear_errors(poses):
    with pytest.raises(InvalidKeypointsError):
        lift_views(poses)


def test_fewer_than_two_usable_members_is_a_clear_error(exact_tree):
    u = exact_tree[0][:3].copy()
    u[1:, :10] = np.nan
    with pytest.raises(InvalidKeypointsError, match="at least 2 usable members"):
        lift_views(u)
    inf = exact_tree[0][:3].copy()
    inf[0, 0, 0] = np.inf
    with pytest.raises(InvalidKeypointsError, match="infinite"):
        lift_views(inf)


def test_bad_arguments(exact_tree):
    u = exact_tree[0][:4]
    with pytest.raises(ValueError, match="weights"):
        lift_views(u, weights=[1.0, -1.0, 1.0, 1.0])
    with pytest.raises(ValueError, match="noise"):
        lift_views(u, noise=float("nan"))
    with pytest.raises(ValueError, match="perspective"):
        lift_views(u, camera="perspective")


def test_pixel_members_give_the_same_pose_and_pinhole_cameras(exact_tree):
    u, _, _, res = exact_tree
    # The members as 800 px tall people at different places of 1920 x 1080 photos.
    offsets = np.random.default_rng(7).uniform(200.0, 900.0, (len(u), 1, 2))
    px = u * 800.0 + offsets
    got = lift_views(px, noise=0.0, image_size=(1920, 1080))
    assert np.abs(got.keypoints - res.keypoints).max() < 1e-3  # Each member is normalized.
    cams = got.members.cameras
    assert all(c.model == "perspective" and c.focal_length == 0.8 * 1920 for c in cams)
    # Pinhole cameras fitted to views made without perspective: an 800 px tall body
    # about 3.5 m from a 1536 px lens is off by up to 17 px (measured); < 3 %.
    for i, cam in enumerate(cams):
        assert np.abs(cam.project(got.keypoints) - px[i]).max() < 25.0
    assert got.reprojection_error < 1.0  # [px]: the shape's fit, in the input's units.


@pytest.mark.parametrize("az, el", [(0.0, 0.0), (30.0, 10.0), (-120.0, -5.0), (179.0, 45.0)])
def test_upright_camera_angles_round_trip(az, el):
    rot = upright_rotation(az, el)
    np.testing.assert_allclose(rot @ rot.T, np.eye(3), atol=1e-12)
    assert abs(rot[0, 2]) < 1e-12  # Level: the image x axis is horizontal.
    got = view_angles(rot)
    assert got[0] == pytest.approx(az) and got[1] == pytest.approx(el)
    # A frontal camera sees the body's left (+y) on the image's right (+x).
    if az == 0.0:
        assert (rot @ [0.0, 1.0, 0.0])[0] > 0.99
