"""The posture catalog: named postures as joint configurations of ``models/humanoid.xml``.

The catalog is data (``humanoid_pose/data/postures.json``), kept in one place: the
rendered image library draws its images from it and the tests use it as ground
truth. Angles are stored in degrees in the JSON file for readability and exposed
in radians.

Each posture names its support ("both", "left", "right" feet, or "seated" for a
pose resting on the buttocks, which is not balance-testable on the feet), whether
it has a mirror image ("mirrorable": left and right differ), synonyms and tags.
Postures sharing a word of their name or a tag are "related" (the library's weakly
related images).
"""

from __future__ import annotations

# MuJoCo reads MUJOCO_GL once, when it is first imported: choose it first (see _gl).
from humanoid_pose import _gl  # noqa: F401

# isort: split
import json
import re
from collections.abc import Mapping
from dataclasses import dataclass, field
from types import MappingProxyType

import mujoco
import numpy as np

from humanoid_pose._paths import DATA_DIR
from humanoid_pose.errors import UnknownNameError
from humanoid_pose.robot.humanoid import SUPPORTS, Humanoid
from humanoid_pose.robot.model import load_humanoid

__all__ = [
    "Posture",
    "CATALOG",
    "CATALOG_PATH",
    "get_posture",
    "posture_names",
    "related_postures",
    "mirror_joints",
    "posture_qpos",
    "posture_keypoints",
    "posture_support",
    "root_quat_from_rpy",
    "quat_multiply",
]

CATALOG_PATH = DATA_DIR / "postures.json"

# Joints whose angle changes sign under a left/right mirror: rotations about the
# body's x (roll) and z (yaw) axes on the midline. Limb joints swap sides instead
# (their axes are mirrored in the MJCF, see models/humanoid.xml).
_MIDLINE_ODD = ("abdomen_x", "abdomen_z", "neck_x")


# Words that relate nothing: "lying on the back" is no kin of "sitting on the floor".
_NOT_RELATING = frozenset({"pose", "the", "and", "with", "for"})


@dataclass(frozen=True)
class Posture:
    """A named posture of ``models/humanoid.xml``.

    Attributes:
        name: Canonical name, lower case (e.g. "tree pose").
        synonyms: Other names it is searched by (lower case).
        tags: Words shared with related postures (e.g. "yoga", "one-leg").
        joints: Joint name -> angle [rad]; joints not named are 0.
        support: "both", "left", "right" (feet carrying the body) or "seated".
        mirrorable: True when the left/right mirror image is a different posture
            configuration (e.g. tree pose on the other leg).
        description: One sentence for people.
        root_rpy: Root (pelvis) roll, pitch, yaw [rad] about the world x, y, z
            axes (applied yaw, then pitch, then roll). Most postures are (0, 0, 0).
    """

    name: str
    synonyms: tuple[str, ...]
    tags: tuple[str, ...]
    joints: Mapping[str, float]
    support: str
    mirrorable: bool
    description: str
    root_rpy: tuple[float, float, float] = field(default=(0.0, 0.0, 0.0))

    def __post_init__(self) -> None:
        if self.support not in SUPPORTS:
            raise UnknownNameError("support", self.support, SUPPORTS)
        rpy = np.asarray(self.root_rpy, dtype=float)
        if rpy.shape != (3,) or not np.isfinite(rpy).all():
            raise ValueError(f"root_rpy must have shape (3,). Got {rpy.shape}.")
        for k, v in self.joints.items():
            if not np.isfinite(v):
                raise ValueError(f"Posture {self.name!r}: joint {k!r} is not finite ({v!r}).")
        object.__setattr__(self, "joints", MappingProxyType(dict(self.joints)))
        object.__setattr__(self, "synonyms", tuple(self.synonyms))
        object.__setattr__(self, "tags", tuple(self.tags))
        object.__setattr__(self, "root_rpy", tuple(float(v) for v in rpy))

    @property
    def words(self) -> frozenset[str]:
        """Words of the name, synonyms and tags (for relatedness)."""
        text = " ".join((self.name, *self.synonyms, *self.tags))
        words = re.split(r"[\s\-_]+", text)
        return frozenset(w for w in words if len(w) > 2 and w not in _NOT_RELATING)


def _load_catalog() -> Mapping[str, Posture]:
    with open(CATALOG_PATH, encoding="utf-8") as f:
        raw = json.load(f)
    out: dict[str, Posture] = {}
    for entry in raw["postures"]:
        posture = Posture(
            name=entry["name"].lower(),
            synonyms=tuple(s.lower() for s in entry.get("synonyms", ())),
            tags=tuple(t.lower() for t in entry.get("tags", ())),
            joints={k: float(np.deg2rad(v)) for k, v in entry.get("joints_deg", {}).items()},
            support=entry["support"],
            mirrorable=bool(entry["mirrorable"]),
            description=entry.get("description", ""),
            root_rpy=tuple(np.deg2rad(entry.get("root_rpy_deg", (0.0, 0.0, 0.0)))),
        )
        out[posture.name] = posture
    return MappingProxyType(out)


