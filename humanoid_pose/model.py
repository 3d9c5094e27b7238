"""MuJoCo humanoids: the project's own model and any MJCF humanoid through a keypoint map.

A :class:`Humanoid` wraps a compiled ``mujoco.MjModel`` with what the pipeline
needs: a site at each of the 14 keypoints of :mod:`humanoid_pose.skeleton`
(named exactly as :data:`~humanoid_pose.skeleton.KEYPOINTS`), the actuated hinge
joints and their ranges, the feet and their soles (for support polygons), and
forward kinematics helpers.

Conventions: world frame z up, [m]; at identity root orientation our humanoid
faces +x and its left is +y. ``qpos`` is MuJoCo's generalised position; the root
is a free joint ``(x, y, z, qw, qx, qy, qz)``.

Any other MJCF humanoid is used through a :data:`KeypointMap`: keypoint name ->
:class:`KeypointSite` (a body name and an offset in that body's frame). Sites are
added with ``mujoco.MjSpec`` before compiling. A model without a free joint gets
one on its root body.

Size (about 1090 lines, over the 300-line guide): two concepts. :class:`Humanoid`, the
compiled model's kinematic queries (about 460 lines), is one; building it (the MJCF
edited through ``MjSpec`` from a robot map: keypoint sites, free root, floor scene,
servos, self-collision geoms, and the loading cache, about 450 lines) is the other.
They stay together for now because the builder needs this module's value types
(:class:`KeypointSite`, :class:`Foot`) and returns a :class:`Humanoid`: moving it out
first needs those types in a module of their own, or the two would import each other.
"""

from __future__ import annotations

# MuJoCo reads MUJOCO_GL once, when it is first imported: choose it first (see _gl).
from humanoid_pose import _gl  # noqa: F401

# isort: split
import functools
import re
import threading
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import mujoco
import numpy as np
import numpy.typing as npt
from scipy.spatial import ConvexHull, QhullError

from humanoid_pose.errors import InvalidModelError, UnknownNameError
from humanoid_pose.robots import builtin_map, load_robot_map
from humanoid_pose.robots.mapfile import RobotMapError
from humanoid_pose.skeleton import KEYPOINTS, NUM_KEYPOINTS

__all__ = [
    "KeypointSite",
    "KeypointMap",
    "Foot",
    "Humanoid",
    "HUMANOID_KEYPOINT_MAP",
    "DM_SUITE_KEYPOINT_MAP",
    "CMU_KEYPOINT_MAP",
    "MODEL_NAMES",
    "SUPPORTS",
    "FLOOR_SUPPORTS",
    "convex_hull_xy",
    "signed_margin",
    "load_humanoid",
    "model_path",
    "prepare_spec",
]

FLOOR_SUPPORTS = ("hands_feet", "knees", "knees_hands", "back")
"""Support modes of postures on the floor: hands and feet (plank, downward dog), knees
and shins (kneeling upright), knees, shins and hands (child's pose), the back (lying
on it). :mod:`humanoid_pose.floor` names the body parts each one puts on the floor."""
SUPPORTS = ("both", "left", "right", "seated", *FLOOR_SUPPORTS)
"""Valid support modes: which feet carry the body ("seated": the lowest geom does; the
floor supports: the parts :data:`humanoid_pose.floor.FLOOR_CONTACTS` names)."""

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


def _file_keypoint_map(name: str) -> KeypointMap:
    """The keypoint map of a built-in robot map file (``humanoid_pose/data/robots``)."""
    return {k: KeypointSite(e.body, e.offset) for k, e in builtin_map(name).keypoints.items()}


HUMANOID_KEYPOINT_MAP: KeypointMap = _file_keypoint_map("humanoid")
"""Keypoint map of ``models/humanoid.xml`` (its sites already sit at these places);
read from ``humanoid_pose/data/robots/humanoid.json``."""

DM_SUITE_KEYPOINT_MAP: KeypointMap = _file_keypoint_map("dm_suite")
"""Keypoint map of the dm_control suite humanoid (``dm_control/suite/humanoid.xml``);
read from ``humanoid_pose/data/robots/dm_suite.json``."""

CMU_KEYPOINT_MAP: KeypointMap = _file_keypoint_map("cmu")
"""Keypoint map of the dm_control CMU humanoid (``humanoid_CMU_V2020.xml``); read from
``humanoid_pose/data/robots/cmu.json``."""


