"""Robot map files: how any MJCF humanoid is driven, as data instead of code.

A robot map is a JSON file (format ``humanoid-pose/robot-map``, version 1)::

    {
      "format": "humanoid-pose/robot-map",
      "version": 1,
      "name": "my_robot",
      "mjcf": "my_robot.xml",
      "keypoints": {"head": {"body": "head", "offset": [0, 0, 0.1]}, ...all 14...},
      "feet": {"left": {"body": "l_foot", "sole_geoms": ["l_sole"]}, "right": {...}},
      "neutral": {"root_quat": [1, 0, 0, 0], "joints": {"l_knee": 0.1}},
      "actuators": {"groups": [{"joints": ["l_knee", "r_knee"], "kp": 300, "kv": 10,
                                "torque_limit": 139}]},
      "self_collision": {"geoms": ["l_shin", "r_shin"], "min_distance": 0.01},
      "sources": ["where the figures come from"]
    }

Fields (see the README's "Robot map files" for the full description):

* ``mjcf``: the model file. A path relative to the map file, an absolute path, or
  ``models:<file>`` (this repository's ``models/``), ``dm_control:<path>`` (inside
  the installed dm_control package), ``fetched:<robot>/<file>`` (a model fetched with
  ``humanoid-pose robots fetch``). ``bare_mjcf`` optionally names the same robot
  without floor and lights.
* ``keypoints``: each of the 14 keypoints of :data:`humanoid_pose.skeleton.KEYPOINTS`
  on a body, with an ``offset`` [m] in that body's frame (default 0). ``existing_sites``
  ``"keep"`` leaves sites the model already has under those names (default ``"replace"``).
* ``feet`` (optional): each foot's body and the geoms it stands on; default: the
  ankle keypoint's body and every colliding geom of its subtree.
* ``neutral`` (optional): the standing pose where ``qpos0`` is not one: root
  orientation (w, x, y, z), normalised on load, that stands the model upright
  facing +x, and joint angles [rad].
* ``actuators`` (optional, for a model without actuators): position servos added
  with ``mujoco.MjSpec``, one per joint of each group (joint names or regular
  expressions, matched whole): ``kp`` [N m/rad] > 0, ``kv`` [N m s/rad] >= 0,
  ``torque_limit`` [N m] > 0, optional ``armature`` [kg m^2] and ``damping``
  [N m s/rad] >= 0 set on the joint. Every hinge must be in exactly one group.
* ``ik_seeds`` (optional): joint angles [rad] of further IK starting poses, tried
  in turn after the neutral one when it does not solve well (e.g. arms overhead
  through the shoulder's pitch, for a robot whose shoulder cannot abduct that far).
* ``balance`` (optional): ``ankle_feedback`` ``{"gain", "lead"}``: the balance
  controller adds an ankle moment ``gain x m g x z x (e + lead v)`` (``e`` the CoM's
  horizontal error [m], ``v`` its velocity [m/s], ``lead`` [s]) on the planted feet's
  ankle joints, shifting the centre of pressure under a narrow foot faster than the
  joint targets alone; ``phase_durations``: phase name -> duration [s] of the motion
  plan (e.g. a shorter ``land``).
* ``self_collision`` (optional): geoms (names or regular expressions) whose pairs
  the IK keeps ``min_distance`` [m] apart (mink's collision-avoidance limit).

:func:`load_robot_map` reads and checks a file; a malformed one is a
:class:`RobotMapError` naming the field.
"""

from __future__ import annotations

import importlib.util
import json
import math
import os
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from humanoid_pose._paths import MODELS_DIR
from humanoid_pose.errors import InvalidModelError
from humanoid_pose.robots.fetch import robots_cache_dir
from humanoid_pose.skeleton import KEYPOINTS

try:  # The regular-expression parser, to bound a pattern's matching time.
    import re._parser as _sre_parse  # Python >= 3.11
except ImportError:  # pragma: no cover
    import sre_parse as _sre_parse

__all__ = [
    "MAP_FORMAT",
    "MAP_VERSION",
    "RobotMapError",
    "KeypointEntry",
    "FootEntry",
    "ActuatorGroup",
    "SelfCollision",
    "RobotMap",
    "load_robot_map",
    "parse_robot_map",
]

