"""Tests of humanoid_pose.robot.retarget: mink IK from 3D keypoints."""

from __future__ import annotations

import json

import numpy as np
import pytest

from humanoid_pose.errors import InvalidKeypointsError, UnknownNameError
from humanoid_pose.robot.catalog import CATALOG, posture_keypoints, posture_support
from humanoid_pose.robot.model import load_humanoid
from humanoid_pose.robot.retarget import (
    BONES,
    bone_directions,
    detect_support,
    direction_errors,
    facing_rotation,
    retarget_keypoints,
    solve_ik,
)
from humanoid_pose.robot.support import signed_margin
from tests.utils import assert_close, kp

# Round-trip tolerances on the bone direction error. Warrior II is the hardest: its
# front knee sits near the ankle's inversion limit with both soles flat, and the
# posture regulariser pulls it a few degrees off. Per posture (worst bone, mean)
# [deg], measured (mirror images alike) plus about a half: warrior II 9.8 / 2.8, squat
# 2.6 / 0.8, tree pose 1.4 / 0.5, sitting 1.0 / 0.3, lunge 0.6 / 0.15, the rest below
# 0.1 / 0.05. One tolerance for all, set by warrior II, would let a regression of any
# other posture pass.
ROUND_TRIP_DEG = {
    "standing": (0.5, 0.2),
    "tree pose": (2.0, 0.8),
    "warrior ii": (12.0, 3.5),
    "t-pose": (0.5, 0.2),
    "arms raised": (0.5, 0.2),
    "squat": (3.5, 1.2),
    "lunge": (1.0, 0.4),
    "sitting": (1.5, 0.5),
    "star": (0.5, 0.2),
    # Floor postures rest on the parts their support names (floor.rest_on_floor): the
    # whole body turns until they touch, so its bones turn with it, most for a body
    # on its knees (measured 5.7 / 3.2, 0.3 / 0.1, 12.0 / 8.3, 11.5 / 4.2, 1.6 / 1.1,
    # x 1.5).
    "downward dog": (8.5, 4.8),
    "plank": (0.5, 0.2),
    "kneeling": (18.0, 12.5),
    "child's pose": (17.3, 6.3),
    "lying on the back": (2.4, 1.7),
}
# Warrior II's excess is all in its bent leg: thigh 9.8 deg, shin 8.1 deg (its knee over
# the ankle at the ankle's inversion limit with both soles flat); every other bone is
# within 5.6 deg (the pelvis). Asserted, so an error that moves elsewhere is seen.
WARRIOR_II_OTHER_BONES_DEG = 6.5
# Noisy keypoints (every bone turned 4 deg, seed 0) and other proportions (bones
# scaled 0.85-1.15, seed 0), per posture (worst bone, mean) [deg], measured x 1.5:
# noisy tree pose 10.3 / 3.6, warrior II 9.7 / 4.4, squat 6.4 / 2.3, arms raised
# 4.9 / 2.0; scaled standing 0.5 / 0.2, tree pose 0.8 / 0.5, lunge 1.0 / 0.4, star
# 1.0 / 0.3. (Before: 16 / 5 and 12 / 3 for all.)
NOISY_DEG = {
    "tree pose": (15.5, 5.4),
    "warrior ii": (14.6, 6.6),
    "squat": (9.6, 3.5),
    "arms raised": (7.3, 3.0),
}
SCALED_DEG = {
    "standing": (0.8, 0.35),
    "tree pose": (1.3, 0.8),
    "lunge": (1.5, 0.6),
    "star": (1.6, 0.5),
}
LIMIT_TOL = 1e-6  # Joint-limit slack [rad].


@pytest.fixture(scope="module")
def humanoid():
    return load_humanoid()


def _cases():
    for name, p in CATALOG.items():
        yield name, False
        if p.mirrorable:
            yield name, True


def _within_limits(h, result):
    v = np.array([result.joint_targets[n] for n in h.joint_names])
    lo, hi = h.joint_ranges.T
    return bool(np.all(v >= lo - LIMIT_TOL) and np.all(v <= hi + LIMIT_TOL))


def _rotate_bones(keypoints, rng, angle_deg=None, scales=None):
    """Rebuild a skeleton bone by bone, turning each direction and scaling each length."""
    dirs, lengths = bone_directions(keypoints)
    pts = np.zeros((15, 3))
    pts[-1] = 0.5 * (keypoints[8] + keypoints[9])
    for k, (p, c) in enumerate(BONES):
        d = dirs[k]
        if angle_deg is not None:
            axis = np.cross(d, rng.normal(size=3))
            axis /= np.linalg.norm(axis)
            a = np.deg2rad(angle_deg)
            d = d * np.cos(a) + np.cross(axis, d) * np.sin(a)
        length = lengths[k] * (scales[k] if scales is not None else 1.0)
        pts[c] = pts[p] + length * d
    return pts[:14]


