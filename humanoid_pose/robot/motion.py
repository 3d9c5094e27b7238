"""Motion plan: the phases that take the humanoid from its neutral stance into a pose.

:func:`plan_motion` turns an IK pose into a sequence of :class:`Phase`\\ s, each
ending at a kinematic keyframe (a whole configuration, placed in the world so
that the feet that stay down do not move):

* two-foot poses with the feet where the neutral stance has them (standing,
  t-pose, squat): ``settle`` -> ``into pose`` -> ``hold``;
* one-foot poses (tree pose): ``settle`` -> ``weight shift`` (CoM over the
  stance foot, both feet flat) -> ``swing`` (the free foot lifted straight up) ->
  ``into pose`` -> ``hold``;
* two-foot poses with the feet further apart than the neutral stance (warrior
  II, lunge, star): the humanoid steps out with one foot while the other stays:
  ``settle`` -> ``weight shift`` -> ``swing`` -> ``step`` (the free foot carried
  over the floor as far towards its place as the leg reaches with the CoM still
  over the stance foot, and set down there when that is its place) -> ``land``
  (only when it is not: the foot hovers at its reach, the CoM moves towards it
  and the body falls the rest of the way onto it, a controlled fall) ->
  ``into pose`` -> ``hold``;
* seated poses: ``settle`` -> ``crouch`` (a deep squat, CoM between the feet)
  -> ``sit down`` (seat behind the heels, feet sliding forward) -> ``into pose``
  (legs stretched along the floor) -> ``hold``.

The plan is pure kinematics; :mod:`humanoid_pose.robot.controller` tracks it in
physics and :mod:`humanoid_pose.robot.physics` judges the result phase by phase.

Size (about 620 lines, over the 300-line guide): one concept, the plan, whose four
kinds of motion share the same keyframe tools (feet placed and levelled in the world,
the small keyframe IK, the reach and lean searches of a step); split by kind, each
part would import the others' helpers.
"""

from __future__ import annotations

# MuJoCo reads MUJOCO_GL once, when it is first imported: choose it first (see _gl).
from humanoid_pose import _gl  # noqa: F401

# isort: split
from collections.abc import Mapping
from dataclasses import dataclass, field

import mink
import mujoco
import numpy as np

from humanoid_pose.robot.floor import FloorContacts, is_floor_support
from humanoid_pose.robot.humanoid import Humanoid
from humanoid_pose.robot.retarget import IKError, IKResult, solve_ik, yaw_quat, yaw_rotation
from humanoid_pose.robot.support import signed_margin
from humanoid_pose.skeleton import KEYPOINT_INDEX

__all__ = [
    "Phase",
    "MotionPlan",
    "plan_motion",
    "PHASE_NAMES",
    "smoothstep",
    "slerp",
    "align_feet",
    "deep_squat",
    "sitting_down",
    "joint_pose",
]

PHASE_NAMES = (
    "settle",
    "crouch",
    "hands down",
    "onto the hands",
    "kneel down",
    "left hand forward",
    "right hand forward",
    "all fours",
    "left leg back",
    "right leg back",
    "sit down",
    "weight shift",
    "swing",
    "step",
    "land",
    "into pose",
    "lie back",
    "hold",
)
"""Every phase name a plan may use, in the order they can occur."""

