"""The rendered image library: the offline default image source.

``RenderedLibrary(seed=0).search("tree pose", 300)`` answers like a web image
search would, with a deterministic mix of pictures rendered from the posture
catalog (:mod:`humanoid_pose.robot.catalog`):

* **strong** (``strong``, default 55 %): the queried posture with natural
  variation: every joint moved by up to +-``joint_noise_deg``, the mirror image
  half of the time when the posture has sides, one of a few body-proportion
  variants (segment lengths and widths +-``proportion_jitter``).
* **weak** (``weak``, 25 %): a related posture, one sharing a word of its name
  or a tag (:func:`~humanoid_pose.robot.catalog.related_postures`), with the same
  variation.
* **outlier** (``outlier``, 20 %): random configurations within the joint
  limits (some lying on the floor) and, a share ``no_person`` of them, frames
  with nobody in them (group ``"empty"``).

Cameras are mostly frontal (within +-45 deg of the body's front), some from the
side (``side_view_share``); elevation -10 to +20 deg above the horizontal;
focal length, distance and framing vary, with some small, off-centre people
(``small_person_share``) and some partial crops (``crop_share``). Floors, walls,
clothes, skin tone and lighting vary too; every texture is procedural (built in
code, no downloaded asset).

Records are cheap: choosing an image (posture, qpos, camera, look) and its
ground truth needs forward kinematics only; the pixels are rendered when
:meth:`ImageRecord.load` is called, in whichever process calls it (each process
keeps its own compiled models and renderers; a process forked *after* its
parent rendered cannot create GL contexts, so pools of workers that load
records should use the ``spawn`` or ``forkserver`` start method, as
:mod:`humanoid_pose.images.extraction` does). ``record.metadata["ground_truth"]``
holds, for evaluation only (the pipeline never reads it):

=================  =====================================================
``group``          "strong", "weak", "outlier" or "empty"
``posture``        catalog name, or None (outlier, empty)
``mirrored``       whether the mirror image was used
``qpos``           (nq,) generating configuration (None when empty)
``keypoints_3d``   (14, 3) world keypoints [m] (NaN when empty)
``keypoints_2d``   (14, 2) projected keypoints [px], NaN outside the frame
``keypoints_2d_unclipped``  (14, 2) the same, kept where outside the frame
``camera``         :class:`~humanoid_pose.pictures.camera.Camera`
``projection``     :class:`~humanoid_pose.pictures.camera.Projection` (K, R, t)
``person_height_px``  vertical extent of the projected keypoints [px]
``bbox_px``        (4,) x0, y0, x1, y1 of the projected keypoints [px]
``view``, ``framing``, ``variant``, ``body_model``
=================  =====================================================

Projected keypoints ignore occlusion: a keypoint hidden behind the body keeps
its exact position.

The procedural room is :mod:`~humanoid_pose.images.sources.studio`. One concept over 300
lines remains here: the library's image distribution (which posture, body variant,
camera and look each record gets, deterministically from the seed) and its rendering.
"""

from __future__ import annotations

# MuJoCo reads MUJOCO_GL once, when it is first imported: choose it first (see _gl).
from humanoid_pose import _gl  # noqa: F401

# isort: split
import dataclasses
import functools
import hashlib
import logging
import os
import threading
import zlib
from collections.abc import Callable, Iterator
from dataclasses import asdict, dataclass, field
from typing import Any

from humanoid_pose.pictures import render

# isort: split
import mujoco
import numpy as np

import humanoid_pose.images.sources.studio as studio
from humanoid_pose.errors import RenderError, UnknownNameError
from humanoid_pose.images.sources.base import FINGERPRINT_KEY, ImageRecord
from humanoid_pose.pictures import camera as hp_camera
from humanoid_pose.robot import model as hp_model
from humanoid_pose.robot.catalog import (
    CATALOG,
    get_posture,
    posture_keypoints,
    posture_qpos,
    posture_support,
    quat_multiply,
    related_postures,
)
from humanoid_pose.robot.humanoid import Humanoid
from humanoid_pose.skeleton import KEYPOINT_INDEX, NUM_KEYPOINTS

__all__ = [
    "RenderedLibrary",
    "LibraryConfig",
    "RenderSpec",
    "LibraryImageLoader",
    "render_spec",
    "BODY_MODELS",
    "GROUPS",
    "OTHER_SOURCES",
    "LICENCE",
    "ATTRIBUTION",
]

logger = logging.getLogger(__name__)

GROUPS = ("strong", "weak", "outlier", "empty")
"""Ground-truth groups of library images."""

OTHER_SOURCES = ("folder:PATH", "openverse", "wikimedia", "coco:PATH")
"""The other image sources, named when a keyword is not in the catalog."""

LICENCE = "CC0-1.0 (rendered by humanoid-pose)"
ATTRIBUTION = "humanoid-pose rendered library"