MAP_FORMAT = "humanoid-pose/robot-map"
MAP_VERSION = 1
_TOP_FIELDS = {
    "format", "version", "name", "description", "mjcf", "bare_mjcf", "keypoints",
    "existing_sites", "feet", "neutral", "actuators", "self_collision", "ik_seeds", "balance",
    "sources",
}  # fmt: skip


# Phases of humanoid_pose.motion whose duration a map may set (not imported from
# there: motion imports model, which reads the built-in maps at import time).
_PHASES = ("settle", "crouch", "sit down", "weight shift", "swing", "step", "land", "into pose")


class RobotMapError(InvalidModelError):
    """A robot map file that is malformed; the message names the field."""

    def __init__(self, source: str, field_name: str, problem: str) -> None:
        self.source = source
        self.field = field_name
        super().__init__(f"Robot map {source}: {field_name} {problem}")


@dataclass(frozen=True)
class KeypointEntry:
    """A keypoint's body and offset in the body's frame [m]."""

    body: str
    offset: tuple[float, float, float] = (0.0, 0.0, 0.0)


@dataclass(frozen=True)
class FootEntry:
    """A foot's body and the geoms it stands on."""

    body: str
    sole_geoms: tuple[str, ...]


@dataclass(frozen=True)
class ActuatorGroup:
    """Position servos for a group of joints.

    Attributes:
        joints: Joint names or regular expressions (matched whole).
        kp: Position gain [N m/rad].
        kv: Velocity gain [N m s/rad].
        torque_limit: Largest torque [N m].
        armature: Joint armature [kg m^2], or None to keep the model's.
        damping: Joint damping [N m s/rad], or None to keep the model's.
    """

    joints: tuple[str, ...]
    kp: float
    kv: float
    torque_limit: float
    armature: float | None = None
    damping: float | None = None


@dataclass(frozen=True)
class SelfCollision:
    """Geoms the IK keeps apart, and by how much [m]."""

    geoms: tuple[str, ...]
    min_distance: float = 0.01


@dataclass(frozen=True)
class RobotMap:
    """A parsed, checked robot map (see the module docstring for the fields).

    Attributes:
        name: The robot's name.
        source: Where the map came from (its path, for messages).
        mjcf: The resolved MJCF path (with floor and lights when ``bare_mjcf`` exists).
        bare_mjcf: The resolved bare MJCF, or None.
        keypoints: Keypoint -> :class:`KeypointEntry`, all 14.
        existing_sites: "keep" or "replace".
        feet: "left"/"right" -> :class:`FootEntry`, or empty (derived on load).
        neutral_root_quat: (w, x, y, z) as written (normalised on load), or None.
        neutral_joints: Joint -> angle [rad].
        actuators: Servo groups to add, or empty.
        self_collision: Pairs kept apart in the IK, or None.
        ik_seeds: Further IK starts, joint -> angle [rad] each.
        ankle_feedback: (gain, lead [s]) of the controller's ankle moment, or None.
        phase_durations: Motion phase name -> duration [s].
        description: Free text.
        sources: Citations of the figures.
        path: The map file, or None for a map built in memory.
    """

    name: str
    source: str
    mjcf: Path
    keypoints: Mapping[str, KeypointEntry]
    bare_mjcf: Path | None = None
    existing_sites: str = "replace"
    feet: Mapping[str, FootEntry] = field(default_factory=dict)
    neutral_root_quat: tuple[float, float, float, float] | None = None
    neutral_joints: Mapping[str, float] = field(default_factory=dict)
    actuators: tuple[ActuatorGroup, ...] = ()
    self_collision: SelfCollision | None = None
    ik_seeds: tuple[Mapping[str, float], ...] = ()
    ankle_feedback: tuple[float, float] | None = None
    phase_durations: Mapping[str, float] = field(default_factory=dict)
    description: str = ""
    sources: tuple[str, ...] = ()
    path: Path | None = None

    def mjcf_for(self, scene: bool) -> Path:
        """The MJCF to load: the bare one when ``scene`` is False and there is one."""
        return self.bare_mjcf if (not scene and self.bare_mjcf is not None) else self.mjcf


def _models_dir() -> Path:
    return MODELS_DIR


