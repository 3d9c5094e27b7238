"""Motion plans from standing onto the floor: kneeling, on all fours, hands and feet, lying.

:func:`plan_floor_motion` is :func:`humanoid_pose.robot.motion.plan_motion` for the floor
supports (:data:`humanoid_pose.robot.humanoid.FLOOR_SUPPORTS`). The body gets down the way a
person without a hand to hold does, on three or more points of the floor at every
step after the hands are down:

* all but lying: ``settle`` -> ``hands down`` (folded forward from standing, knees
  bent, the hands to the floor in front of the flat feet, the CoM still over them)
  -> ``onto the hands`` (the weight forward between hands and flat feet) -> ``kneel
  down`` (the knees lowered to the floor, the feet rolling onto the tucked toes), then
* kneeling upright (``knees``): ``into pose`` (up onto the knees, the hands leaving the
  floor) -> ``hold``;
* child's pose (``knees_hands``): ``left hand forward`` -> ``right hand forward`` (to
  where the folded body has them) -> ``into pose`` (sitting back) -> ``hold``;
* plank, downward dog (``hands_feet``): the hands forward to where ``all fours`` (hips
  over the knees, shoulders over the hands) has them -> ``all fours`` -> ``left leg
  back`` -> ``right leg back`` (each leg stretched back onto its toes in turn) ->
  ``into pose`` -> ``hold``;
* lying on the back (``back``): the seated motion (``crouch`` -> ``sit down`` ->
  ``into pose``, legs stretched along the floor) -> ``lie back`` -> ``hold``.

Each floor phase names the parts that stay on the floor (``contacts``) and those
that come down during it (``touchdown``), with the point of each that touches
(``contact_points``); the keyframes are solved with those points held where the
previous keyframe has them (a small mink IK with
:class:`~humanoid_pose.robot.floor.ContactPointTask`),
so the planted hands, knees and feet need not move from one phase to the next.

The intermediate keyframes are joint templates of ``models/humanoid.xml``; another
robot gets them retargeted from our humanoid's keypoints by the pose IK.
"""

from __future__ import annotations

# MuJoCo reads MUJOCO_GL once, when it is first imported: choose it first (see _gl).
from humanoid_pose import _gl  # noqa: F401

# isort: split
from collections.abc import Mapping

import mink
import mujoco
import numpy as np

from humanoid_pose.robot.catalog import mirror_joints, root_quat_from_rpy
from humanoid_pose.robot.floor import (
    ContactPointTask,
    contact_point,
    contacts_of,
    feature_point,
    is_floor_support,
    move_inside,
    point_world,
)
from humanoid_pose.robot.humanoid import Humanoid
from humanoid_pose.robot.model import load_humanoid
from humanoid_pose.robot.motion import (
    MotionPlan,
    Phase,
    align_feet,
    deep_squat,
    joint_pose,
    sitting_down,
)
from humanoid_pose.robot.retarget import IKResult, solve_ik, yaw_quat
from humanoid_pose.robot.support import convex_hull_xy
from humanoid_pose.skeleton import KEYPOINT_INDEX

__all__ = ["plan_floor_motion", "FLOOR_PHASE_SECONDS"]

FLOOR_PHASE_SECONDS: Mapping[str, float] = {
    "settle": 0.5,
    "crouch": 2.0,
    "kneel down": 4.0,
    "hands down": 2.5,
    "onto the hands": 1.5,
    "left hand forward": 1.5,
    "right hand forward": 1.5,
    "all fours": 2.0,
    "left leg back": 2.0,
    "right leg back": 2.0,
    "sit down": 2.0,
    "into pose": 2.0,
    "lie back": 3.0,
}
"""Length of each phase of a floor motion [s] (slower than a standing posture's:
the body moves its weight between hands, knees and feet)."""

