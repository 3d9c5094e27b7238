"""Building a humanoid: any MJCF humanoid made ready through a robot map.

:func:`load_humanoid` loads the project's own model, the dm_control ones, the G1 or
any MJCF through a :data:`~humanoid_pose.robot.humanoid.KeypointMap`: keypoint name ->
:class:`~humanoid_pose.robot.humanoid.KeypointSite` (a body name and an offset in that
body's frame). The MJCF is edited through ``mujoco.MjSpec`` before compiling: keypoint
sites, a free joint on a root without one, the floor scene, servos, self-collision
geoms; the result, cached per process, is a :class:`~humanoid_pose.robot.humanoid.Humanoid`.
"""

from __future__ import annotations

# MuJoCo reads MUJOCO_GL once, when it is first imported: choose it first (see _gl).
from humanoid_pose import _gl  # noqa: F401

# isort: split
import functools
import re
from collections.abc import Mapping, Sequence
from pathlib import Path

import mujoco
import numpy as np

from humanoid_pose._deprecated import moved_names
from humanoid_pose.errors import InvalidModelError, UnknownNameError
from humanoid_pose.robot.humanoid import (
    MODEL_NAMES,
    Humanoid,
    KeypointMap,
    KeypointSite,
)
from humanoid_pose.robot.mapfile import RobotMapError, load_robot_map
from humanoid_pose.robot.registry import builtin_map
from humanoid_pose.skeleton import KEYPOINTS

__all__ = [
    "HUMANOID_KEYPOINT_MAP",
    "DM_SUITE_KEYPOINT_MAP",
    "CMU_KEYPOINT_MAP",
    "load_humanoid",
    "model_path",
    "prepare_spec",
]

# Names that lived here before 0.2; each has one home now (see _deprecated).
__getattr__ = moved_names(
    __name__,
    {
        "FLOOR_SUPPORTS": "humanoid_pose.robot.humanoid",
        "Foot": "humanoid_pose.robot.humanoid",
        "SUPPORTS": "humanoid_pose.robot.humanoid",
        "Support": "humanoid_pose.robot.humanoid",
        "convex_hull_xy": "humanoid_pose.robot.support",
        "signed_margin": "humanoid_pose.robot.support",
    },
)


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
            map file (``.json``, see :mod:`humanoid_pose.robot.mapfile`), or a path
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
