"""The compiled humanoid: keypoint sites, joints, feet, support modes and kinematics.

A :class:`Humanoid` wraps a compiled ``mujoco.MjModel`` with what the pipeline
needs: a site at each of the 14 keypoints of :mod:`humanoid_pose.skeleton`
(named exactly as :data:`~humanoid_pose.skeleton.KEYPOINTS`), the actuated hinge
joints and their ranges, the feet and their soles (for support polygons), and
forward kinematics helpers. :mod:`humanoid_pose.robot.model` builds one from an MJCF
file and a robot map (:func:`~humanoid_pose.robot.model.load_humanoid`).

Conventions: world frame z up, [m]; at identity root orientation our humanoid
faces +x and its left is +y. ``qpos`` is MuJoCo's generalised position; the root
is a free joint ``(x, y, z, qw, qx, qy, qz)``.

Over the 300-line guide (about 600 lines) because it is one concept: the compiled
model's kinematic queries.
"""

from __future__ import annotations

# MuJoCo reads MUJOCO_GL once, when it is first imported: choose it first (see _gl).
from humanoid_pose import _gl  # noqa: F401

# isort: split
import threading
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import mujoco
import numpy as np
import numpy.typing as npt

from humanoid_pose.errors import InvalidModelError, UnknownNameError
from humanoid_pose.robot.support import convex_hull_xy
from humanoid_pose.skeleton import KEYPOINTS, NUM_KEYPOINTS

__all__ = [
    "FLOOR_SUPPORTS",
    "SUPPORTS",
    "Support",
    "KeypointSite",
    "KeypointMap",
    "Foot",
    "MODEL_NAMES",
    "Humanoid",
]

FLOOR_SUPPORTS = ("hands_feet", "knees", "knees_hands", "back")
"""Support modes of postures on the floor: hands and feet (plank, downward dog), knees
and shins (kneeling upright), knees, shins and hands (child's pose), the back (lying
on it). :mod:`humanoid_pose.robot.floor` names the body parts each one puts on the floor."""

SUPPORTS = ("both", "left", "right", "seated", *FLOOR_SUPPORTS)
"""Valid support modes: which feet carry the body ("seated": the lowest geom does; the
floor supports: the parts :data:`humanoid_pose.robot.floor.FLOOR_CONTACTS` names)."""

Support = Literal["both", "left", "right", "seated", "hands_feet", "knees", "knees_hands", "back"]


@dataclass(frozen=True)
class KeypointSite:
    """Where a keypoint sits on a robot: a body and an offset in its frame.

    Attributes:
        body: Name of the MJCF body the keypoint is attached to.
        offset: Position of the keypoint in the body's frame [m].
    """

    body: str
    offset: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        offset = np.asarray(self.offset, dtype=float)
        if offset.shape != (3,) or not np.isfinite(offset).all():
            raise ValueError(
                f"offset must be 3 finite numbers of shape (3,). Got {np.shape(self.offset)}: "
                f"{self.offset!r}."
            )
        object.__setattr__(self, "offset", tuple(float(v) for v in offset))


KeypointMap = Mapping[str, KeypointSite]
"""Keypoint name (one of :data:`~humanoid_pose.skeleton.KEYPOINTS`) -> :class:`KeypointSite`."""


@dataclass(frozen=True)
class Foot:
    """A foot of the humanoid.

    Attributes:
        side: "left" or "right".
        body: Name of the foot body (the ankle keypoint's body).
        sole_geoms: Names of the geoms that touch the floor when standing (the
            colliding geoms of the foot body and its descendants, e.g. toes).
    """

    side: str
    body: str
    sole_geoms: tuple[str, ...]


MODEL_NAMES = ("humanoid", "dm_suite", "cmu", "g1")
"""Built-in model names accepted by :func:`load_humanoid` (each a robot map file in
``humanoid_pose/data/robots``; "g1" needs ``humanoid-pose robots fetch g1`` first)."""