# Joint templates of models/humanoid.xml [deg] (both sides for limb joints) and the
# root pitch [deg] of each intermediate keyframe; the keyframe IK moves them until
# the planted points are where they were.
_TEMPLATES: Mapping[str, tuple[Mapping[str, float], float]] = {
    # Folded forward from standing, knees bent, the arms reaching down to the floor.
    "hands down": (
        {"hip_y": 110, "knee": 70, "ankle_y": 15, "abdomen_y": 40, "shoulder_y": 80},
        30.0,
    ),
    # On hands, knees and tucked toes, the knees drawn in towards the hands.
    "kneel down": (
        {"hip_y": 80, "knee": 140, "ankle_y": 25, "abdomen_y": 30, "shoulder_y": 70},
        30.0,
    ),
    # Table top: thighs and arms vertical, back horizontal, on the tucked toes.
    "all fours": ({"hip_y": 90, "knee": 100, "ankle_y": 20, "shoulder_y": 90, "neck_y": -20}, 90.0),
}
_HANDS_AHEAD = 0.45  # The hands go down this far in front of the toes [m].
_KNEES_AHEAD = 0.3  # The knees come down this far in front of the toes [m].
_LEG_BACK_DEG = {"hip_y": 25.0, "knee": 5.0, "ankle_y": 0.0}  # A leg stretched back.
_KEYFRAME_ITERATIONS = 200
_POINT_COST = 300.0  # The keyframe IK's weight on a planted or landing point.
_COM_COST = 50.0  # The keyframe IK's weight on the CoM's place over the floor points.
_COM_MARGIN = 0.12  # The keyframe's CoM at least this far inside its floor points [m].


def plan_floor_motion(h: Humanoid, ik: IKResult, *, hold: float = 5.0) -> MotionPlan:
    """The phases from the neutral stance onto the floor into ``ik``'s pose, then a hold.

    Args:
        h: The humanoid ``ik`` was solved for.
        ik: A pose with a floor support (``ik.support_mode`` in
            :data:`~humanoid_pose.robot.humanoid.FLOOR_SUPPORTS`).
        hold: Length of the final hold [s].

    Returns:
        The :class:`~humanoid_pose.robot.motion.MotionPlan` (``floor_contacts`` set);
        deterministic for the same input.

    Raises:
        ValueError: ``ik`` has no floor support.
    """
    mode = ik.support_mode
    if not is_floor_support(mode):
        raise ValueError(f"plan_floor_motion plans floor supports. Got {mode!r}.")
    contacts = contacts_of(h, mode)
    start = h.neutral_qpos()
    final = np.asarray(ik.qpos, dtype=float)
    b = _Builder(h, start)
    both = ("left", "right")
    b.add("settle", start, planted=both)
    if mode == "back":
        crouch = align_feet(h, deep_squat(h, start), start)
        b.add("crouch", crouch, planted=both)
        # The seated motion, then the torso lowered onto the floor.
        sit = sitting_down(h, crouch, final)
        b.add("sit down", sit, seated=True, sliding=both)
        seated = _seated_legs_out(h, sit)
        b.add("into pose", seated, seated=True, sliding=both)
        a = h.root_qpos_adr
        lying = final.copy()
        lying[a : a + 2] += _part_xy(h, seated, "pelvis") - _part_xy(h, final, "pelvis")
        seat = {"pelvis": contact_point(h, lying, "pelvis")}
        back = _all_measured(h, lying, [p for p in contacts.required if p != "pelvis"])
        b.add_floor("lie back", lying, seat, back)
        b.add_floor("hold", lying, _all_measured(h, lying, contacts.required), hold=hold)
        return b.plan(contacts)

    toes = {f"{s}_foot": feature_point(h, f"{s}_foot", "toes") for s in both}
    heels = {f"{s}_heel": feature_point(h, f"{s}_foot", "heel") for s in both}
    knees = {f"{s}_shin": feature_point(h, f"{s}_shin", "knee") for s in both}
    palms = {f"{s}_hand": feature_point(h, f"{s}_hand", "palm") for s in both}
    # Folded forward from standing, knees bent, hands to the floor in front of the flat
    # feet, the CoM still over them (not from a deep squat: its ankles and knees are
    # at their limits, and the weight could not move forward onto the hands).
    flat = _at(h, start, {**toes, **heels})
    hands = b.solve("hands down", held=flat, landing=_ahead(h, start, palms, flat), com_over=flat)
    b.add("hands down", hands, planted=both, touchdown=tuple(palms), contact_points=palms)
    # The weight forward over hands and flat feet, the CoM over their middle (onto hands
    # and toes at once, the heels rising, it is not followed: the hands lift and the
    # body sits back behind its heels).
    on_hands = {**_at(h, hands, palms), **flat}
    lean = _keyframe(h, hands, on_hands, {}, centre=True)
    b.add("onto the hands", lean, planted=both, contacts=tuple(palms), contact_points=palms)
    # Knees to the floor between the hands and the feet, the feet rolling onto the toes.
    on_four = _at(h, lean, {**palms, **toes})
    # The shoulders over the hands as the knees come down: an arm carrying weight at
    # an angle gives way at the shoulder.
    down_knees = _knees_ahead(h, knees, on_four)
    kneel = b.solve(
        "kneel down", held=on_four, landing=down_knees, above=_shoulders_over(h, on_four)
    )
    b.add_floor("kneel down", kneel, {**palms, **toes}, knees)
    on_knees = {**knees, **toes}
    if mode == "knees":  # Up onto the knees, the hands leaving the floor.
        final_q = _align(h, final, knees, _at(h, kneel, knees))
        down = _all_measured(h, final_q, contacts.required)
        b.add_floor("into pose", final_q, down)
        b.add_floor("hold", final_q, down, hold=hold)
        return b.plan(contacts)

    if mode == "knees_hands":  # The hands walk out to where the folded body has them.
        final_q = _align(h, final, knees, _at(h, kneel, knees))
        reach = _at(h, final_q, _all_measured(h, final_q, tuple(palms)))
    else:  # Hands and feet: first onto all fours (table top).
        fours = b.solve("all fours", held=_at(h, kneel, on_knees), landing=_free(palms))
        reach = _at(h, fours, palms)
    key = kneel
    for side in both:
        hand, other = f"{side}_hand", f"{_other(side)}_hand"
        stay = {**on_knees, other: b.phases[-1].contact_points[other]}
        key = b.solve(
            "hand forward",
            held=_at(h, key, stay),
            landing={hand: reach[hand]},
            start=_halfway(h, key, final_q if mode == "knees_hands" else fours),
        )
        b.add_floor(f"{side} hand forward", key, stay, {hand: reach[hand][:2]})
    if mode == "knees_hands":  # Sitting back, folded forward over the knees.
        down = _all_measured(h, final_q, contacts.required)
        b.add_floor("into pose", final_q, down)
        b.add_floor("hold", final_q, down, hold=hold)
        return b.plan(contacts)

    b.add_floor("all fours", fours, {**on_knees, **palms})
    final_q = _align(h, final, palms, _at(h, fours, palms))
    feet_down = _all_measured(h, final_q, ("left_foot", "right_foot"))
    key = fours
    stay = {**palms, **on_knees}
    for side in both:
        foot = f"{side}_foot"
        stay = {p: v for p, v in stay.items() if p not in (f"{side}_shin", foot)}
        landing = _at(h, final_q, {foot: feet_down[foot]})
        key = b.leg_back(key, side, held=_at(h, key, stay), landing=landing)
        b.add_floor(f"{side} leg back", key, stay, {foot: feet_down[foot]})
        stay = {**stay, foot: feet_down[foot]}
    hands_feet = _all_measured(h, final_q, contacts.required)
    b.add_floor("into pose", final_q, hands_feet)
    b.add_floor("hold", final_q, hands_feet, hold=hold)
    return b.plan(contacts)