_SETTLE = 0.5  # Standing still before the motion starts [s].
_SHIFT = 1.2  # Weight shift onto the stance foot [s].
_SWING = 0.8  # Lifting the free foot [s].
_STEP = 1.8  # Carrying the free foot out and setting it down [s].
_INTO_POSE = 1.6  # Moving into the pose [s].
_SIT = 2.0  # Crouch and sit-down phases of a seated pose, each [s].
_REACH = (1.0, 0.9, 0.8, 0.7, 0.6, 0.5, 0.4, 0.3)  # Shares of a step tried, longest first.
_REACH_OUTWARDS = tuple(round(0.1 * k, 1) for k in range(1, 11))  # longest_step's, in order.
_HOVER = 0.01  # A step that falls short of its spot hovers this high above the floor [m].
# The controlled fall from the hover onto the landing foot [s]. Slower is steadier
# (catalog, largest landing tilt at 1.6 / 2.0 / 2.2 / 2.4 s: warrior II 12.1 / 10.8 /
# 8.0 / 6.0 deg; star fell at 1.6 s, then held at 17.1 / 17.7 / 18.5; lunge 4.7 at
# every one), up to where star's landing starts to tilt more.
_LAND = 2.2
# The landing keyframe's CoM: the first of these shares of the way from the stance
# foot towards the landing foot at which the leg reaches its spot.
_LEAN_SHARES = (0.1, 0.2, 0.3, 0.4, 0.5, 0.6)
_REACH_TOL = 0.01  # A keyframe off its foot or CoM target by more is not reached [m].
_LEAN_COM_TOL = 0.03  # A landing keyframe's CoM may be off its lean's by this too [m].
_MIN_PELVIS = 0.85  # A step keyframe keeps the pelvis this share of its neutral height.
_STEP_DISTANCE = 0.08  # Feet further apart than neutral by this step out [m].
_CLEARANCE = 0.08  # Height the free foot is lifted above the floor [m].
_SHIFT_COM_COST = 200.0  # CoM task weight of the weight-shift keyframe.
_SHIFT_MARGIN = 0.04  # CoM margin inside the stance foot after the shift [m].


def smoothstep(x: float) -> float:
    """0 -> 1 with zero slope at both ends; ``x`` clipped to [0, 1]."""
    x = min(max(float(x), 0.0), 1.0)
    return x * x * (3.0 - 2.0 * x)


@dataclass(frozen=True)
class Phase:
    """One stretch of the motion.

    Attributes:
        name: One of :data:`PHASE_NAMES`.
        start: Start time [s].
        duration: Length [s] (``inf`` for the final hold when open-ended).
        keyframe: (nq,) configuration reached at the end of the phase, placed in
            the world [m, quaternion, rad].
        planted: Feet that stay on the floor throughout the phase.
        swing: The foot carried through the air, or None.
        com: (3,) CoM target at the end of the phase, world [m].
        swing_from: (3,) swing-foot body position at the start [m] (when ``swing``).
        swing_to: (3,) swing-foot body position at the end [m] (when ``swing``).
        swing_quat: (4,) swing-foot orientation at the end (w, x, y, z).
        seated: The pelvis is allowed to rest on the floor (sit-down and hold of
            a seated pose).
        leaves_support: The CoM target leaves the planted feet's support polygon
            on purpose (a controlled fall onto a landing foot).
        sliding: Feet carried along the floor to where the keyframe has them (the
            heels of a seated body stretching its legs).
        floor: A phase of a floor motion (:mod:`humanoid_pose.robot.floor_motion`): the
            body rests on the parts in ``contacts`` (feet included), not on flat
            feet; ``planted`` is empty.
        contacts: Parts (:data:`humanoid_pose.robot.floor.PARTS`) that stay where they are
            on the floor throughout the phase (in a phase on flat ``planted`` feet
            too: the hands held beside them).
        touchdown: Parts that come down onto the floor during the phase and carry
            from when they touch it.
        contact_points: Part -> (3,) the point of it that touches the floor, in the
            frame of the body it lies on [m] (for ``contacts`` and ``touchdown``),
            measured on the keyframe.
    """

    name: str
    start: float
    duration: float
    keyframe: np.ndarray
    planted: tuple[str, ...]
    swing: str | None
    com: np.ndarray
    swing_from: np.ndarray | None = None
    swing_to: np.ndarray | None = None
    swing_quat: np.ndarray | None = None
    seated: bool = False
    leaves_support: bool = False
    sliding: tuple[str, ...] = ()
    floor: bool = False
    contacts: tuple[str, ...] = ()
    touchdown: tuple[str, ...] = ()
    contact_points: Mapping[str, tuple[int, np.ndarray]] = field(default_factory=dict)

    @property
    def end(self) -> float:
        """End time [s]."""
        return self.start + self.duration


