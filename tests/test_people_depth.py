"""Tests for humanoid_pose.lifting.people: depth from people where the views do not decide it."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from humanoid_pose.lifting import (
    depth_from_people,
    lift_views,
    members_world,
    pa_mpjpe,
    view_spread,
)
from humanoid_pose.lifting.people import world_median
from humanoid_pose.robot.catalog import posture_keypoints
from humanoid_pose.skeleton import MIRROR_PERMUTATION, mirror


def _rz(deg: float) -> np.ndarray:
    a = np.radians(deg)
    return np.array([[np.cos(a), -np.sin(a), 0.0], [np.sin(a), np.cos(a), 0.0], [0, 0, 1.0]])


def _members(truth: np.ndarray, azimuths: np.ndarray, rng, world_noise: float = 0.01):
    """Orthographic 2D views [px] and viewer-aligned world keypoints [m] of ``truth``.

    The viewer-aligned frame (x towards the camera, y image right, z up) of a
    camera at azimuth ``a`` around the body is the body frame turned by -a.
    """
    body = truth - 0.5 * (truth[8] + truth[9])
    views, world = [], []
    for a in azimuths:
        v = body @ _rz(-a).T
        views.append(np.column_stack([v[:, 1], -v[:, 2]]) * 300.0 + 500.0)
        world.append(v + rng.normal(scale=world_noise, size=v.shape))
    views = np.asarray(views) + rng.normal(scale=1.0, size=(len(azimuths), 14, 2))
    return views, np.asarray(world)


def test_view_spread():
    assert view_spread([0.0, 1.0, -1.0]) == pytest.approx(1.6, abs=0.01)
    # Around +-180: the circular median, not the linear one.
    assert view_spread([179.0, -179.0, 178.0, -178.0]) < 5.0
    assert view_spread([np.nan, 3.0]) == 0.0
    assert view_spread(np.linspace(-60, 60, 41)) == pytest.approx(96.0, abs=0.5)


def test_members_world_mirrors_and_relabels():
    rng = np.random.default_rng(0)
    w = rng.normal(size=(3, 14, 3))
    out = members_world(w, mirrored=[True, False, False], swapped=[False, True, True])
    expected_mirror = w[0][MIRROR_PERMUTATION] * np.array([1.0, -1.0, 1.0])
    np.testing.assert_allclose(out[0], expected_mirror)
    np.testing.assert_allclose(out[1], w[1][MIRROR_PERMUTATION])
    # Mirroring the 3D world keypoints is the 3D mirror of the skeleton (y -> -y).
    np.testing.assert_allclose(out[0][:, [1, 0, 2]], mirror(w[0][:, [1, 0, 2]]))
    with pytest.raises(ValueError, match="bool"):
        members_world(w, mirrored=[True])


def test_world_median_is_rigidly_invariant():
    rng = np.random.default_rng(1)
    truth = posture_keypoints("tree pose")
    members = np.stack([truth @ _rz(a).T + rng.normal(size=3) for a in (-30, 0, 20, 45)])
    members[2, 5] = np.nan  # A missing landmark does not stop the alignment.
    med = world_median(members)
    assert pa_mpjpe(med, truth) < 1e-6


@pytest.fixture(scope="module")
def frontal_tree():
    rng = np.random.default_rng(2)
    truth = posture_keypoints("tree pose")
    azimuths = rng.uniform(-5.0, 5.0, 12)
    views, world = _members(truth, azimuths, rng)
    pose = lift_views(views, noise=0.01)
    return truth, views, world, pose


def test_frontal_views_take_depth_from_people(frontal_tree):
    """Frontal members (+-5 deg): people's depth (their world keypoints, 1 cm noise)
    recovers the tree pose; the approximate pose gives the image plane."""
    truth, views, world, pose = frontal_tree
    approx = np.median(views, axis=0)
    out = depth_from_people(pose, approx, world)
    assert out.depth_source == ("people",) * 14
    assert pa_mpjpe(out.keypoints, truth) < 0.015  # [m]
    # The camera was refitted: it reprojects the result onto the approximate pose.
    assert out.reprojection_error < 3.0  # [px]
    assert out.candidates[0].keypoints is out.keypoints or np.allclose(
        out.candidates[0].keypoints, out.keypoints
    )


def test_depth_from_people_is_mirror_consistent(frontal_tree):
    """Mirrored members with mirrored world keypoints give the mirrored pose."""
    truth, views, world, pose = frontal_tree
    m_views = mirror(views, axis_x=500.0)
    m_world = members_world(world, mirrored=np.ones(len(world), dtype=bool))
    out = depth_from_people(pose, np.median(m_views, axis=0), m_world)
    mirrored_truth = truth[MIRROR_PERMUTATION] * np.array([1.0, -1.0, 1.0])
    assert pa_mpjpe(out.keypoints, mirrored_truth) < 0.015


def test_depth_from_views_or_prior_leaves_the_pose(frontal_tree):
    truth, views, world, pose = frontal_tree
    approx = np.median(views, axis=0)
    no_world = depth_from_people(pose, approx, None)
    assert no_world.depth_source == ("prior",) * 14
    np.testing.assert_array_equal(no_world.keypoints, pose.keypoints)
    # Views that spread over 30 deg or more decide depth themselves.
    wide = dataclasses.replace(
        pose.members, azimuth=np.linspace(-40, 40, len(pose.members.azimuth))
    )
    decided = depth_from_people(dataclasses.replace(pose, members=wide), approx, world)
    assert decided.depth_source == ("views",) * 14
    np.testing.assert_array_equal(decided.keypoints, pose.keypoints)
    # A keypoint no member's landmarks had keeps the lift's depth and says so.
    holed = world.copy()
    holed[:, 13] = np.nan
    out = depth_from_people(pose, approx, holed)
    assert out.depth_source[13] == "prior" and out.depth_source[:13] == ("people",) * 13
    with pytest.raises(ValueError, match="depth_source"):
        dataclasses.replace(pose, depth_source=("nowhere",) * 14)