def _sample_geom_points(
    model: mujoco.MjModel, data: mujoco.MjData, gid: int, sole: bool = False
) -> np.ndarray:
    """World points on a geom that include its lowest point and cover its base.

    Boxes (and meshes, through their bounding box) give their 8 corners, spheres
    their bottom point, capsules the bottom points of their end spheres,
    ellipsoids their lowest point, cylinders their rim. With ``sole``, a box gives
    only the 4 corners of its local -z face: a sole stands on its bottom face,
    not on its toe or heel.
    """
    kind = model.geom_type[gid]
    pos = data.geom_xpos[gid]
    rot = data.geom_xmat[gid].reshape(3, 3)
    size = model.geom_size[gid]
    down = np.array([0.0, 0.0, 1.0])
    if kind == mujoco.mjtGeom.mjGEOM_SPHERE:
        return (pos - size[0] * down)[None]
    if kind == mujoco.mjtGeom.mjGEOM_CAPSULE:
        ends = pos + np.outer([-1.0, 1.0], rot[:, 2] * size[1])
        return ends - size[0] * down
    if kind == mujoco.mjtGeom.mjGEOM_ELLIPSOID:
        shape = rot @ np.diag(size**2) @ rot.T
        extreme = shape @ down / np.sqrt(down @ shape @ down)
        return (pos - extreme)[None]
    if kind == mujoco.mjtGeom.mjGEOM_CYLINDER:
        angles = np.linspace(0, 2 * np.pi, 12, endpoint=False)
        rim = np.stack([np.cos(angles), np.sin(angles), np.zeros_like(angles)], 1) * size[0]
        pts = [pos + rot @ (rim[i] + [0, 0, s * size[1]]) for s in (-1, 1) for i in range(12)]
        return np.asarray(pts)
    if kind == mujoco.mjtGeom.mjGEOM_BOX:
        centre, half = np.zeros(3), size[:3]
    elif kind == mujoco.mjtGeom.mjGEOM_PLANE:
        return np.empty((0, 3))
    else:  # Mesh, hfield, sdf: their local bounding box.
        aabb = model.geom_aabb[gid]
        centre, half = aabb[:3], aabb[3:]
    signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)])
    if sole and kind == mujoco.mjtGeom.mjGEOM_BOX:
        signs = signs[signs[:, 2] < 0]
    return pos + (centre + signs * half) @ rot.T


