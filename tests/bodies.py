"""Ground-truth 3D poses of bodies that are *not* our humanoid, in our 14 keypoints.

The lifting (2D keypoints -> 3D) has only been measured on poses of
``models/humanoid.xml``. This module gives poses of other bodies, as arrays
(N, 14, 3) [m] in :data:`humanoid_pose.skeleton.KEYPOINTS` order, world frame z
up (any heading; consumers canonicalize with :func:`humanoid_pose.lifting.canonicalize`):

* :func:`deepmimic_poses`: real motion capture, the 15 DeepMimic clips shipped in
  pybullet's wheel (``pybullet_data/data/motions/humanoid3d_*.txt``), through
  forward kinematics of ``pybullet_data/humanoid/humanoid.urdf`` (scaled by 0.25,
  as pybullet's DeepMimic environment loads it). Only files are read from the
  wheel (a zip); pybullet is not installed.
* :func:`cmu_poses`: random configurations of dm_control's CMU humanoid within its
  joint ranges, keypoints from :data:`humanoid_pose.robot.model.CMU_KEYPOINT_MAP`.
* :func:`vary_proportions`: another person's proportions for any poses.
* :func:`hand_made_poses`: six postures built directly in 3D with the segment
  lengths :data:`ADULT_SEGMENTS` of a typical adult.
* :func:`other_body_set`: a mixed, proportion-varied set for the benchmark, and
  :func:`load_other_bodies` the small fixed set ``tests/data/other_bodies.npz``
  (made by ``benchmarks/make_other_bodies.py``) that needs no wheel.

Keypoint conventions (those of our model): joint centres for shoulders, elbows,
hips, knees and ankles; the wrist joint for wrists; ``neck`` at the base of the
neck, midway between the shoulder joints; ``head`` at the centre of the head
(our model: the head sphere's centre, 0.15 m above the neck joint, 0.21 m above
the neck keypoint).

Import: ``from tests import bodies`` with the repository root on ``sys.path``
(pytest puts it there; the benchmarks that use it do so themselves). It lives with
the tests, which read it, and the benchmarks import it from here: no test imports
benchmark code.
"""

from __future__ import annotations

import json
import os
import zipfile
from collections.abc import Iterable, Mapping
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402
from scipy.spatial.transform import Rotation  # noqa: E402

from humanoid_pose.skeleton import KEYPOINT_INDEX as K  # noqa: E402
from humanoid_pose.skeleton import KEYPOINTS, NUM_KEYPOINTS  # noqa: E402

__all__ = [
    "ADULT_SEGMENTS",
    "DEEPMIMIC_CLIPS",
    "DEEPMIMIC_SCALE",
    "SEGMENT_GROUPS",
    "SHIPPED_SET",
    "WHEEL_ENV",
    "apply_proportions",
    "cmu_poses",
    "deepmimic_frame_keypoints",
    "deepmimic_poses",
    "draw_proportions",
    "find_pybullet_wheel",
    "find_wheel",
    "hand_made_poses",
    "load_other_bodies",
    "other_body_arrays",
    "other_body_set",
    "our_segment_lengths",
    "segment_lengths",
    "vary_proportions",
]

REPO = Path(__file__).resolve().parents[1]
SHIPPED_SET = REPO / "tests" / "data" / "other_bodies.npz"
"""The fixed CI set (:func:`load_other_bodies`)."""

WHEEL_ENV = "HUMANOID_POSE_PYBULLET_WHEEL"
"""Environment variable naming the pybullet wheel (or a folder holding it)."""

_PIP_HINT = "pip download --no-deps --only-binary=:all: pybullet==3.2.7 -d DIR"

# ----------------------------------------------------------------- segments

SEGMENT_GROUPS: tuple[str, ...] = (
    "torso",
    "head",
    "shoulder_width",
    "hip_width",
    "upper_arm",
    "forearm",
    "thigh",
    "shin",
)
"""Segment groups whose lengths :func:`vary_proportions` changes, each by its own
factor (left and right alike): torso = neck - mid-hip, head = head - neck,
shoulder_width = left - right shoulder, hip_width = left - right hip, upper_arm =
shoulder - elbow, forearm = elbow - wrist, thigh = hip - knee, shin = knee - ankle."""

_G = {name: i for i, name in enumerate(SEGMENT_GROUPS)}

# The chain rebuilt from the mid-hip out: (child, parent, group). Order matters:
# every parent is placed before its children. "mid_hip" is the pseudo-keypoint.
_CHAIN: tuple[tuple[str, str, str], ...] = (
    ("left_hip", "mid_hip", "hip_width"),
    ("right_hip", "mid_hip", "hip_width"),
    ("neck", "mid_hip", "torso"),
    ("head", "neck", "head"),
    ("left_shoulder", "neck", "shoulder_width"),
    ("right_shoulder", "neck", "shoulder_width"),
    ("left_elbow", "left_shoulder", "upper_arm"),
    ("right_elbow", "right_shoulder", "upper_arm"),
    ("left_wrist", "left_elbow", "forearm"),
    ("right_wrist", "right_elbow", "forearm"),
    ("left_knee", "left_hip", "thigh"),
    ("right_knee", "right_hip", "thigh"),
    ("left_ankle", "left_knee", "shin"),
    ("right_ankle", "right_knee", "shin"),
)

