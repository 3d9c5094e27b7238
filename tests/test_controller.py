"""The balance controller on its own (humanoid_pose.robot.controller), in a short loop.

Known answers: its feed-forward is the function it was given, called on the measured
state with the planted feet (here: both, standing); its servo targets never leave the
joint ranges; and closing the loop on a tree pose's settle and weight shift keeps the
centre of mass inside the support polygon and brings it over the stance foot, where
holding the first targets open-loop (the same servos, no feed-forward) leaves it
between the feet.
"""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from humanoid_pose.robot.catalog import posture_keypoints
from humanoid_pose.robot.controller import CONTROL_HZ, BalanceController
from humanoid_pose.robot.model import load_humanoid
from humanoid_pose.robot.motion import plan_motion
from humanoid_pose.robot.retarget import solve_ik
from humanoid_pose.robot.servos import ServoDriver, static_torques
from humanoid_pose.robot.support import signed_margin


@pytest.fixture(scope="module")
def tree():
    h = load_humanoid()
    ik = solve_ik(posture_keypoints("tree pose"), h)
    return h, plan_motion(h, ik, hold=0.5)


def _run(h, plan, controller, seconds: float):
    m = h.model
    data = mujoco.MjData(m)
    data.qpos[:] = plan.start_qpos
    mujoco.mj_forward(m, data)
    servo = ServoDriver(h)
    if controller is not None:
        controller.reset(data)
    every = int(round(1.0 / (CONTROL_HZ * m.opt.timestep)))
    start = h.joint_vector(plan.start_qpos)
    targets, margins, stance = [], [], []
    single = next((p for p in plan.phases if len(p.planted) == 1), None)
    for step in range(int(round(seconds / m.opt.timestep))):
        if step % every == 0:
            if controller is None:
                target, tau = start, None
            else:
                target, tau = controller(data)
                targets.append(target.copy())
        servo.apply(data, target, tau)
        mujoco.mj_step(m, data)
        if step % every == 0:
            # Against the feet the plan keeps on the floor in this phase.
            phase = next(p for p in plan.phases if data.time < p.end or p is plan.phases[-1])
            com = data.subtree_com[h.root_body_id][:2]
            margins.append(signed_margin(com, h.support_polygon(data.qpos, list(phase.planted))))
            if single is not None:  # Over the foot the body will stand on next.
                foot = h.support_polygon(data.qpos, list(single.planted))
                stance.append(signed_margin(com, foot))
    return np.asarray(targets), np.asarray(margins), np.asarray(stance)


def test_the_feed_forward_is_the_given_function_on_the_measured_state(tree):
    h, plan = tree
    calls = []

    def spy(humanoid, qpos, feet, **kwargs):
        calls.append((np.array(qpos), tuple(feet)))
        return static_torques(humanoid, qpos, feet, **kwargs)

    controller = BalanceController(h, plan, spy)
    data = mujoco.MjData(h.model)
    data.qpos[:] = plan.start_qpos
    mujoco.mj_forward(h.model, data)
    controller.reset(data)
    target, tau = controller(data)
    assert calls and set(calls[-1][1]) == {"left", "right"}  # Standing: both feet.
    np.testing.assert_allclose(calls[-1][0], data.qpos)
    np.testing.assert_allclose(tau, static_torques(h, data.qpos, calls[-1][1]), atol=1e-9)
    assert target.shape == (len(h.joint_names),)


def test_closed_loop_targets_stay_in_range_and_keep_the_com_over_the_feet(tree):
    h, plan = tree
    # Through the phases with both feet planted: the settle and the weight shift.
    seconds = next(p.start for p in plan.phases if len(p.planted) < 2)
    targets, margins, stance = _run(h, plan, BalanceController(h, plan, static_torques), seconds)
    lo, hi = h.joint_ranges[:, 0], h.joint_ranges[:, 1]
    assert ((targets >= lo - 1e-9) & (targets <= hi + 1e-9)).all()
    assert margins.min() > 0.0, margins.min()  # [m] inside the support polygon throughout.
    # The shift brought the CoM over the stance foot; held open-loop it stays between
    # the feet, outside that foot's polygon (measured +0.032 m and -0.042 m).
    _, _, still = _run(h, plan, None, seconds)
    assert stance[-1] > 0.0 > still[-1], (stance[-1], still[-1])