BODY_MODELS = ("humanoid", "dm_suite", "cmu")
"""Body models the library renders. Catalog postures are joint angles of ``humanoid``;
for the dm_control suite and CMU humanoids they are retargeted by the IK the caller
passes as ``pose_solver`` (e.g. :func:`~humanoid_pose.robot.retarget.solve_qpos`, once per
posture, side and variant and process, about a second each for cmu), then varied by
joint noise as usual."""

# Materials that take the sampled clothes/skin colours, by role; the dm_control
# humanoids have one body material ("self"), which takes the shirt colour.
_PERSON_MATERIALS = {
    "shirt": ("shirt", "self"),
    "trousers": ("trousers",),
    "skin": ("skin",),
    "hair": ("hair",),
}

_GOLDEN = 0.6180339887498949  # Weyl-sequence step: group draws spread evenly over any prefix.
_BLOCK = 10  # Group draws are shuffled within blocks of this many records.
_VARIANT_SEED = 20_240_611  # Proportion variants are fixed: the same bodies for every seed.
_FRAMING_MARGIN = 0.12  # Extra space around the keypoint box when framing [m].
_HEAD_TOP = 0.13  # Head keypoint (head centre) to the top of the head [m].
_MIN_CAMERA_HEIGHT = 0.25  # Lowest camera position above the floor [m].

# Clothes and skin colours (linear RGB in [0, 1]); each image draws one of each
# and jitters it slightly.
_SKIN = np.array(
    [
        [0.95, 0.80, 0.69],
        [0.87, 0.68, 0.55],
        [0.78, 0.57, 0.44],
        [0.64, 0.45, 0.33],
        [0.48, 0.32, 0.22],
        [0.33, 0.22, 0.15],
    ]
)
_CLOTHES = np.array(
    [
        [0.16, 0.38, 0.72],
        [0.75, 0.15, 0.15],
        [0.15, 0.55, 0.30],
        [0.92, 0.92, 0.90],
        [0.12, 0.12, 0.14],
        [0.85, 0.65, 0.15],
        [0.55, 0.25, 0.60],
        [0.95, 0.45, 0.55],
        [0.40, 0.40, 0.42],
        [0.20, 0.60, 0.70],
        [0.60, 0.45, 0.30],
        [0.18, 0.18, 0.30],
    ]
)
_HAIR = np.array([[0.22, 0.14, 0.09], [0.05, 0.04, 0.04], [0.55, 0.38, 0.20], [0.80, 0.68, 0.45]])


# ---------------------------------------------------------------------------
# Configuration and per-image specification.


@dataclass(frozen=True)
class LibraryConfig:
    """Everything that decides a library's images (see :class:`RenderedLibrary`)."""

    seed: int = 0
    strong: float = 0.55
    weak: float = 0.25
    outlier: float = 0.20
    no_person: float = 0.25
    joint_noise_deg: float = 10.0
    proportion_jitter: float = 0.10
    body_model: str = "humanoid"
    width: int = hp_camera.DEFAULT_WIDTH
    height: int = hp_camera.DEFAULT_HEIGHT
    small_person_share: float = 0.10
    crop_share: float = 0.10
    side_view_share: float = 0.15
    n_variants: int = 4

    def __post_init__(self) -> None:
        shares = {
            "strong": self.strong,
            "weak": self.weak,
            "outlier": self.outlier,
            "no_person": self.no_person,
            "small_person_share": self.small_person_share,
            "crop_share": self.crop_share,
            "side_view_share": self.side_view_share,
        }
        for name, value in shares.items():
            if not (np.isfinite(value) and 0.0 <= value <= 1.0):
                raise ValueError(f"{name} must be a share in [0, 1]. Got {value!r}.")
        total = self.strong + self.weak + self.outlier
        if abs(total - 1.0) > 1e-6:
            raise ValueError(
                f"strong + weak + outlier must be 1. Got {self.strong} + {self.weak} + "
                f"{self.outlier} = {total}."
            )
        if self.small_person_share + self.crop_share > 1.0:
            raise ValueError("small_person_share + crop_share must not exceed 1.")
        if not (np.isfinite(self.joint_noise_deg) and 0 <= self.joint_noise_deg <= 90):
            raise ValueError(f"joint_noise_deg must be in [0, 90]. Got {self.joint_noise_deg!r}.")
        if not (np.isfinite(self.proportion_jitter) and 0 <= self.proportion_jitter < 0.5):
            raise ValueError(
                f"proportion_jitter must be in [0, 0.5). Got {self.proportion_jitter!r}."
            )
        if self.body_model not in BODY_MODELS:
            raise UnknownNameError("library body model", str(self.body_model), BODY_MODELS)
        if int(self.width) < 16 or int(self.height) < 16:
            raise ValueError(f"Image size must be at least 16x16. Got {self.width}x{self.height}.")
        if int(self.n_variants) < 1:
            raise ValueError(f"n_variants must be at least 1. Got {self.n_variants}.")
        if not isinstance(self.seed, (int, np.integer)) or self.seed < 0:
            raise ValueError(f"seed must be a non-negative integer. Got {self.seed!r}.")

    @property
    def digest(self) -> str:
        """Short hash of every field but the seed (part of record ids when not default)."""
        values = asdict(self)
        values.pop("seed")
        return hashlib.sha256(repr(sorted(values.items())).encode()).hexdigest()[:8]