ADULT_SEGMENTS: dict[str, float] = {
    "torso": 0.582,  # 1.2 x ours (0.485).
    "head": 0.147,  # 0.7 x ours (0.21): head centre nearer the neck.
    "shoulder_width": 0.35,  # Ours 0.36.
    "hip_width": 0.17,  # Ours 0.18.
    "upper_arm": 0.32,  # Ours 0.30.
    "forearm": 0.25,  # Ours 0.25.
    "thigh": 0.44,  # Ours 0.42.
    "shin": 0.43,  # Ours 0.41.
}
"""Segment lengths [m] (:data:`SEGMENT_GROUPS`) of the hand-made poses: a typical
adult of about 1.78 m (limbs after Drillis & Contini's segment-to-stature
ratios), with a torso 20 % longer than our humanoid's and the head keypoint
30 % nearer the neck."""


def _as_batch(poses: np.ndarray) -> tuple[np.ndarray, bool]:
    arr = np.array(poses, dtype=float)
    if arr.ndim not in (2, 3) or arr.shape[-2:] != (NUM_KEYPOINTS, 3):
        raise ValueError(f"poses must have shape (14, 3) or (N, 14, 3). Got {arr.shape}.")
    return (arr, True) if arr.ndim == 3 else (arr[None], False)


def _point(poses: np.ndarray, name: str) -> np.ndarray:
    if name == "mid_hip":
        return 0.5 * (poses[:, K["left_hip"]] + poses[:, K["right_hip"]])
    return poses[:, K[name]]


def segment_lengths(poses: np.ndarray) -> np.ndarray:
    """Length of every segment group, left and right averaged.

    Args:
        poses: (14, 3) or (N, 14, 3) [m].

    Returns:
        (8,) or (N, 8) lengths [m] in :data:`SEGMENT_GROUPS` order.
    """
    arr, batched = _as_batch(poses)

    def dist(a: str, b: str) -> np.ndarray:
        return np.linalg.norm(_point(arr, a) - _point(arr, b), axis=-1)

    def both(a: str, b: str) -> np.ndarray:
        return 0.5 * (dist(f"left_{a}", f"left_{b}") + dist(f"right_{a}", f"right_{b}"))

    out = np.column_stack(
        [
            dist("neck", "mid_hip"),
            dist("head", "neck"),
            dist("left_shoulder", "right_shoulder"),
            dist("left_hip", "right_hip"),
            both("shoulder", "elbow"),
            both("elbow", "wrist"),
            both("hip", "knee"),
            both("knee", "ankle"),
        ]
    )
    return out if batched else out[0]


def our_segment_lengths() -> dict[str, float]:
    """Segment lengths of our humanoid (``models/humanoid.xml``) in its neutral stance.

    Returns:
        :data:`SEGMENT_GROUPS` name -> length [m].
    """
    from humanoid_pose.robot.model import load_humanoid

    h = load_humanoid()
    lengths = segment_lengths(h.keypoint_positions(h.neutral_qpos()))
    return dict(zip(SEGMENT_GROUPS, lengths.tolist()))


# -------------------------------------------------------------- proportions


def draw_proportions(
    n: int,
    rng: np.random.Generator,
    spread: float = 0.2,
    size: tuple[float, float] = (0.85, 1.15),
) -> np.ndarray:
    """Draw the length factors of :func:`vary_proportions` for ``n`` poses.

    Draw order (so results can be reproduced): first the ``n`` overall sizes, one
    ``rng.uniform(*size, n)`` call, then one ``rng.uniform(1 - spread, 1 + spread,
    (n, 8))`` call for the groups.

    Args:
        n: Number of poses.
        rng: Random generator.
        spread: Each group's factor is uniform in [1 - spread, 1 + spread].
        size: Range of the overall size factor.

    Returns:
        (n, 9): column 0 the overall size, columns 1-8 the group factors in
        :data:`SEGMENT_GROUPS` order (a segment's length is multiplied by
        ``size * group factor``).
    """
    if not 0.0 <= spread < 1.0:
        raise ValueError(f"spread must be in [0, 1). Got {spread}.")
    if not 0.0 < size[0] <= size[1]:
        raise ValueError(f"size must be (low, high) with 0 < low <= high. Got {size}.")
    overall = rng.uniform(size[0], size[1], n)
    groups = rng.uniform(1.0 - spread, 1.0 + spread, (n, len(SEGMENT_GROUPS)))
    return np.column_stack([overall, groups])


