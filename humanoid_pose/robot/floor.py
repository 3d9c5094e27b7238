"""Floor contacts: which body parts carry a posture on the floor, and where they touch.

A standing posture is carried by its feet; a floor posture by other parts as well:
hands and feet (plank, downward dog), knees and shins (kneeling), knees, shins and
hands (child's pose), the back (lying on it). The *parts* are named from the
keypoint sites of any humanoid robot (a part is the body carrying a keypoint site,
with the bodies below it that no other part claims):

==================  ============================================================
part                body
==================  ============================================================
``{side}_foot``     the foot (the robot map's foot body)
``{side}_hand``     the body of the wrist keypoint (the forearm and the hand)
``{side}_shin``     the body of the knee keypoint (the shank, the knee on it)
``{side}_thigh``    the body of the hip keypoint
``{side}_upper_arm``the body of the shoulder keypoint
``head``            the body of the head keypoint
``torso``           the body of the neck keypoint (chest and back)
``pelvis``          the root body (the seat)
==================  ============================================================

:data:`FLOOR_CONTACTS` says, per floor support, which parts must touch the floor in
the held posture and which may: a part that touches and is in neither is an
*unplanned contact* (a plank's belly, a kneeling body's hands), the sign of a
collapse. Pure geometry on MuJoCo kinematics; no simulation.
"""

from __future__ import annotations

# MuJoCo reads MUJOCO_GL once, when it is first imported: choose it first (see _gl).
from humanoid_pose import _gl  # noqa: F401

# isort: split
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from types import MappingProxyType

import mink
import mujoco
import numpy as np
import numpy.typing as npt

from humanoid_pose.robot.humanoid import FLOOR_SUPPORTS, Humanoid
from humanoid_pose.robot.support import signed_margin
from humanoid_pose.skeleton import KEYPOINT_INDEX

__all__ = [
    "PARTS",
    "FloorContacts",
    "FLOOR_CONTACTS",
    "is_floor_support",
    "contacts_of",
    "body_parts",
    "part_geoms",
    "parts_on_floor",
    "contact_point",
    "floor_support_from_keypoints",
    "ContactPointTask",
    "point_world",
    "rest_on_floor",
    "move_inside",
    "FEATURES",
    "feature_point",
]

_SIDES = ("left", "right")
PARTS = (
    *(f"{s}_{p}" for p in ("foot", "hand", "shin", "thigh", "upper_arm") for s in _SIDES),
    "head",
    "torso",
    "pelvis",
)
"""Every part name, in the order a body is claimed (the first part that claims a body
keeps it: a robot whose wrist and elbow keypoints share a body gives it to the hand)."""


@dataclass(frozen=True)
class FloorContacts:
    """The parts a floor support puts on the floor.

    Attributes:
        required: Parts that carry the held posture: each must touch the floor.
        allowed: Parts that may touch as well (a kneeling body's thighs near the
            knees); any other part touching is an unplanned contact.
    """

    required: tuple[str, ...]
    allowed: tuple[str, ...] = ()

    @property
    def planned(self) -> frozenset[str]:
        """Every part allowed on the floor (required or allowed)."""
        return frozenset(self.required) | frozenset(self.allowed)


def _both(*parts: str) -> tuple[str, ...]:
    return tuple(f"{s}_{p}" for p in parts for s in _SIDES)


FLOOR_CONTACTS: Mapping[str, FloorContacts] = MappingProxyType(
    {
        "hands_feet": FloorContacts(_both("hand", "foot")),
        "knees": FloorContacts(_both("shin", "foot"), _both("thigh")),
        "knees_hands": FloorContacts(_both("shin", "hand", "foot"), _both("thigh", "upper_arm")),
        "back": FloorContacts(
            ("pelvis", "torso"), (*_both("foot", "hand", "shin", "thigh", "upper_arm"), "head")
        ),
    }
)
"""Floor support -> :class:`FloorContacts` (the supports of
:data:`~humanoid_pose.robot.humanoid.FLOOR_SUPPORTS`)."""

_LOW = 0.12  # A knee, hip or shoulder this close above the lowest keypoint is down [m].
# A wrist or an ankle this close: a plank's ankles are its toes' height above the floor
# (0.09 m in the catalog's, 0.19 m in the plank learned from 150 library images).
_LOW_HAND_FOOT = 0.2


