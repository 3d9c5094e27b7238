"""Balance controller: whole-body differential IK on the measured floating base.

At a fixed control rate the controller reads the simulated state and solves one
mink IK step (solver daqp) for the joint servo targets:

* the configuration is the *measured* free root (position and orientation of the
  pelvis, as the simulation has it) with the joints at the controller's own
  commanded angles, so a body that tips, sways or slips is seen as it is and the
  tasks below correct it (an ankle and hip strategy emerges from them);
* a ``ComTask`` pulls the centre of mass towards the plan's CoM, interpolated
  over the phase: over the stance foot before a foot leaves the floor, between
  the feet after a step;
* a ``FrameTask`` on each planted foot holds it flat and still where it landed;
  the swing foot follows a path that lifts it ``clearance`` above the floor
  before it moves sideways and sets it down at the end;
* a ``FrameTask`` on the root orientation and a ``PostureTask`` move the body
  through the plan's keyframes (smooth steps);
* ``ConfigurationLimit`` keeps every commanded joint inside its range.

The servos track the commanded angles, with a gravity and ground-reaction
feed-forward (:func:`humanoid_pose.physics.static_torques` on the commanded
configuration) so that a loaded joint does not first sag into its servo error.
"""

from __future__ import annotations

from collections.abc import Callable

import mink
import mujoco
import numpy as np

from humanoid_pose.model import Humanoid
from humanoid_pose.motion import MotionPlan, Phase, smoothstep

__all__ = ["BalanceController", "CONTROL_HZ"]

CONTROL_HZ = 50.0  # IK solves per simulated second.
_COM_COST = np.array([40.0, 40.0, 2.0])  # CoM task weights (x, y, z).
_COM_GAIN = 0.5  # Share of the CoM error corrected per control step.
_FOOT_POSITION_COST = 100.0  # Planted feet stay where they landed.
_FOOT_ORIENTATION_COST = 50.0  # Planted soles stay flat.
_SWING_POSITION_COST = 20.0  # The swing foot follows its path.
_SWING_ORIENTATION_COST = 5.0
_ROOT_ORIENTATION_COST = 2.0  # The pelvis turns through the keyframes' orientations.
_POSTURE_COST = 1.0  # Joints move through the keyframes.
_DAMPING = 1e-3  # Levenberg-Marquardt damping of the IK QP.
_COM_VELOCITY_GAIN = 0.15  # CoM target moved against the measured CoM velocity by this [s].


def _slerp(q0: np.ndarray, q1: np.ndarray, s: float) -> np.ndarray:
    q0 = q0 / np.linalg.norm(q0)
    q1 = q1 / np.linalg.norm(q1)
    if q0 @ q1 < 0:
        q1 = -q1
    dot = float(np.clip(q0 @ q1, -1.0, 1.0))
    if dot > 0.9995:
        q = q0 + s * (q1 - q0)
        return q / np.linalg.norm(q)
    theta = np.arccos(dot)
    return (np.sin((1 - s) * theta) * q0 + np.sin(s * theta) * q1) / np.sin(theta)