@pytest.mark.parametrize(("name", "mirrored"), list(_cases()))
def test_round_trip_catalog(humanoid, name, mirrored):
    keypoints = posture_keypoints(name, humanoid, mirrored=mirrored)
    result = solve_ik(keypoints, humanoid)
    assert result.support_mode == posture_support(name, mirrored=mirrored)
    worst, mean = np.deg2rad(ROUND_TRIP_DEG[name])
    assert result.max_direction_error <= worst, np.rad2deg(result.direction_error)
    assert result.direction_error.mean() <= mean
    assert _within_limits(humanoid, result)
    assert result.converged
    if name == "warrior ii":
        bent = "right" if mirrored else "left"
        leg = {(kp(f"{bent}_hip"), kp(f"{bent}_knee")), (kp(f"{bent}_knee"), kp(f"{bent}_ankle"))}
        others = [e for bone, e in zip(BONES, result.direction_error) if bone not in leg]
        assert np.rad2deg(max(others)) <= WARRIOR_II_OTHER_BONES_DEG, np.rad2deg(others)
    if result.support:
        # Support soles flat on the floor (1 mm), the CoM inside the support polygon.
        for foot in result.support:
            z = humanoid.sole_points(result.qpos, (foot,))[:, 2]
            assert_close(z, np.zeros_like(z), 1e-3, f"{foot} sole")
        assert result.com_margin > 0.01


@pytest.mark.parametrize("name", ["tree pose", "warrior ii", "squat", "arms raised"])
def test_noisy_keypoints(humanoid, name, rng):
    clean = posture_keypoints(name, humanoid)
    noisy = _rotate_bones(clean, rng, angle_deg=4.0)
    result = solve_ik(noisy, humanoid)
    # Every bone is turned by 4 deg: the solution follows the noisy input nearly as
    # well as a clean one, and stays near the clean skeleton on average.
    worst, mean = np.deg2rad(NOISY_DEG[name])
    assert result.max_direction_error <= worst, np.rad2deg(result.direction_error)
    assert result.direction_error.mean() <= mean
    to_clean = direction_errors(result.keypoints, clean @ result.facing.T)  # Same frame.
    noise = direction_errors(noisy @ result.facing.T, clean)  # About 4 deg per bone.
    assert np.median(noise) == pytest.approx(np.deg2rad(4.0), abs=np.deg2rad(1.0))
    assert np.mean(to_clean) <= np.deg2rad(8.0)
    assert _within_limits(humanoid, result)


@pytest.mark.parametrize("name", ["standing", "tree pose", "lunge", "star"])
def test_differently_proportioned_skeleton(humanoid, name, rng):
    clean = posture_keypoints(name, humanoid)
    scaled = _rotate_bones(clean, rng, scales=rng.uniform(0.85, 1.15, size=14))
    result = solve_ik(scaled, humanoid)
    # Retargeting keeps directions, not lengths: bone directions as in the round trip.
    worst, mean = np.deg2rad(SCALED_DEG[name])
    assert result.max_direction_error <= worst, np.rad2deg(result.direction_error)
    assert result.direction_error.mean() <= mean
    assert result.support_mode == CATALOG[name].support
    assert _within_limits(humanoid, result)


def test_any_frame_scale_and_yaw(humanoid, rng):
    """A rotated (camera frame, y down), scaled, shifted skeleton gives the same solution."""
    k = posture_keypoints("tree pose", humanoid)
    base = solve_ik(k, humanoid)
    yaw = 1.1
    rz = np.array([[np.cos(yaw), -np.sin(yaw), 0], [np.sin(yaw), np.cos(yaw), 0], [0, 0, 1]])
    to_camera = np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]])  # z up -> y down.
    moved = (k @ rz.T) @ to_camera.T * 37.0 + [5.0, -2.0, 300.0]
    result = solve_ik(moved, humanoid, up=to_camera @ [0, 0, 1])
    assert result.scale == pytest.approx(base.scale / 37.0, rel=1e-9)
    assert_close(result.direction_error, base.direction_error, 1e-3, "direction error")
    assert_close(result.qpos[7:], base.qpos[7:], 1e-3, "joint angles")
    assert_close(result.facing @ (to_camera @ rz), np.eye(3), 1e-9, "facing")