Point = tuple[int, np.ndarray]  # (body id, (3,) point in its frame [m]).
Placed = tuple[int, np.ndarray, np.ndarray]  # A Point and where it is, (3,) world [m].


class _Builder:
    """The phases of one floor plan and the keyframe tools they share."""

    def __init__(self, h: Humanoid, start: np.ndarray) -> None:
        self.h = h
        self.start = start
        self.phases: list[Phase] = []
        self.t = 0.0

    def add(self, name: str, key: np.ndarray, planted=(), **kw) -> None:
        duration = kw.pop("hold", None) or FLOOR_PHASE_SECONDS[name]
        self.phases.append(
            Phase(
                name=name,
                start=self.t,
                duration=duration,
                keyframe=key,
                planted=tuple(planted),
                swing=None,
                **{"com": np.asarray(self.h.com(key), dtype=float), **kw},
            )
        )
        self.t += duration

    def add_floor(
        self,
        name: str,
        key: np.ndarray,
        contacts: Mapping[str, Point],
        touchdown: Mapping[str, Point] | None = None,
        hold: float | None = None,
    ) -> None:
        touchdown = touchdown or {}
        self.add(
            name,
            key,
            floor=True,
            contacts=tuple(contacts),
            touchdown=tuple(touchdown),
            contact_points={**contacts, **touchdown},
            hold=hold,
        )

    def plan(self, contacts) -> MotionPlan:
        return MotionPlan(
            start_qpos=self.start, phases=tuple(self.phases), stance=None, floor_contacts=contacts
        )

    def solve(
        self,
        name: str,
        *,
        held: Mapping[str, Placed],
        landing: Mapping[str, Placed | tuple[int, np.ndarray, None]],
        com_over: Mapping[str, Placed] | None = None,
        start: np.ndarray | None = None,
        centre: bool = False,
        above: Mapping[str, Placed] | None = None,
    ) -> np.ndarray:
        """Template ``name`` (or ``start``) with the ``held`` points at their world
        positions and the ``landing`` points on the floor (at their world positions
        where given), the CoM inside the polygon of them all (or of ``com_over``)."""
        if start is None:
            joints, pitch = _TEMPLATES[name]
            start = _template_qpos(self.h, joints, pitch)
        q = _align(self.h, start, {p: (b, l) for p, (b, l, _) in held.items()}, held)
        return _keyframe(self.h, q, held, landing, com_over, centre=centre, above=above)

    def leg_back(self, prev: np.ndarray, side: str, *, held, landing) -> np.ndarray:
        """``prev`` with the ``side`` leg stretched back onto the ``landing`` point, the
        ``held`` points staying."""
        h = self.h
        a = h.root_qpos_adr
        leg = {f"{side}_{name}": value for name, value in _LEG_BACK_DEG.items()}
        q = joint_pose(h, leg, root=prev[a : a + 7], base=prev)
        return _keyframe(h, q, held, landing)