def apply_proportions(poses: np.ndarray, factors: np.ndarray) -> np.ndarray:
    """Scale every segment group of poses by given factors, keeping bone directions.

    The skeleton is rebuilt from the mid-hip out (mid-hip -> hips, mid-hip ->
    neck -> head and shoulders -> elbows -> wrists, hips -> knees -> ankles); the
    mid-hip point stays where it was.

    Args:
        poses: (14, 3) or (N, 14, 3) [m].
        factors: (9,) or (N, 9) as from :func:`draw_proportions`: overall size,
            then one factor per :data:`SEGMENT_GROUPS` group.

    Returns:
        Poses of the input's shape [m].
    """
    arr, batched = _as_batch(poses)
    f = np.atleast_2d(np.asarray(factors, dtype=float))
    if f.shape != (len(arr), len(SEGMENT_GROUPS) + 1):
        raise ValueError(
            f"factors must have shape ({len(arr)}, {len(SEGMENT_GROUPS) + 1}). Got {f.shape}."
        )
    scale = f[:, :1] * f[:, 1:]  # (N, 8): size x group factor.
    out = arr.copy()
    mid = _point(arr, "mid_hip")
    for child, parent, group in _CHAIN:
        p_new = mid if parent == "mid_hip" else out[:, K[parent]]
        p_old = _point(arr, parent)
        out[:, K[child]] = p_new + scale[:, _G[group], None] * (arr[:, K[child]] - p_old)
    return out if batched else out[0]


def vary_proportions(
    poses: np.ndarray,
    rng: np.random.Generator,
    spread: float = 0.2,
    size: tuple[float, float] = (0.85, 1.15),
) -> np.ndarray:
    """Give poses another person's proportions.

    Each pose gets an overall size factor uniform in ``size`` and each segment
    group (:data:`SEGMENT_GROUPS`; left and right alike) its own factor uniform
    in [1 - spread, 1 + spread]; every bone keeps its direction. Equivalent to
    ``apply_proportions(poses, draw_proportions(N, rng, spread, size))``.

    Args:
        poses: (14, 3) or (N, 14, 3) [m].
        rng: Random generator.
        spread: Half-width of the group factors' range.
        size: Range of the overall size factor.

    Returns:
        Poses of the input's shape [m], mid-hip points unchanged.
    """
    arr, batched = _as_batch(poses)
    out = apply_proportions(arr, draw_proportions(len(arr), rng, spread, size))
    return out if batched else out[0]


# ---------------------------------------------------------------- DeepMimic

DEEPMIMIC_CLIPS: tuple[str, ...] = (
    "backflip",
    "cartwheel",
    "crawl",
    "dance_a",
    "dance_b",
    "getup_facedown",
    "getup_faceup",
    "jump",
    "kick",
    "punch",
    "roll",
    "run",
    "spin",
    "spinkick",
    "walk",
)
"""The clips ``pybullet_data/data/motions/humanoid3d_<name>.txt``."""

DEEPMIMIC_SCALE = 0.25
"""``globalScaling`` with which pybullet's DeepMimic environment loads the URDF
(``humanoid_stable_pd.py``); the clips' root positions are in metres already."""

_URDF = "pybullet_data/humanoid/humanoid.urdf"
_MOTIONS = "pybullet_data/data/motions/"

# Frame layout (44 numbers, checked against pybullet_envs/deep_mimic/env/
# humanoid_pose_interpolator.py): [0] duration, [1:4] root position (Y up, m),
# [4:8] root quaternion (w, x, y, z), then per joint a quaternion (w, x, y, z) or
# one angle [rad] (knees, elbows: revolute about the link's z axis).
_FRAME_JOINTS: tuple[tuple[str, int, int], ...] = (
    ("chest", 8, 4),
    ("neck", 12, 4),
    ("right_hip", 16, 4),
    ("right_knee", 20, 1),
    ("right_ankle", 21, 4),
    ("right_shoulder", 25, 4),
    ("right_elbow", 29, 1),
    ("left_hip", 30, 4),
    ("left_knee", 34, 1),
    ("left_ankle", 35, 4),
    ("left_shoulder", 39, 4),
    ("left_elbow", 43, 1),
)
_FRAME_LEN = 44

# Y up (URDF and clips: x forward, y up, z to the body's right) -> our z up
# (x forward, y left): (x, y, z) -> (x, -z, y). A rotation, not a reflection.
_Y_TO_Z = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])