def test_deterministic(humanoid):
    k = posture_keypoints("warrior ii", humanoid)
    a, b = solve_ik(k, humanoid), solve_ik(k, humanoid)
    assert np.array_equal(a.qpos, b.qpos)
    assert a.iterations == b.iterations


def test_explicit_support_and_result_serialises(humanoid):
    k = posture_keypoints("standing", humanoid)
    result = solve_ik(k, humanoid, support=["left"])
    assert result.support == ("left",) and result.support_mode == "left"
    # Standing on the left foot pulls the CoM over it (target margin 2 cm; the
    # keypoint tasks pull back a little).
    assert result.com_margin >= 0.01
    payload = json.loads(json.dumps(result.to_dict()))
    assert payload["support"] == ["left"]
    assert set(payload["joint_targets"]) == set(humanoid.joint_names)
    with pytest.raises(ValueError, match="shape"):
        result.__class__(**{**result.__dict__, "direction_error": np.zeros(3)})


def test_detect_support_and_facing(humanoid):
    k = posture_keypoints("tree pose", humanoid, mirrored=True)
    rot = facing_rotation(k)
    assert_close(rot, np.eye(3), 1e-9, "upright skeleton facing +x")
    targets, scale = retarget_keypoints(k, humanoid, rot)
    assert scale == pytest.approx(1.0)
    assert detect_support(targets) == "right"
    sit, _ = retarget_keypoints(posture_keypoints("sitting", humanoid), humanoid, rot)
    assert detect_support(sit) == "seated"


def test_signed_margin_known_answers():
    square = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
    assert signed_margin([0.5, 0.5], square) == pytest.approx(0.5)
    assert signed_margin([0.9, 0.5], square) == pytest.approx(0.1)
    assert signed_margin([1.5, 0.5], square) == pytest.approx(-0.5)
    assert signed_margin([2.0, 2.0], square) == pytest.approx(-np.sqrt(2))
    assert signed_margin([0.5, 0.0], square[:2]) == pytest.approx(0.0)
    assert signed_margin([0.5, 1.0], square[:2]) == pytest.approx(-1.0)


def test_cmu_model_round_trip(humanoid):
    cmu = load_humanoid("cmu")
    for name in ("standing", "squat"):
        result = solve_ik(posture_keypoints(name, humanoid), cmu)
        # Our skeleton retargeted onto the CMU body's own proportions (5 deg).
        assert result.max_direction_error < np.deg2rad(5.0), name
        assert result.support == ("left", "right")


def test_other_model(humanoid):
    suite = load_humanoid("dm_suite")
    result = solve_ik(posture_keypoints("t-pose", humanoid), suite)
    assert result.model_name == "dm_suite"
    assert set(result.joint_targets) == set(suite.joint_names)
    assert np.isfinite(result.qpos).all()
    # The suite humanoid's arms cannot reach straight out; legs and torso can.
    legs = [10, 11, 12, 13]
    assert result.direction_error[legs].max() < np.deg2rad(10.0)


def test_bad_inputs(humanoid):
    k = posture_keypoints("standing", humanoid)
    with pytest.raises(InvalidKeypointsError, match=r"shape \(14, 3\)"):
        solve_ik(k[:, :2], humanoid)
    nan = k.copy()
    nan[6] = np.nan
    with pytest.raises(InvalidKeypointsError, match="left_wrist"):
        solve_ik(nan, humanoid)
    with pytest.raises(InvalidKeypointsError, match="degenerate"):
        solve_ik(np.zeros((14, 3)), humanoid)
    collapsed = k.copy()
    collapsed[4] = collapsed[2]  # Left elbow on the left shoulder: zero-length bone.
    with pytest.raises(InvalidKeypointsError, match="left_shoulder->left_elbow"):
        solve_ik(collapsed, humanoid)
    with pytest.raises(UnknownNameError, match="seated"):
        solve_ik(k, humanoid, support="hands")
    with pytest.raises(ValueError, match="up"):
        solve_ik(k, humanoid, up=(0, 0, 0))
    with pytest.raises(ValueError, match="max_iters"):
        solve_ik(k, humanoid, max_iters=0)
    with pytest.raises(ValueError, match="initial_qpos"):
        solve_ik(k, humanoid, initial_qpos=np.zeros(5))
    before = k.copy()
    solve_ik(k, humanoid, max_iters=5)
    assert np.array_equal(before, k)  # Input left unmodified.