def contacts_of(h: Humanoid, support: str) -> FloorContacts:
    """:data:`FLOOR_CONTACTS` of ``support`` for this robot: the parts it has colliding
    geometry on (the G1's chest carries none, so lying on its back it must rest on its
    pelvis, not its torso)."""
    have = set(part_geoms(h))
    contacts = FLOOR_CONTACTS[support]
    return FloorContacts(
        tuple(p for p in contacts.required if p in have),
        tuple(p for p in contacts.allowed if p in have),
    )


def is_floor_support(support: str) -> bool:
    """Whether a support mode is one of the floor supports."""
    return support in FLOOR_SUPPORTS


def body_parts(h: Humanoid) -> dict[int, str]:
    """Body id -> part name for every body of the robot below the world.

    A body carrying a part's keypoint site is that part; any other body belongs to
    its nearest ancestor's part (a hand body below the wrist's, toes below the
    foot), the root's bodies to "pelvis".
    """
    m = h.model
    site_body = {n: int(m.site_bodyid[h.keypoint_site_ids[i]]) for n, i in KEYPOINT_INDEX.items()}
    anchors: dict[int, str] = {}
    keypoint_of = {"hand": "wrist", "shin": "knee", "thigh": "hip", "upper_arm": "shoulder"}
    for part in PARTS:
        if part.endswith("_foot"):
            body = m.body(h.feet[part.split("_")[0]].body).id
        elif part == "pelvis":
            body = h.root_body_id
        elif part in ("head", "torso"):
            body = site_body["head" if part == "head" else "neck"]
        else:
            side, kind = part.split("_", 1)
            body = site_body[f"{side}_{keypoint_of[kind]}"]
        anchors.setdefault(int(body), part)
    out: dict[int, str] = {}
    for b in range(1, m.nbody):
        a = b
        while a > 0 and a not in anchors:
            a = int(m.body_parentid[a])
        out[b] = anchors.get(a, "pelvis")
    return out


def part_geoms(h: Humanoid, parts: Sequence[str] | None = None) -> dict[str, np.ndarray]:
    """Part -> ids of its colliding geoms (every part with one, or those in ``parts``)."""
    owner = body_parts(h)
    out: dict[str, list[int]] = {}
    for g in h.body_geom_ids():
        part = owner[int(h.model.geom_bodyid[g])]
        if parts is None or part in parts:
            out.setdefault(part, []).append(int(g))
    return {p: np.array(ids, dtype=int) for p, ids in out.items()}


def parts_on_floor(h: Humanoid, qpos: npt.ArrayLike, tol: float = 0.02) -> tuple[str, ...]:
    """Parts whose lowest point is within ``tol`` of the body's lowest point [m], in
    :data:`PARTS` order: what a pose placed on the floor rests on."""
    data = mujoco.MjData(h.model)
    data.qpos[:] = np.asarray(qpos, dtype=float)
    mujoco.mj_kinematics(h.model, data)
    lows = {p: float(h.geom_points(data, g)[:, 2].min()) for p, g in part_geoms(h).items()}
    floor = min(lows.values())
    return tuple(p for p in PARTS if p in lows and lows[p] <= floor + tol)


def contact_point(
    h: Humanoid, qpos: npt.ArrayLike, part: str, tol: float = 0.005
) -> tuple[int, np.ndarray]:
    """Where ``part`` touches the floor in ``qpos``, fixed to the body it lies on.

    The mean of the part's surface points within ``tol`` of its lowest one: a hand's
    fingertip end, a foot's toe edge when it stands on its toes, the middle of a
    shin lying on the floor.

    Returns:
        ``(body id, (3,) point in that body's frame [m])``.
    """
    geoms = part_geoms(h, [part]).get(part)
    if geoms is None:
        raise ValueError(f"{h.name!r} has no colliding geom on part {part!r}.")
    data = mujoco.MjData(h.model)
    data.qpos[:] = np.asarray(qpos, dtype=float)
    mujoco.mj_kinematics(h.model, data)
    per_geom = [(g, h.geom_points(data, np.array([g]))) for g in geoms]
    g, pts = min(per_geom, key=lambda gp: gp[1][:, 2].min())
    low = pts[pts[:, 2] <= pts[:, 2].min() + tol].mean(axis=0)
    body = int(h.model.geom_bodyid[g])
    local = data.xmat[body].reshape(3, 3).T @ (low - data.xpos[body])
    return body, local