MODEL_NAMES = ("humanoid", "dm_suite", "cmu", "g1")
"""Built-in model names accepted by :func:`load_humanoid` (each a robot map file in
``humanoid_pose/data/robots``; "g1" needs ``humanoid-pose robots fetch g1`` first)."""


def model_path(model: str | Path | None = None, *, scene: bool = True) -> Path:
    """Path of a built-in model's MJCF file, a robot map's MJCF, or ``model`` itself.

    Args:
        model: None or "humanoid" (ours), "dm_suite", "cmu", "g1", a robot map file
            (``.json``), or a path to an MJCF file.
        scene: The MJCF with floor and lights (our model: ``models/scene.xml``)
            instead of the bare body, where the map names both.

    Returns:
        The MJCF path.

    Raises:
        UnknownNameError: For a name that is neither built in nor an existing file.
    """
    robot_map = _robot_map_for(model)
    if robot_map is not None:
        return robot_map.mjcf_for(scene)
    path = Path(model)
    if isinstance(model, str) and not path.suffix and not path.exists():
        raise UnknownNameError(
            "model", model, MODEL_NAMES, hint="Or give a robot map file (.json) or an MJCF file."
        )
    return path


def _robot_map_for(model: str | Path | None):
    """The robot map of a built-in name or a ``.json`` path; None for an MJCF path."""
    if model is None:
        return builtin_map("humanoid")
    if isinstance(model, str) and model in MODEL_NAMES:
        return builtin_map(model)
    if Path(model).suffix.lower() == ".json":
        return load_robot_map(model)
    return None


def _spec_body_names(spec: mujoco.MjSpec) -> list[str]:
    return [b.name for b in spec.bodies if b.name and b.name != "world"]


def _add_scene(spec: mujoco.MjSpec) -> None:
    """Give a bare model a floor, lights and a sky (what models/scene.xml adds to ours)."""
    has_plane = any(g.type == mujoco.mjtGeom.mjGEOM_PLANE for g in spec.worldbody.geoms)
    if has_plane:
        return
    spec.add_texture(
        name="hp_grid",
        type=mujoco.mjtTexture.mjTEXTURE_2D,
        builtin=mujoco.mjtBuiltin.mjBUILTIN_CHECKER,
        rgb1=[0.62, 0.6, 0.56],
        rgb2=[0.52, 0.5, 0.47],
        width=256,
        height=256,
    )
    mat = spec.add_material(name="hp_floor")
    mat.textures[mujoco.mjtTextureRole.mjTEXROLE_RGB] = "hp_grid"
    mat.texrepeat = [8, 8]
    mat.texuniform = True
    spec.worldbody.add_geom(
        name="floor",
        type=mujoco.mjtGeom.mjGEOM_PLANE,
        size=[0, 0, 0.05],
        material="hp_floor",
        contype=1,
        conaffinity=1,
        friction=[1.0, 0.005, 0.0001],
    )
    spec.worldbody.add_light(
        name="hp_key", pos=[2, -2, 4], dir=[-0.45, 0.45, -0.77], diffuse=[0.6, 0.6, 0.6]
    )
    spec.visual.global_.offwidth = max(spec.visual.global_.offwidth, 1920)
    spec.visual.global_.offheight = max(spec.visual.global_.offheight, 1080)


def _add_keypoint_sites(spec: mujoco.MjSpec, keypoint_map: KeypointMap, replace: bool) -> None:
    missing_kp = [k for k in KEYPOINTS if k not in keypoint_map]
    if missing_kp:
        raise InvalidModelError(
            f"keypoint_map lacks keypoints {missing_kp}. It needs all of: {', '.join(KEYPOINTS)}."
        )
    extra = sorted(set(keypoint_map) - set(KEYPOINTS))
    if extra:
        raise UnknownNameError("keypoint", extra[0], KEYPOINTS)
    bodies = _spec_body_names(spec)
    for name in KEYPOINTS:
        kp = keypoint_map[name]
        body = spec.body(kp.body)
        if body is None:
            raise InvalidModelError(
                f"keypoint_map puts {name!r} on body {kp.body!r}, which the model lacks. "
                f"Bodies: {', '.join(bodies)}."
            )
        existing = spec.site(name)
        if existing is not None:
            if not replace:
                continue
            spec.delete(existing)
        body.add_site(
            name=name,
            pos=list(kp.offset),
            size=[0.012, 0.012, 0.012],
            rgba=[1, 0.1, 0.1, 1],
            group=4,
        )