@dataclass(frozen=True)
class MotionPlan:
    """The phases of one motion, from the neutral stance to the held pose.

    Attributes:
        start_qpos: (nq,) the neutral stance on the floor the motion starts in.
        phases: The phases in order; the last is ``hold``.
        stance: The foot that never leaves the floor (None when seated).
        floor_contacts: For a floor posture, the parts its hold must rest on and
            may rest on (:class:`humanoid_pose.robot.floor.FloorContacts`); None otherwise.
    """

    start_qpos: np.ndarray
    phases: tuple[Phase, ...]
    stance: str | None
    floor_contacts: FloorContacts | None = None

    @property
    def duration(self) -> float:
        """Total planned time [s]."""
        return self.phases[-1].end

    def phase_index(self, t: float) -> int:
        """Index of the phase running at time ``t`` [s]."""
        for k, ph in enumerate(self.phases):
            if t < ph.end:
                return k
        return len(self.phases) - 1

    def previous_keyframe(self, k: int) -> np.ndarray:
        """(nq,) configuration phase ``k`` starts from."""
        return self.start_qpos if k == 0 else self.phases[k - 1].keyframe

    def timeline(self) -> list[dict[str, float | str]]:
        """``[{"name", "start", "end"}, ...]`` for reports [s]."""
        return [{"name": p.name, "start": p.start, "end": p.end} for p in self.phases]


# ---------------------------------------------------------------- geometry
def _foot_se3(h: Humanoid, qpos: np.ndarray, foot: str) -> tuple[np.ndarray, np.ndarray]:
    """(3,) position [m] and (4,) orientation (w, x, y, z) of a foot body."""
    data = mujoco.MjData(h.model)
    data.qpos[:] = qpos
    mujoco.mj_kinematics(h.model, data)
    body = h.model.body(h.feet[foot].body).id
    return data.xpos[body].copy(), data.xquat[body].copy()


def _foot_pose(h: Humanoid, qpos: np.ndarray, foot: str) -> tuple[np.ndarray, float]:
    """World position (3,) [m] and yaw [rad] of a foot body."""
    pos, quat = _foot_se3(h, qpos, foot)
    rot = np.empty(9)
    mujoco.mju_quat2Mat(rot, quat)
    return pos, float(np.arctan2(rot[3], rot[0]))


def _foot_quat(h: Humanoid, qpos: np.ndarray, foot: str) -> np.ndarray:
    return _foot_se3(h, qpos, foot)[1]


def _moved(h: Humanoid, qpos: np.ndarray, yaw: float, shift: np.ndarray) -> np.ndarray:
    """``qpos`` turned by ``yaw`` about the world z axis through the origin, then shifted."""
    out = qpos.copy()
    a = h.root_qpos_adr
    out[a : a + 3] = yaw_rotation(yaw) @ qpos[a : a + 3] + shift
    quat = np.empty(4)
    mujoco.mju_mulQuat(quat, yaw_quat(yaw), qpos[a + 3 : a + 7])
    out[a + 3 : a + 7] = quat / np.linalg.norm(quat)
    return out


def _align_foot(h: Humanoid, qpos: np.ndarray, foot: str, reference: np.ndarray) -> np.ndarray:
    """``qpos`` moved rigidly (yaw and horizontal shift) so that ``foot`` lies where it
    lies in ``reference``; heights are kept."""
    p_ref, yaw_ref = _foot_pose(h, reference, foot)
    p, yaw = _foot_pose(h, qpos, foot)
    d_yaw = yaw_ref - yaw
    moved = _moved(h, qpos, d_yaw, np.zeros(3))
    p_moved, _ = _foot_pose(h, moved, foot)
    shift = np.array([p_ref[0] - p_moved[0], p_ref[1] - p_moved[1], 0.0])
    return _moved(h, qpos, d_yaw, shift)