def _dm_control_dir() -> Path:
    spec = importlib.util.find_spec("dm_control")
    if spec is None or not spec.submodule_search_locations:
        raise InvalidModelError("dm_control is not installed: the dm_suite and cmu models need it.")
    return Path(next(iter(spec.submodule_search_locations)))


def _fetched_dir() -> Path:
    return robots_cache_dir()


def resolve_mjcf(spec: str, base: Path | None) -> Path:
    """Resolve an ``mjcf`` value (see the module docstring) to a path."""
    prefixes = {"models:": _models_dir, "dm_control:": _dm_control_dir, "fetched:": _fetched_dir}
    for prefix, root in prefixes.items():
        if spec.startswith(prefix):
            return root() / spec[len(prefix) :]
    path = Path(os.path.expanduser(spec))
    if not path.is_absolute() and base is not None:
        path = base / path
    return path


_MAX_MAP_BYTES = 16 * 2**20  # A map is a few kB.
_MAX_NUMBER = 1e6  # No gain, limit, angle or offset of a humanoid's map is larger.
_MAX_ANGLE = 100.0  # [rad] A joint angle far past any joint's range.
_MAX_DURATION = 60.0  # [s] A motion phase longer than a minute is a mistake.
_MAX_DISTANCE = 1.0  # [m] self_collision.min_distance.
_MAX_PATTERN = 200  # Characters of a joint or geom name pattern.


def _finite(value: Any, bound: float = _MAX_NUMBER) -> bool:
    """A real number within +-``bound`` (a 10**400 integer or a 5000-digit one is not)."""
    if isinstance(value, bool) or not isinstance(value, int | float):
        return False
    try:
        return math.isfinite(value) and abs(value) <= bound
    except (OverflowError, ValueError):
        return False


def _show(value: Any) -> str:
    """``repr`` of a value for a message, shortened (a 5000-digit integer)."""
    try:
        text = repr(value)
    except ValueError:  # Integers past the int -> str conversion limit.
        return "a number too large to print"
    return text if len(text) <= 80 else text[:77] + "..."


def _number(
    src: str, name: str, value: Any, *, positive: bool = False, maximum: float = _MAX_NUMBER
) -> float:
    if not _finite(value, maximum):
        raise RobotMapError(
            src, name, f"must be a finite number of at most {maximum:g}. Got {_show(value)}."
        )
    if positive and value <= 0:
        raise RobotMapError(src, name, f"must be positive. Got {value!r}.")
    if not positive and value < 0:
        raise RobotMapError(src, name, f"must not be negative. Got {value!r}.")
    return float(value)


def _pattern(src: str, name: str, value: Any) -> str:
    """A name pattern (a regular expression matched whole), compiled and bounded.

    A pattern with a repeat inside a repeat, or a repeat over alternatives
    (``((.|.)|(.|.))*X``), takes exponential time on a non-matching name: such
    patterns are refused (list the names instead), so matching stays linear.
    """
    text = _string(src, name, value)
    if len(text) > _MAX_PATTERN:
        raise RobotMapError(src, name, f"is longer than {_MAX_PATTERN} characters.")
    try:
        parsed = _sre_parse.parse(text)
    except (re.error, RecursionError, OverflowError) as exc:
        raise RobotMapError(src, name, f"is not a valid pattern: {exc}") from None
    if _nested_repeat(parsed, inside=False):
        raise RobotMapError(
            src,
            name,
            f"({text!r}) repeats a group that repeats or has alternatives; that can take "
            "exponential time to match. List the names, or use one repeat (e.g. 'l_.*').",
        )
    return text


def _nested_repeat(parsed, inside: bool) -> bool:
    """Whether a parsed pattern has a repeat (or alternatives) inside a repeat."""
    for op, arg in parsed:
        name = str(op)
        if name in ("MAX_REPEAT", "MIN_REPEAT", "POSSESSIVE_REPEAT"):
            if inside:
                return True
            if _nested_repeat(arg[2], inside=True):
                return True
        elif name == "BRANCH":
            if inside:
                return True
            if any(_nested_repeat(branch, inside) for branch in arg[1]):
                return True
        elif name in ("SUBPATTERN", "ATOMIC_GROUP"):
            sub = arg[-1] if name == "SUBPATTERN" else arg
            if _nested_repeat(sub, inside):
                return True
        elif name in ("ASSERT", "ASSERT_NOT"):
            if _nested_repeat(arg[1], inside):
                return True
    return False