def _ensure_free_root(spec: mujoco.MjSpec) -> None:
    if any(j.type == mujoco.mjtJoint.mjJNT_FREE for j in spec.joints):
        return
    roots = [b for b in spec.worldbody.bodies]
    if not roots:
        raise InvalidModelError("The model has no body under the worldbody.")
    roots[0].add_freejoint(name="root")


def prepare_spec(spec: mujoco.MjSpec, keypoint_map: KeypointMap, *, replace: bool = False) -> None:
    """Give an uncompiled model what a :class:`Humanoid` needs, as :func:`load_humanoid` does.

    Adds a site at each of the 14 keypoints of ``keypoint_map`` and, when the model
    has no free joint, one on its first root body (named ``"root"``); for callers
    that change the spec further before compiling (e.g. the rendered library's
    proportion variants).

    Args:
        spec: The model, changed in place.
        keypoint_map: Where the keypoints sit (all 14).
        replace: Replace sites already named as keypoints; otherwise they are kept.

    Raises:
        InvalidModelError: For a map lacking keypoints or naming a body the model
            lacks (the message lists the bodies), or a model without bodies.
        UnknownNameError: For a map naming a keypoint that does not exist.
    """
    _add_keypoint_sites(spec, keypoint_map, replace=replace)
    _ensure_free_root(spec)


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
            the robot map (see :mod:`humanoid_pose.robots.mapfile`), or None.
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


def signed_margin(point: npt.ArrayLike, polygon: np.ndarray) -> float:
    """Signed distance of a 2D point to a convex polygon's edge, positive inside [m].

    Args:
        point: (2,).
        polygon: (K, 2) vertices in counter-clockwise order (a hull from
            :meth:`~humanoid_pose.model.Humanoid.support_polygon`). With fewer than
            3 vertices, minus the distance to the segment or point.
    """
    p = np.asarray(point, dtype=float)[:2]
    poly = np.asarray(polygon, dtype=float)
    if len(poly) == 0:
        return -np.inf
    if len(poly) < 3:
        a, b = poly[0], poly[-1]
        e = b - a
        t = 0.0 if not e.any() else float(np.clip((p - a) @ e / (e @ e), 0, 1))
        return -float(np.linalg.norm(p - (a + t * e)))
    edges = np.roll(poly, -1, axis=0) - poly
    normals = np.stack([edges[:, 1], -edges[:, 0]], 1) / np.linalg.norm(edges, axis=1)[:, None]
    dist = -np.sum((p - poly) * normals, axis=1)  # Positive on the inner side of each edge.
    if (dist >= 0).all():
        return float(dist.min())
    # Outside: exact distance to the nearest edge segment.
    best = np.inf
    for a, e in zip(poly, edges):
        t = float(np.clip((p - a) @ e / (e @ e), 0, 1))
        best = min(best, float(np.linalg.norm(p - (a + t * e))))
    return -best


def convex_hull_xy(points: np.ndarray) -> np.ndarray:
    """Convex hull of (N, 2) points, (K, 2) counter-clockwise; a line's two extreme
    points or the points themselves when fewer than three are distinct."""
    uniq = np.unique(np.round(points, 9), axis=0)
    if len(uniq) < 3:
        return uniq
    try:
        hull = ConvexHull(uniq)
    except QhullError:  # Collinear points: keep the two extremes.
        d = uniq - uniq.mean(0)
        axis = np.linalg.svd(d)[2][0]
        t = d @ axis
        return uniq[[np.argmin(t), np.argmax(t)]]
    return uniq[hull.vertices]