@dataclass(frozen=True, eq=False)
class RenderSpec:
    """Everything needed to render one library image (no pixels, picklable).

    Attributes:
        group: One of :data:`GROUPS`.
        variant: Index of the body-proportion variant (0: the model as shipped).
        qpos: (nq,) configuration (ignored when ``group == "empty"``).
        camera: The view.
        floor: Index of the floor material.
        wall: Index of the wall material.
        colours: (4, 3) RGB of shirt, trousers, skin, hair, in [0, 1].
        light_dirs: (2, 3) directions of the key and fill lights (world frame).
        light_diffuse: (2, 3) their diffuse colours.
        headlight: (2,) ambient and diffuse intensity of the camera headlight.
    """

    group: str
    variant: int
    qpos: np.ndarray
    camera: hp_camera.Camera
    floor: int
    wall: int
    colours: np.ndarray
    light_dirs: np.ndarray
    light_diffuse: np.ndarray
    headlight: np.ndarray

    def __post_init__(self) -> None:
        if self.group not in GROUPS:
            raise UnknownNameError("group", self.group, GROUPS)
        for name, shape in (
            ("colours", (4, 3)),
            ("light_dirs", (2, 3)),
            ("light_diffuse", (2, 3)),
            ("headlight", (2,)),
        ):
            arr = np.array(getattr(self, name), dtype=float)
            if arr.shape != shape:
                raise ValueError(f"{name} must have shape {shape}. Got {arr.shape}.")
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)
        qpos = np.array(self.qpos, dtype=float)
        if qpos.ndim != 1:
            raise ValueError(f"qpos must have shape (nq,). Got {qpos.shape}.")
        qpos.setflags(write=False)
        object.__setattr__(self, "qpos", qpos)

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, RenderSpec):
            return NotImplemented
        return all(
            np.array_equal(getattr(self, f.name), getattr(other, f.name))
            if isinstance(getattr(self, f.name), np.ndarray)
            else getattr(self, f.name) == getattr(other, f.name)
            for f in dataclasses.fields(self)
        )

    def __hash__(self) -> int:
        return hash((self.group, self.variant, self.qpos.tobytes(), self.camera))

    def fingerprint(self) -> str:
        """A digest of everything the picture is drawn from: a record whose picture
        changed under the same id (the catalog gained postures, so a query's related
        images are others) is estimated again, not served from the pose database."""
        parts = [self.group, str(self.variant), repr(self.camera), str(self.floor), str(self.wall)]
        arrays = (self.qpos, self.colours, self.light_dirs, self.light_diffuse, self.headlight)
        data = "\0".join(parts).encode() + b"".join(np.asarray(a).tobytes() for a in arrays)
        return hashlib.sha256(data).hexdigest()[:16]


# ---------------------------------------------------------------------------
# Models: proportion variants in a procedural studio (cached per process).


def _body_group(name: str) -> str:
    """Which proportion group a body belongs to, from its name."""
    name = name.lower()
    if any(k in name for k in ("head", "neck", "skull")):
        return "head"
    if any(
        k in name
        for k in ("arm", "hand", "humerus", "radius", "wrist", "finger", "thumb", "clavicle")
    ):
        return "arm"
    if any(k in name for k in ("thigh", "shin", "foot", "leg", "femur", "tibia", "toe")):
        return "leg"
    return "torso"


def _variant_scales(variant: int, jitter: float) -> dict[str, float]:
    """Length scale per body group and a width scale; variant 0 is unscaled."""
    if variant == 0 or jitter == 0:
        return {"torso": 1.0, "arm": 1.0, "leg": 1.0, "head": 1.0, "width": 1.0}
    rng = np.random.default_rng([_VARIANT_SEED, variant])
    lo, hi = 1.0 - jitter, 1.0 + jitter
    return {
        "torso": rng.uniform(lo, hi),
        "arm": rng.uniform(lo, hi),
        "leg": rng.uniform(lo, hi),
        "head": rng.uniform(1.0 - jitter / 2, 1.0 + jitter / 2),
        "width": rng.uniform(lo, hi),
    }


