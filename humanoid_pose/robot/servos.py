"""Driving a humanoid's actuators: joint targets to ``ctrl``, their strength, statics.

:class:`ServoDriver` turns joint targets [rad] and feed-forward torques [N m] into
``ctrl`` for position servos (target plus torque over the servo gain, within the
servo's target range) or motors (a software PD); :func:`actuator_strength` says how
much torque each joint's actuator has; :func:`static_torques` is the gravity and
ground-reaction feed-forward that holds a configuration still on its feet.
"""

from __future__ import annotations

# MuJoCo reads MUJOCO_GL once, when it is first imported: choose it first (see _gl).
from humanoid_pose import _gl  # noqa: F401

# isort: split
from collections.abc import Mapping, Sequence

import mujoco
import numpy as np
import numpy.typing as npt
from scipy.optimize import nnls

from humanoid_pose.robot.humanoid import Humanoid

__all__ = ["ServoDriver", "actuator_strength", "static_torques"]

_PD_KP_PER_KG = 60.0  # Software PD for motor-driven models: kp = this x subtree mass [N m/rad/kg].
_PD_DAMPING_RATIO = 0.1  # kd = this x kp [s].


class ServoDriver:
    """Maps joint targets to ``ctrl``: position servos directly, motors through a PD.

    Args:
        h: The humanoid whose actuators are driven.
    """

    def __init__(self, h: Humanoid) -> None:
        m = h.model
        self.h = h
        self.act_joint = np.full(m.nu, -1)
        self.position = np.zeros(m.nu, dtype=bool)
        for a in range(m.nu):
            if m.actuator_trntype[a] != mujoco.mjtTrn.mjTRN_JOINT:
                continue
            j = int(m.actuator_trnid[a, 0])
            if j not in h.joint_ids:
                continue
            self.act_joint[a] = list(h.joint_ids).index(j)
            kp = m.actuator_gainprm[a, 0]
            self.position[a] = (
                m.actuator_biastype[a] == mujoco.mjtBias.mjBIAS_AFFINE
                and kp > 0
                and np.isclose(m.actuator_biasprm[a, 1], -kp)
            )
        used = self.act_joint >= 0
        self.used = used
        joint_of = self.act_joint[used]
        self.qadr = h.qpos_adr[joint_of]
        self.vadr = h.dof_adr[joint_of]
        gear = m.actuator_gear[used, 0]
        self.gear = np.where(gear == 0, 1.0, gear)
        bodies = m.jnt_bodyid[h.joint_ids[joint_of]]
        self.kp = _PD_KP_PER_KG * m.body_subtreemass[bodies]
        self.kd = _PD_DAMPING_RATIO * self.kp
        self.lo, self.hi = m.actuator_ctrlrange[used].T
        self.limited = m.actuator_ctrllimited[used].astype(bool)

    def vector(self, targets: Mapping[str, float] | np.ndarray) -> np.ndarray:
        """(J,) joint targets from a mapping (missing joints: their neutral value)."""
        if isinstance(targets, np.ndarray):
            if targets.shape != (len(self.h.joint_names),):
                raise ValueError(
                    f"targets must have shape ({len(self.h.joint_names)},). Got {targets.shape}."
                )
            return targets
        vec = self.h.joint_vector(self.h.model.qpos0).copy()
        for name, value in targets.items():
            vec[self.h.joint_index(name)] = float(value)
        return vec

    def apply(
        self, data: mujoco.MjData, target_vec: np.ndarray, torque_vec: np.ndarray | None = None
    ) -> None:
        """Set ``ctrl`` for joint targets (J,) [rad] plus feed-forward torques (J,) [N m]."""
        idx = self.act_joint[self.used]
        t = target_vec[idx]
        q = data.qpos[self.qadr]
        v = data.qvel[self.vadr]
        tau = np.zeros_like(t) if torque_vec is None else torque_vec[idx]
        pd = (self.kp * (t - q) - self.kd * v + tau) / self.gear
        pos = self.position[self.used]
        servo_kp = self.h.model.actuator_gainprm[self.used, 0]
        # A position servo's torque is kp (ctrl - q): a torque offset is a target offset.
        ctrl = np.where(pos, t + tau / np.where(pos, servo_kp, 1.0), pd)
        ctrl = np.where(self.limited, np.clip(ctrl, self.lo, self.hi), ctrl)
        data.ctrl[self.used] = ctrl