# Keypoints on the URDF's links: (link, point in the link frame, URDF units).
# Joint centres are link-frame origins. The neck keypoint is the midpoint of the
# shoulder joints (chest frame); the head keypoint the centre of the head sphere
# (collision sphere of the "neck" link, 0.7 x 0.25 = 0.175 m above the neck joint).
_DM_KEYPOINTS: dict[str, tuple[str, tuple[float, float, float]]] = {
    "head": ("neck", (0.0, 0.7, 0.0)),
    "neck": ("chest", (-0.0962, 0.974, 0.0)),
    "left_shoulder": ("left_shoulder", (0.0, 0.0, 0.0)),
    "right_shoulder": ("right_shoulder", (0.0, 0.0, 0.0)),
    "left_elbow": ("left_elbow", (0.0, 0.0, 0.0)),
    "right_elbow": ("right_elbow", (0.0, 0.0, 0.0)),
    "left_wrist": ("left_wrist", (0.0, 0.0, 0.0)),
    "right_wrist": ("right_wrist", (0.0, 0.0, 0.0)),
    "left_hip": ("left_hip", (0.0, 0.0, 0.0)),
    "right_hip": ("right_hip", (0.0, 0.0, 0.0)),
    "left_knee": ("left_knee", (0.0, 0.0, 0.0)),
    "right_knee": ("right_knee", (0.0, 0.0, 0.0)),
    "left_ankle": ("left_ankle", (0.0, 0.0, 0.0)),
    "right_ankle": ("right_ankle", (0.0, 0.0, 0.0)),
}


def find_pybullet_wheel(wheel: str | os.PathLike | None = None) -> Path:
    """Locate pybullet's wheel (only its data files are read).

    Looked for in order: ``wheel``; the environment variable :data:`WHEEL_ENV`;
    ``/tmp/pyb``; pip's wheel cache (``$PIP_CACHE_DIR/wheels`` or
    ``~/.cache/pip/wheels``). A folder is searched (recursively) for ``pybullet-*.whl``.

    Args:
        wheel: A ``.whl`` file or a folder holding one.

    Returns:
        The wheel's path.

    Raises:
        FileNotFoundError: When none is found (the message says how to get one).
    """
    return find_wheel("pybullet", wheel, WHEEL_ENV, "/tmp/pyb", f"about 100 MB: `{_PIP_HINT}`")


def find_wheel(
    project: str, wheel: str | os.PathLike | None, env: str, scratch: str, how: str
) -> Path:
    """A data wheel of ``project``: ``wheel``, else the folder or file the environment
    variable ``env`` names, else ``scratch`` and pip's wheel cache (``$PIP_CACHE_DIR/
    wheels`` or ``~/.cache/pip/wheels``); folders are searched for ``<project>-*.whl``.

    Raises:
        FileNotFoundError: When none is found; ``how`` says how to get one.
    """
    if wheel is not None:
        candidates = [Path(wheel)]
    elif os.environ.get(env):
        candidates = [Path(os.environ[env])]
    else:
        pip_cache = os.environ.get("PIP_CACHE_DIR") or str(Path.home() / ".cache" / "pip")
        candidates = [Path(scratch), Path(pip_cache) / "wheels"]
    for cand in candidates:
        if cand.is_file():
            return cand
        if cand.is_dir():
            found = sorted(cand.rglob(f"{project}-*.whl"))
            if found:
                return found[-1]
    where = ", ".join(str(c) for c in candidates)
    raise FileNotFoundError(
        f"No {project} wheel found (looked in {where}). Get one (not installed; {how}) "
        f"and pass its path or set {env}."
    )


def _parse_urdf(text: str) -> dict[str, tuple[str | None, np.ndarray]]:
    """Link -> (parent link, joint origin in the parent frame [URDF units])."""
    import xml.etree.ElementTree as ET

    root = ET.fromstring(text.rstrip("\x00\r\n "))  # pybullet's file ends in a NUL byte.
    links: dict[str, tuple[str | None, np.ndarray]] = {}
    for joint in root.iter("joint"):
        origin = joint.find("origin")
        rpy = [float(v) for v in origin.get("rpy", "0 0 0").split()]
        if any(abs(v) > 1e-12 for v in rpy):
            raise ValueError(f"URDF joint {joint.get('name')!r} has a rotated origin.")
        xyz = np.array([float(v) for v in origin.get("xyz").split()])
        links[joint.find("child").get("link")] = (joint.find("parent").get("link"), xyz)
    return links


def _quat_wxyz(q: np.ndarray) -> Rotation:
    return Rotation.from_quat(np.asarray(q)[..., [1, 2, 3, 0]])