def _scale_proportions(spec: mujoco.MjSpec, scales: dict[str, float]) -> None:
    """Scale segment lengths (body offsets, geoms, sites) per group, and limb widths.

    A body's offset from its parent is a length of the *parent's* segment (the
    shin's offset is the thigh length), so it takes the parent's group scale.
    Heads scale uniformly so faces stay on them.
    """
    width = scales["width"]
    for body in spec.bodies:
        if body.name == "world" or body.parent is None:
            continue
        group = _body_group(body.name)
        length = scales[group]
        parent = body.parent
        if parent.name != "world":  # The root's offset is its placement, not a length.
            body.pos = np.asarray(body.pos) * scales[_body_group(parent.name)]
        radius_scale = length if group == "head" else width
        for geom in body.geoms:
            fromto = np.asarray(geom.fromto, dtype=float)
            size = np.asarray(geom.size, dtype=float).copy()
            if np.isfinite(fromto).all():
                geom.fromto = fromto * length
                size[0] *= radius_scale
            else:
                geom.pos = np.asarray(geom.pos) * length
                if geom.type == mujoco.mjtGeom.mjGEOM_SPHERE:
                    size[0] *= radius_scale
                elif geom.type in (mujoco.mjtGeom.mjGEOM_CAPSULE, mujoco.mjtGeom.mjGEOM_CYLINDER):
                    size[0] *= radius_scale
                    size[1] *= length
                elif geom.type in (mujoco.mjtGeom.mjGEOM_BOX, mujoco.mjtGeom.mjGEOM_ELLIPSOID):
                    size *= length
            geom.size = size
        for site in body.sites:
            site.pos = np.asarray(site.pos) * length
        for joint in body.joints:
            joint.pos = np.asarray(joint.pos) * length


@dataclass
class _Variant:
    """A compiled proportion variant: the Humanoid and the ids the renderer changes."""

    humanoid: Any
    n_floors: int
    n_walls: int
    floor_geom: int
    wall_geoms: np.ndarray
    floor_mats: np.ndarray
    wall_mats: np.ndarray
    person_mats: dict[str, int] = field(default_factory=dict)
    lights: np.ndarray = field(default_factory=lambda: np.zeros(0, int))


@functools.lru_cache(maxsize=16)
def _variant(body_model: str, jitter: float, variant: int, width: int, height: int) -> _Variant:
    path = hp_model.model_path(body_model, scene=False)
    spec = mujoco.MjSpec.from_file(str(path))
    keypoint_map = {
        "humanoid": hp_model.HUMANOID_KEYPOINT_MAP,
        "dm_suite": hp_model.DM_SUITE_KEYPOINT_MAP,
        "cmu": hp_model.CMU_KEYPOINT_MAP,
    }[body_model]
    if body_model != "humanoid":
        studio.strip_scene(spec)
    # Before scaling: the keypoint sites are scaled with the segments they sit on.
    hp_model.prepare_spec(spec, keypoint_map)
    _scale_proportions(spec, _variant_scales(variant, jitter))
    n_floors, n_walls = studio.add_studio(spec, width, height)
    model = spec.compile()
    shipped = hp_model.load_humanoid(body_model, scene=False)
    upright = shipped.neutral_qpos()[shipped.root_qpos_adr + 3 : shipped.root_qpos_adr + 7]
    humanoid = Humanoid(model, body_model, path, keypoint_map, neutral_root_quat=upright)

    def ids(kind: mujoco.mjtObj, names: list[str]) -> np.ndarray:
        return np.array([mujoco.mj_name2id(model, kind, n) for n in names], dtype=int)

    person_mats = {}
    for role, names in _PERSON_MATERIALS.items():
        for name in names:
            mat = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_MATERIAL, name)
            if mat >= 0:
                person_mats[role] = mat
                break
    return _Variant(
        humanoid=humanoid,
        n_floors=n_floors,
        n_walls=n_walls,
        floor_geom=mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, studio.FLOOR_GEOM),
        wall_geoms=ids(mujoco.mjtObj.mjOBJ_GEOM, list(studio.WALL_GEOMS)),
        floor_mats=ids(mujoco.mjtObj.mjOBJ_MATERIAL, studio.floor_materials(n_floors)),
        wall_mats=ids(mujoco.mjtObj.mjOBJ_MATERIAL, studio.wall_materials(n_walls)),
        person_mats={k: v for k, v in person_mats.items() if v >= 0},
        lights=ids(mujoco.mjtObj.mjOBJ_LIGHT, list(studio.LIGHTS)),
    )


PoseSolver = Callable[[np.ndarray, Humanoid, Any], np.ndarray]
"""IK for the library's other bodies: ``(keypoints (14, 3) [m], humanoid, support) -> qpos``."""


@functools.lru_cache(maxsize=256)
def _posture_qpos(
    body_model: str,
    jitter: float,
    variant: int,
    width: int,
    height: int,
    posture: str,
    mirrored: bool,
    pose_solver: PoseSolver | None,
) -> np.ndarray:
    """A catalog posture on a body variant: its joint angles on ``humanoid``, by the
    given IK elsewhere (the library does not import the robot stack's IK)."""
    humanoid = _variant(body_model, jitter, variant, width, height).humanoid
    if body_model == "humanoid":
        qpos = posture_qpos(posture, humanoid, mirrored=mirrored)
    else:
        keypoints = posture_keypoints(posture, mirrored=mirrored)
        support = posture_support(posture, mirrored=mirrored)
        qpos = np.array(pose_solver(keypoints, humanoid, support), dtype=float)
        if qpos.shape != (humanoid.model.nq,) or not np.isfinite(qpos).all():
            raise ValueError(
                f"pose_solver must return a finite qpos of shape ({humanoid.model.nq},) for "
                f"{body_model}. Got shape {qpos.shape}."
            )
    qpos.setflags(write=False)
    return qpos