class BalanceController:
    """Closed-loop tracking of a :class:`~humanoid_pose.motion.MotionPlan`.

    Call :meth:`reset` once with the initial state, then :meth:`__call__` every
    control period; it returns the joint servo targets and feed-forward torques.

    Args:
        humanoid: The humanoid the plan was made for.
        plan: The motion to track.
        feedforward: ``(humanoid, qpos, feet) -> (J,) torques [N m]``; see
            :func:`humanoid_pose.physics.static_torques`.
        com_cost: Weights of the CoM task (x, y, z); raise them to repair balance.
    """

    def __init__(
        self,
        humanoid: Humanoid,
        plan: MotionPlan,
        feedforward: Callable[[Humanoid, np.ndarray, tuple[str, ...]], np.ndarray],
        *,
        com_cost: np.ndarray | float = _COM_COST,
    ) -> None:
        h = humanoid
        m = h.model
        self.h = h
        self.plan = plan
        self.dt = 1.0 / CONTROL_HZ
        self._feedforward = feedforward
        self.configuration = mink.Configuration(m, plan.start_qpos.copy())
        self.q_cmd = h.joint_vector(plan.start_qpos).copy()
        self.com_task = mink.ComTask(cost=np.broadcast_to(com_cost, (3,)).astype(float))
        self.com_task.gain = _COM_GAIN
        self.posture_task = mink.PostureTask(m, cost=_POSTURE_COST)
        self.root_task = mink.FrameTask(
            h.root_body, "body", position_cost=0.0, orientation_cost=_ROOT_ORIENTATION_COST
        )
        self.foot_tasks = {
            f: mink.FrameTask(h.feet[f].body, "body", position_cost=0.0, orientation_cost=0.0)
            for f in ("left", "right")
        }
        self.limits = [mink.ConfigurationLimit(m)]
        rest = mujoco.MjData(m)
        rest.qpos[:] = h.neutral_qpos()
        mujoco.mj_kinematics(m, rest)
        self._foot_body = {f: m.body(h.feet[f].body).id for f in self.foot_tasks}
        self._foot_rest = {f: rest.xmat[b].reshape(3, 3).copy() for f, b in self._foot_body.items()}
        self._planted: dict[str, mink.SE3] = {}
        self._phase = -1
        self._phase_com0 = np.asarray(h.com(plan.start_qpos), dtype=float)
        a = h.root_qpos_adr
        self._root_adr = slice(a, a + 7)
        self.tau = np.zeros(len(h.joint_names))
        self._root_body = m.body(h.root_body).id
        self._com_prev: np.ndarray | None = None

    # ------------------------------------------------------------ helpers
    def _flat_pose(self, data: mujoco.MjData, foot: str) -> mink.SE3:
        """The foot's measured pose with its sole levelled (rest orientation, own yaw)."""
        b = self._foot_body[foot]
        rot = data.xmat[b].reshape(3, 3)
        rest = self._foot_rest[foot]
        rel = rot @ rest.T
        yaw = np.arctan2(rel[1, 0], rel[0, 0])
        c, s = np.cos(yaw), np.sin(yaw)
        flat = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]) @ rest
        return mink.SE3.from_rotation_and_translation(mink.SO3.from_matrix(flat), data.xpos[b])

    def _enter_phase(self, k: int, data: mujoco.MjData) -> None:
        ph = self.plan.phases[k]
        planted = {}
        for f in ph.planted:
            # A foot already down keeps its anchor; one that just landed is anchored
            # where it touched the floor, not where the plan wanted it.
            planted[f] = self._planted.get(f) or self._flat_pose(data, f)
        self._planted = planted
        if k > 0:
            self._phase_com0 = self.plan.phases[k - 1].com
        self._phase = k

    def _swing_target(self, ph: Phase, s: float) -> mink.SE3:
        """Lift straight up first, carry over the floor, set down last."""
        p0, p1 = np.asarray(ph.swing_from), np.asarray(ph.swing_to)
        if ph.name in ("swing", "slide"):
            pos = p0 + smoothstep(s) * (p1 - p0)
        else:
            carry = smoothstep(s / 0.75)
            pos = p0 + carry * (p1 - p0)
            clearance = p0[2] - p1[2]
            pos[2] = p1[2] + clearance * (1.0 - smoothstep((s - 0.55) / 0.45))
        return mink.SE3.from_rotation_and_translation(mink.SO3(np.asarray(ph.swing_quat)), pos)

    # ------------------------------------------------------------ control
    def reset(self, data: mujoco.MjData) -> None:
        """Start from the state in ``data`` (the plan's first phase)."""
        self.q_cmd = self.h.joint_vector(data.qpos).copy()
        self._planted = {}
        self._phase = -1
        self._com_prev = None
        self._enter_phase(0, data)

    def phase_at(self, t: float) -> int:
        """Index of the plan's phase at time ``t`` [s]."""
        return self.plan.phase_index(t)

    def __call__(self, data: mujoco.MjData) -> tuple[np.ndarray, np.ndarray]:
        """One control step from the measured state.

        Returns:
            ``(targets, tau)``: (J,) servo targets [rad] and (J,) feed-forward
            torques [N m], in :attr:`~humanoid_pose.model.Humanoid.joint_names` order.
        """
        h = self.h
        plan = self.plan
        k = plan.phase_index(data.time)
        if k != self._phase:
            self._enter_phase(k, data)
        ph = plan.phases[k]
        s = smoothstep((data.time - ph.start) / ph.duration) if np.isfinite(ph.duration) else 1.0
        prev = plan.previous_keyframe(k)

        q = data.qpos.copy()
        q[h.qpos_adr] = self.q_cmd
        self.configuration.update(q)

        posture = prev + s * (ph.keyframe - prev)
        posture[self._root_adr] = ph.keyframe[self._root_adr]
        self.posture_task.set_target(posture)
        root_quat = _slerp(prev[self._root_adr][3:], ph.keyframe[self._root_adr][3:], s)
        self.root_task.set_target(
            mink.SE3.from_rotation_and_translation(mink.SO3(root_quat), np.zeros(3))
        )
        tasks: list[mink.Task] = [self.posture_task, self.root_task]
        com = data.subtree_com[self._root_body].copy()
        com_vel = (com - self._com_prev) / self.dt if self._com_prev is not None else 0.0 * com
        self._com_prev = com
        if ph.planted:
            # Aiming against the CoM's measured velocity damps the sway the way
            # a capture point does: a body already moving is stopped before the target.
            target = self._phase_com0 + s * (ph.com - self._phase_com0)
            target[:2] -= _COM_VELOCITY_GAIN * com_vel[:2]
            self.com_task.set_target(target)
            tasks.append(self.com_task)
        for f, task in self.foot_tasks.items():
            if f in self._planted:
                task.set_position_cost(_FOOT_POSITION_COST)
                task.set_orientation_cost(_FOOT_ORIENTATION_COST)
                task.set_target(self._planted[f])
            elif f == ph.swing:
                task.set_position_cost(_SWING_POSITION_COST)
                task.set_orientation_cost(_SWING_ORIENTATION_COST)
                task.set_target(self._swing_target(ph, s))
            else:
                continue
            tasks.append(task)
        try:
            vel = mink.solve_ik(
                self.configuration, tasks, self.dt, "daqp", damping=_DAMPING, limits=self.limits
            )
            q_new = self.configuration.integrate(vel, self.dt)
        except mink.NoSolutionFound:
            q_new = q  # Keep the last command: the QP had no feasible step.
        self.q_cmd = np.clip(q_new[h.qpos_adr], *h.joint_ranges.T)
        q_new[h.qpos_adr] = self.q_cmd
        feet = tuple(self._planted)
        if ph.name == "slide":  # The sliding foot is on the floor and carries its share.
            feet += (ph.swing,)
        self.tau = self._feedforward(h, q_new, feet) if feet else np.zeros(len(h.joint_names))
        return self.q_cmd.copy(), self.tau
