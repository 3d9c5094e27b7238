"""Tests of humanoid_pose.physics: balance check, simulation, transitions."""

from __future__ import annotations

import dataclasses
import json

import mujoco
import numpy as np
import pytest

from humanoid_pose.catalog import posture_keypoints
from humanoid_pose.model import load_humanoid
from humanoid_pose.physics import (
    MAX_TILT,
    Trajectory,
    check_balance,
    simulate,
    simulate_transition,
    static_torques,
)
from humanoid_pose.retarget import direction_errors, solve_ik
from tests.utils import assert_close

UPRIGHT_POSTURES = ("standing", "t-pose", "arms raised", "squat", "warrior ii", "tree pose")


@pytest.fixture(scope="module")
def humanoid():
    return load_humanoid()


@pytest.fixture(scope="module")
def ik(humanoid):
    cache = {}

    def get(name):
        if name not in cache:
            cache[name] = solve_ik(posture_keypoints(name, humanoid), humanoid)
        return cache[name]

    return get


@pytest.mark.slow
@pytest.mark.parametrize("name", UPRIGHT_POSTURES)
def test_upright_for_five_seconds(humanoid, ik, name):
    report = check_balance(ik(name), humanoid, duration=5.0, repair=False)
    assert report.upright and report.fell_at is None, report.summary()
    assert report.duration == pytest.approx(5.0, abs=0.05)
    assert report.min_height_ratio >= 0.85 and report.max_tilt <= MAX_TILT
    assert report.max_root_drift < 0.05  # [m]
    assert max(report.foot_slip.values()) < 0.04  # [m]
    assert not report.non_foot_contacts
    assert not report.joint_limit_violations  # Beyond 2 deg of soft-limit penetration.
    assert report.com_margin_min > 0.0
    assert report.statically_stable and not report.repaired
    json.dumps(report.to_dict())


def _leaning_skeleton(humanoid, degrees):
    """Standing keypoints turned forward about the ankles: leaning far past the toes."""
    k = posture_keypoints("standing", humanoid)
    a = np.deg2rad(degrees)
    rot = np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])
    pivot = k[12]
    leaning = (k - pivot) @ rot.T + pivot
    leaning[[12, 13], 2] = k[[12, 13], 2]  # Feet stay put.
    return leaning


def test_unbalanced_pose_reported_falling(humanoid):
    # No CoM task: the IK keeps the lean, the feet flat, the CoM ~0.4 m past the ankles.
    result = solve_ik(_leaning_skeleton(humanoid, 25.0), humanoid, com_cost=0.0)
    assert result.com_margin < -0.1
    report = check_balance(result, humanoid, duration=3.0, repair=False)
    assert not report.upright
    assert report.fell_at is not None and report.fell_at < 3.0
    assert not report.statically_stable
    assert report.min_height_ratio < 0.85 or report.max_tilt > MAX_TILT
    assert json.loads(json.dumps(report.to_dict()))["upright"] is False


@pytest.mark.slow
def test_balance_repair_changes_pose_and_says_so(humanoid):
    result = solve_ik(_leaning_skeleton(humanoid, 12.0), humanoid, com_cost=0.0)
    assert result.com_margin < 0.0
    report = check_balance(result, humanoid, duration=3.0, repair=True)
    assert report.repair["attempted"] and report.repair["reason"] == "statically unstable"
    assert report.original is not None and report.original["upright"] is False
    assert report.repaired and report.upright
    assert report.repair["joint_changes_deg"]  # Some joints moved, in degrees.
    assert report.repair["com_margin_after"] > report.repair["com_margin_before"]
    assert report.ik is not result and report.com_margin_start > 0.0
    json.dumps(report.to_dict())


@pytest.mark.parametrize(("name", "feet"), [("tree pose", ("left",)), ("squat", ("left", "right"))])
def test_static_torques_match_settled_servos(humanoid, ik, name, feet):
    """Known answer: after settling without feed-forward, the servos' torques are the
    statics' torques (within 15 N m + 10 % of the largest) on the leg joints. With two
    feet down the split between the legs is indeterminate, so for the (symmetric)
    squat the left + right sum of each leg joint is compared."""
    result = ik(name)
    tau = static_torques(humanoid, result.qpos, feet)
    m = humanoid.model
    data = mujoco.MjData(m)
    data.qpos[:] = result.qpos
    act_q = [m.jnt_qposadr[m.actuator_trnid[a, 0]] for a in range(m.nu)]
    data.ctrl[:] = data.qpos[act_q]
    for _ in range(1000):  # 2 s.
        mujoco.mj_step(m, data)
    settled = {m.joint(m.actuator_trnid[a, 0]).name: data.actuator_force[a] for a in range(m.nu)}
    want = dict(zip(humanoid.joint_names, tau))
    tol = 15.0 + 0.1 * np.abs(tau).max()
    for joint in ("hip_x", "hip_y", "knee", "ankle_y"):
        names = [f"{f}_{joint}" for f in feet]
        assert abs(sum(want[n] for n in names) - sum(settled[n] for n in names)) < tol, joint
    assert abs(want[f"{feet[0]}_knee"]) + abs(want[f"{feet[0]}_hip_y"]) > 20.0  # Loaded.


def test_simulate_same_seed_same_trajectory(humanoid):
    start = humanoid.neutral_qpos()
    targets = {"left_shoulder_x": 1.0}
    a = simulate(humanoid, start, targets, 0.5, ctrl_noise=0.02, seed=7)
    b = simulate(humanoid, start, targets, 0.5, ctrl_noise=0.02, seed=7)
    c = simulate(humanoid, start, targets, 0.5, ctrl_noise=0.02, seed=8)
    assert np.array_equal(a.qpos, b.qpos)
    assert not np.array_equal(a.qpos, c.qpos)