def _string(src: str, name: str, value: Any) -> str:
    if not isinstance(value, str) or not value:
        raise RobotMapError(src, name, f"must be a non-empty string. Got {value!r}.")
    return value


def _strings(src: str, name: str, value: Any) -> tuple[str, ...]:
    if isinstance(value, str) or not isinstance(value, Sequence) or not value:
        raise RobotMapError(src, name, f"must be a non-empty list of strings. Got {value!r}.")
    return tuple(_string(src, f"{name}[{i}]", v) for i, v in enumerate(value))


def _object(src: str, name: str, value: Any) -> Mapping[str, Any]:
    if not isinstance(value, Mapping):
        raise RobotMapError(src, name, f"must be an object. Got {type(value).__name__}.")
    return value


def _vector(src: str, name: str, value: Any, n: int) -> tuple[float, ...]:
    if isinstance(value, str) or not isinstance(value, Sequence) or len(value) != n:
        raise RobotMapError(src, name, f"must be a list of {n} numbers. Got {_show(value)}.")
    out = []
    for i, v in enumerate(value):
        if not _finite(v):
            raise RobotMapError(
                src,
                f"{name}[{i}]",
                f"must be a finite number of at most {_MAX_NUMBER:g}. Got {_show(v)}.",
            )
        out.append(float(v))
    return tuple(out)


def _angle(src: str, name: str, value: Any) -> float:
    if not _finite(value, _MAX_ANGLE):
        raise RobotMapError(
            src,
            name,
            f"must be a finite angle [rad] of at most {_MAX_ANGLE:g}. Got {_show(value)}.",
        )
    return float(value)