def align_feet(h: Humanoid, qpos: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """(nq,) ``qpos`` moved rigidly (a turn about z, a horizontal shift) so that the
    midpoint and heading of its two feet match those of (nq,) ``reference``."""

    def frame(q: np.ndarray) -> tuple[np.ndarray, float]:
        (pl, yl), (pr, yr) = _foot_pose(h, q, "left"), _foot_pose(h, q, "right")
        return 0.5 * (pl + pr), float(np.arctan2(np.sin(yl) + np.sin(yr), np.cos(yl) + np.cos(yr)))

    m_ref, y_ref = frame(reference)
    _, y = frame(qpos)
    moved = _moved(h, qpos, y_ref - y, np.zeros(3))
    m, _ = frame(moved)
    return _moved(h, qpos, y_ref - y, np.array([m_ref[0] - m[0], m_ref[1] - m[1], 0.0]))


def _level_on(h: Humanoid, qpos: np.ndarray, foot: str) -> np.ndarray:
    """Turn the root so that ``foot`` is flat (its neutral orientation up to yaw), then
    rest it on the floor."""
    m = h.model
    rest = mujoco.MjData(m)
    rest.qpos[:] = h.neutral_qpos()
    mujoco.mj_kinematics(m, rest)
    data = mujoco.MjData(m)
    data.qpos[:] = qpos
    mujoco.mj_kinematics(m, data)
    body = m.body(h.feet[foot].body).id
    r_foot = data.xmat[body].reshape(3, 3)
    r_rest = rest.xmat[body].reshape(3, 3)
    rel = r_foot @ r_rest.T
    r_want = yaw_rotation(np.arctan2(rel[1, 0], rel[0, 0])) @ r_rest
    a = h.root_qpos_adr
    r_root = np.empty(9)
    mujoco.mju_quat2Mat(r_root, qpos[a + 3 : a + 7])
    quat = np.empty(4)
    mujoco.mju_mat2Quat(quat, (r_want @ r_foot.T @ r_root.reshape(3, 3)).ravel())
    out = qpos.copy()
    out[a + 3 : a + 7] = quat
    return h.place_on_floor(out, support=foot)


def _feet_apart(h: Humanoid, start: np.ndarray, final: np.ndarray) -> bool:
    i = KEYPOINT_INDEX
    k0, kf = h.keypoint_positions(start), h.keypoint_positions(final)
    gap0 = k0[i["left_ankle"], :2] - k0[i["right_ankle"], :2]
    gap1 = kf[i["left_ankle"], :2] - kf[i["right_ankle"], :2]
    return bool(np.linalg.norm(gap1 - gap0) >= _STEP_DISTANCE)


def _lifted(h: Humanoid, qpos: np.ndarray, swing: str) -> np.ndarray:
    """``qpos`` with the swing leg's hip and knee flexed so its foot clears the floor."""
    joints = h.joints_from_qpos(qpos)
    names = (f"{swing}_hip_y", f"{swing}_knee", f"{swing}_ankle_y")
    if all(n in joints for n in names):  # models/humanoid.xml names.
        # Hip and knee flexion lift the foot; dorsiflexion by the knee-minus-hip
        # angle keeps the sole level so the toes do not catch the floor.
        for n, delta in zip(names, (0.45, 0.9, 0.45)):
            lo, hi = h.joint_ranges[h.joint_index(n)]
            joints[n] = float(np.clip(joints[n] + delta, lo, hi))
    a = h.root_qpos_adr
    return h.qpos_from_joints(joints, root=qpos[a : a + 7])


def _com(h: Humanoid, qpos: np.ndarray) -> np.ndarray:
    return np.asarray(h.com(qpos), dtype=float)


def _other(foot: str) -> str:
    return "right" if foot == "left" else "left"


def _stepping_foot(h: Humanoid, final: np.ndarray) -> str:
    """The foot that steps out: the one whose knee the pose bends more (the front
    leg of a lunge or warrior), measured at the hip, knee and ankle keypoints so that
    it holds for any robot's joint names; left on a tie."""
    k = h.keypoint_positions(final)
    left, right = _knee_bend(k, "left"), _knee_bend(k, "right")
    return "right" if right > left + 1e-3 else "left"


def _knee_bend(keypoints: np.ndarray, side: str) -> float:
    """How far the leg bends at the knee [rad]: 0 straight, from (14, 3) keypoints."""
    i = KEYPOINT_INDEX
    knee = keypoints[i[f"{side}_knee"]]
    thigh = keypoints[i[f"{side}_hip"]] - knee
    shin = keypoints[i[f"{side}_ankle"]] - knee
    cos = float(thigh @ shin / (np.linalg.norm(thigh) * np.linalg.norm(shin)))
    return float(np.pi - np.arccos(np.clip(cos, -1.0, 1.0)))


# -------------------------------------------------------------------- plan
def plan_motion(
    h: Humanoid,
    ik: IKResult,
    *,
    hold: float = 5.0,
    lead: str | None = None,
    longest_step: bool = False,
) -> MotionPlan:
    """The phases from the neutral stance into ``ik``'s pose, then a hold.

    Args:
        h: The humanoid ``ik`` was solved for.
        ik: The pose to move into.
        hold: Length of the final hold [s].
        lead: For a wide stance, the foot that steps out ("left" or "right"); default
            the one whose knee the pose bends more. Ignored by other stances.
        longest_step: For a wide stance, search the step's keyframe outwards in small
            shares of the way, each from the last one reached: the foot goes as far as
            the leg reaches with the CoM over the stance foot (the development set's
            warrior II: 0.32 m of its 1.07 m step, where the default search, each
            share solved from the lifted foot, falls into a local minimum short of it
            and plans no step at all), so the landing that follows falls less far.

    Returns:
        The :class:`MotionPlan`; deterministic for the same input.
    """
    if is_floor_support(ik.support_mode):
        raise ValueError(
            f"A pose on the floor ({ik.support_mode!r}) is planned by "
            "humanoid_pose.robot.floor_motion.plan_floor_motion."
        )
    start = h.neutral_qpos()
    final = np.asarray(ik.qpos, dtype=float)
    phases: list[Phase] = []
    t = 0.0

    def add(name: str, duration: float, key: np.ndarray, planted, swing=None, **kw) -> None:
        nonlocal t
        duration = getattr(h, "phase_durations", {}).get(name, duration)  # A robot map's.
        com = kw.pop("com", None)
        phases.append(
            Phase(
                name=name,
                start=t,
                duration=duration,
                keyframe=key,
                planted=tuple(planted),
                swing=swing,
                com=_com(h, key) if com is None else np.asarray(com, dtype=float),
                **kw,
            )
        )
        t += duration

    both = ("left", "right")
    add("settle", _SETTLE, start, both)
    if not ik.support:  # Seated: crouch over the feet, sit back onto the floor, then
        # stretch into the pose.
        crouch = align_feet(h, deep_squat(h, start), start)
        add("crouch", _SIT, crouch, both)
        sit = sitting_down(h, crouch, final)
        add("sit down", _SIT, sit, (), seated=True, sliding=both)
        a = h.root_qpos_adr
        seated = final.copy()
        seated[a : a + 2] += sit[a : a + 2] - final[a : a + 2]
        add("into pose", _INTO_POSE, seated, (), seated=True, sliding=both)
        add("hold", hold, seated, (), seated=True)
        return MotionPlan(start_qpos=start, phases=tuple(phases), stance=None)

    one_foot = len(ik.support) == 1
    wide = not one_foot and _feet_apart(h, start, final)
    if not one_foot and not wide:
        key = align_feet(h, final, start)
        add("into pose", _INTO_POSE, key, both)
        add("hold", hold, key, both)
        return MotionPlan(start_qpos=start, phases=tuple(phases), stance=None)

    if one_foot:
        stance = ik.support[0]
        shift_q = _align_foot(h, _shifted_onto(h, start, stance), stance, start)
        add("weight shift", _SHIFT, shift_q, both)
        _add_swing(h, add, shift_q, stance)
        final_q = _align_foot(h, final, stance, start)
        add("into pose", _INTO_POSE, final_q, (stance,))
        add("hold", hold, final_q, (stance,))
        return MotionPlan(start_qpos=start, phases=tuple(phases), stance=stance)

    # Wide stance: one foot stays (the back or inner one), the other steps out to
    # where the pose puts it. As far as the leg reaches with the CoM still over the
    # stance foot the step is quasi-static; a longer one is finished the way people
    # finish it: the foot hovers at its reach, then the CoM starts towards it and
    # the body falls the rest of the way onto it ("land", a controlled fall caught
    # by the landing foot).
    if lead not in (None, "left", "right"):
        raise ValueError(f"lead must be 'left', 'right' or None. Got {lead!r}.")
    foot = _stepping_foot(h, final) if lead is None else lead
    stance = _other(foot)
    final_q = _align_foot(h, final, stance, start)
    shift_q = _align_foot(h, _shifted_onto(h, start, stance), stance, start)
    add("weight shift", _SHIFT, shift_q, both)
    lift_q = _add_swing(h, add, shift_q, stance)
    p_lift = _foot_pose(h, shift_q, foot)[0] + [0.0, 0.0, _CLEARANCE]
    p_floor = _foot_pose(h, shift_q, foot)[0]
    quat0 = _foot_quat(h, shift_q, foot)
    goal_pos, goal_quat = _foot_se3(h, final_q, foot)
    reach, step_q, hover, hover_quat = 0.0, lift_q, p_lift, quat0
    for share in _REACH_OUTWARDS if longest_step else _REACH:
        spot = p_floor + share * (goal_pos - p_floor)
        spot[2] = goal_pos[2] + (0.0 if share == 1.0 else _HOVER)
        # The foot turns with the share of the way it covers: the hip's twist range
        # cannot turn it all the way with the pelvis still facing forward.
        quat = slerp(quat0, goal_quat, share)
        q = _keyframe(h, step_q if longest_step else lift_q, {foot: (spot, quat)}, stance)
        if _miss(h, q, {foot: spot}, stance) <= _REACH_TOL:
            reach, step_q, hover, hover_quat = share, q, spot, quat
            if not longest_step:
                break  # Longest first: the first reached is the longest.
        elif longest_step:
            break  # Outwards: past the leg's reach.
    add(
        "step",
        _STEP,
        step_q,
        (stance,),
        foot,
        com=_com(h, step_q),
        swing_from=p_lift,
        swing_to=hover,
        swing_quat=hover_quat,
    )
    if reach < 1.0:
        a = h.root_qpos_adr
        # The least lean at which the leg reaches its spot with the CoM where the lean
        # puts it: a keyframe that reaches by throwing the CoM further (its CoM task
        # gives way to the foot's) would plan a fall past the pose.
        tried = []
        moved = {foot: (goal_pos, goal_quat)}
        for lean in _LEAN_SHARES:
            land_q = _keyframe(
                h, step_q, moved, stance, com_share=lean, root_quat=final_q[a + 3 : a + 7]
            )
            com_off = np.linalg.norm(
                _com(h, land_q)[:2] - _com_target(h, step_q, moved, stance, lean)
            )
            miss = max(_miss(h, land_q, {foot: goal_pos}, None), com_off - _LEAN_COM_TOL)
            tried.append((miss, land_q))
            if miss <= _REACH_TOL:
                break
        else:  # None is what it was asked: the nearest.
            land_q = min(tried, key=lambda t: t[0])[1]
        add(
            "land",
            _LAND,
            land_q,
            (stance,),
            foot,
            com=_com(h, land_q),
            leaves_support=True,
            swing_from=hover,
            swing_to=goal_pos,
            swing_quat=goal_quat,
        )
    add("into pose", _INTO_POSE, final_q, both)
    add("hold", hold, final_q, both)
    return MotionPlan(start_qpos=start, phases=tuple(phases), stance=stance)


def _miss(h: Humanoid, qpos: np.ndarray, feet: dict[str, np.ndarray], balance: str | None) -> float:
    """How far a keyframe is from what it was asked [m]: its feet from their spots, its
    CoM outside ``balance``'s sole (when given), its pelvis below a comfortable knee bend."""
    miss = max(np.linalg.norm(_foot_pose(h, qpos, f)[0] - want) for f, want in feet.items())
    poly = h.support_polygon(qpos, [balance]) if balance is not None else []
    if len(poly):
        miss = max(miss, -signed_margin(_com(h, qpos)[:2], poly))
    a = h.root_qpos_adr
    return float(max(miss, _MIN_PELVIS * h.neutral_qpos()[a + 2] - qpos[a + 2]))


def slerp(q0: np.ndarray, q1: np.ndarray, s: float) -> np.ndarray:
    """Spherical interpolation of unit quaternions (w, x, y, z), ``s`` in [0, 1]
    (mink's ``SO3.interpolate``: the shorter way round)."""
    a = mink.SO3(np.asarray(q0, dtype=float) / np.linalg.norm(q0))
    b = mink.SO3(np.asarray(q1, dtype=float) / np.linalg.norm(q1))
    return a.interpolate(b, float(s)).wxyz.copy()


def _add_swing(h: Humanoid, add, from_q: np.ndarray, stance: str) -> np.ndarray:
    """Append the phase lifting the free foot straight up; returns its keyframe."""
    swing = _other(stance)
    lift_q = _align_foot(h, _level_on(h, _lifted(h, from_q, swing), stance), stance, from_q)
    p0 = _foot_pose(h, from_q, swing)[0]
    add(
        "swing",
        _SWING,
        lift_q,
        (stance,),
        swing,
        com=_com(h, from_q),
        swing_from=p0,
        swing_to=p0 + [0.0, 0.0, _CLEARANCE],
        swing_quat=_foot_quat(h, from_q, swing),
    )
    return lift_q


def _shifted_onto(h: Humanoid, qpos: np.ndarray, stance: str) -> np.ndarray:
    """The stance of ``qpos`` with both feet flat and the CoM over ``stance``."""
    # One start, the stance itself (the answer is its neighbour), with its joints
    # inside their ranges: a start outside them leaves the IK's QP no feasible step.
    start = qpos.copy()
    start[h.qpos_adr] = np.clip(start[h.qpos_adr], *h.joint_ranges.T)
    keypoints = h.keypoint_positions(qpos)
    kw = {
        "support": "both",
        "balance_feet": [stance],
        "com_cost": _SHIFT_COM_COST,
        "com_margin_target": _SHIFT_MARGIN,
    }
    try:
        return solve_ik(keypoints, h, initial_qpos=start, **kw).qpos
    except IKError:  # Then the IK's own starts.
        return solve_ik(keypoints, h, **kw).qpos


def _keyframe(
    h: Humanoid,
    from_q: np.ndarray,
    moved: dict[str, tuple[np.ndarray, np.ndarray]],
    balance: str,
    iterations: int = 150,
    com_share: float = 0.0,
    root_quat: np.ndarray | None = None,
) -> np.ndarray:
    """A configuration near ``from_q`` with the feet in ``moved`` at their new poses, the
    other feet where they are, soles flat, pelvis upright, CoM over ``balance``'s sole
    (``com_share`` of the way from there towards the other foot).

    A small mink IK of its own: the pose IK (:func:`solve_ik`) retargets bone
    directions, which cannot place a foot at an exact spot.
    """
    m = h.model
    configuration = mink.Configuration(m, from_q.copy())
    tasks: list[mink.Task] = []
    for foot in ("left", "right"):
        pos, quat = moved.get(foot, _foot_se3(h, from_q, foot))
        task = mink.FrameTask(
            h.feet[foot].body, "body", position_cost=500.0, orientation_cost=100.0
        )
        task.set_target(mink.SE3.from_rotation_and_translation(mink.SO3(quat), pos))
        tasks.append(task)
    root = mink.FrameTask(h.root_body, "body", position_cost=0.0, orientation_cost=5.0)
    a = h.root_qpos_adr
    quat = start_quat(h) if root_quat is None else np.asarray(root_quat, dtype=float)
    root.set_target(mink.SE3.from_rotation_and_translation(mink.SO3(quat), np.zeros(3)))
    tasks.append(root)
    posture = mink.PostureTask(m, cost=0.1)
    posture.set_target(from_q)
    tasks.append(posture)
    centre = _com_target(h, from_q, moved, balance, com_share)
    com = mink.ComTask(cost=np.array([50.0, 50.0, 0.0]))
    com.set_target(np.array([centre[0], centre[1], 0.0]))
    tasks.append(com)
    limits = [mink.ConfigurationLimit(m)]
    for _ in range(iterations):
        try:
            vel = mink.solve_ik(configuration, tasks, 0.05, "daqp", damping=1e-3, limits=limits)
        except mink.NoSolutionFound:  # A start outside the joint ranges: keep it.
            break
        configuration.integrate_inplace(vel, 0.05)
        if np.abs(vel).max() * 0.05 < 1e-5:
            break
    q = configuration.q.copy()
    q[a + 3 : a + 7] /= np.linalg.norm(q[a + 3 : a + 7])
    return q


def _com_target(
    h: Humanoid,
    from_q: np.ndarray,
    moved: dict[str, tuple[np.ndarray, np.ndarray]],
    balance: str,
    com_share: float,
) -> np.ndarray:
    """(2,) where :func:`_keyframe` puts the CoM: over ``balance``'s sole, ``com_share``
    of the way towards the other foot [m]."""
    pos_b, _ = moved.get(balance, _foot_se3(h, from_q, balance))
    sole = h.support_polygon(from_q, [balance]) if balance not in moved else None
    centre = sole.mean(axis=0) if sole is not None and len(sole) else pos_b[:2]
    other = _other(balance)
    return centre + com_share * (moved.get(other, _foot_se3(h, from_q, other))[0][:2] - centre)


def start_quat(h: Humanoid) -> np.ndarray:
    """(4,) the root orientation of the neutral stance (w, x, y, z)."""
    a = h.root_qpos_adr
    return h.neutral_qpos()[a + 3 : a + 7].copy()


# Joint angles [deg] of models/humanoid.xml for the seated motion: a deep squat with the
# arms forward for balance, and sitting on the floor with the knees up, feet flat.
_DEEP_SQUAT_DEG = {
    "hip_y": 95.0,
    "knee": 120.0,
    "ankle_y": 30.0,
    "shoulder_y": 80.0,
    "abdomen_y": 30.0,
}
_SEAT_BEHIND = 0.15  # Sitting down, the pelvis lands this far behind the squat's [m].
# Seat, then heels, on the floor; torso and arms forward and up: the seat lands behind
# the feet and the body rocks back on it, which the arms' and torso's weight ahead of
# the hips checks (the torso tilted 18.7 deg with hip_y 115 and shoulder_y 60; 9.5-11.5
# in every phase with hip_y 118-120 and shoulder_y 120-160).
_SIT_DOWN_DEG = {
    "hip_y": 120.0,
    "knee": 70.0,
    "ankle_y": -45.0,
    "shoulder_y": 150.0,
    "abdomen_y": 15.0,
}


def joint_pose(
    h: Humanoid,
    degrees: Mapping[str, float],
    root: np.ndarray | None = None,
    base: np.ndarray | None = None,
) -> np.ndarray:
    """(nq,) the neutral stance (or the (nq,) ``base``) with the named joints (both
    sides for limb joints) set [deg], clipped to their ranges; ``root``: (7,) the
    root's position and quaternion (default the neutral stance's)."""
    joints = h.joints_from_qpos(h.neutral_qpos() if base is None else base)
    for name, value in degrees.items():
        for full in (name, f"left_{name}", f"right_{name}"):
            if full in joints:
                lo, hi = h.joint_ranges[h.joint_index(full)]
                joints[full] = float(np.clip(np.deg2rad(value), lo, hi))
    a = h.root_qpos_adr
    return h.qpos_from_joints(joints, root=h.neutral_qpos()[a : a + 7] if root is None else root)


def sitting_down(h: Humanoid, crouch: np.ndarray, seated: np.ndarray) -> np.ndarray:
    """(nq,) seated on the floor with the knees up and the feet flat in front, the seat just
    behind where ``crouch`` has its pelvis: what a body lowering itself out of a deep
    squat sits down into (its feet slide forward as the seat takes the weight)."""
    a = h.root_qpos_adr
    q = h.place_on_floor(joint_pose(h, _SIT_DOWN_DEG), "seated")
    q[a : a + 2] = crouch[a : a + 2] - [_SEAT_BEHIND, 0.0]
    return q


def deep_squat(h: Humanoid, start: np.ndarray) -> np.ndarray:
    """(nq,) a deep squat, heels down, with the CoM between the feet (the crouch of a
    seated motion; ``start``: the (nq,) stance it crouches from)."""
    q = h.place_on_floor(joint_pose(h, _DEEP_SQUAT_DEG))
    if not all(f"left_{n}" in h.joint_names for n in ("hip_y", "knee")):
        q = solve_ik(_crouch_keypoints(h, start), h, support="both", com_cost=50.0).qpos
    return _keyframe(h, q, {}, "left", com_share=0.5)


def _crouch_keypoints(h: Humanoid, start: np.ndarray) -> np.ndarray:
    """The neutral stance's keypoints with the hips lowered and pushed back into a deep
    squat, arms forward for balance."""
    i = KEYPOINT_INDEX
    k = h.keypoint_positions(start).copy()
    drop = 0.35 * (k[i["neck"], 2] - k[i["left_ankle"], 2])
    for n in ("left_hip", "right_hip"):
        k[i[n]] += [-0.15, 0.0, -drop]
    for n in ("left_knee", "right_knee"):
        k[i[n]] += [0.12, 0.0, -0.5 * drop]
    for n in ("neck", "head", "left_shoulder", "right_shoulder"):
        k[i[n]] += [0.05, 0.0, -drop]
    for side in ("left", "right"):
        sh = k[i[f"{side}_shoulder"]]
        k[i[f"{side}_elbow"]] = sh + [0.3, 0.0, 0.0]
        k[i[f"{side}_wrist"]] = sh + [0.55, 0.0, 0.0]
    return k