# Renderers are per process (GL contexts do not survive a fork): keyed by pid.
_RENDERERS: dict[tuple, render.SceneRenderer] = {}
_RENDER_LOCK = threading.Lock()


def _renderer(config: LibraryConfig, variant: int) -> tuple[_Variant, render.SceneRenderer]:
    var = _variant(
        config.body_model, config.proportion_jitter, variant, config.width, config.height
    )
    key = (
        os.getpid(),
        config.body_model,
        config.proportion_jitter,
        variant,
        config.width,
        config.height,
    )
    renderer = _RENDERERS.get(key)
    if renderer is None:
        renderer = render.SceneRenderer(
            var.humanoid.model,
            config.width,
            config.height,
            shadows=False,
            reflections=False,
            skybox=False,
        )
        _RENDERERS[key] = renderer
    return var, renderer


def render_spec(config: LibraryConfig, spec: RenderSpec) -> np.ndarray:
    """Render one library image.

    Returns:
        RGB uint8 array of shape (height, width, 3).

    Raises:
        RenderError: When no OpenGL backend works.
    """
    with _RENDER_LOCK:  # Models and renderers are shared state within a process.
        var, renderer = _renderer(config, spec.variant)
        model, data = renderer.model, renderer.data
        model.geom_matid[var.floor_geom] = var.floor_mats[spec.floor % len(var.floor_mats)]
        model.geom_matid[var.wall_geoms] = var.wall_mats[spec.wall % len(var.wall_mats)]
        for i, name in enumerate(("shirt", "trousers", "skin", "hair")):
            if name in var.person_mats:
                model.mat_rgba[var.person_mats[name], :3] = spec.colours[i]
        model.light_dir[var.lights] = spec.light_dirs
        model.light_diffuse[var.lights] = spec.light_diffuse
        model.vis.headlight.ambient[:] = spec.headlight[0]
        model.vis.headlight.diffuse[:] = spec.headlight[1]
        model.vis.headlight.specular[:] = 0.05
        empty = spec.group == "empty"
        renderer.option.geomgroup[:] = 0
        renderer.option.geomgroup[studio.STUDIO_GROUP] = 1
        if not empty:
            renderer.option.geomgroup[: studio.STUDIO_GROUP] = 1
            data.qpos[:] = spec.qpos
        else:
            data.qpos[:] = var.humanoid.neutral_qpos()
        mujoco.mj_kinematics(model, data)
        mujoco.mj_camlight(model, data)
        return renderer.render_data(data, spec.camera)


@dataclass(frozen=True)
class LibraryImageLoader:
    """Picklable loader of one library image: renders it on demand (cached models per process).

    Attributes:
        config: The library's configuration.
        spec: The image's render specification.
    """

    config: LibraryConfig
    spec: RenderSpec

    def __call__(self) -> np.ndarray:
        try:
            return render_spec(self.config, self.spec)
        except RenderError:
            raise
        except Exception as exc:  # GL errors come in many types; keep the record's story.
            raise RenderError(f"Rendering a library image failed: {exc}") from exc


# ---------------------------------------------------------------------------
# Sampling.


def _yaw_quat(yaw: float) -> np.ndarray:
    quat = np.empty(4)
    mujoco.mju_axisAngle2Quat(quat, np.array([0.0, 0.0, 1.0]), float(yaw))
    return quat


def _body_front(keypoints: np.ndarray) -> float:
    """Azimuth [rad] of the body's facing direction in the world xy plane.

    The front is perpendicular to the shoulder and hip lines (left minus right,
    crossed with up); a body lying with its shoulders vertical falls back to +x.
    """
    k = KEYPOINT_INDEX
    across = (
        keypoints[k["left_shoulder"]]
        - keypoints[k["right_shoulder"]]
        + keypoints[k["left_hip"]]
        - keypoints[k["right_hip"]]
    )
    front = np.cross(across, [0.0, 0.0, 1.0])
    if np.linalg.norm(front[:2]) < 1e-6:
        return 0.0
    return float(np.arctan2(front[1], front[0]))