def parse_robot_map(doc: Mapping[str, Any], source: str, base: Path | None = None) -> RobotMap:
    """Check a robot map document and build the :class:`RobotMap`.

    Args:
        doc: The parsed JSON.
        source: Where it came from, for messages.
        base: Directory relative ``mjcf`` paths are resolved against.

    Raises:
        RobotMapError: Naming the first malformed field.
    """
    src = source
    doc = _object(src, "the document", doc)
    unknown = sorted(set(doc) - _TOP_FIELDS)
    if unknown:
        raise RobotMapError(
            src,
            unknown[0],
            f"is not a field of a robot map. Fields: {', '.join(sorted(_TOP_FIELDS))}.",
        )
    if doc.get("format") != MAP_FORMAT:
        raise RobotMapError(src, "format", f"must be {MAP_FORMAT!r}. Got {doc.get('format')!r}.")
    if doc.get("version") != MAP_VERSION:
        raise RobotMapError(src, "version", f"must be {MAP_VERSION}. Got {doc.get('version')!r}.")
    for required in ("name", "mjcf", "keypoints"):
        if required not in doc:
            raise RobotMapError(src, required, "is missing.")
    name = _string(src, "name", doc["name"])
    mjcf = resolve_mjcf(_string(src, "mjcf", doc["mjcf"]), base)
    bare = None
    if "bare_mjcf" in doc:
        bare = resolve_mjcf(_string(src, "bare_mjcf", doc["bare_mjcf"]), base)

    kps = _object(src, "keypoints", doc["keypoints"])
    missing = [k for k in KEYPOINTS if k not in kps]
    if missing:
        raise RobotMapError(
            src,
            f"keypoints.{missing[0]}",
            f"is missing. The map needs all of: {', '.join(KEYPOINTS)}.",
        )
    extra = sorted(set(kps) - set(KEYPOINTS))
    if extra:
        raise RobotMapError(
            src, f"keypoints.{extra[0]}", f"is not a keypoint. Keypoints: {', '.join(KEYPOINTS)}."
        )
    keypoints = {}
    for k in KEYPOINTS:
        entry = _object(src, f"keypoints.{k}", kps[k])
        bad = sorted(set(entry) - {"body", "offset"})
        if bad:
            raise RobotMapError(src, f"keypoints.{k}.{bad[0]}", "is not a field (body, offset).")
        if "body" not in entry:
            raise RobotMapError(src, f"keypoints.{k}.body", "is missing.")
        offset = _vector(src, f"keypoints.{k}.offset", entry.get("offset", [0, 0, 0]), 3)
        keypoints[k] = KeypointEntry(_string(src, f"keypoints.{k}.body", entry["body"]), offset)
    existing = doc.get("existing_sites", "replace")
    if existing not in ("keep", "replace"):
        raise RobotMapError(
            src, "existing_sites", f"must be 'keep' or 'replace'. Got {existing!r}."
        )

    feet = {}
    if "feet" in doc:
        f_doc = _object(src, "feet", doc["feet"])
        if set(f_doc) != {"left", "right"}:
            raise RobotMapError(src, "feet", f"must name 'left' and 'right'. Got {sorted(f_doc)}.")
        for side in ("left", "right"):
            e = _object(src, f"feet.{side}", f_doc[side])
            for req in ("body", "sole_geoms"):
                if req not in e:
                    raise RobotMapError(src, f"feet.{side}.{req}", "is missing.")
            feet[side] = FootEntry(
                _string(src, f"feet.{side}.body", e["body"]),
                _strings(src, f"feet.{side}.sole_geoms", e["sole_geoms"]),
            )

    quat, joints = None, {}
    if "neutral" in doc:
        n_doc = _object(src, "neutral", doc["neutral"])
        bad = sorted(set(n_doc) - {"root_quat", "joints"})
        if bad:
            raise RobotMapError(src, f"neutral.{bad[0]}", "is not a field (root_quat, joints).")
        if "root_quat" in n_doc:
            quat = _vector(src, "neutral.root_quat", n_doc["root_quat"], 4)
            if math.hypot(*quat) < 1e-9:
                raise RobotMapError(src, "neutral.root_quat", "must not be zero.")
        for j, v in _object(src, "neutral.joints", n_doc.get("joints", {})).items():
            joints[str(j)] = _angle(src, f"neutral.joints.{j}", v)

    groups = []
    if "actuators" in doc:
        a_doc = _object(src, "actuators", doc["actuators"])
        bad = sorted(set(a_doc) - {"groups", "sources"})
        if bad:
            raise RobotMapError(src, f"actuators.{bad[0]}", "is not a field (groups, sources).")
        g_list = a_doc.get("groups")
        if not isinstance(g_list, Sequence) or isinstance(g_list, str) or not g_list:
            raise RobotMapError(src, "actuators.groups", "must be a non-empty list of groups.")
        for i, g in enumerate(g_list):
            fld = f"actuators.groups[{i}]"
            g = _object(src, fld, g)
            allowed = {"joints", "kp", "kv", "torque_limit", "armature", "damping", "note"}
            bad = sorted(set(g) - allowed)
            if bad:
                raise RobotMapError(
                    src, f"{fld}.{bad[0]}", f"is not a field ({', '.join(sorted(allowed))})."
                )
            for req in ("joints", "kp", "torque_limit"):
                if req not in g:
                    raise RobotMapError(src, f"{fld}.{req}", "is missing.")
            groups.append(
                ActuatorGroup(
                    joints=tuple(
                        _pattern(src, f"{fld}.joints[{k}]", v)
                        for k, v in enumerate(_strings(src, f"{fld}.joints", g["joints"]))
                    ),
                    kp=_number(src, f"{fld}.kp", g["kp"], positive=True),
                    kv=_number(src, f"{fld}.kv", g.get("kv", 0.0)),
                    torque_limit=_number(
                        src, f"{fld}.torque_limit", g["torque_limit"], positive=True
                    ),
                    armature=None
                    if "armature" not in g
                    else _number(src, f"{fld}.armature", g["armature"]),
                    damping=None
                    if "damping" not in g
                    else _number(src, f"{fld}.damping", g["damping"]),
                )
            )

    collision = None
    if "self_collision" in doc:
        c_doc = _object(src, "self_collision", doc["self_collision"])
        if "geoms" not in c_doc:
            raise RobotMapError(src, "self_collision.geoms", "is missing.")
        geoms = _strings(src, "self_collision.geoms", c_doc["geoms"])
        collision = SelfCollision(
            tuple(_pattern(src, f"self_collision.geoms[{k}]", g) for k, g in enumerate(geoms)),
            _number(
                src,
                "self_collision.min_distance",
                c_doc.get("min_distance", 0.01),
                maximum=_MAX_DISTANCE,
            ),
        )
    seeds = []
    if "ik_seeds" in doc:
        s_list = doc["ik_seeds"]
        if not isinstance(s_list, Sequence) or isinstance(s_list, str):
            raise RobotMapError(src, "ik_seeds", "must be a list of {joint: angle} objects.")
        for i, seed in enumerate(s_list):
            seed = _object(src, f"ik_seeds[{i}]", seed)
            seeds.append({str(j): _angle(src, f"ik_seeds[{i}].{j}", v) for j, v in seed.items()})
    ankle, durations = None, {}
    if "balance" in doc:
        b_doc = _object(src, "balance", doc["balance"])
        bad = sorted(set(b_doc) - {"ankle_feedback", "phase_durations"})
        if bad:
            raise RobotMapError(
                src, f"balance.{bad[0]}", "is not a field (ankle_feedback, phase_durations)."
            )
        if "ankle_feedback" in b_doc:
            a_doc = _object(src, "balance.ankle_feedback", b_doc["ankle_feedback"])
            for req in ("gain", "lead"):
                if req not in a_doc:
                    raise RobotMapError(src, f"balance.ankle_feedback.{req}", "is missing.")
            ankle = (
                _number(src, "balance.ankle_feedback.gain", a_doc["gain"]),
                _number(src, "balance.ankle_feedback.lead", a_doc["lead"]),
            )
        for phase, value in _object(
            src, "balance.phase_durations", b_doc.get("phase_durations", {})
        ).items():
            if phase not in _PHASES:
                raise RobotMapError(
                    src,
                    f"balance.phase_durations.{phase}",
                    f"is not a phase. Phases: {', '.join(_PHASES)}.",
                )
            durations[phase] = _number(
                src, f"balance.phase_durations.{phase}", value, positive=True, maximum=_MAX_DURATION
            )
    sources = ()
    if "sources" in doc:
        sources = _strings(src, "sources", doc["sources"])
    description = doc.get("description", "")
    if not isinstance(description, str):
        raise RobotMapError(src, "description", "must be a string.")
    return RobotMap(
        name=name,
        source=src,
        mjcf=mjcf,
        bare_mjcf=bare,
        keypoints=keypoints,
        existing_sites=existing,
        feet=feet,
        neutral_root_quat=quat,
        neutral_joints=joints,
        actuators=tuple(groups),
        self_collision=collision,
        ik_seeds=tuple(seeds),
        ankle_feedback=ankle,
        phase_durations=durations,
        description=description,
        sources=sources,
        path=None,
    )