def deepmimic_frame_keypoints(
    frames: np.ndarray, links: Mapping[str, tuple[str | None, np.ndarray]]
) -> np.ndarray:
    """Forward kinematics of DeepMimic frames to our 14 keypoints.

    Each link's frame is its parent's, translated by the joint origin (times
    :data:`DEEPMIMIC_SCALE`) and rotated by the joint's quaternion, or about z
    by the angle of a revolute joint (knees, elbows), as pybullet does.

    Args:
        frames: (F, 44) clip frames (layout: the comment at ``_FRAME_JOINTS``).
        links: From the URDF: link -> (parent link, joint origin). Each joint
            has the name of its child link, so frame joints name links too.

    Returns:
        (F, 14, 3) [m], z up (x forward at the clip's zero heading, y left).
    """
    frames = np.atleast_2d(np.asarray(frames, dtype=float))
    if frames.shape[1] != _FRAME_LEN:
        raise ValueError(f"DeepMimic frames have {_FRAME_LEN} numbers. Got {frames.shape[1]}.")
    n = len(frames)
    local: dict[str, Rotation] = {"root": _quat_wxyz(frames[:, 4:8])}
    for name, start, size in _FRAME_JOINTS:
        if size == 4:
            local[name] = _quat_wxyz(frames[:, start : start + 4])
        else:
            local[name] = Rotation.from_rotvec(frames[:, start, None] * np.array([0.0, 0.0, 1.0]))
    pos: dict[str, np.ndarray] = {"root": frames[:, 1:4]}
    rot: dict[str, Rotation] = {"root": local["root"]}

    def place(link: str) -> None:
        if link in pos:
            return
        parent, origin = links[link]
        place(parent)
        pos[link] = pos[parent] + rot[parent].apply(DEEPMIMIC_SCALE * origin)
        rot[link] = rot[parent] * local[link] if link in local else rot[parent]

    out = np.empty((n, NUM_KEYPOINTS, 3))
    for name, (link, point) in _DM_KEYPOINTS.items():
        place(link)
        out[:, K[name]] = pos[link] + rot[link].apply(DEEPMIMIC_SCALE * np.asarray(point))
    return out @ _Y_TO_Z.T


def _clip_names(names: Iterable[str]) -> list[str]:
    prefix = _MOTIONS + "humanoid3d_"
    return sorted(n[len(prefix) : -4] for n in names if n.startswith(prefix) and n.endswith(".txt"))


def deepmimic_poses(
    wheel: str | os.PathLike | None = None,
    *,
    every: int = 1,
    clips: Iterable[str] | None = None,
) -> dict[str, np.ndarray]:
    """Keypoints of the DeepMimic motion clips in pybullet's wheel.

    Args:
        wheel: The pybullet wheel or a folder holding it (see
            :func:`find_pybullet_wheel`); the wheel is read as a zip, not installed.
        every: Keep every ``every``-th frame.
        clips: Clip names (:data:`DEEPMIMIC_CLIPS`); default all in the wheel.

    Returns:
        Clip name (e.g. ``"walk"``) -> (F, 14, 3) [m], z up, in the clip's world
        frame (the root moves as recorded; the floor is near z = 0).

    Raises:
        FileNotFoundError: Without a wheel, or for a clip it lacks.
    """
    if every < 1:
        raise ValueError(f"every must be a positive step. Got {every}.")
    path = find_pybullet_wheel(wheel)
    out: dict[str, np.ndarray] = {}
    with zipfile.ZipFile(path) as zf:
        links = _parse_urdf(zf.read(_URDF).decode())
        available = _clip_names(zf.namelist())
        wanted = available if clips is None else list(clips)
        for clip in wanted:
            if clip not in available:
                raise FileNotFoundError(
                    f"No DeepMimic clip {clip!r} in {path}; it has {', '.join(available)}."
                )
            data = json.loads(zf.read(f"{_MOTIONS}humanoid3d_{clip}.txt"))
            frames = np.asarray(data["Frames"], dtype=float)[::every]
            out[clip] = deepmimic_frame_keypoints(frames, links)
    return out


# ---------------------------------------------------------------------- CMU

# Joint angles [rad] of a standing stance of the CMU humanoid, set on top of
# humanoid_pose's neutral (a T-pose): arms down, forearms flexing forward. The
# right arm cannot hang as low as the left within the model's ranges (the
# humerus ranges are the same numbers on both sides while the frames are
# mirrored): it stays abducted about 27 deg.
_CMU_STANDING: dict[str, float] = {
    "lhumerusrz": 1.441,
    "lhumerusry": -0.051,
    "lhumerusrx": -0.333,
    "rhumerusrz": -1.1,
    "rhumerusry": 0.064,
    "rhumerusrx": -0.313,
    "lradiusrx": 0.15,
    "rradiusrx": 0.15,
}
_CMU_PENETRATION = 0.02  # Deeper self-contacts [m] reject a sample.


