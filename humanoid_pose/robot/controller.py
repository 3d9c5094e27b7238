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
* ``ConfigurationLimit`` keeps every commanded joint inside its range, and for a
  robot whose map lists self-collision geoms (the G1) mink's
  ``CollisionAvoidanceLimit`` keeps them apart
  (:func:`humanoid_pose.robot.retarget.self_collision_limit`), as the pose IK does.

The servos track the commanded angles, with a gravity and ground-reaction
feed-forward (:func:`humanoid_pose.robot.servos.static_torques` on the commanded
configuration) so that a loaded joint does not first sag into its servo error.

A robot whose map asks for it (``balance.ankle_feedback``, e.g. the G1 on its 5 cm
wide soles) also gets an ankle strategy on top: a moment ``gain m g z x (e + lead v)``
from the CoM's horizontal error ``e`` to its target and its velocity ``v``, split over
the planted feet and projected onto each foot's ankle joints (the hinges between the
foot and the knee), added to the feed-forward torques. It moves the centre of
pressure at once, where the joint targets alone move it only through the servos.

Over CONTRIBUTING.md's 300-line guide (about 400 lines) because it is one concept: the
tasks, their targets per phase and the touchdown logic act on one mink
configuration at every tick.
"""

from __future__ import annotations

# MuJoCo reads MUJOCO_GL once, when it is first imported: choose it first (see _gl).
from humanoid_pose import _gl  # noqa: F401

# isort: split
from collections.abc import Callable

import mink
import mujoco
import numpy as np

from humanoid_pose.robot.floor import ContactPointTask, move_inside, part_geoms, point_world
from humanoid_pose.robot.humanoid import Humanoid
from humanoid_pose.robot.motion import MotionPlan, Phase, slerp, smoothstep
from humanoid_pose.robot.retarget import self_collision_limit
from humanoid_pose.robot.support import convex_hull_xy, signed_margin
from humanoid_pose.skeleton import KEYPOINTS

__all__ = ["BalanceController", "CONTROL_HZ"]

CONTROL_HZ = 50.0  # IK solves per simulated second.
_COM_COST = np.array([40.0, 40.0, 2.0])  # CoM task weights (x, y, z).
_COM_GAIN = 1.0  # Share of the CoM error corrected per control step.
_FOOT_POSITION_COST = 100.0  # Planted feet stay where they landed.
_FOOT_ORIENTATION_COST = 50.0  # Planted soles stay flat.
_SWING_POSITION_COST = 20.0  # The swing foot follows its path.
_SWING_ORIENTATION_COST = 5.0
_ROOT_ORIENTATION_COST = 6.0  # The pelvis turns through the keyframes' orientations.
_POSTURE_COST = 1.0  # Joints move through the keyframes.
_CARRY_END = 0.75  # Share of a step by which the swing foot is over its landing spot.
_DESCENT_FROM = 0.55  # Share of a step at which the swing foot starts down.
_LAND_CARRY_END = 0.8  # Share of a landing by which the foot is over its spot.
_LANDING_RADIUS = 0.04  # A swing foot touching down this near its spot has landed [m].
_DAMPING = 1e-3  # Levenberg-Marquardt damping of the IK QP.
_COM_VELOCITY_GAIN = 0.15  # CoM target moved against the measured CoM velocity by this [s].
_FLOOR_JOINT_SPEED = 3.0  # Fastest commanded joint motion with a part held on the floor [rad/s].
_LOW_COM = 0.2  # A floor phase's CoM planned below this height: no CoM task [m].
_FLOOR_COM_MARGIN = 0.15  # On the floor, the CoM target this far inside the held points [m].
_LANDING_COST = 20.0  # A part coming down onto the floor follows its way there.
_PRESS = 0.01  # A part coming down onto the floor is aimed this far into it [m].
_COM_MARGIN = 0.03  # With feet planted, the CoM target stays this far inside their polygon [m].
_VELOCITY_FILTER = 0.5  # Share of the new finite difference in the ankle feedback's CoM velocity.
# Self-collision pairs closer than their minimum distance plus this are constrained: a
# control step moves a hand by millimetres, so only near pairs need checking [m].
_COLLISION_DETECTION = 0.05
# The commands keep self-collision geoms this much further apart than the map's minimum
# distance, for the servos' lag behind them (with none a G1 hand touched its hip in
# tree pose; 0.02 would drop the hand-hip pairs, 2.9 cm apart standing, from the limit) [m].
_COLLISION_MARGIN = 0.01


class BalanceController:
    """Closed-loop tracking of a :class:`~humanoid_pose.robot.motion.MotionPlan`.

    Call :meth:`reset` once with the initial state, then :meth:`__call__` every
    control period; it returns the joint servo targets and feed-forward torques.

    Args:
        humanoid: The humanoid the plan was made for.
        plan: The motion to track.
        feedforward: ``(humanoid, qpos, feet, data=scratch) -> (J,) torques [N m]``;
            see :func:`humanoid_pose.robot.servos.static_torques`.
        com_cost: Weights of the CoM task (x, y, z); raise them to repair balance.
    """

    def __init__(
        self,
        humanoid: Humanoid,
        plan: MotionPlan,
        feedforward: Callable[..., np.ndarray],
        *,
        com_cost: np.ndarray | float | None = None,
    ) -> None:
        h = humanoid
        m = h.model
        self.h = h
        self.plan = plan
        self.dt = 1.0 / CONTROL_HZ
        self._feedforward = feedforward
        self.configuration = mink.Configuration(m, plan.start_qpos.copy())
        self.q_cmd = h.joint_vector(plan.start_qpos).copy()
        cost = _COM_COST if com_cost is None else com_cost
        self._com_cost = np.broadcast_to(cost, (3,)).astype(float)
        self.com_task = mink.ComTask(cost=self._com_cost.copy())
        self.com_task.gain = _COM_GAIN
        self.posture_task = mink.PostureTask(m, cost=_POSTURE_COST)  # noqa
        self.root_task = mink.FrameTask(
            h.root_body, "body", position_cost=0.0, orientation_cost=_ROOT_ORIENTATION_COST
        )
        self.foot_tasks = {
            f: mink.FrameTask(h.feet[f].body, "body", position_cost=0.0, orientation_cost=0.0)
            for f in ("left", "right")
        }
        self.limits: list[mink.Limit] = [mink.ConfigurationLimit(m)]
        collision = self_collision_limit(h, self.dt, _COLLISION_DETECTION, _COLLISION_MARGIN)
        if collision is not None:
            self.limits.append(collision)
        rest = mujoco.MjData(m)
        rest.qpos[:] = h.neutral_qpos()
        mujoco.mj_kinematics(m, rest)
        self._foot_body = {f: m.body(h.feet[f].body).id for f in self.foot_tasks}
        self._foot_rest = {f: rest.xmat[b].reshape(3, 3).copy() for f, b in self._foot_body.items()}
        self._rest_height = {f: float(rest.xpos[b][2]) for f, b in self._foot_body.items()}
        self._planted: dict[str, mink.SE3] = {}
        self._sole_geoms = {
            f: {mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, g) for g in h.feet[f].sole_geoms}
            for f in self.foot_tasks
        }
        self._phase = -1
        self._swing_quat0: np.ndarray | None = None
        self._phase_com0 = np.asarray(h.com(plan.start_qpos), dtype=float)
        self._com_target: np.ndarray | None = None
        self._com_offset = np.zeros(3)
        self._polygon: tuple[tuple[str, ...], np.ndarray] | None = None
        scratch = mujoco.MjData(m)
        self._scratch = mujoco.MjData(m)  # For the feed-forward.
        self._keyframe_feet: list[dict[str, np.ndarray]] = []
        self._keyframe_quats: list[dict[str, np.ndarray]] = []
        self._slide_from: dict[str, tuple[np.ndarray, np.ndarray]] = {}
        for ph in plan.phases:
            scratch.qpos[:] = ph.keyframe
            mujoco.mj_kinematics(m, scratch)
            self._keyframe_feet.append(
                {f: scratch.xpos[b].copy() for f, b in self._foot_body.items()}
            )
            self._keyframe_quats.append(
                {f: scratch.xquat[b].copy() for f, b in self._foot_body.items()}
            )
        a = h.root_qpos_adr
        self._root_adr = slice(a, a + 7)
        self.tau = np.zeros(len(h.joint_names))
        self._root_body = m.body(h.root_body).id
        self._com_prev: np.ndarray | None = None
        self._ankle_feedback = getattr(h, "ankle_feedback", None)
        self._ankle_joints = {f: _ankle_joints(h, f) for f in self.foot_tasks}
        self._ankle_velocity = np.zeros(2)
        self._ankle_com_last: np.ndarray | None = None
        # Floor phases: part -> (body id, point in its frame, world position held).
        self._anchors: dict[str, tuple[int, np.ndarray, np.ndarray]] = {}
        # Parts on their way down: part -> (body, point, world start, world goal).
        self._landing: dict[str, tuple[int, np.ndarray, np.ndarray, np.ndarray]] = {}
        self._keyframe_points: list[dict[str, np.ndarray]] = []
        self._keyframe_clearance: list[dict[str, float]] = []
        geoms_of = part_geoms(h)
        for ph in plan.phases:
            scratch.qpos[:] = ph.keyframe
            mujoco.mj_kinematics(m, scratch)
            points = ph.contact_points.items()
            self._keyframe_points.append(
                {p: point_world(scratch, b, loc).copy() for p, (b, loc) in points}
            )
            # How high above its lowest surface point each contact point is: a hand's
            # point is its end, lower than its side only when the hand hangs.
            clear = {}
            for p in ph.contact_points:
                if p in geoms_of:
                    low = h.geom_points(scratch, geoms_of[p])[:, 2].min()
                    clear[p] = max(float(self._keyframe_points[-1][p][2] - low), 0.0)
            self._keyframe_clearance.append(clear)
        self._part_geoms = {p: set(g.tolist()) for p, g in geoms_of.items()}
        self._anchor_tasks: dict[str, ContactPointTask] = {}
        self._velocity_limit = mink.VelocityLimit(
            m, dict.fromkeys(h.joint_names, _FLOOR_JOINT_SPEED)
        )

    # ------------------------------------------------------------ helpers
    def _flat_pose(self, data: mujoco.MjData, foot: str) -> mink.SE3:
        """The foot's measured pose with its sole levelled (rest orientation, own yaw)
        and resting on the floor (its body at its standing height)."""
        b = self._foot_body[foot]
        rot = data.xmat[b].reshape(3, 3)
        rest = self._foot_rest[foot]
        rel = rot @ rest.T
        yaw = np.arctan2(rel[1, 0], rel[0, 0])
        c, s = np.cos(yaw), np.sin(yaw)
        flat = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]) @ rest
        pos = data.xpos[b].copy()
        pos[2] = self._rest_height[foot]
        return mink.SE3.from_rotation_and_translation(mink.SO3.from_matrix(flat), pos)

    def _enter_phase(self, k: int, data: mujoco.MjData) -> None:
        ph = self.plan.phases[k]
        planted = {}
        for f in ph.planted:
            # A foot already down keeps its anchor; one that just landed is anchored
            # where it touched the floor, not where the plan wanted it.
            planted[f] = self._planted.get(f) or self._flat_pose(data, f)
        self._planted = planted
        if self._com_target is not None:
            self._phase_com0 = self._com_target.copy()
        self._com_offset = self._anchor_offset(k)
        self._polygon = None
        self._phase = k
        self._swing_quat0 = None
        self._data = data
        self._slide_from = {
            f: (data.xpos[self._foot_body[f]].copy(), data.xquat[self._foot_body[f]].copy())
            for f in ph.sliding
        }
        anchors, landing = {}, {}
        for part in (*ph.contacts, *ph.touchdown):
            body, local = ph.contact_points[part]
            old = self._anchors.get(part)
            here = point_world(data, body, local).copy()
            if part in ph.contacts and old is not None and old[0] == body:
                if np.allclose(old[1], local, atol=0.02):
                    anchors[part] = old  # Still the same point where it was put down.
                    continue
            touching = self._geoms_touch_floor(data, self._part_geoms.get(part, set()))
            if part in ph.contacts and touching:
                anchors[part] = (body, local, here)  # On the floor: it stays where it is.
                continue
            # In the air (or another point of it, a foot rolling onto the tops of its
            # toes): carried to its planned spot, a centimetre into the floor so that
            # it gets there, and held from when it touches.
            goal = self._keyframe_points[k][part].copy()
            goal[2] = self._keyframe_clearance[k].get(part, 0.0) - _PRESS
            landing[part] = (body, local, here, goal)
        self._anchors = anchors
        self._landing = landing
        self._foot_quat0 = {f: data.xquat[b].copy() for f, b in self._foot_body.items()}

    def _swing_target(self, ph: Phase, s: float) -> mink.SE3:
        """Lift straight up first, carry over the floor turning the foot, set down last."""
        p0, p1 = np.asarray(ph.swing_from), np.asarray(ph.swing_to)
        if ph.name == "swing":
            pos = p0 + smoothstep(s) * (p1 - p0)
            return mink.SE3.from_rotation_and_translation(mink.SO3(np.asarray(ph.swing_quat)), pos)
        if ph.name == "land":  # Out at hover height, down at the end.
            carry = smoothstep(s / _LAND_CARRY_END)
            pos = p0 + carry * (p1 - p0)
            pos[2] = p1[2] + (p0[2] - p1[2]) * (1.0 - smoothstep((s - 0.7) / 0.3))
            quat = slerp(self._start_quat(ph), np.asarray(ph.swing_quat), carry)
            return mink.SE3.from_rotation_and_translation(mink.SO3(quat), pos)
        carry = smoothstep(s / _CARRY_END)
        pos = p0 + carry * (p1 - p0)
        clearance = p0[2] - p1[2]
        pos[2] = p1[2] + clearance * (1.0 - smoothstep((s - _DESCENT_FROM) / (1 - _DESCENT_FROM)))
        quat = slerp(self._start_quat(ph), np.asarray(ph.swing_quat), carry)
        return mink.SE3.from_rotation_and_translation(mink.SO3(quat), pos)

    def _anchor_offset(self, k: int) -> np.ndarray:
        """(3,) mean xy offset of the planted feet from where phase ``k``'s keyframe has
        them: a foot that landed off its spot carries the phase's CoM target with it."""
        feet = [f for f in self._planted if f in self._keyframe_feet[k]]
        if not feet:
            return np.zeros(3)
        d = [self._planted[f].translation() - self._keyframe_feet[k][f] for f in feet]
        off = np.mean(d, axis=0)
        off[2] = 0.0
        return off

    def _inside_support(self, q: np.ndarray, target: np.ndarray) -> np.ndarray:
        """``target`` moved towards the centre of the planted feet's support polygon
        until it is ``_COM_MARGIN`` inside it."""
        key = (*sorted(self._planted), *sorted(self._anchors))
        if self._polygon is None or self._polygon[0] != key:
            # The planted feet do not move while they are planted: one polygon each time
            # the set of planted feet changes. Hands already on the floor count too.
            poly = self.h.support_polygon(q, tuple(sorted(self._planted)))
            if self._anchors:
                held = np.array([w[:2] for _, _, w in self._anchors.values()])
                poly = convex_hull_xy(np.concatenate([poly.reshape(-1, 2), held]))
            self._polygon = (key, poly)
        poly = self._polygon[1]
        if len(poly) < 3:
            return target
        d = signed_margin(target[:2], poly)
        if d >= _COM_MARGIN:
            return target
        centre = poly.mean(axis=0)
        towards = centre - target[:2]
        dist = float(np.linalg.norm(towards))
        out = target.copy()
        if dist > 1e-9:
            out[:2] += towards / dist * min(_COM_MARGIN - d, dist)
        return out

    def _point_task(
        self, part: str, body: int, local: np.ndarray, target: np.ndarray, cost: float
    ) -> ContactPointTask:
        task = self._anchor_tasks.get(part)
        if task is None or task.body != body or not np.array_equal(task.local, local):
            task = self._anchor_tasks[part] = ContactPointTask(body, local, cost)
        task.cost[:] = cost
        task.set_target(target)
        return task

    def _inside_anchors(self, target: np.ndarray) -> np.ndarray:
        """``target`` moved towards the centre of the held floor points' polygon until it
        is well inside it (unchanged with fewer than three points)."""
        if len(self._anchors) < 3:
            return target
        poly = convex_hull_xy(np.array([w[:2] for _, _, w in self._anchors.values()]))
        out = target.copy()
        # Well inside: a CoM near the hands loads the arms more than they carry.
        out[:2] = move_inside(target[:2], poly, _FLOOR_COM_MARGIN)
        return out

    def _start_quat(self, ph: Phase) -> np.ndarray:
        """The swing foot's orientation when the phase began (measured)."""
        if self._swing_quat0 is None:
            self._swing_quat0 = self._data.xquat[self._foot_body[ph.swing]].copy()
        return self._swing_quat0

    def _near_landing(self, data: mujoco.MjData, ph: Phase, t_phase: float) -> bool:
        """A foot that grazes the floor on its way out is not landed yet."""
        xy = data.xpos[self._foot_body[ph.swing]][:2]
        close = np.linalg.norm(xy - np.asarray(ph.swing_to)[:2]) < _LANDING_RADIUS
        return bool(close or t_phase > 0.9)

    def _touches_floor(self, data: mujoco.MjData, foot: str) -> bool:
        return self._geoms_touch_floor(data, self._sole_geoms[foot])

    def _geoms_touch_floor(self, data: mujoco.MjData, geoms: set[int]) -> bool:
        floor = self.h.floor_geom
        for c in data.contact[: data.ncon]:
            g1, g2 = int(c.geom1), int(c.geom2)
            if (g1 == floor and g2 in geoms) or (g2 == floor and g1 in geoms):
                return True
        return False

    # ------------------------------------------------------------ control
    def reset(self, data: mujoco.MjData) -> None:
        """Start from the state in ``data`` (the plan's first phase)."""
        self.q_cmd = self.h.joint_vector(data.qpos).copy()
        self._planted = {}
        self._phase = -1
        self._com_prev = None
        self._com_target = None
        self._polygon = None
        self._ankle_velocity = np.zeros(2)
        self._ankle_com_last = None
        self._anchors = {}
        self._landing = {}
        self._phase_com0 = data.subtree_com[self._root_body].copy()
        self._enter_phase(0, data)

    def __call__(self, data: mujoco.MjData) -> tuple[np.ndarray, np.ndarray]:
        """One control step from the measured state.

        Returns:
            ``(targets, tau)``: (J,) servo targets [rad] and (J,) feed-forward
            torques [N m], in :attr:`~humanoid_pose.robot.humanoid.Humanoid.joint_names` order.
        """
        h = self.h
        plan = self.plan
        k = plan.phase_index(data.time)
        if k != self._phase:
            self._enter_phase(k, data)
        ph = plan.phases[k]
        t_phase = (data.time - ph.start) / ph.duration if np.isfinite(ph.duration) else 1.0
        s = smoothstep(t_phase)
        if ph.swing is not None and ph.swing not in self._planted and t_phase > 0.5:
            if self._touches_floor(data, ph.swing) and self._near_landing(data, ph, t_phase):
                # Landed (early, if the body fell onto it): the foot carries from now on.
                self._planted[ph.swing] = self._flat_pose(data, ph.swing)
                self._com_offset = self._anchor_offset(k)
                self._polygon = None
        for part, (body, local, _, _) in list(self._landing.items()):
            # Down on the floor (early, if the body came down onto it): it carries.
            if (t_phase > 0.3 or part in ph.contacts) and self._geoms_touch_floor(
                data, self._part_geoms.get(part, set())
            ):
                self._anchors[part] = (body, local, point_world(data, body, local).copy())
                del self._landing[part]
        prev = plan.previous_keyframe(k)

        q = data.qpos.copy()
        q[h.qpos_adr] = self.q_cmd
        self.configuration.update(q)

        posture = prev + s * (ph.keyframe - prev)
        posture[self._root_adr] = ph.keyframe[self._root_adr]
        self.posture_task.set_target(posture)
        root_quat = slerp(prev[self._root_adr][3:], ph.keyframe[self._root_adr][3:], s)
        self.root_task.set_target(
            mink.SE3.from_rotation_and_translation(mink.SO3(root_quat), np.zeros(3))
        )
        tasks: list[mink.Task] = [self.posture_task, self.root_task]
        com = data.subtree_com[self._root_body].copy()
        com_vel = (com - self._com_prev) / self.dt if self._com_prev is not None else 0.0 * com
        self._com_prev = com
        if ph.planted or ph.seated or ph.floor:
            # Aiming against the CoM's measured velocity damps the sway the way
            # a capture point does: a body already moving is stopped before the target.
            goal = ph.com + self._com_offset
            if ph.floor:
                # The goal well inside what will carry it; the way there from where the
                # CoM was (over the flat feet, behind the toes the phase holds).
                goal = self._inside_anchors(goal)
            target = self._phase_com0 + s * (goal - self._phase_com0)
            if not (ph.leaves_support or ph.seated or ph.floor):
                target = self._inside_support(q, target)
            self._com_target = target.copy()
            target[:2] -= _COM_VELOCITY_GAIN * com_vel[:2]
            self.com_task.set_target(target)
            # A body whose CoM is planned lower than _LOW_COM lies on the floor and
            # cannot fall: a CoM task turns its spine to move the CoM a centimetre, and
            # the body slides about.
            lying = ph.floor and float(ph.com[2]) < _LOW_COM
            self.com_task.cost[:] = 0.0 if lying else self._com_cost
            tasks.append(self.com_task)
        for f, task in self.foot_tasks.items():
            if f in self._planted:
                task.set_position_cost(_FOOT_POSITION_COST)
                task.set_orientation_cost(_FOOT_ORIENTATION_COST)
                task.set_target(self._planted[f])
            elif f == ph.swing and f not in self._planted:
                task.set_position_cost(_SWING_POSITION_COST)
                task.set_orientation_cost(_SWING_ORIENTATION_COST)
                task.set_target(self._swing_target(ph, s))
            elif f in self._slide_from:
                p0, q0 = self._slide_from[f]
                pos = p0 + s * (self._keyframe_feet[k][f] - p0)
                quat = slerp(q0, self._keyframe_quats[k][f], s)
                task.set_position_cost(_SWING_POSITION_COST)
                task.set_orientation_cost(_SWING_ORIENTATION_COST)
                task.set_target(mink.SE3.from_rotation_and_translation(mink.SO3(quat), pos))
            else:
                continue
            tasks.append(task)
        for part, (body, local, world) in self._anchors.items():
            side = part.removesuffix("_foot")
            if ph.floor and side in self.foot_tasks and body == self._foot_body[side]:
                # A foot on the floor turns as planned about the point it rests on (onto
                # its toes): held on a point alone it could turn any way in the IK,
                # through the floor too, and the body with it.
                # From where it was as the phase began (measured), to the plan's.
                quat = slerp(self._foot_quat0[side], self._keyframe_quats[k][side], s)
                rot = np.empty(9)
                mujoco.mju_quat2Mat(rot, quat)
                origin = world - rot.reshape(3, 3) @ local
                task = self.foot_tasks[side]
                task.set_position_cost(_FOOT_POSITION_COST)
                task.set_orientation_cost(_FOOT_ORIENTATION_COST)
                task.set_target(mink.SE3.from_rotation_and_translation(mink.SO3(quat), origin))
                tasks.append(task)
                continue
            tasks.append(self._point_task(part, body, local, world, _FOOT_POSITION_COST))
        for part, (body, local, p0, p1) in self._landing.items():
            tasks.append(self._point_task(part, body, local, p0 + s * (p1 - p0), _LANDING_COST))
        try:
            # On hands and feet the body is a closed chain: near a straight arm the QP's
            # step can jump by tens of degrees, which the servos turn into a kick.
            limits = self.limits + [self._velocity_limit] if self._anchors else self.limits
            vel = mink.solve_ik(
                self.configuration, tasks, self.dt, "daqp", damping=_DAMPING, limits=limits
            )
            q_new = self.configuration.integrate(vel, self.dt)
        except mink.NoSolutionFound:
            q_new = q  # Keep the last command: the QP had no feasible step.
        self.q_cmd = np.clip(q_new[h.qpos_adr], *h.joint_ranges.T)
        q_new[h.qpos_adr] = self.q_cmd
        feet = tuple(self._planted)
        if self._anchors:
            # A foot held on the floor carries on whatever of its sole is down (the
            # whole sole while the heel is still on the floor, the toes once it rose):
            # a feed-forward on the toe point alone, with the CoM still over the heels,
            # pushes the body back off its hands.
            held = [f for f in self.foot_tasks if f in feet or f"{f}_foot" in self._anchors]
            contacts = [
                (b, loc) for p, (b, loc, _) in self._anchors.items() if not p.endswith("_foot")
            ]
            self.tau = self._feedforward(h, q_new, held, data=self._scratch, contacts=contacts)
        elif feet:
            self.tau = self._feedforward(h, q_new, feet, data=self._scratch)
        else:
            self.tau = np.zeros(len(h.joint_names))
        if self._ankle_feedback is not None and feet and self._com_target is not None:
            self.tau = self.tau + self._ankle_moment(data, com, feet)
        return self.q_cmd.copy(), self.tau

    def _ankle_moment(self, data: mujoco.MjData, com: np.ndarray, feet: tuple) -> np.ndarray:
        """(J,) the ankle strategy's joint torques [N m] (see the module docstring)."""
        gain, lead = self._ankle_feedback
        if self._ankle_com_last is not None:
            diff = (com[:2] - self._ankle_com_last) / self.dt
            a = _VELOCITY_FILTER
            self._ankle_velocity = (1.0 - a) * self._ankle_velocity + a * diff
        self._ankle_com_last = com[:2].copy()
        s = com[:2] - self._com_target[:2] + lead * self._ankle_velocity
        weight = self.h.total_mass * float(np.linalg.norm(self.h.model.opt.gravity))
        moment = gain * weight * np.array([-s[1], s[0], 0.0])  # z x s
        out = np.zeros(len(self.h.joint_names))
        for f in feet:
            for k, j in self._ankle_joints[f]:
                out[k] += float(data.xaxis[j] @ moment) / len(feet)
        return out


def _ankle_joints(h: Humanoid, foot: str) -> list[tuple[int, int]]:
    """(index in joint_names, joint id) of the hinges from the foot body up to, not
    including, the knee keypoint's body."""
    m = h.model
    knee_body = int(m.site_bodyid[h.keypoint_site_ids[KEYPOINTS.index(f"{foot}_knee")]])
    body = m.body(h.feet[foot].body).id
    out = []
    while body > 0 and body != knee_body:
        for j in range(m.body_jntadr[body], m.body_jntadr[body] + m.body_jntnum[body]):
            name = m.joint(j).name
            if name in h.joint_names:
                out.append((h.joint_index(name), j))
        body = int(m.body_parentid[body])
    return out