def _add_actuators(spec: mujoco.MjSpec, groups: tuple, source: str) -> None:
    """Position servos (and joint armature, damping) for a model without actuators."""
    if len(spec.actuators):
        raise RobotMapError(
            source,
            "actuators",
            f"adds servos, but the MJCF has {len(spec.actuators)} actuators already; "
            "remove the field to use the model's own.",
        )
    hinges = [j.name for j in spec.joints if j.type == mujoco.mjtJoint.mjJNT_HINGE]
    owner: dict[str, int] = {}
    for i, (patterns, *_rest) in enumerate(groups):
        for k, pattern in enumerate(patterns):
            try:
                rx = re.compile(pattern)
            except re.error as exc:
                raise RobotMapError(
                    source, f"actuators.groups[{i}].joints[{k}]", f"is not a valid pattern: {exc}"
                ) from None
            hits = [j for j in hinges if rx.fullmatch(j)]
            if not hits:
                raise RobotMapError(
                    source,
                    f"actuators.groups[{i}].joints[{k}]",
                    f"({pattern!r}) matches no hinge joint. Hinge joints: {', '.join(hinges)}.",
                )
            for j in hits:
                if owner.get(j, i) != i:
                    raise RobotMapError(
                        source,
                        f"actuators.groups[{i}].joints[{k}]",
                        f"puts joint {j!r} in a second group (also in groups[{owner[j]}]).",
                    )
                owner[j] = i
    unmatched = [j for j in hinges if j not in owner]
    if unmatched:
        raise RobotMapError(
            source,
            "actuators.groups",
            f"leave hinge joints without a servo: {', '.join(unmatched)}.",
        )
    for j in hinges:
        _, kp, kv, torque, armature, damping = groups[owner[j]]
        joint = spec.joint(j)
        if armature is not None:
            joint.armature = armature
        if damping is not None:
            joint.damping = damping
        act = spec.add_actuator(name=j, target=j, trntype=mujoco.mjtTrn.mjTRN_JOINT)
        act.set_to_position(kp=kp, kv=kv)
        act.forcelimited = mujoco.mjtLimited.mjLIMITED_TRUE
        act.forcerange = [-torque, torque]
        # The servo's target stays inside the joint's range (MJCF inheritrange="1", as
        # the built-in humanoid's servos have it): a feed-forward or balance torque
        # added to the target can bring a joint to its stop, never push it past.
        act.inheritrange = 1.0


def _check_map_names(spec: mujoco.MjSpec, keypoint_map: KeypointMap, feet: tuple, source: str):
    """Bodies and geoms a robot map names must exist; the error names the field."""
    bodies = _spec_body_names(spec)
    for k in KEYPOINTS:
        if k in keypoint_map and spec.body(keypoint_map[k].body) is None:
            raise RobotMapError(
                source,
                f"keypoints.{k}.body",
                f"names body {keypoint_map[k].body!r}, which the model lacks. "
                f"Bodies: {', '.join(bodies)}.",
            )
    geoms = [g.name for g in spec.geoms if g.name]
    for side, body, soles in feet:
        if spec.body(body) is None:
            raise RobotMapError(
                source,
                f"feet.{side}.body",
                f"names body {body!r}, which the model lacks. Bodies: {', '.join(bodies)}.",
            )
        for i, g in enumerate(soles):
            if spec.geom(g) is None:
                raise RobotMapError(
                    source,
                    f"feet.{side}.sole_geoms[{i}]",
                    f"names geom {g!r}, which the model lacks. Named geoms: {', '.join(geoms)}.",
                )