def floor_support_from_keypoints(keypoints: npt.ArrayLike) -> str | None:
    """The floor support of a z-up skeleton, from which keypoints rest near its lowest.

    Args:
        keypoints: (14, 3) z-up [m] (a retargeted or lifted skeleton).

    Returns:
        "hands_feet" (both wrists and both ankles low, the knees not), "knees_hands"
        (knees and wrists low, the hips not), "knees" (knees low, wrists and hips
        not), "back" (shoulders and hips low), or None (no floor support: the feet
        or the seat carry it).
    """
    k = np.asarray(keypoints, dtype=float)
    i = KEYPOINT_INDEX
    z = k[:, 2] - k[:, 2].min()

    def low(name: str, tol: float = _LOW) -> bool:
        return bool(max(z[i[f"left_{name}"]], z[i[f"right_{name}"]]) < tol)

    if low("shoulder") and low("hip"):
        return "back"
    if low("hip"):
        return None  # Seated: the seat carries it.
    if low("knee"):
        return "knees_hands" if low("wrist") else "knees"
    if low("wrist", _LOW_HAND_FOOT) and low("ankle", _LOW_HAND_FOOT):
        return "hands_feet"
    return None


def point_world(data: mujoco.MjData, body: int, local: np.ndarray) -> np.ndarray:
    """(3,) world position [m] of a point fixed to ``body`` at ``local`` (its frame)."""
    return data.xpos[body] + data.xmat[body].reshape(3, 3) @ local


class ContactPointTask(mink.Task):
    """Hold a point fixed to a body at a world position (a hand or a knee on the floor).

    mink's ``FrameTask`` holds a body's or a site's frame; a contact is a point of a
    body's surface that no site marks (where the fingertips of a hand, or the toes of
    a foot on its toes, touch the floor), and only its position matters: the body may
    turn about it, as a foot rolls onto its toes.

    Args:
        body: MuJoCo body id.
        local: (3,) the point in the body's frame [m].
        cost: Cost per world axis (x, y, z), or one for all three.
    """

    def __init__(self, body: int, local: npt.ArrayLike, cost: npt.ArrayLike = 100.0) -> None:
        super().__init__(cost=np.broadcast_to(np.asarray(cost, dtype=float), (3,)).copy())
        self.body = int(body)
        self.local = np.asarray(local, dtype=float).copy()
        self.target = np.zeros(3)

    def set_target(self, target: npt.ArrayLike) -> None:
        """Where the point should be, (3,) world [m]."""
        self.target = np.asarray(target, dtype=float).copy()

    def compute_error(self, configuration: mink.Configuration) -> np.ndarray:
        return point_world(configuration.data, self.body, self.local) - self.target

    def compute_jacobian(self, configuration: mink.Configuration) -> np.ndarray:
        data = configuration.data
        jac = np.zeros((3, configuration.model.nv))
        p = point_world(data, self.body, self.local)
        mujoco.mj_jac(configuration.model, data, jac, None, p, self.body)
        return jac


def rest_on_floor(
    h: Humanoid, qpos: npt.ArrayLike, parts: Sequence[str], iterations: int = 100
) -> np.ndarray:
    """``qpos`` moved as little as it takes for every one of ``parts`` to touch the floor.

    A pose solved from bone directions rests on its lowest point only (a downward
    dog on its feet, the hands a few centimetres up). A small mink IK brings each
    part's lowest point to the floor (a task on its height alone) while a posture
    task keeps the joints, mostly by turning the root; then the body is set down.

    Args:
        h: The humanoid.
        qpos: (nq,) a pose on the floor.
        parts: Parts that must touch (:data:`PARTS` names).
        iterations: Largest number of IK steps.

    Returns:
        (nq,) the pose resting on ``parts`` (each within a few millimetres of the floor).
    """
    q0 = h.place_on_floor(np.asarray(qpos, dtype=float), "seated")
    m = h.model
    configuration = mink.Configuration(m, q0.copy())
    tasks: list[mink.Task] = []
    for part in parts:
        body, local = contact_point(h, q0, part)
        task = ContactPointTask(body, local, np.array([0.0, 0.0, 100.0]))
        task.set_target(np.zeros(3))
        tasks.append(task)
    posture = mink.PostureTask(m, cost=10.0)
    posture.set_target(q0)
    tasks.append(posture)
    limits = [mink.ConfigurationLimit(m)]
    for _ in range(iterations):
        try:
            vel = mink.solve_ik(configuration, tasks, 0.05, "daqp", damping=1e-3, limits=limits)
        except mink.NoSolutionFound:
            break
        configuration.integrate_inplace(vel, 0.05)
        if np.abs(vel).max() * 0.05 < 1e-6:
            break
    q = configuration.q.copy()
    a = h.root_qpos_adr
    q[a + 3 : a + 7] /= np.linalg.norm(q[a + 3 : a + 7])
    return h.place_on_floor(q, "seated")