def test_simulate_tracks_a_schedule(humanoid):
    start = humanoid.neutral_qpos()
    schedule = [(0.0, {}), (0.5, {"left_shoulder_x": 1.2, "right_elbow": 1.0})]
    traj = simulate(humanoid, start, schedule, 1.5, sample_hz=50)
    assert len(traj) == 76 and traj.fps == pytest.approx(50.0)
    assert traj.qpos.shape == (76, humanoid.model.nq)
    end = humanoid.joints_from_qpos(traj.qpos[-1])
    # Position servos hold the arm within 3 deg of its target under gravity.
    assert abs(end["left_shoulder_x"] - 1.2) < np.deg2rad(3.0)
    assert abs(end["right_elbow"] - 1.0) < np.deg2rad(3.0)
    assert traj.tilt.max() < np.deg2rad(5.0)
    assert np.all(traj.com_margin > 0.0)


def test_transition_into_pose(humanoid, ik):
    result = ik("squat")
    traj = simulate_transition(humanoid, result, transition=1.5, hold=1.0, settle=0.2)
    assert traj.time[-1] == pytest.approx(2.7, abs=0.04)
    assert traj.fps == pytest.approx(30.0, rel=0.02)
    assert_close(traj.qpos[0], humanoid.neutral_qpos(), 1e-12, "starts at the neutral stance")
    end = humanoid.joint_vector(traj.qpos[-1])
    want = np.array([result.joint_targets[n] for n in humanoid.joint_names])
    assert np.abs(end - want).max() < np.deg2rad(4.0)  # Reached and held.
    assert np.nanmin(traj.com_margin) > 0.0  # Never left its feet.


@pytest.mark.slow
@pytest.mark.parametrize("name", ["tree pose", "star"])
def test_transition_into_one_foot_and_wide_poses(humanoid, ik, name):
    result = ik(name)
    traj = simulate_transition(humanoid, result, transition=1.5, hold=1.0)
    # Tree pose: shift, lift, move (3 phases); star: from a wide stance (1 phase).
    phases = 3 if name == "tree pose" else 1
    assert traj.time[-1] == pytest.approx(0.3 + 1.5 * phases + 1.0, abs=0.04)
    ratio = traj.torso_height / traj.torso_height[0]
    assert ratio.min() > 0.85 and traj.tilt.max() < MAX_TILT  # Never fell.
    end = humanoid.keypoint_positions(traj.qpos[-1])
    err = direction_errors(end, humanoid.keypoint_positions(result.qpos))
    assert err.max() < np.deg2rad(20.0)  # In the pose at the end.
    if name == "star":  # Started with the feet already apart.
        k0 = humanoid.keypoint_positions(traj.qpos[0])
        assert abs(k0[12, 1] - k0[13, 1]) > 0.5


def test_motor_driven_model_runs():
    suite = load_humanoid("dm_suite")
    traj = simulate(suite, suite.neutral_qpos(), {}, 0.3)
    assert np.isfinite(traj.qpos).all() and len(traj) >= 9  # 0.3 s at ~30 Hz (5 ms steps).


def test_bad_inputs(humanoid, ik):
    start = humanoid.neutral_qpos()
    with pytest.raises(ValueError, match=r"start_qpos must be finite of shape \(32,\)"):
        simulate(humanoid, start[:5], {}, 1.0)
    with pytest.raises(ValueError, match="duration"):
        simulate(humanoid, start, {}, 0.0)
    with pytest.raises(ValueError, match="no floor"):
        bare = load_humanoid(scene=False)
        simulate(bare, bare.neutral_qpos(), {}, 0.1)
    with pytest.raises(ValueError, match="increase"):
        simulate(humanoid, start, [(1.0, {}), (0.5, {})], 1.0)
    with pytest.raises(KeyError, match="left_knee"):
        simulate(humanoid, start, {"knee": 0.1}, 0.1)
    with pytest.raises(ValueError, match="duration"):
        check_balance(ik("standing"), humanoid, duration=-1)
    with pytest.raises(ValueError, match="qpos must have shape"):
        Trajectory(np.zeros(3), np.zeros(3), np.zeros(3), np.zeros(3), np.zeros(3))


def test_joint_limit_violation_is_reported(humanoid, ik):
    """A start beyond a joint's range (knee hyperextended 15 deg, range -5..140) is
    reported with its excursion; the servos' ctrl range cannot pull it further."""
    base = ik("standing")
    qpos = np.array(base.qpos)
    knee = humanoid.joint_index("left_knee")
    qpos[humanoid.qpos_adr[knee]] = np.deg2rad(-20.0)
    bent = dataclasses.replace(base, qpos=qpos)
    report = check_balance(bent, humanoid, duration=0.5, repair=False)
    assert "left_knee" in report.joint_limit_violations
    assert report.joint_limit_violations["left_knee"] == pytest.approx(np.deg2rad(15.0), abs=0.02)
    assert set(report.joint_limit_violations) == {"left_knee"}


@pytest.mark.parametrize("module", ["model", "catalog", "retarget", "physics"])
def test_public_names_resolve(module):
    import importlib

    mod = importlib.import_module(f"humanoid_pose.{module}")
    for name in mod.__all__:
        assert hasattr(mod, name), f"humanoid_pose.{module}.__all__ lists missing {name!r}"