@functools.lru_cache(maxsize=8)
def _load_cached(
    path_str: str,
    name: str,
    map_items: tuple,
    replace: bool,
    scene: bool,
    neutral_items: tuple | None = None,
    neutral_quat: tuple | None = None,
    feet_items: tuple = (),
    actuator_items: tuple = (),
    collision: tuple | None = None,
    map_source: str | None = None,
    seed_items: tuple = (),
    balance_items: tuple = (None, ()),
) -> Humanoid:
    path = Path(path_str)
    keypoint_map = {k: KeypointSite(b, o) for k, b, o in map_items}
    if path.exists() and not path.is_file():  # A folder, a device (/dev/zero), a FIFO.
        raise InvalidModelError(f"MJCF file {str(path)!r} is not a regular file.")
    if not path.is_file():
        hint = ""
        if map_source is not None and name in _FETCHABLE:
            hint = f" Fetch it first: humanoid-pose robots fetch {name}."
        raise InvalidModelError(f"MJCF file {str(path)!r} does not exist.{hint}")
    try:
        spec = mujoco.MjSpec.from_file(str(path))
    except Exception as exc:  # mujoco raises ValueError with the parser's message.
        raise InvalidModelError(f"Cannot read MJCF {str(path)!r}: {exc}") from exc
    if map_source is not None:
        _check_map_names(spec, keypoint_map, feet_items, map_source)
    have_all = all(spec.site(k) is not None for k in KEYPOINTS)
    if keypoint_map:
        _add_keypoint_sites(spec, keypoint_map, replace=replace)
    elif not have_all:
        missing = [k for k in KEYPOINTS if spec.site(k) is None]
        raise InvalidModelError(
            f"Model {str(path)!r} has no sites {missing} and no keypoint_map was given. "
            f"Pass keypoint_map={{keypoint: KeypointSite(body, offset)}}; bodies: "
            f"{', '.join(_spec_body_names(spec))}."
        )
    if actuator_items:
        _add_actuators(spec, actuator_items, map_source or str(path))
    _ensure_free_root(spec)
    if scene:
        _add_scene(spec)
    try:
        model = spec.compile()
    except Exception as exc:
        raise InvalidModelError(f"Cannot compile MJCF {str(path)!r}: {exc}") from exc
    quat = None
    if neutral_quat is not None:
        quat = np.asarray(neutral_quat, dtype=float) / np.linalg.norm(neutral_quat)
    joints = dict(neutral_items) if neutral_items is not None else None
    for joint in joints or {}:
        if mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, joint) < 0:
            names = [model.joint(j).name for j in range(model.njnt)]
            raise UnknownNameError("joint", joint, names, hint="(in neutral_joints)")
    self_collision = None
    if collision is not None:
        self_collision = _collision_geoms(model, collision, map_source or str(path))
    for i, seed in enumerate(seed_items):
        for joint, _ in seed:
            if mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, joint) < 0:
                names = [model.joint(j).name for j in range(model.njnt)]
                raise UnknownNameError("joint", joint, names, hint=f"(in ik_seeds[{i}])")
    humanoid = Humanoid(
        model,
        name,
        path,
        keypoint_map,
        neutral_root_quat=quat,
        scene=scene,
        neutral_joints=joints,
        feet={side: (body, soles) for side, body, soles in feet_items} or None,
        self_collision=self_collision,
        map_path=Path(map_source) if map_source is not None else None,
        ik_seeds=tuple(dict(seed) for seed in seed_items),
        ankle_feedback=balance_items[0],
        phase_durations=dict(balance_items[1]),
    )
    humanoid._spec = spec  # What it was compiled from: Humanoid.spec_copy.
    return humanoid


_FETCHABLE = ("g1",)  # Built-in robots whose MJCF comes from `robots fetch`.


def _collision_geoms(model: mujoco.MjModel, collision: tuple, source: str):
    """(geom names, min distance) of a map's self_collision field, patterns expanded."""
    patterns, distance = collision
    names = [model.geom(g).name for g in range(model.ngeom) if model.geom(g).name]
    chosen: list[str] = []
    for k, pattern in enumerate(patterns):
        try:  # Checked when the map is read; a map built in code is checked here.
            rx = re.compile(pattern)
        except re.error as exc:
            raise RobotMapError(
                source, f"self_collision.geoms[{k}]", f"is not a valid pattern: {exc}"
            ) from None
        hits = [n for n in names if rx.fullmatch(n)]
        if not hits:
            raise RobotMapError(
                source,
                f"self_collision.geoms[{k}]",
                f"({pattern!r}) matches no geom. Named geoms: {', '.join(names)}.",
            )
        chosen.extend(h for h in hits if h not in chosen)
    return tuple(chosen), float(distance)