def _world(h: Humanoid, q: np.ndarray, point: Point) -> np.ndarray:
    return _at(h, q, {"": point})[""][2]


def _at(
    h: Humanoid, q: np.ndarray, points: Mapping[str, Point]
) -> dict[str, tuple[int, np.ndarray, np.ndarray]]:
    """Part -> (body, local, where ``q`` has the point [m]), one forward kinematics."""
    data = mujoco.MjData(h.model)
    data.qpos[:] = q
    mujoco.mj_kinematics(h.model, data)
    return {p: (b, l, point_world(data, b, l).copy()) for p, (b, l) in points.items()}


def _free(points: Mapping[str, Point]) -> dict[str, tuple[int, np.ndarray, None]]:
    """Part -> (body, local, None): put on the floor, anywhere."""
    return {p: (b, l, None) for p, (b, l) in points.items()}


def _all_measured(h: Humanoid, q: np.ndarray, parts) -> dict[str, Point]:
    """Part -> where it touches the floor in ``q``
    (:func:`~humanoid_pose.robot.floor.contact_point`)."""
    return {p: contact_point(h, q, p) for p in parts}


def _ahead(
    h: Humanoid, q: np.ndarray, palms: Mapping[str, Point], feet: Mapping[str, Placed]
) -> dict[str, Placed]:
    """Where the hands go down in front of the feet: ``_HANDS_AHEAD`` ahead of the toes,
    shoulder width apart (the body's heading from ``q``'s root)."""
    a = h.root_qpos_adr
    rot = np.empty(9)
    mujoco.mju_quat2Mat(rot, q[a + 3 : a + 7])
    fwd = rot.reshape(3, 3)[:, 0].copy()
    fwd[2] = 0.0
    fwd /= np.linalg.norm(fwd)
    left = np.array([-fwd[1], fwd[0], 0.0])
    toes = np.mean([w for name, (_, _, w) in feet.items() if name.endswith("_foot")], axis=0)
    both = _at(h, q, palms)
    width = 0.5 * np.linalg.norm(both["left_hand"][2] - both["right_hand"][2])
    out = {}
    for part, (body, local) in palms.items():
        side = 1.0 if part.startswith("left") else -1.0
        spot = toes + _HANDS_AHEAD * fwd + side * max(width, 0.15) * left
        spot[2] = 0.0
        out[part] = (body, local, spot)
    return out


def _knees_ahead(
    h: Humanoid, knees: Mapping[str, Point], on_four: Mapping[str, Placed]
) -> dict[str, Placed]:
    """Where the knees come down: ``_KNEES_AHEAD`` in front of their own foot's toes,
    towards the hands."""
    out = {}
    for side in ("left", "right"):
        toe = on_four[f"{side}_foot"][2]
        hand = on_four[f"{side}_hand"][2]
        fwd = hand[:2] - toe[:2]
        fwd /= max(np.linalg.norm(fwd), 1e-9)
        spot = np.array([*(toe[:2] + _KNEES_AHEAD * fwd), 0.0])
        body, local = knees[f"{side}_shin"]
        out[f"{side}_shin"] = (body, local, spot)
    return out