CATALOG: Mapping[str, Posture] = _load_catalog()
"""Canonical posture name -> :class:`Posture`, in the JSON file's order."""


def _normalise(text: str) -> str:
    return re.sub(r"[\s_\-]+", " ", text.strip().lower())


_LOOKUP: dict[str, str] = {}
for _p in CATALOG.values():
    for _n in (_p.name, *_p.synonyms):
        _LOOKUP.setdefault(_normalise(_n), _p.name)


def posture_names() -> tuple[str, ...]:
    """Canonical names of every posture in the catalog."""
    return tuple(CATALOG)


def get_posture(name: str) -> Posture:
    """Look a posture up by name or synonym (case-insensitive; spaces, "-" and "_" alike).

    Raises:
        UnknownNameError: Listing every posture, for an unknown name.
    """
    if not isinstance(name, str):
        raise TypeError(f"name must be a str. Got {type(name).__name__}.")
    key = _normalise(name)
    if key in _LOOKUP:
        return CATALOG[_LOOKUP[key]]
    raise UnknownNameError("posture", name, CATALOG)


def related_postures(posture: Posture | str) -> tuple[Posture, ...]:
    """Other postures sharing a word of their names/synonyms or a tag with ``posture``."""
    p = get_posture(posture) if isinstance(posture, str) else posture
    return tuple(q for q in CATALOG.values() if q.name != p.name and q.words & p.words)


def mirror_joints(joints: Mapping[str, float]) -> dict[str, float]:
    """The left/right mirror image of a joint configuration of ``models/humanoid.xml``.

    Left and right joint angles swap; midline roll and yaw joints change sign.
    """
    out: dict[str, float] = {}
    for name, value in joints.items():
        if name.startswith("left_"):
            out["right_" + name[5:]] = value
        elif name.startswith("right_"):
            out["left_" + name[6:]] = value
        elif name in _MIDLINE_ODD:
            out[name] = -value
        else:
            out[name] = value
    return out


def root_quat_from_rpy(rpy: tuple[float, float, float]) -> np.ndarray:
    """Unit quaternion (w, x, y, z) of R = Rz(yaw) Ry(pitch) Rx(roll); rpy in [rad]
    (MuJoCo's ``mju_euler2Quat``, intrinsic X then Y then Z)."""
    quat = np.empty(4)
    mujoco.mju_euler2Quat(quat, np.asarray(rpy, dtype=float), "XYZ")
    return quat


def quat_multiply(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product ``a * b`` of two (w, x, y, z) quaternions (``mju_mulQuat``)."""
    out = np.empty(4)
    mujoco.mju_mulQuat(out, np.asarray(a, dtype=float), np.asarray(b, dtype=float))
    return out


def _support_mirrored(support: str) -> str:
    return {"left": "right", "right": "left"}.get(support, support)


def posture_qpos(
    posture: Posture | str, humanoid: Humanoid | None = None, *, mirrored: bool = False
) -> np.ndarray:
    """qpos of a posture, with the support feet (or the seat) resting on the floor.

    Args:
        posture: A :class:`Posture` or a name/synonym.
        humanoid: Our humanoid (default ``load_humanoid()``). The joints are those
            of ``models/humanoid.xml``; proportion variants of it work too.
        mirrored: Use the left/right mirror image.

    Returns:
        (nq,) qpos.
    """
    p = get_posture(posture) if isinstance(posture, str) else posture
    h = load_humanoid() if humanoid is None else humanoid
    joints = mirror_joints(p.joints) if mirrored else dict(p.joints)
    roll, pitch, yaw = p.root_rpy
    if mirrored:
        roll, yaw = -roll, -yaw
    root = np.concatenate([[0.0, 0.0, 1.0], root_quat_from_rpy((roll, pitch, yaw))])
    qpos = h.qpos_from_joints(joints, root=root)
    support = _support_mirrored(p.support) if mirrored else p.support
    return h.place_on_floor(qpos, support=support)


def posture_support(posture: Posture | str, *, mirrored: bool = False) -> str:
    """The support of a posture, swapped for its mirror image."""
    p = get_posture(posture) if isinstance(posture, str) else posture
    return _support_mirrored(p.support) if mirrored else p.support


def posture_keypoints(
    posture: Posture | str, humanoid: Humanoid | None = None, mirrored: bool = False
) -> np.ndarray:
    """World positions of the 14 keypoints of a posture (feet on the floor).

    Returns:
        (14, 3) [m].
    """
    h = load_humanoid() if humanoid is None else humanoid
    return h.keypoint_positions(posture_qpos(posture, h, mirrored=mirrored))