def actuator_strength(h: Humanoid) -> np.ndarray:
    """The largest torque each joint's actuator can apply.

    Position servos: their force range; motors: control range x gear (what the
    software PD of :func:`simulate` is clipped to). Unlimited actuators and
    joints without one: ``inf``.

    Returns:
        (J,) in :attr:`~humanoid_pose.robot.humanoid.Humanoid.joint_names` order [N m].
    """
    m = h.model
    out = np.full(len(h.joint_names), np.inf)
    index = {int(j): k for k, j in enumerate(h.joint_ids)}
    for a in range(m.nu):
        if m.actuator_trntype[a] != mujoco.mjtTrn.mjTRN_JOINT:
            continue
        k = index.get(int(m.actuator_trnid[a, 0]))
        if k is None:
            continue
        gear = abs(float(m.actuator_gear[a, 0])) or 1.0
        limits = []
        if m.actuator_forcelimited[a]:
            limits.append(float(np.abs(m.actuator_forcerange[a]).max()) * gear)
        is_servo = m.actuator_biastype[a] == mujoco.mjtBias.mjBIAS_AFFINE
        if m.actuator_ctrllimited[a] and not is_servo:
            limits.append(
                float(np.abs(m.actuator_ctrlrange[a]).max() * m.actuator_gainprm[a, 0]) * gear
            )
        if limits:
            out[k] = min(limits)
    return out


def static_torques(
    h: Humanoid,
    qpos: npt.ArrayLike,
    feet: Sequence[str],
    *,
    data: mujoco.MjData | None = None,
    contacts: Sequence[tuple[int, np.ndarray]] = (),
) -> np.ndarray:
    """Joint torques that hold ``qpos`` still on the support ``feet`` (gravity feed-forward).

    Statics with vertical ground forces at the sole corners of the support feet:
    non-negative forces that carry the weight with no moment about the CoM
    (non-negative least squares), then ``tau = bias - J^T f`` on the joints.

    Args:
        h: The humanoid.
        qpos: (nq,) configuration at rest on the floor.
        feet: Support feet; empty for none (then no feed-forward unless ``contacts``).
        contacts: Further points carrying the body, ``(body id, (3,) point in the
            body's frame [m])`` each (a hand or a knee on the floor,
            :func:`humanoid_pose.robot.floor.contact_point`).
        data: Scratch ``MjData`` of ``h.model`` to compute in (a controller calling
            this 50 times a second keeps one); default a new one.

    Returns:
        (J,) torques for :attr:`~humanoid_pose.robot.humanoid.Humanoid.joint_names` [N m].
    """
    m = h.model
    q = np.asarray(qpos, dtype=float)
    if not feet and not contacts:
        return np.zeros(len(h.joint_names))
    data = mujoco.MjData(m) if data is None else data
    data.qpos[:] = q
    data.qvel[:] = 0.0
    mujoco.mj_forward(m, data)
    bias = data.qfrc_bias.copy()
    com = data.subtree_com[h.root_body_id][:2]
    weight = h.total_mass * float(np.linalg.norm(m.opt.gravity))
    points, bodies = [], []
    for f in feet:
        pts = h.sole_points(q, [f])
        low = pts[pts[:, 2] <= pts[:, 2].min() + 0.01]
        points.append(low)
        bodies += [m.body(h.feet[f].body).id] * len(low)
    for body, local in contacts:
        points.append((data.xpos[body] + data.xmat[body].reshape(3, 3) @ local)[None])
        bodies.append(int(body))
    pts = np.concatenate(points)
    rows = np.vstack([np.ones(len(pts)), pts[:, 0] - com[0], pts[:, 1] - com[1]])
    # With two feet down the split between them is statically indeterminate;
    # non-negative least squares picks one pushing-only split.
    force, _ = nnls(rows, np.array([weight, 0.0, 0.0]))
    tau = bias.copy()
    jac = np.zeros((3, m.nv))
    for p, body, fz in zip(pts, bodies, force):
        if fz <= 0:
            continue
        mujoco.mj_jac(m, data, jac, None, p, body)
        tau -= jac[2] * fz
    return tau[h.dof_adr]