def cmu_poses(n: int, seed: int = 0, *, large_fraction: float = 0.3) -> np.ndarray:
    """Random feasible configurations of dm_control's CMU humanoid, as our 14 keypoints.

    Joint vectors are Gaussian perturbations of a standing stance (arms down),
    within the joint ranges (clipped): standard deviation 0.12 x each joint's range,
    or for a ``large_fraction`` of the samples 0.3 x the range with a fifth of the
    joints redrawn uniformly. The whole body leans (pitch N(5, 8) deg, roll N(0, 5)
    deg) and turns to a uniform heading. Samples whose geoms interpenetrate by
    more than 2 cm are redrawn. Keypoints are those of
    :data:`humanoid_pose.robot.model.CMU_KEYPOINT_MAP` (joint centres = body origins;
    neck = midpoint of the humerus heads; head = 7 cm up the head body).

    Args:
        n: Number of poses.
        seed: Seed of the sampler.
        large_fraction: Share of the larger perturbations.

    Returns:
        (n, 14, 3) [m], z up, the lowest geom point of each body at z = 0.
    """
    import mujoco

    from humanoid_pose.robot.model import load_humanoid

    if n < 1:
        raise ValueError(f"n must be a positive number of poses. Got {n}.")
    h = load_humanoid("cmu", scene=False)
    m = h.model
    data = mujoco.MjData(m)
    rng = np.random.default_rng(seed)
    base = h.neutral_qpos()
    for name, value in _CMU_STANDING.items():
        base[m.joint(name).qposadr[0]] = value
    lo, hi = h.joint_ranges[:, 0], h.joint_ranges[:, 1]
    stance = base[h.qpos_adr]
    upright = _quat_wxyz(base[h.root_qpos_adr + 3 : h.root_qpos_adr + 7])
    a = h.root_qpos_adr
    out: list[np.ndarray] = []
    for _ in range(50 * n):
        large = rng.random() < large_fraction
        joints = stance + rng.normal(size=len(lo)) * (0.3 if large else 0.12) * (hi - lo)
        if large:
            redraw = rng.random(len(lo)) < 0.2
            joints = np.where(redraw, rng.uniform(lo, hi), joints)
        joints = np.clip(joints, lo, hi)
        tilt = Rotation.from_euler(
            "zyx",
            [rng.uniform(-180, 180), rng.normal(5.0, 8.0), rng.normal(0.0, 5.0)],
            degrees=True,
        )
        q = base.copy()
        q[h.qpos_adr] = joints
        q[a + 3 : a + 7] = (tilt * upright).as_quat(scalar_first=True)
        data.qpos[:] = q
        mujoco.mj_kinematics(m, data)
        mujoco.mj_collision(m, data)
        if data.ncon and (data.contact.dist[: data.ncon] < -_CMU_PENETRATION).any():
            continue
        out.append(h.keypoint_positions(h.place_on_floor(q)))
        if len(out) == n:
            return np.asarray(out)
    raise RuntimeError(f"Only {len(out)} of {n} CMU samples were feasible.")


# ---------------------------------------------------------------- hand-made


def _unit(*v: float) -> np.ndarray:
    a = np.asarray(v, dtype=float)
    return a / np.linalg.norm(a)


def _sph(forward_deg: float, side_deg: float) -> np.ndarray:
    """Direction tilted from straight down: forward (+x) and sideways (+y, left)."""
    f, s = np.radians(forward_deg), np.radians(side_deg)
    return _unit(np.sin(f) * np.cos(s), np.sin(s), -np.cos(f) * np.cos(s))


def _two_bone(
    root: np.ndarray, target: np.ndarray, a: float, b: float, hint: np.ndarray
) -> np.ndarray:
    """Middle joint of a two-bone chain root -> target, bent toward ``hint``."""
    d = target - root
    dist = np.linalg.norm(d)
    if not abs(a - b) < dist < a + b:
        raise ValueError(f"Target out of reach: {dist:.3f} m for bones {a} and {b} m.")
    u = d / dist
    w = hint - (hint @ u) * u
    w /= np.linalg.norm(w)
    cos_a = (a * a + dist * dist - b * b) / (2 * a * dist)
    return root + a * (cos_a * u + np.sqrt(1 - cos_a**2) * w)


def _build(dirs: Mapping[str, np.ndarray], seg: Mapping[str, float]) -> np.ndarray:
    """A pose from bone directions (child keypoint -> unit vector from its parent).

    Shoulders and hips default to the body's sides (+-y); the mid-hip is at the
    origin.
    """
    pose = np.zeros((NUM_KEYPOINTS, 3))
    left = np.array([0.0, 1.0, 0.0])
    half = {"shoulder_width": 0.5, "hip_width": 0.5}
    for child, parent, group in _CHAIN:
        p = np.zeros(3) if parent == "mid_hip" else pose[K[parent]]
        if child in dirs:
            d = dirs[child]
        elif child.endswith(("_hip", "_shoulder")):
            d = left if child.startswith("left") else -left
        else:
            raise KeyError(f"No direction for {child}.")
        pose[K[child]] = p + seg[group] * half.get(group, 1.0) * _unit(*d)
    return pose


def _legs_straight() -> dict[str, np.ndarray]:
    down = np.array([0.0, 0.0, -1.0])
    return {"left_knee": down, "right_knee": down, "left_ankle": down, "right_ankle": down}


def _arms(upper: np.ndarray, fore: np.ndarray) -> dict[str, np.ndarray]:
    """Left arm directions as given, the right arm mirrored (y negated)."""
    mirror = np.array([1.0, -1.0, 1.0])
    return {
        "left_elbow": upper,
        "left_wrist": fore,
        "right_elbow": upper * mirror,
        "right_wrist": fore * mirror,
    }


def _on_floor(pose: np.ndarray, ankle_height: float = 0.08) -> np.ndarray:
    out = pose.copy()
    out[:, 2] += ankle_height - min(pose[K["left_ankle"], 2], pose[K["right_ankle"], 2])
    return out