def load_humanoid(
    model: str | Path | None = None,
    keypoint_map: KeypointMap | None = None,
    *,
    scene: bool = True,
    neutral_joints: Mapping[str, float] | None = None,
    neutral_root_quat: Sequence[float] | None = None,
) -> Humanoid:
    """Load a humanoid and make sure it has the 14 keypoint sites.

    Loads are cached (same arguments -> the same :class:`Humanoid` object).

    Args:
        model: None or "humanoid" for ``models/humanoid.xml``, "dm_suite" for the
            dm_control suite humanoid, "cmu" for the dm_control CMU humanoid, "g1"
            for the Unitree G1 (after ``humanoid-pose robots fetch g1``), a robot
            map file (``.json``, see :mod:`humanoid_pose.robots.mapfile`), or a path
            to any MJCF humanoid.
        keypoint_map: Where the keypoints sit on the model's bodies. Defaults to the
            robot map's for a built-in model or a map file; for an MJCF path, the
            model must then already have sites named as the keypoints. Given
            explicitly, it replaces any such sites.
        scene: Load with a floor, lights and sky (our model: ``models/scene.xml``;
            others get a floor added when they have none).
        neutral_joints: Joint name -> angle [rad] of the model's neutral stance
            (upright, straight legs, soles flat) where ``qpos0`` is not one; other
            joints keep ``qpos0`` (clipped into their ranges). Default: the map's.
        neutral_root_quat: (4,) root orientation (w, x, y, z) that stands the model
            upright facing +x, for models whose root frame is not z up. Default:
            the map's.

    Returns:
        The :class:`Humanoid`.

    Raises:
        InvalidModelError: For an unreadable or invalid MJCF, a keypoint map naming
            a body the model lacks (the message lists the bodies), missing sites,
            or a G1 not fetched yet.
        RobotMapError: For a malformed robot map file (the message names the field).
        UnknownNameError: For an unknown built-in model name.
    """
    robot_map = _robot_map_for(model)
    map_source = None
    feet_items: tuple = ()
    actuator_items: tuple = ()
    collision = None
    seed_items: tuple = ()
    balance_items: tuple = (None, ())
    if robot_map is not None:
        path = robot_map.mjcf_for(scene)
        name = robot_map.name
        map_source = str(robot_map.path) if robot_map.path is not None else robot_map.source
        replace = keypoint_map is not None or robot_map.existing_sites == "replace"
        if keypoint_map is None:
            keypoint_map = {
                k: KeypointSite(e.body, e.offset) for k, e in robot_map.keypoints.items()
            }
        if neutral_joints is None and robot_map.neutral_joints:
            neutral_joints = robot_map.neutral_joints
        if neutral_root_quat is None and robot_map.neutral_root_quat is not None:
            neutral_root_quat = robot_map.neutral_root_quat
        feet_items = tuple(
            (side, f.body, tuple(f.sole_geoms)) for side, f in sorted(robot_map.feet.items())
        )
        actuator_items = tuple(
            (tuple(g.joints), g.kp, g.kv, g.torque_limit, g.armature, g.damping)
            for g in robot_map.actuators
        )
        seed_items = tuple(tuple(sorted(seed.items())) for seed in robot_map.ik_seeds)
        balance_items = (robot_map.ankle_feedback, tuple(sorted(robot_map.phase_durations.items())))
        if robot_map.self_collision is not None:
            sc = robot_map.self_collision
            collision = (tuple(sc.geoms), float(sc.min_distance))
    else:
        path = model_path(model, scene=scene)
        name = path.stem
        replace = keypoint_map is not None
        if keypoint_map is None:
            keypoint_map = {}
    items = tuple(
        (k, v.body, tuple(v.offset)) for k, v in sorted(keypoint_map.items(), key=lambda kv: kv[0])
    )
    for k, v in keypoint_map.items():
        if not isinstance(v, KeypointSite):
            raise ValueError(f"keypoint_map[{k!r}] must be a KeypointSite. Got {type(v).__name__}.")
    neutral_items = None
    if neutral_joints is not None:
        neutral_items = tuple(sorted((str(k), float(v)) for k, v in neutral_joints.items()))
        if not all(np.isfinite(v) for _, v in neutral_items):
            raise ValueError("neutral_joints angles must be finite [rad].")
    quat = None
    if neutral_root_quat is not None:
        q = np.asarray(neutral_root_quat, dtype=float)
        if q.shape != (4,) or not np.isfinite(q).all() or np.linalg.norm(q) < 1e-9:
            raise ValueError(f"neutral_root_quat must be a non-zero (4,) quaternion. Got {q!r}.")
        quat = tuple(q.tolist())
    return _load_cached(
        str(path.resolve()),
        name,
        items,
        replace,
        scene,
        neutral_items,
        quat,
        feet_items,
        actuator_items,
        collision,
        map_source,
        seed_items,
        balance_items,
    )