class RenderedLibrary:
    """The offline default image source: rendered, mixed search results for a posture.

    See the module docstring for what the images show and what their metadata holds.

    Args:
        seed: Seed of the whole library; the same seed gives the same records and pixels.
        strong: Share of images of the queried posture.
        weak: Share of images of related postures.
        outlier: Share of outliers (random configurations and empty frames).
        no_person: Share of the outliers that show nobody.
        joint_noise_deg: Per-joint noise of strong and weak images, uniform in
            +-this many [deg], clipped to the joint ranges.
        proportion_jitter: Segment lengths and widths of the body variants vary
            by up to +-this share.
        body_model: The body rendered: None or "humanoid" (``models/humanoid.xml``),
            or "dm_suite" / "cmu" (the dm_control humanoids, postures retargeted by
            IK: a robustness test with a body other than the one being driven).
        width: Image width in [px].
        height: Image height in [px].
        small_person_share: Share of images with a small (12-28 % of the image
            height), often off-centre person.
        crop_share: Share of images framed so tightly that part of the body is
            cut off.
        side_view_share: Share of side views (60-110 deg from the body's front);
            the rest are frontal (within +-45 deg).
        n_variants: Number of body-proportion variants (variant 0 is the model as
            shipped).
        pose_solver: The IK that poses a catalog posture on a body other than the
            built-in humanoid: ``pose_solver(keypoints (14, 3) [m], humanoid,
            support) -> qpos (nq,)``, e.g. :func:`humanoid_pose.robot.retarget.solve_qpos`;
            required with ``body_model`` ``"dm_suite"`` or ``"cmu"`` (the built-in
            humanoid's postures are the catalog's own joint angles). Passed in, so
            that an image source does not depend on the robot stack.

    Raises:
        ValueError: For shares outside [0, 1], a mixture not summing to 1 or other
            bad numbers.
        UnknownNameError: For an unknown ``body_model``.
    """

    name = "library"

    def __init__(
        self,
        seed: int = 0,
        *,
        strong: float = 0.55,
        weak: float = 0.25,
        outlier: float = 0.20,
        no_person: float = 0.25,
        joint_noise_deg: float = 10.0,
        proportion_jitter: float = 0.10,
        body_model: str | None = None,
        width: int = hp_camera.DEFAULT_WIDTH,
        height: int = hp_camera.DEFAULT_HEIGHT,
        small_person_share: float = 0.10,
        crop_share: float = 0.10,
        side_view_share: float = 0.15,
        n_variants: int = 4,
        pose_solver: PoseSolver | None = None,
    ) -> None:
        self.config = LibraryConfig(
            seed=int(seed) if isinstance(seed, (int, np.integer)) else seed,
            strong=float(strong),
            weak=float(weak),
            outlier=float(outlier),
            no_person=float(no_person),
            joint_noise_deg=float(joint_noise_deg),
            proportion_jitter=float(proportion_jitter),
            body_model="humanoid" if body_model is None else body_model,
            width=int(width),
            height=int(height),
            small_person_share=float(small_person_share),
            crop_share=float(crop_share),
            side_view_share=float(side_view_share),
            n_variants=int(n_variants),
        )
        self._default = self.config.digest == LibraryConfig().digest
        if self.config.body_model != "humanoid" and not callable(pose_solver):
            raise ValueError(
                f"body_model={body_model!r}: the catalog postures are posed on that body by "
                "IK, given as pose_solver (e.g. humanoid_pose.robot.retarget.solve_qpos)."
            )
        self.pose_solver = pose_solver

    def __repr__(self) -> str:
        return f"RenderedLibrary({self.config})"

    # ------------------------------------------------------------ queries
    @staticmethod
    def posture_for(query: str):
        """The catalog posture a query names (name or synonym, case-insensitive).

        Raises:
            UnknownNameError: Listing the catalog and naming the other sources.
        """
        try:
            return get_posture(query)
        except UnknownNameError:
            raise UnknownNameError(
                "library keyword",
                str(query),
                CATALOG,
                hint=(
                    "The rendered library only knows catalog postures (names or synonyms). "
                    f"For other keywords use another source: {', '.join(OTHER_SOURCES)}."
                ),
            ) from None

    def search(self, query: str, limit: int) -> Iterator[ImageRecord]:
        """Yield ``limit`` records for a posture query (deterministic for the seed).

        Args:
            query: A catalog posture name or synonym (case-insensitive).
            limit: Number of records.

        Yields:
            :class:`ImageRecord` objects whose pixels render on ``load()``.

        Raises:
            UnknownNameError: For a keyword outside the catalog (raised on the call,
                before any record).
            ValueError: For a negative limit.
        """
        posture = self.posture_for(query)
        if not isinstance(limit, (int, np.integer)) or limit < 0:
            raise ValueError(f"limit must be a non-negative integer. Got {limit!r}.")
        return self._records(posture.name, int(limit))

    def _records(self, posture: str, limit: int) -> Iterator[ImageRecord]:
        for index in range(limit):
            yield self.record(posture, index)

    # ------------------------------------------------------------ one record
    def _key(self, posture: str) -> int:
        return zlib.crc32(posture.encode("utf-8"))

    def group_of(self, posture: str, index: int) -> str:
        """Group of the ``index``-th record for ``posture`` (cheap: no kinematics)."""
        cfg = self.config
        block, slot = divmod(int(index), _BLOCK)
        perm = np.random.default_rng([cfg.seed, self._key(posture), block, 1]).permutation(_BLOCK)
        offset = np.random.default_rng([cfg.seed, self._key(posture), 2]).random()
        u = (offset + (block * _BLOCK + perm[slot]) * _GOLDEN) % 1.0
        edges = np.cumsum(
            [cfg.strong, cfg.weak, cfg.outlier * (1 - cfg.no_person), cfg.outlier * cfg.no_person]
        )
        return GROUPS[min(int(np.searchsorted(edges, u, side="right")), len(GROUPS) - 1)]

    def record(self, query: str, index: int) -> ImageRecord:
        """The ``index``-th record for a query (random access, same as in :meth:`search`)."""
        posture = self.posture_for(query)
        cfg = self.config
        index = int(index)
        if index < 0:
            raise ValueError(f"index must be non-negative. Got {index}.")
        group = self.group_of(posture.name, index)
        rng = np.random.default_rng([cfg.seed, self._key(posture.name), index, 3])
        variant = int(rng.integers(cfg.n_variants))
        var = _variant(cfg.body_model, cfg.proportion_jitter, variant, cfg.width, cfg.height)
        humanoid = var.humanoid

        shown, mirrored = None, False
        if group in ("strong", "weak"):
            shown = posture
            if group == "weak":
                related = related_postures(posture)
                if not related:  # A posture with no relative: any other one.
                    related = tuple(p for p in CATALOG.values() if p.name != posture.name)
                shown = related[int(rng.integers(len(related)))]
            mirrored = bool(shown.mirrorable and rng.random() < 0.5)
            qpos = _posture_qpos(
                cfg.body_model,
                cfg.proportion_jitter,
                variant,
                cfg.width,
                cfg.height,
                shown.name,
                mirrored,
                self.pose_solver,
            ).copy()
            noise = np.deg2rad(cfg.joint_noise_deg) * rng.uniform(-1, 1, len(humanoid.joint_names))
            joints = qpos[humanoid.qpos_adr] + noise
            qpos[humanoid.qpos_adr] = np.clip(
                joints, humanoid.joint_ranges[:, 0], humanoid.joint_ranges[:, 1]
            )
            adr = humanoid.root_qpos_adr
            yaw = np.deg2rad(rng.uniform(-15, 15))
            qpos[adr + 3 : adr + 7] = quat_multiply(_yaw_quat(yaw), qpos[adr + 3 : adr + 7])
            qpos = humanoid.place_on_floor(qpos, support=posture_support(shown, mirrored=mirrored))
        else:
            lo, hi = humanoid.joint_ranges[:, 0], humanoid.joint_ranges[:, 1]
            root = np.zeros(7)
            quat = _yaw_quat(rng.uniform(0, 2 * np.pi))
            if rng.random() < 0.3:  # Lying on the back, front or side.
                axis = [0.0, 1.0, 0.0] if rng.random() < 0.6 else [1.0, 0.0, 0.0]
                angle = rng.choice([-1, 1]) * np.pi / 2
                tilt = np.empty(4)
                mujoco.mju_axisAngle2Quat(tilt, np.array(axis), float(angle))
                quat = quat_multiply(quat, tilt)
            root[3:] = quat
            qpos = humanoid.qpos_from_joints(
                dict(zip(humanoid.joint_names, rng.uniform(lo, hi))), root=root
            )
            qpos = humanoid.place_on_floor(qpos, support="seated")

        keypoints_3d = humanoid.keypoint_positions(qpos)
        camera, view, framing = self._camera(rng, keypoints_3d)
        projection = camera.projection(cfg.width, cfg.height)
        spec = RenderSpec(
            group=group,
            variant=variant,
            qpos=qpos,
            camera=camera,
            floor=int(rng.integers(var.n_floors)),
            wall=int(rng.integers(var.n_walls)),
            colours=self._colours(rng),
            light_dirs=self._light_dirs(rng),
            light_diffuse=np.outer(rng.uniform([0.45, 0.1], [0.85, 0.35]), [1, 1, 1])
            * rng.uniform(0.9, 1.0, (2, 3)),
            headlight=rng.uniform([0.15, 0.15], [0.4, 0.45]),
        )

        if group == "empty":
            kp3 = np.full((NUM_KEYPOINTS, 3), np.nan)
            unclipped = np.full((NUM_KEYPOINTS, 2), np.nan)
        else:
            kp3 = keypoints_3d
            unclipped = projection.project(kp3)
        kp2 = np.where(projection.in_frame(unclipped)[:, None], unclipped, np.nan)
        if group == "empty":
            height_px, bbox = 0.0, np.full(4, np.nan)
        else:
            lo2, hi2 = unclipped.min(axis=0), unclipped.max(axis=0)
            height_px, bbox = float(hi2[1] - lo2[1]), np.concatenate([lo2, hi2])
        truth = {
            "group": group,
            "posture": None if shown is None else shown.name,
            "query_posture": posture.name,
            "mirrored": mirrored,
            "qpos": None if group == "empty" else spec.qpos,
            "keypoints_3d": kp3,
            "keypoints_2d": kp2,
            "keypoints_2d_unclipped": unclipped,
            "camera": camera,
            "projection": projection,
            "person_height_px": height_px,
            "bbox_px": bbox,
            "view": view,
            "framing": framing,
            "variant": variant,
            "body_model": cfg.body_model,
        }
        run = f"seed{cfg.seed}" if self._default else f"seed{cfg.seed}-{cfg.digest}"
        return ImageRecord(
            id=f"{posture.name}/{run}/{index:06d}",
            source=self.name,
            loader=LibraryImageLoader(cfg, spec),
            licence=LICENCE,
            attribution=ATTRIBUTION,
            url=None,
            metadata={
                "query": posture.name,
                "index": index,
                "ground_truth": truth,
                FINGERPRINT_KEY: spec.fingerprint(),
            },
        )

    # ------------------------------------------------------------ sampling helpers
    def _camera(
        self, rng: np.random.Generator, keypoints: np.ndarray
    ) -> tuple[hp_camera.Camera, str, str]:
        """A camera for a body with these keypoints: view, elevation, lens and framing."""
        cfg = self.config
        front = np.rad2deg(_body_front(keypoints))
        if rng.random() < cfg.side_view_share:
            view = "side"
            offset = rng.choice([-1, 1]) * rng.uniform(60, 110)
        else:
            view = "front"
            offset = rng.uniform(-45, 45)
        # MuJoCo's camera at azimuth a looks along a; seeing the front means looking back at it.
        azimuth = float((front + 180.0 + offset + 180.0) % 360.0 - 180.0)
        elevation = -rng.uniform(-10.0, 20.0)  # Camera 10 deg below to 20 deg above.
        fovy = rng.uniform(38.0, 60.0)
        u = rng.random()
        if u < cfg.small_person_share:
            framing, fill = "small", rng.uniform(0.12, 0.28)
        elif u < cfg.small_person_share + cfg.crop_share:
            framing, fill = "crop", rng.uniform(0.85, 1.4)
        else:
            framing, fill = "full", rng.uniform(0.45, 0.85)

        pts = np.concatenate(
            [keypoints, keypoints[[KEYPOINT_INDEX["head"]]] + [0.0, 0.0, _HEAD_TOP]]
        )
        lo, hi = pts.min(axis=0) - _FRAMING_MARGIN, pts.max(axis=0) + _FRAMING_MARGIN
        lo[2] = max(lo[2], 0.0)
        centre = 0.5 * (lo + hi)
        corners = np.array(
            [[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])]
        )
        extent = float(np.max(hi - lo))
        cam = hp_camera.Camera(azimuth, elevation, 1.0, centre, fovy)
        distance = extent / (fill * 2 * np.tan(np.deg2rad(fovy) / 2)) + 0.5 * extent
        for _ in range(3):  # Refine: size on screen scales ~ 1 / distance.
            cam = cam.replace(distance=max(distance, 0.6))
            px = cam.projection(cfg.width, cfg.height).project(corners)
            if not np.isfinite(px).all():
                distance *= 1.5
                continue
            size = max(np.ptp(px[:, 1]) / cfg.height, np.ptp(px[:, 0]) / cfg.width)
            distance *= size / fill
        cam = cam.replace(distance=float(np.clip(distance, 0.6, 0.8 * studio.ROOM_HALF)))
        # Shift the view: people off-centre, or partly out of the frame for crops.
        half_h = cam.distance * np.tan(np.deg2rad(fovy) / 2)
        half_w = half_h * cfg.width / cfg.height
        if framing == "crop":
            direction = rng.choice(["up", "down", "side"], p=[0.3, 0.45, 0.25])
            amount = rng.uniform(0.15, 0.45)
            shift = {
                "up": (0.0, amount),
                "down": (0.0, -amount),
                "side": (rng.choice([-1, 1]) * amount, 0.0),
            }[direction]
        else:
            slack = max(0.0, 1.0 - fill)
            shift = tuple(rng.uniform(-0.8, 0.8, 2) * slack * 0.5)
        forward = cam.lookat - cam.position
        forward /= np.linalg.norm(forward)
        right = np.cross(forward, [0.0, 0.0, 1.0])
        right /= np.linalg.norm(right)
        up = np.cross(right, forward)
        lookat = cam.lookat + 2 * shift[0] * half_w * right + 2 * shift[1] * half_h * up
        cam = cam.replace(lookat=lookat)
        if cam.position[2] < _MIN_CAMERA_HEIGHT:  # A far camera looking up sinks below the floor.
            sin_el = (lookat[2] - _MIN_CAMERA_HEIGHT) / cam.distance
            cam = cam.replace(elevation=float(np.rad2deg(np.arcsin(np.clip(sin_el, -0.99, 0.99)))))
        return cam, view, framing

    @staticmethod
    def _colours(rng: np.random.Generator) -> np.ndarray:
        shirt, trousers = rng.choice(len(_CLOTHES), 2, replace=False)
        colours = np.stack(
            [
                _CLOTHES[shirt],
                _CLOTHES[trousers],
                _SKIN[rng.integers(len(_SKIN))],
                _HAIR[rng.integers(len(_HAIR))],
            ]
        )
        return np.clip(colours * rng.uniform(0.9, 1.1, (4, 1)), 0, 1)

    @staticmethod
    def _light_dirs(rng: np.random.Generator) -> np.ndarray:
        az = rng.uniform(0, 2 * np.pi, 2)
        el = np.deg2rad(rng.uniform([30, 20], [75, 60]))
        return -np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)], axis=1)