def load_robot_map(path: str | os.PathLike) -> RobotMap:
    """Read and check a robot map file.

    Args:
        path: The JSON file.

    Returns:
        The :class:`RobotMap`, its ``mjcf`` resolved relative to the file.

    Raises:
        RobotMapError: For a file that is not valid JSON or a malformed field.
        InvalidModelError: For a file that does not exist.
    """
    p = Path(path).expanduser()
    if not p.exists():
        raise InvalidModelError(f"Robot map file {str(p)!r} does not exist.")
    if not p.is_file():
        raise InvalidModelError(f"Robot map file {str(p)!r} is not a regular file.")
    try:
        with open(p, "rb") as fh:
            raw = fh.read(_MAX_MAP_BYTES + 1)
        if len(raw) > _MAX_MAP_BYTES:
            raise RobotMapError(str(p), "the document", f"is larger than {_MAX_MAP_BYTES} bytes.")
        doc = json.loads(raw.decode("utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise RobotMapError(str(p), "the document", f"is not valid JSON: {exc}") from exc
    except RecursionError:
        raise RobotMapError(str(p), "the document", "is nested too deeply.") from None
    except ValueError as exc:  # An integer past the int conversion limit.
        raise RobotMapError(str(p), "the document", f"is not valid JSON: {exc}") from None
    m = parse_robot_map(doc, str(p), base=p.resolve().parent)
    return RobotMap(**{**m.__dict__, "path": p.resolve()})