class Humanoid:
    """A compiled humanoid with keypoint sites, joints, feet and kinematics helpers.

    Treat it as immutable. Its methods share one private ``MjData`` for forward
    kinematics, so one instance must not be used from several threads at once
    (processes are fine: each unpickles its own).

    Attributes:
        model: The compiled ``mujoco.MjModel``.
        name: "humanoid", "dm_suite", "cmu", or the MJCF file's stem.
        path: The MJCF file it was loaded from.
        keypoint_map: The map used to place the keypoint sites.
        keypoint_site_ids: (14,) site ids in :data:`~humanoid_pose.skeleton.KEYPOINTS` order.
        joint_names: Names of the actuated hinge joints (all hinges if none is actuated).
        joint_ids: (J,) their joint ids.
        joint_ranges: (J, 2) their ranges [rad] (unlimited joints: [-pi, pi]).
        qpos_adr: (J,) their addresses in ``qpos``.
        dof_adr: (J,) their addresses in ``qvel``.
        actuator_joint: Actuator name -> joint name, for actuators driving a joint.
        root_body: Name of the body carrying the free joint.
        root_qpos_adr: Address of the free joint's 7 values in ``qpos``.
        feet: "left" and "right" -> :class:`Foot`.
        floor_geom: Id of the floor plane geom, or -1 when the model has none.
        map_path: The robot map file it was loaded through, or None.
        self_collision: (geom names, minimum distance [m]) the IK keeps apart, or None.
        ik_seeds: Further IK starting poses (joint -> angle [rad]) from the robot map.
        ankle_feedback: (gain, lead [s]) of the balance controller's ankle moment from
            the robot map (see :mod:`humanoid_pose.robot.mapfile`), or None.
        phase_durations: Motion phase name -> duration [s] from the robot map.
    """

    def __init__(
        self,
        model: mujoco.MjModel,
        name: str,
        path: Path,
        keypoint_map: KeypointMap,
        neutral_root_quat: npt.ArrayLike | None = None,
        scene: bool = True,
        neutral_joints: Mapping[str, float] | None = None,
        feet: Mapping[str, tuple[str, Sequence[str]]] | None = None,
        self_collision: tuple[tuple[str, ...], float] | None = None,
        map_path: Path | None = None,
        ik_seeds: Sequence[Mapping[str, float]] = (),
        ankle_feedback: tuple[float, float] | None = None,
        phase_durations: Mapping[str, float] | None = None,
    ) -> None:
        self.model = model
        self.map_path = Path(map_path) if map_path is not None else None
        self.self_collision = self_collision
        self.ik_seeds = tuple(dict(seed) for seed in ik_seeds)
        self.ankle_feedback = ankle_feedback
        self.phase_durations = dict(phase_durations or {})
        self.name = name
        self.path = Path(path)
        self.keypoint_map = dict(keypoint_map)
        self.scene = scene
        self._data = mujoco.MjData(model)
        self._lock = threading.Lock()

        self.keypoint_site_ids = np.array(
            [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, k) for k in KEYPOINTS]
        )
        free = np.flatnonzero(model.jnt_type == mujoco.mjtJoint.mjJNT_FREE)
        if len(free) == 0:
            raise InvalidModelError(f"Model {name!r} has no free joint for its root.")
        root_joint = int(free[0])
        self.root_qpos_adr = int(model.jnt_qposadr[root_joint])
        self._root_body_id = int(model.jnt_bodyid[root_joint])
        self.root_body = model.body(self._root_body_id).name

        hinge = model.jnt_type == mujoco.mjtJoint.mjJNT_HINGE
        self.actuator_joint: dict[str, str] = {}
        actuated: set[int] = set()
        for a in range(model.nu):
            if model.actuator_trntype[a] == mujoco.mjtTrn.mjTRN_JOINT:
                j = int(model.actuator_trnid[a, 0])
                self.actuator_joint[model.actuator(a).name or f"actuator{a}"] = model.joint(j).name
                actuated.add(j)
        ids = [j for j in range(model.njnt) if hinge[j] and (j in actuated or not actuated)]
        if not ids:
            # A body with no hinge cannot take a posture; say so here, not with an
            # IndexError in the IK or the physics later.
            what = "actuated hinge joint" if actuated else "hinge joint"
            raise InvalidModelError(
                f"Model {name!r} has no {what}: a humanoid needs hinge joints to take a "
                f"posture ({model.njnt} joints, {int(hinge.sum())} hinges, {model.nu} actuators)."
            )
        self.joint_ids = np.array(ids, dtype=int)
        self.joint_names: tuple[str, ...] = tuple(model.joint(j).name for j in ids)
        ranges = model.jnt_range[self.joint_ids].copy()
        unlimited = ~model.jnt_limited[self.joint_ids].astype(bool)
        ranges[unlimited] = (-np.pi, np.pi)
        self.joint_ranges = ranges
        self.qpos_adr = model.jnt_qposadr[self.joint_ids].copy()
        self.dof_adr = model.jnt_dofadr[self.joint_ids].copy()
        self._joint_index = {n: i for i, n in enumerate(self.joint_names)}
        for arr in (self.keypoint_site_ids, self.joint_ids, self.joint_ranges, self.qpos_adr):
            arr.setflags(write=False)

        given = dict(feet or {})
        self.feet = {side: self._make_foot(side, given.get(side)) for side in ("left", "right")}
        floors = [
            g
            for g in range(model.ngeom)
            if model.geom_type[g] == mujoco.mjtGeom.mjGEOM_PLANE and model.geom_bodyid[g] == 0
        ]
        self.floor_geom = floors[0] if floors else -1

        root = model.qpos0[self.root_qpos_adr : self.root_qpos_adr + 7].copy()
        if neutral_root_quat is not None:
            root[3:] = neutral_root_quat
        self._neutral_root = root
        self._neutral_joints = dict(neutral_joints or {})

    def _make_foot(self, side: str, given: tuple[str, Sequence[str]] | None = None) -> Foot:
        model = self.model
        if given is not None:  # A robot map's feet: body and sole geoms by name.
            body_name, soles = given
            ids = np.array([mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, g) for g in soles])
            self.__dict__.setdefault("_sole_ids", {})[side] = ids
            return Foot(side=side, body=body_name, sole_geoms=tuple(soles))
        site = self.keypoint_site_ids[KEYPOINTS.index(f"{side}_ankle")]
        body = int(model.site_bodyid[site])
        subtree = {body}
        for b in range(body + 1, model.nbody):
            if model.body_parentid[b] in subtree:
                subtree.add(b)
        geoms = tuple(
            model.geom(g).name or f"geom{g}"
            for g in range(model.ngeom)
            if model.geom_bodyid[g] in subtree
            and (model.geom_contype[g] or model.geom_conaffinity[g])
        )
        if not geoms:
            raise InvalidModelError(
                f"The {side} foot (body {model.body(body).name!r}) has no colliding geom "
                "to serve as a sole."
            )
        self.__dict__.setdefault("_sole_ids", {})[side] = np.array(
            [g for g in range(model.ngeom) if (model.geom(g).name or f"geom{g}") in geoms]
        )
        return Foot(side=side, body=model.body(body).name, sole_geoms=geoms)

    def __repr__(self) -> str:
        return (
            f"Humanoid(name={self.name!r}, path={str(self.path)!r}, "
            f"joints={len(self.joint_names)}, mass={self.total_mass:.1f} kg)"
        )

    def spec_copy(self) -> mujoco.MjSpec | None:
        """A copy of the uncompiled model this humanoid was compiled from (keypoint
        sites, servos, free root and scene added), for exports that edit it; None
        for a humanoid built from a compiled model alone or unpickled."""
        spec = getattr(self, "_spec", None)
        return None if spec is None else spec.copy()

    def __getstate__(self) -> dict:
        state = self.__dict__.copy()
        del state["_data"], state["_lock"]
        state.pop("_spec", None)  # An MjSpec does not pickle; workers do not edit it.
        return state

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self._data = mujoco.MjData(self.model)
        self._lock = threading.Lock()

    # ----------------------------------------------------------------- basics
    @property
    def total_mass(self) -> float:
        """Mass of the humanoid [kg]."""
        return float(self.model.body_subtreemass[self._root_body_id])

    @property
    def source_path(self) -> Path:
        """What :func:`load_humanoid` reloads it from: the robot map file of a user's
        map, else the MJCF file (built-in models reload by :attr:`name`)."""
        if self.map_path is not None and self.name not in MODEL_NAMES:
            return self.map_path
        return self.path

    @property
    def nq(self) -> int:
        return int(self.model.nq)

    def joint_index(self, name: str) -> int:
        """Index of an actuated joint in :attr:`joint_names`.

        Raises:
            UnknownNameError: For a name that is not an actuated joint.
        """
        try:
            return self._joint_index[name]
        except KeyError:
            raise UnknownNameError("joint", name, self.joint_names) from None

    def _check_qpos(self, qpos: npt.ArrayLike, name: str = "qpos") -> np.ndarray:
        arr = np.array(qpos, dtype=float)
        if arr.ndim not in (1, 2) or arr.shape[-1] != self.model.nq:
            raise ValueError(
                f"{name} must have shape ({self.model.nq},) or (N, {self.model.nq}). "
                f"Got {arr.shape}."
            )
        if not np.isfinite(arr).all():
            raise ValueError(f"{name} contains NaN or infinite values.")
        return arr

    def _kinematics(self, qpos: np.ndarray) -> mujoco.MjData:
        data = self._data
        data.qpos[:] = qpos
        mujoco.mj_kinematics(self.model, data)
        return data

    # ------------------------------------------------------------ qpos helpers
    def neutral_qpos(self) -> np.ndarray:
        """Standing qpos: every joint at its neutral value, root upright, feet on the floor.

        Returns:
            (nq,) qpos.
        """
        qpos = self.model.qpos0.copy()
        qpos[self.root_qpos_adr : self.root_qpos_adr + 7] = self._neutral_root
        # Some models (the CMU humanoid) have qpos0 outside a joint's range.
        m = self.model
        for j in range(m.njnt):
            if m.jnt_limited[j] and m.jnt_type[j] in (
                mujoco.mjtJoint.mjJNT_HINGE,
                mujoco.mjtJoint.mjJNT_SLIDE,
            ):
                a = m.jnt_qposadr[j]
                qpos[a] = np.clip(qpos[a], *m.jnt_range[j])
        for name, value in self._neutral_joints.items():
            qpos[m.joint(name).qposadr[0]] = value
        return self.place_on_floor(qpos, support="both")

    def qpos_from_joints(
        self,
        joints: Mapping[str, float],
        root: npt.ArrayLike | None = None,
        *,
        clip: bool = False,
    ) -> np.ndarray:
        """qpos from named joint angles; unnamed joints keep their neutral value.

        Args:
            joints: Joint name -> angle [rad], for actuated hinge joints.
            root: (7,) free-joint pose ``(x, y, z, qw, qx, qy, qz)`` [m, unit quaternion];
                None keeps the neutral root (upright at the origin, not yet on the floor:
                call :meth:`place_on_floor`).
            clip: Clip angles to the joint ranges instead of using them as given.

        Returns:
            (nq,) qpos.

        Raises:
            UnknownNameError: For a joint that is not actuated.
            ValueError: For a non-finite angle or a root of the wrong shape.
        """
        qpos = self.model.qpos0.copy()
        qpos[self.root_qpos_adr : self.root_qpos_adr + 7] = self._neutral_root
        if root is not None:
            r = np.asarray(root, dtype=float)
            if r.shape != (7,) or not np.isfinite(r).all():
                raise ValueError(f"root must be 7 finite numbers of shape (7,). Got {r.shape}.")
            norm = np.linalg.norm(r[3:])
            if norm < 1e-9:
                raise ValueError("root quaternion must not be zero.")
            qpos[self.root_qpos_adr : self.root_qpos_adr + 3] = r[:3]
            qpos[self.root_qpos_adr + 3 : self.root_qpos_adr + 7] = r[3:] / norm
        for name, value in joints.items():
            i = self.joint_index(name)
            value = float(value)
            if not np.isfinite(value):
                raise ValueError(f"Joint {name!r} has a non-finite angle {value!r}.")
            if clip:
                value = float(np.clip(value, *self.joint_ranges[i]))
            qpos[self.qpos_adr[i]] = value
        return qpos

    def joints_from_qpos(self, qpos: npt.ArrayLike) -> dict[str, float]:
        """Actuated joint angles of a qpos.

        Args:
            qpos: (nq,).

        Returns:
            Joint name -> angle [rad], in :attr:`joint_names` order.
        """
        arr = self._check_qpos(qpos)
        if arr.ndim != 1:
            raise ValueError(f"qpos must have shape ({self.model.nq},). Got {arr.shape}.")
        return {n: float(arr[a]) for n, a in zip(self.joint_names, self.qpos_adr)}

    def joint_vector(self, qpos: npt.ArrayLike) -> np.ndarray:
        """Actuated joint angles of a qpos as a (J,) or (N, J) array [rad]."""
        arr = self._check_qpos(qpos)
        return arr[..., self.qpos_adr]

    # -------------------------------------------------------------- kinematics
    def keypoint_positions(self, qpos: npt.ArrayLike) -> np.ndarray:
        """World positions of the 14 keypoint sites (forward kinematics).

        Args:
            qpos: (nq,) or (N, nq).

        Returns:
            (14, 3) or (N, 14, 3) [m], in :data:`~humanoid_pose.skeleton.KEYPOINTS` order.
        """
        arr = self._check_qpos(qpos)
        batch = np.atleast_2d(arr)
        out = np.empty((len(batch), NUM_KEYPOINTS, 3))
        with self._lock:
            for i, q in enumerate(batch):
                out[i] = self._kinematics(q).site_xpos[self.keypoint_site_ids]
        return out if arr.ndim == 2 else out[0]

    def com(self, qpos: npt.ArrayLike) -> np.ndarray:
        """Centre of mass of the humanoid [m], (3,)."""
        arr = self._check_qpos(qpos)
        if arr.ndim != 1:
            raise ValueError(f"qpos must have shape ({self.model.nq},). Got {arr.shape}.")
        with self._lock:
            data = self._kinematics(arr)
            mujoco.mj_comPos(self.model, data)
            return data.subtree_com[self._root_body_id].copy()

    def _feet_for(self, support: Support | Sequence[str] | str) -> tuple[str, ...]:
        if isinstance(support, str):
            if support not in SUPPORTS:
                raise UnknownNameError("support", support, SUPPORTS)
            return {"both": ("left", "right"), "left": ("left",), "right": ("right",)}.get(
                support, ()
            )
        feet = tuple(support)
        for f in feet:
            if f not in self.feet:
                raise UnknownNameError("foot", str(f), self.feet)
        if not feet:
            raise ValueError("support names no foot; use 'seated' for a pose without foot support.")
        return feet

    def geom_points(self, data: mujoco.MjData, geoms: np.ndarray, sole: bool = False) -> np.ndarray:
        """Sample points [m] (P, 3) on the surfaces of ``geoms`` in ``data``'s state.

        ``sole``: the bottom points a geom stands on (box corners, capsule bottoms).
        """
        pts = [_sample_geom_points(self.model, data, int(g), sole) for g in geoms]
        return np.concatenate(pts) if pts else np.empty((0, 3))

    @property
    def root_body_id(self) -> int:
        """MuJoCo id of the root body (the one the free joint moves)."""
        return self._root_body_id

    def sole_geom_ids(self, side: str) -> np.ndarray:
        """Ids (G,) of the sole geoms of the ``"left"`` or ``"right"`` foot."""
        try:
            return self._sole_ids[side].copy()
        except KeyError:
            raise UnknownNameError("foot", side, tuple(self._sole_ids)) from None

    def body_geom_ids(self) -> np.ndarray:
        """Ids of the body's colliding geoms (not the world's, not planes)."""
        model = self.model
        return np.array(
            [
                g
                for g in range(model.ngeom)
                if model.geom_bodyid[g] != 0
                and (model.geom_contype[g] or model.geom_conaffinity[g])
                and model.geom_type[g] != mujoco.mjtGeom.mjGEOM_PLANE
            ]
        )

    def sole_points(
        self, qpos: npt.ArrayLike, feet: Sequence[str] = ("left", "right")
    ) -> np.ndarray:
        """World points on the soles of ``feet`` (bottom corners of boxes, capsule bottoms, ...).

        Returns:
            (P, 3) [m].
        """
        arr = self._check_qpos(qpos)
        with self._lock:
            data = self._kinematics(arr)
            return self.geom_points(
                data, np.concatenate([self._sole_ids[f] for f in feet]), sole=True
            )

    def place_on_floor(
        self, qpos: npt.ArrayLike, support: Support | Sequence[str] = "both"
    ) -> np.ndarray:
        """Shift the root vertically so the body rests on the floor (z = 0).

        The lowest point of the whole body is brought to z = 0, so nothing
        interpenetrates the floor. For a pose meant to stand on ``support``, that
        lowest point is a support sole; :meth:`support_gap` says how far the
        support soles hover when it is not.

        Args:
            qpos: (nq,).
            support: "both", "left", "right", "seated", or a sequence of foot sides
                (validated; the body's lowest point decides the height).

        Returns:
            (nq,) a new qpos; only the root's z changes.
        """
        arr = self._check_qpos(qpos)
        if arr.ndim != 1:
            raise ValueError(f"qpos must have shape ({self.model.nq},). Got {arr.shape}.")
        self._feet_for(support)
        out = arr.copy()
        with self._lock:
            data = self._kinematics(arr)
            lowest = self.geom_points(data, self.body_geom_ids())[:, 2].min()
        out[self.root_qpos_adr + 2] -= lowest
        return out

    def support_gap(self, qpos: npt.ArrayLike, support: Support | Sequence[str] = "both") -> float:
        """Height of the highest support foot's lowest sole point above the body's lowest point.

        0 when every support foot touches the floor after :meth:`place_on_floor` [m].
        """
        arr = self._check_qpos(qpos)
        feet = self._feet_for(support)
        if not feet:
            return 0.0
        with self._lock:
            data = self._kinematics(arr)
            lowest = self.geom_points(data, self.body_geom_ids())[:, 2].min()
            gaps = [
                self.geom_points(data, self._sole_ids[f], sole=True)[:, 2].min() - lowest
                for f in feet
            ]
        return float(max(gaps))

    def support_polygon(
        self,
        qpos: npt.ArrayLike,
        feet: Support | Sequence[str] = "both",
        *,
        contact_tol: float = 0.02,
    ) -> np.ndarray:
        """Convex hull, in xy, of the sole points of ``feet`` near the lowest one.

        Args:
            qpos: (nq,).
            feet: "both", "left", "right", a sequence of foot sides, or "seated"
                (then the points of every body geom near the lowest one count).
            contact_tol: Points up to this height above the lowest one count as
                touching [m].

        Returns:
            (K, 2) hull vertices, counter-clockwise [m]. Degenerate hulls (a line or
            a point) are returned as their extreme points.
        """
        sides = self._feet_for(feet)
        arr = self._check_qpos(qpos)
        with self._lock:
            data = self._kinematics(arr)
            if sides:
                ids = np.concatenate([self._sole_ids[f] for f in sides])
            else:
                ids = self.body_geom_ids()
            pts = self.geom_points(data, ids, sole=bool(sides))
        low = pts[pts[:, 2] <= pts[:, 2].min() + contact_tol, :2]
        return convex_hull_xy(low)