FEATURES = {
    "foot": ("toes", "toe tops", "heel"),
    "shin": ("knee",),
    "hand": ("palm",),
}
"""Named points of a part that a motion puts on the floor (see :func:`feature_point`)."""

_FEATURE_TOL = 0.006  # Surface points this close to an extreme belong to it [m].


def feature_point(h: Humanoid, part: str, feature: str) -> tuple[int, np.ndarray]:
    """A named point of a part, fixed to its body, from the neutral stance's geometry.

    * foot: ``toes`` (the front edge of the sole: a foot on its toes, tucked under),
      ``toe tops`` (the front edge of the foot's top: toes pointed back), ``heel``;
    * shin: ``knee`` (the front of the shank at the knee, what a kneeling body
      rests on);
    * hand: ``palm`` (the end of the hand: what an arm propping the body rests on).

    The body faces +x in the neutral stance (:mod:`humanoid_pose.robot.model`): front is
    +x, bottom is -z there.

    Returns:
        ``(body id, (3,) point in that body's frame [m])``.
    """
    kind = part.split("_", 1)[1] if "_" in part else part
    if feature not in FEATURES.get(kind, ()):
        raise ValueError(f"Part {part!r} has no feature {feature!r}; it has {FEATURES.get(kind)}.")
    geoms = part_geoms(h, [part]).get(part)
    if geoms is None:
        raise ValueError(f"{h.name!r} has no colliding geom on part {part!r}.")
    m = h.model
    data = mujoco.MjData(m)
    data.qpos[:] = h.neutral_qpos()
    mujoco.mj_kinematics(m, data)
    pts = h.geom_points(data, geoms)
    if kind == "foot":
        front = pts[pts[:, 0] >= pts[:, 0].max() - 0.02]
        if feature == "toes":
            sel = front[front[:, 2] <= front[:, 2].min() + _FEATURE_TOL]
        elif feature == "toe tops":
            sel = front[front[:, 2] >= front[:, 2].max() - _FEATURE_TOL]
        else:
            back = pts[pts[:, 0] <= pts[:, 0].min() + 0.02]
            sel = back[back[:, 2] <= back[:, 2].min() + _FEATURE_TOL]
    elif kind == "shin":
        knee = data.site_xpos[h.keypoint_site_ids[KEYPOINT_INDEX[part.replace("shin", "knee")]]]
        # The front of the shank's end at the knee (a capsule's end sphere; another
        # shape: 5 cm in front of the knee keypoint).
        sel = (knee + [0.05, 0.0, -0.03])[None]
        for g in geoms:
            if m.geom_type[g] == mujoco.mjtGeom.mjGEOM_CAPSULE:
                axis = data.geom_xmat[g].reshape(3, 3)[:, 2] * m.geom_size[g][1]
                ends = data.geom_xpos[g] + np.outer([-1.0, 1.0], axis)
                top = ends[np.argmin(np.linalg.norm(ends - knee, axis=1))]
                sel = (top + [m.geom_size[g][0], 0.0, 0.0])[None]
                break
    else:  # The hand hangs in the neutral stance: its end is its lowest point.
        sel = pts[pts[:, 2] <= pts[:, 2].min() + _FEATURE_TOL]
    point = sel.mean(axis=0)
    # The body the point is fixed to: the part's geom nearest it.
    near_geom = min(
        geoms, key=lambda g: np.linalg.norm(h.geom_points(data, [g]) - point, axis=1).min()
    )
    body = int(m.geom_bodyid[near_geom])
    local = data.xmat[body].reshape(3, 3).T @ (point - data.xpos[body])
    return body, local


def move_inside(point: npt.ArrayLike, polygon: np.ndarray, margin: float) -> np.ndarray:
    """(2,) ``point`` moved towards the centre of a convex ``polygon`` until it is
    ``margin`` inside its edge, or half as deep as the centre is, whichever is less
    (a narrow polygon has no point a full margin in) [m]. Unchanged when already
    that deep, or when the polygon has fewer than three vertices.

    Args:
        point: (2,) xy [m].
        polygon: (K, 2) counter-clockwise vertices [m].
        margin: Depth wanted [m].
    """
    p = np.asarray(point, dtype=float)[:2].copy()
    if len(polygon) < 3:
        return p
    centre = polygon.mean(axis=0)
    depth = min(margin, 0.5 * signed_margin(centre, polygon))
    d = signed_margin(p, polygon)
    if d >= depth:
        return p
    towards = centre - p
    dist = float(np.linalg.norm(towards))
    if dist > 1e-9:
        p += towards / dist * min(depth - d, dist)
    return p
