"""Actuators on their own (humanoid_pose.robot.servos): targets to ``ctrl``, strengths, statics.

Known answers: a position servo's ``ctrl`` is its target (plus torque / kp), clipped to
its range; a dict of targets leaves every other joint at its neutral angle; the static
torques of a symmetric stance are symmetric, and nothing is fed forward without a
support.
"""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from humanoid_pose.robot.model import load_humanoid
from humanoid_pose.robot.servos import ServoDriver, actuator_strength, static_torques


@pytest.fixture(scope="module")
def h():
    return load_humanoid()


def test_a_target_vector_from_a_mapping_keeps_the_others_neutral(h):
    drive = ServoDriver(h)
    name = h.joint_names[3]
    vec = drive.vector({name: 0.3})
    neutral = h.joint_vector(h.model.qpos0)
    assert vec[3] == 0.3
    np.testing.assert_array_equal(np.delete(vec, 3), np.delete(neutral, 3))
    with pytest.raises(ValueError, match="shape"):
        drive.vector(np.zeros(2))


def test_position_servos_get_their_target_plus_torque_over_gain_clipped(h):
    drive = ServoDriver(h)
    m = h.model
    assert drive.position[drive.used].all()  # The built-in humanoid: position servos only.
    data = mujoco.MjData(m)
    target = np.clip(np.full(len(h.joint_names), 0.2), h.joint_ranges[:, 0], h.joint_ranges[:, 1])
    torque = np.full(len(h.joint_names), 5.0)
    drive.apply(data, target, torque)
    a = np.flatnonzero(drive.used)
    joint = drive.act_joint[a]
    kp = m.actuator_gainprm[a, 0]
    expected = target[joint] + torque[joint] / kp
    lo, hi = m.actuator_ctrlrange[a].T
    expected = np.where(m.actuator_ctrllimited[a].astype(bool), np.clip(expected, lo, hi), expected)
    np.testing.assert_allclose(data.ctrl[a], expected, atol=1e-12)


def test_actuator_strength_is_each_servo_s_force_range(h):
    strength = actuator_strength(h)
    m = h.model
    assert strength.shape == (len(h.joint_names),) and (strength > 0).all()
    for a in range(m.nu):
        j = list(h.joint_ids).index(int(m.actuator_trnid[a, 0]))
        if m.actuator_forcelimited[a]:
            gear = abs(float(m.actuator_gear[a, 0])) or 1.0
            assert strength[j] == pytest.approx(np.abs(m.actuator_forcerange[a]).max() * gear)


def test_standing_statics_are_symmetric_and_need_a_support(h):
    """tau = bias - J^T f on both feet: finite, none without a support, and the two
    knees of a symmetric stance need torques of one size (test_physics checks the
    torques against servos settled in that pose)."""
    qpos = h.place_on_floor(h.neutral_qpos(), support="both")
    tau = static_torques(h, qpos, ["left", "right"])
    assert tau.shape == (len(h.joint_names),) and np.isfinite(tau).all()
    assert np.allclose(static_torques(h, qpos, []), 0.0)  # No support: no feed-forward.
    # Standing symmetric: left and right legs need mirror torques of one size.
    legs = [i for i, n in enumerate(h.joint_names) if "knee" in n]
    assert len(legs) == 2
    # Measured -30.976 and +30.980 N m (mirror hinges: opposite signs); 1 % bound.
    assert abs(tau[legs]).min() > 10.0  # They carry the body: not a zero answer.
    assert abs(tau[legs[0]] + tau[legs[1]]) < 0.01 * abs(tau[legs]).max()
