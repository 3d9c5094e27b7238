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
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import (
    AfterValidator,
    BaseModel,
    ConfigDict,
    Field,
    ValidationError,
    create_model,
    field_validator,
    model_validator,
)

from humanoid_pose._json import field_path
from humanoid_pose._paths import MODELS_DIR
from humanoid_pose.errors import InvalidModelError
from humanoid_pose.robot.fetch import robots_cache_dir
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
    "RobotMapDoc",
    "load_robot_map",
    "parse_robot_map",
    "robot_map_json_schema",
]

MAP_FORMAT = "humanoid-pose/robot-map"
MAP_VERSION = 1


# Phases of humanoid_pose.robot.motion whose duration a map may set (not imported from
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


def _check_pattern(text: str) -> str:
    """A name pattern (a regular expression matched whole), compiled and bounded.

    A pattern with a repeat inside a repeat, or a repeat over alternatives
    (``((.|.)|(.|.))*X``), takes exponential time on a non-matching name: such
    patterns are refused (list the names instead), so matching stays linear.
    """
    if len(text) > _MAX_PATTERN:
        raise ValueError(f"is longer than {_MAX_PATTERN} characters.")
    try:
        parsed = _sre_parse.parse(text)
    except (re.error, RecursionError, OverflowError) as exc:
        raise ValueError(f"is not a valid pattern: {exc}") from None
    if _nested_repeat(parsed, inside=False):
        raise ValueError(
            f"({text!r}) repeats a group that repeats or has alternatives; that can take "
            "exponential time to match. List the names, or use one repeat (e.g. 'l_.*')."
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


# ---------------------------------------------------------------- the schema
# One description of the file, read by parse_robot_map and exported as JSON Schema
# (robot_map_json_schema, shipped in humanoid_pose/data/schemas). Strict: no string
# is read as a number, no number as a string, no unknown field anywhere.

_Text = Annotated[str, Field(min_length=1)]
_Pattern = Annotated[
    str, Field(min_length=1, max_length=_MAX_PATTERN), AfterValidator(_check_pattern)
]
_Number = Annotated[float, Field(ge=-_MAX_NUMBER, le=_MAX_NUMBER, allow_inf_nan=False)]
_Positive = Annotated[float, Field(gt=0, le=_MAX_NUMBER, allow_inf_nan=False)]
_NonNegative = Annotated[float, Field(ge=0, le=_MAX_NUMBER, allow_inf_nan=False)]
_Angle = Annotated[float, Field(ge=-_MAX_ANGLE, le=_MAX_ANGLE, allow_inf_nan=False)]
_Phase = Literal[_PHASES]  # type: ignore[valid-type]


class _Section(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True, frozen=True)


class KeypointDoc(_Section):
    """A keypoint on a body, ``offset`` [m] in the body's frame."""

    body: _Text = Field(description="The MJCF body the keypoint is on.")
    offset: Annotated[list[_Number], Field(min_length=3, max_length=3)] = Field(
        [0.0, 0.0, 0.0], description="[m] in the body's frame."
    )


KeypointsDoc = create_model(
    "KeypointsDoc",
    __base__=_Section,
    __doc__="All 14 keypoints of humanoid_pose.skeleton.KEYPOINTS.",
    **{k: (KeypointDoc, ...) for k in KEYPOINTS},
)


class FootDoc(_Section):
    """A foot's body and the geoms it stands on."""

    body: _Text
    sole_geoms: Annotated[list[_Text], Field(min_length=1)] = Field(
        description="The geoms the foot stands on."
    )


class FeetDoc(_Section):
    left: FootDoc
    right: FootDoc

    @model_validator(mode="before")
    @classmethod
    def _both_feet(cls, value: Any) -> Any:
        if isinstance(value, dict) and set(value) != {"left", "right"}:
            raise ValueError(f"must name 'left' and 'right'. Got {sorted(value)}.")
        return value


class NeutralDoc(_Section):
    """The standing pose: root orientation (w, x, y, z), joint angles [rad]."""

    root_quat: Annotated[list[_Number], Field(min_length=4, max_length=4)] | None = Field(
        None, description="(w, x, y, z), normalised on load: stands the model upright facing +x."
    )
    joints: dict[str, _Angle] = Field({}, description="Joint name -> angle [rad].")

    @field_validator("root_quat")
    @classmethod
    def _not_zero(cls, value: list[float] | None) -> list[float] | None:
        if value is not None and math.hypot(*value) < 1e-9:
            raise ValueError("must not be zero.")
        return value


class ActuatorGroupDoc(_Section):
    """Position servos for joints (names or patterns matched whole)."""

    joints: Annotated[list[_Pattern], Field(min_length=1)]
    kp: _Positive = Field(description="Position gain [N m/rad].")
    kv: _NonNegative = Field(0.0, description="Velocity gain [N m s/rad].")
    torque_limit: _Positive = Field(description="Largest torque [N m].")
    armature: _NonNegative | None = Field(None, description="Joint armature [kg m^2].")
    damping: _NonNegative | None = Field(None, description="Joint damping [N m s/rad].")
    note: str | None = None


class ActuatorsDoc(_Section):
    groups: Annotated[list[ActuatorGroupDoc], Field(min_length=1)]
    sources: list[str] = []


class SelfCollisionDoc(_Section):
    geoms: Annotated[list[_Pattern], Field(min_length=1)]
    min_distance: Annotated[float, Field(ge=0, le=_MAX_DISTANCE, allow_inf_nan=False)] = Field(
        0.01, description="[m] kept between every pair of these geoms in the IK."
    )


class AnkleFeedbackDoc(_Section):
    gain: _NonNegative = Field(description="Ankle moment per (m g z x CoM error) [1].")
    lead: _NonNegative = Field(description="[s] of CoM velocity added to its error.")


class BalanceDoc(_Section):
    ankle_feedback: AnkleFeedbackDoc | None = None
    phase_durations: dict[
        _Phase, Annotated[float, Field(gt=0, le=_MAX_DURATION, allow_inf_nan=False)]
    ] = Field({}, description="Motion phase -> duration [s].")


class RobotMapDoc(_Section):
    """A robot map file (``humanoid-pose/robot-map``, version 1)."""

    schema_ref: str | None = Field(None, alias="$schema", description="This schema's URI.")
    format: Literal["humanoid-pose/robot-map"]
    version: Literal[1]
    name: _Text
    description: str = ""
    mjcf: _Text = Field(
        description="The model: a path relative to the map, absolute, or models:<file>, "
        "dm_control:<path>, fetched:<robot>/<file>."
    )
    bare_mjcf: _Text | None = Field(None, description="The same robot without floor and lights.")
    keypoints: KeypointsDoc  # type: ignore[valid-type]
    existing_sites: Literal["keep", "replace"] = "replace"
    feet: FeetDoc | None = None
    neutral: NeutralDoc | None = None
    actuators: ActuatorsDoc | None = None
    self_collision: SelfCollisionDoc | None = None
    ik_seeds: list[dict[str, _Angle]] = Field(
        [], description="Further IK starting poses: joint -> angle [rad] each."
    )
    balance: BalanceDoc | None = None
    sources: Annotated[list[_Text], Field(min_length=1)] | None = None


def robot_map_json_schema() -> dict[str, Any]:
    """The robot map's JSON Schema (draft 2020-12), as shipped in
    ``humanoid_pose/data/schemas/robot-map.schema.json``."""
    schema = RobotMapDoc.model_json_schema(by_alias=True)
    return {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        **schema,
    }


def _show(value: Any) -> str:
    """``repr`` of a value for a message, shortened (a 5000-digit integer)."""
    try:
        text = repr(value)
    except ValueError:  # Integers past the int -> str conversion limit.
        return "a number too large to print"
    return text if len(text) <= 80 else text[:77] + "..."


def _section_model(annotation: Any) -> type[BaseModel] | None:
    """The section type inside an annotation (``X``, ``X | None``, ``list[X]``)."""
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return annotation
    for arg in getattr(annotation, "__args__", ()):
        found = _section_model(arg)
        if found is not None:
            return found
    return None


def _section_fields(loc: tuple[Any, ...]) -> list[str]:
    """The fields of the section at ``loc`` (list positions skipped), for messages."""
    model: type[BaseModel] | None = RobotMapDoc
    for part in loc:
        if isinstance(part, int):
            continue
        info = None if model is None else model.model_fields.get(part)
        model = None if info is None else _section_model(info.annotation)
    if model is None:
        return []
    return sorted(f.alias or k for k, f in model.model_fields.items())


def _problem(error: Mapping[str, Any]) -> str:
    """Our wording of one of pydantic's errors (what the field must be, what it was)."""
    kind, ctx, got = error["type"], error.get("ctx") or {}, error.get("input")
    loc = tuple(error["loc"])
    if kind == "missing":
        if loc[:1] == ("keypoints",):
            return f"is missing. The map needs all of: {', '.join(KEYPOINTS)}."
        return "is missing."
    if kind == "extra_forbidden":
        fields = _section_fields(loc[:-1])
        if len(loc) == 1:
            return f"is not a field of a robot map. Fields: {', '.join(fields)}."
        if len(loc) == 2 and loc[0] == "keypoints":
            return f"is not a keypoint. Keypoints: {', '.join(KEYPOINTS)}."
        return f"is not a field ({', '.join(fields)})."
    if kind == "value_error":
        return str(ctx.get("error", error["msg"]))
    if kind == "greater_than":
        return f"must be positive. Got {_show(got)}."
    if kind == "greater_than_equal" and ctx.get("ge") == 0:
        return f"must not be negative. Got {_show(got)}."
    if kind in ("greater_than_equal", "less_than_equal", "finite_number", "float_type"):
        bound = ctx.get("le", ctx.get("ge"))
        limit = "" if bound is None else f" of at most {abs(float(bound)):g}"
        return f"must be a finite number{limit}. Got {_show(got)}."
    if kind == "literal_error":
        if "[key]" in loc:
            return f"is not a phase. Phases: {', '.join(_PHASES)}."
        return f"must be {ctx.get('expected')}. Got {_show(got)}."
    if kind == "string_too_long":
        return f"is longer than {ctx.get('max_length')} characters."
    if kind in ("string_type", "string_too_short"):
        return f"must be a non-empty string. Got {_show(got)}."
    if kind in ("dict_type", "model_type", "model_attributes_type"):
        return f"must be an object. Got {type(got).__name__}."
    if kind == "too_short":
        return f"must be a list of at least {ctx.get('min_length')} items. Got {_show(got)}."
    if kind == "too_long":
        return f"must be a list of at most {ctx.get('max_length')} items. Got {_show(got)}."
    if kind == "list_type":
        return f"must be a list. Got {_show(got)}."
    return f"is invalid: {error['msg']}. Got {_show(got)}."


def parse_robot_map(doc: Mapping[str, Any], source: str, base: Path | None = None) -> RobotMap:
    """Check a robot map document against :class:`RobotMapDoc` and build the :class:`RobotMap`.

    Args:
        doc: The parsed JSON.
        source: Where it came from, for messages.
        base: Directory relative ``mjcf`` paths are resolved against.

    Raises:
        RobotMapError: Naming the first malformed field.
    """
    if not isinstance(doc, Mapping):
        raise RobotMapError(source, "the document", f"must be an object. Got {type(doc).__name__}.")
    try:
        m = RobotMapDoc.model_validate(dict(doc))
    except ValidationError as exc:
        first = exc.errors(include_url=False)[0]
        raise RobotMapError(source, field_path(tuple(first["loc"])), _problem(first)) from None
    neutral = m.neutral or NeutralDoc()
    feedback = None if m.balance is None else m.balance.ankle_feedback
    return RobotMap(
        name=m.name,
        source=source,
        mjcf=resolve_mjcf(m.mjcf, base),
        bare_mjcf=None if m.bare_mjcf is None else resolve_mjcf(m.bare_mjcf, base),
        keypoints={
            k: KeypointEntry(e.body, tuple(e.offset))
            for k in KEYPOINTS
            for e in (getattr(m.keypoints, k),)
        },
        existing_sites=m.existing_sites,
        feet={}
        if m.feet is None
        else {
            side: FootEntry(f.body, tuple(f.sole_geoms))
            for side, f in (("left", m.feet.left), ("right", m.feet.right))
        },
        neutral_root_quat=None if neutral.root_quat is None else tuple(neutral.root_quat),
        neutral_joints=dict(neutral.joints),
        actuators=()
        if m.actuators is None
        else tuple(
            ActuatorGroup(tuple(g.joints), g.kp, g.kv, g.torque_limit, g.armature, g.damping)
            for g in m.actuators.groups
        ),
        self_collision=None
        if m.self_collision is None
        else SelfCollision(tuple(m.self_collision.geoms), m.self_collision.min_distance),
        ik_seeds=tuple(dict(seed) for seed in m.ik_seeds),
        ankle_feedback=None if feedback is None else (feedback.gain, feedback.lead),
        phase_durations={} if m.balance is None else dict(m.balance.phase_durations),
        description=m.description,
        sources=() if m.sources is None else tuple(m.sources),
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