def _shoulders_over(h: Humanoid, hands: Mapping[str, Placed]) -> dict[str, Placed]:
    """Each shoulder over its hand: an arm carrying weight straight up and down (at an
    angle the shoulder's servo gives way under it)."""
    m = h.model
    out = {}
    for side in ("left", "right"):
        site = h.keypoint_site_ids[KEYPOINT_INDEX[f"{side}_shoulder"]]
        body = int(m.site_bodyid[site])
        out[f"{side}_shoulder"] = (body, m.site_pos[site].copy(), hands[f"{side}_hand"][2])
    return out


def _other(side: str) -> str:
    return "right" if side == "left" else "left"


def _halfway(h: Humanoid, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The joints halfway between two keyframes, the root of ``a``."""
    out = a.copy()
    out[h.qpos_adr] = 0.5 * (a[h.qpos_adr] + b[h.qpos_adr])
    return out


def _part_xy(h: Humanoid, q: np.ndarray, part: str) -> np.ndarray:
    return _world(h, q, contact_point(h, q, part))[:2]


def _align(
    h: Humanoid,
    q: np.ndarray,
    points: Mapping[str, Point],
    targets: Mapping[str, tuple[int, np.ndarray, np.ndarray]],
) -> np.ndarray:
    """``q`` turned about z and shifted in xy so that its ``points`` fit where
    ``targets`` has them best in the least-squares sense (2-D Kabsch)."""
    if not points:
        return q
    placed = _at(h, q, points)
    pts = np.array([placed[p][2][:2] for p in points])
    want = np.array([targets[p][2][:2] for p in points])
    yaw = 0.0
    if len(pts) >= 2:
        a, b = pts - pts.mean(0), want - want.mean(0)
        yaw = float(np.arctan2(np.sum(a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]), np.sum(a * b)))
    c, s = np.cos(yaw), np.sin(yaw)
    rot = np.array([[c, -s], [s, c]])
    out = q.copy()
    r = h.root_qpos_adr
    root_xy = q[r : r + 2]
    out[r : r + 2] = want.mean(0) + rot @ (root_xy - pts.mean(0))
    quat = np.empty(4)
    turn = yaw_quat(yaw)
    mujoco.mju_mulQuat(quat, turn, q[r + 3 : r + 7])
    out[r + 3 : r + 7] = quat / np.linalg.norm(quat)
    return out


def _keyframe(
    h: Humanoid,
    q0: np.ndarray,
    held: Mapping[str, Placed],
    landing: Mapping[str, Placed | tuple[int, np.ndarray, None]],
    com_over: Mapping[str, Placed] | None = None,
    centre: bool = False,
    above: Mapping[str, Placed] | None = None,
) -> np.ndarray:
    """A configuration near ``q0`` with the ``held`` points at their world positions,
    the ``landing`` points on the floor (at their world positions when given) and the
    CoM inside the polygon of them all (or of ``com_over``'s points; over its centre
    with ``centre``)."""
    m = h.model
    configuration = mink.Configuration(m, q0.copy())
    tasks: list[mink.Task] = []
    for body, local, world in held.values():
        task = ContactPointTask(body, local, _POINT_COST)
        task.set_target(world)
        tasks.append(task)
    for body, local, world in landing.values():
        cost = _POINT_COST if world is not None else np.array([0.0, 0.0, _POINT_COST])
        task = ContactPointTask(body, local, cost)
        task.set_target(np.zeros(3) if world is None else world)
        tasks.append(task)
    for body, local, world in (above or {}).values():  # Over a point: x and y only.
        task = ContactPointTask(body, local, np.array([_POINT_COST, _POINT_COST, 0.0]))
        task.set_target(world)
        tasks.append(task)
    posture = mink.PostureTask(m, cost=1.0)
    posture.set_target(q0)
    tasks.append(posture)
    a = h.root_qpos_adr
    root = mink.FrameTask(h.root_body, "body", position_cost=0.0, orientation_cost=2.0)
    root.set_target(
        mink.SE3.from_rotation_and_translation(mink.SO3(q0[a + 3 : a + 7]), np.zeros(3))
    )
    tasks.append(root)
    com = mink.ComTask(cost=np.array([_COM_COST, _COM_COST, 0.0]))
    tasks.append(com)
    over = (*held.values(), *landing.values()) if com_over is None else com_over.values()
    points = [(b, l) for b, l, _ in over]
    limits = [mink.ConfigurationLimit(m)]
    for _ in range(_KEYFRAME_ITERATIONS):
        com.set_target(_com_inside(h, configuration.data, points, centre))
        try:
            vel = mink.solve_ik(configuration, tasks, 0.05, "daqp", damping=1e-3, limits=limits)
        except mink.NoSolutionFound:
            break
        configuration.integrate_inplace(vel, 0.05)
        # Kept left-right symmetric, one-sided steps too (a hand forward, a leg back
        # come out as both halfway): solved one-sided, plank and downward dog fell
        # moving the first hand forward (9.7 s) where symmetric keyframes bring them
        # onto all fours.
        configuration.update(_symmetric(h, configuration.q, y0=float(q0[a + 1])))
        if np.abs(vel).max() * 0.05 < 1e-5:
            break
    q = configuration.q.copy()
    q[a + 3 : a + 7] /= np.linalg.norm(q[a + 3 : a + 7])
    return q


def _symmetric(h: Humanoid, q: np.ndarray, y0: float) -> np.ndarray:
    """``q`` made left-right symmetric about the plane y = ``y0``: each joint the mean
    of itself and its mirror, the root with its pitch only."""
    joints = h.joints_from_qpos(q)
    mirror = mirror_joints(joints)
    if set(mirror) != set(joints):  # A robot whose joints do not pair by name.
        return q
    mean = {n: 0.5 * (joints[n] + mirror[n]) for n in joints}
    a = h.root_qpos_adr
    rot = np.empty(9)
    mujoco.mju_quat2Mat(rot, q[a + 3 : a + 7] / np.linalg.norm(q[a + 3 : a + 7]))
    rot = rot.reshape(3, 3)
    pitch = float(np.arctan2(rot[0, 2], rot[2, 2]))
    root = np.concatenate([[q[a], y0, q[a + 2]], [np.cos(pitch / 2), 0.0, np.sin(pitch / 2), 0.0]])
    return h.qpos_from_joints(mean, root=root)


def _com_inside(
    h: Humanoid, data: mujoco.MjData, points: list[Point], centre: bool = False
) -> np.ndarray:
    """Where the keyframe IK pulls the CoM: where it is when it is ``_COM_MARGIN`` inside
    the polygon of the floor points, else towards the polygon's centre until it is."""
    mujoco.mj_comPos(h.model, data)
    com = data.subtree_com[h.root_body_id].copy()
    poly = convex_hull_xy(np.array([point_world(data, b, l)[:2] for b, l in points]))
    if len(poly) < 3:
        return com
    if centre:  # A little of the way at each step: a far target turns the IK inside out.
        towards = poly.mean(axis=0) - com[:2]
        dist = float(np.linalg.norm(towards))
        if dist > 1e-9:
            com[:2] += towards / dist * min(dist, 0.01)
        return com
    # At most half as deep as the polygon's centre is: a foot's sole is narrow.
    com[:2] = move_inside(com[:2], poly, _COM_MARGIN)
    return com


def _template_qpos(h: Humanoid, joints_deg: Mapping[str, float], pitch_deg: float) -> np.ndarray:
    """A template keyframe on the floor: the joints of ``models/humanoid.xml`` (both
    sides for limb joints) and the root pitched by ``pitch_deg``; for another robot,
    our humanoid's keypoints of it retargeted by the pose IK."""
    root = np.concatenate([[0.0, 0.0, 1.0], root_quat_from_rpy((0.0, np.deg2rad(pitch_deg), 0.0))])
    if not all(f"left_{n}" in h.joint_names for n in ("hip_y", "knee")):
        ours = load_humanoid()
        keypoints = ours.keypoint_positions(_template_qpos(ours, joints_deg, pitch_deg))
        return solve_ik(keypoints, h, support="seated").qpos
    return h.place_on_floor(joint_pose(h, joints_deg, root=root), "seated")


def _seated_legs_out(h: Humanoid, sit: np.ndarray) -> np.ndarray:
    """Sitting upright with the legs stretched along the floor, the seat where ``sit``
    has it (the seated motion's last keyframe before lying back)."""
    q = _template_qpos(h, {"hip_y": 90, "shoulder_y": 10, "shoulder_x": 12}, 0.0)
    a = h.root_qpos_adr
    q[a : a + 2] += _part_xy(h, sit, "pelvis") - _part_xy(h, q, "pelvis")
    return q