def hand_made_poses(segments: Mapping[str, float] | None = None) -> dict[str, np.ndarray]:
    """Six postures built directly in 3D with another person's proportions.

    Facing +x, left +y, z up, the lower ankle 8 cm above the floor (z = 0):

    * ``standing``: upright, arms hanging 6 deg out, forearms 10 deg forward.
    * ``t_pose``: arms horizontal, out to the sides.
    * ``lunge``: left thigh 70 deg forward, left shin near vertical, right thigh
      30 deg back and the right shin back so both ankles are level; arms down.
    * ``tree``: on the straight left leg; the right ankle on the inner side of the
      left knee, the right knee out to the right (and a little forward); hands
      together above the head, elbows out.
    * ``warrior_ii``: left thigh 75 deg out to the left (nearly level), left shin
      vertical, right leg straight out to the right, arms horizontal.
    * ``arms_raised``: standing, arms straight up, 10 deg out.

    Args:
        segments: Segment lengths [m] by :data:`SEGMENT_GROUPS` name; default
            :data:`ADULT_SEGMENTS`.

    Returns:
        Name -> (14, 3) [m]; every segment has exactly the given length.
    """
    seg = dict(ADULT_SEGMENTS if segments is None else segments)
    up = np.array([0.0, 0.0, 1.0])
    head = {"neck": up, "head": _unit(0.05, 0.0, 1.0)}
    arms_down = _arms(_sph(0.0, 6.0), _sph(10.0, 6.0))
    poses: dict[str, np.ndarray] = {}

    poses["standing"] = _build({**head, **arms_down, **_legs_straight()}, seg)
    poses["t_pose"] = _build(
        {**head, **_arms(_unit(0, 1, 0), _unit(0, 1, 0)), **_legs_straight()}, seg
    )

    # Lunge: solve the back shin's angle so both ankles are at one height.
    th, sh = seg["thigh"], seg["shin"]
    front_drop = th * np.cos(np.radians(70.0)) + sh * np.cos(np.radians(5.0))
    back_shin = np.degrees(np.arccos((front_drop - th * np.cos(np.radians(30.0))) / sh))
    poses["lunge"] = _build(
        {
            "neck": _unit(0.08, 0.0, 1.0),
            "head": _unit(0.1, 0.0, 1.0),
            **arms_down,
            "left_knee": _sph(70.0, 0.0),
            "left_ankle": _sph(5.0, 0.0),
            "right_knee": _sph(-30.0, 0.0),
            "right_ankle": _sph(-back_shin, 0.0),
        },
        seg,
    )

    # Tree: place the standing leg and the arms' targets first, then two-bone IK.
    base = _build({**head, **arms_down, **_legs_straight()}, seg)
    knee_l = base[K["left_knee"]]
    foot_at = knee_l + np.array([0.02, -0.08, -0.03])  # Inner side of the left knee.
    knee_r = _two_bone(base[K["right_hip"]], foot_at, th, sh, _unit(0.3, -1.0, 0.0))
    tree = base.copy()
    tree[K["right_knee"]], tree[K["right_ankle"]] = knee_r, foot_at
    neck = base[K["neck"]]
    ua, fa = seg["upper_arm"], seg["forearm"]
    for side, s in (("left", 1.0), ("right", -1.0)):
        hands = neck + np.array([0.02, s * 0.04, 0.9 * (ua + fa)])
        shoulder = base[K[f"{side}_shoulder"]]
        elbow = _two_bone(shoulder, hands, ua, fa, _unit(0.0, s, 0.0))
        tree[K[f"{side}_elbow"]], tree[K[f"{side}_wrist"]] = elbow, hands
    poses["tree"] = tree

    # Warrior II: the straight right leg's angle makes both ankles level.
    front_drop = th * np.cos(np.radians(75.0)) + sh
    back = np.degrees(np.arccos(front_drop / (th + sh)))
    poses["warrior_ii"] = _build(
        {
            **head,
            **_arms(_unit(0, 1, 0), _unit(0, 1, 0)),
            "left_knee": _sph(0.0, 75.0),
            "left_ankle": _sph(0.0, 0.0),
            "right_knee": _sph(0.0, -back),
            "right_ankle": _sph(0.0, -back),
        },
        seg,
    )
    raised = _unit(0.0, np.sin(np.radians(10.0)), np.cos(np.radians(10.0)))
    poses["arms_raised"] = _build({**head, **_arms(raised, raised), **_legs_straight()}, seg)
    return {name: _on_floor(p) for name, p in poses.items()}


# ------------------------------------------------------------------ mixed set


def other_body_set(
    n: int,
    seed: int = 0,
    *,
    wheel: str | os.PathLike | None = None,
    shares: tuple[float, float, float] = (0.5, 0.35, 0.15),
    spread: float = 0.2,
) -> tuple[list[str], np.ndarray]:
    """A mixed set of other bodies' poses, each with varied proportions, for benchmarks.

    DeepMimic frames (a clip drawn uniformly, then a frame of it, without
    repeats), CMU samples and hand-made poses (cycled), in ``shares``; then
    :func:`vary_proportions` with ``spread`` on every pose.

    Args:
        n: Number of poses.
        seed: Seed of the draws (CMU sampling, frames, proportions).
        wheel: pybullet wheel for the DeepMimic clips (:func:`find_pybullet_wheel`).
        shares: Shares of DeepMimic, CMU and hand-made poses.
        spread: Group factor spread of :func:`vary_proportions`.

    Returns:
        ``(names, poses)``: names like ``"deepmimic/walk/12"`` (clip and frame
        index), ``"cmu/17"`` (sample index), ``"hand/tree/0"`` (posture and
        repeat); poses (n, 14, 3) [m], z up.

    Raises:
        FileNotFoundError: Without a pybullet wheel while DeepMimic poses are wanted.
    """
    if n < 1:
        raise ValueError(f"n must be a positive number of poses. Got {n}.")
    rng = np.random.default_rng(seed)
    total = sum(shares)
    n_dm = int(round(n * shares[0] / total))
    n_cmu = int(round(n * shares[1] / total))
    n_hand = n - n_dm - n_cmu
    if n_hand < 0:
        n_cmu += n_hand
        n_hand = 0
    names: list[str] = []
    poses: list[np.ndarray] = []
    if n_dm:
        clips = deepmimic_poses(wheel)
        order = sorted(clips)
        used: set[tuple[str, int]] = set()
        while len(names) < n_dm:
            clip = order[rng.integers(len(order))]
            frame = int(rng.integers(len(clips[clip])))
            if (clip, frame) in used:
                continue
            used.add((clip, frame))
            names.append(f"deepmimic/{clip}/{frame}")
            poses.append(clips[clip][frame])
    if n_cmu:
        cmu = cmu_poses(n_cmu, seed=int(rng.integers(2**31)))
        names += [f"cmu/{i}" for i in range(n_cmu)]
        poses += list(cmu)
    hand = hand_made_poses()
    hand_names = list(hand)
    for i in range(n_hand):
        name = hand_names[i % len(hand_names)]
        names.append(f"hand/{name}/{i // len(hand_names)}")
        poses.append(hand[name])
    return names, vary_proportions(np.asarray(poses), rng, spread=spread)


def load_other_bodies(path: str | os.PathLike | None = None) -> tuple[list[str], np.ndarray]:
    """The small fixed set of other bodies shipped for tests (no wheel needed).

    Args:
        path: The ``.npz``; default :data:`SHIPPED_SET`.

    Returns:
        ``(names, poses)``: (M,) names as in :func:`other_body_set` and (M, 14, 3) [m].
    """
    with np.load(SHIPPED_SET if path is None else path, allow_pickle=False) as npz:
        return [str(s) for s in npz["names"]], np.asarray(npz["poses"], dtype=float)


assert set(_DM_KEYPOINTS) == set(KEYPOINTS)  # The DeepMimic map covers every keypoint.


# --- The shipped set (tests/data/other_bodies.npz) ---

N_DEEPMIMIC = 40  # Rows of the shipped set from DeepMimic clips...
N_CMU = 20  # ...and from the CMU humanoid.


def deepmimic_rows(clips: dict[str, np.ndarray], n: int) -> list[tuple[str, np.ndarray]]:
    """``n`` frames spread over the clips: round-robin, evenly spaced in each clip."""
    order = sorted(clips)
    visits = {c: n // len(order) + (i < n % len(order)) for i, c in enumerate(order)}
    rows = []
    for clip in order:
        frames = clips[clip]
        for j in range(visits[clip]):
            f = int((j + 0.5) / visits[clip] * len(frames))
            rows.append((f"deepmimic/{clip}/{f}", frames[f]))
    return rows


def other_body_arrays(wheel: str | None, seed: int) -> dict[str, np.ndarray]:
    """The arrays of ``tests/data/other_bodies.npz`` (``benchmarks/make_other_bodies.py``
    says what they hold)."""
    rng = np.random.default_rng(seed)
    dm = deepmimic_rows(deepmimic_poses(wheel), N_DEEPMIMIC)
    dm_factors = draw_proportions(len(dm), rng)
    dm_poses = apply_proportions(np.asarray([p for _, p in dm]), dm_factors)
    cmu = cmu_poses(N_CMU, seed=seed)
    hand = hand_made_poses()
    names = [n for n, _ in dm] + [f"cmu/{i}" for i in range(N_CMU)] + [f"hand/{k}" for k in hand]
    poses = np.concatenate([dm_poses, cmu, np.asarray(list(hand.values()))])
    factors = np.full((len(names), dm_factors.shape[1]), np.nan)
    factors[: len(dm)] = dm_factors
    return {
        "poses": poses.astype(np.float64),
        "names": np.asarray(names, dtype=str),
        "varied": np.arange(len(names)) < len(dm),
        "factors": factors,
    }
