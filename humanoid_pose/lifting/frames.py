"""The body frame, mirror images and depth flips of 3D poses.

Body frame of every 3D pose the lifting returns: origin at the mid-hip point,
z up, the hip axis (right hip -> left hip) along +y (the body's left), x = y
cross z forward of the body, in [m].
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import numpy.typing as npt

from humanoid_pose.errors import InvalidKeypointsError
from humanoid_pose.lifting.camera import ProjectionCamera
from humanoid_pose.skeleton import (
    KEYPOINT_INDEX,
    MIRROR_PERMUTATION,
    NUM_KEYPOINTS,
    PARTS,
    as_keypoints,
)

__all__ = [
    "BONES",
    "BONE_MATRIX",
    "LIMBS",
    "TORSO_MASK",
    "canonicalize",
    "describe_flips",
    "flip_signature",
    "limb_flip",
    "mirror_3d",
    "recanonicalize",
]

_FLIP_LEVEL = 0.25  # |depth change| below this fraction of a part's length is "level".

_TORSO = ("head", "neck", "left_shoulder", "right_shoulder", "left_hip", "right_hip")
TORSO_MASK = np.isin(np.arange(NUM_KEYPOINTS), [KEYPOINT_INDEX[k] for k in _TORSO])
LHIP = KEYPOINT_INDEX["left_hip"]
RHIP = KEYPOINT_INDEX["right_hip"]

BONES: tuple[tuple[str, str], ...] = (
    ("neck", "head"),
    ("neck", "left_shoulder"),
    ("neck", "right_shoulder"),
    ("left_shoulder", "left_elbow"),
    ("left_elbow", "left_wrist"),
    ("right_shoulder", "right_elbow"),
    ("right_elbow", "right_wrist"),
    ("left_shoulder", "left_hip"),
    ("right_shoulder", "right_hip"),
    ("left_hip", "right_hip"),
    ("left_hip", "left_knee"),
    ("left_knee", "left_ankle"),
    ("right_hip", "right_knee"),
    ("right_knee", "right_ankle"),
)
"""Segments whose lengths the anthropometric constraint of PMP fixes."""

# Bone vectors as one matrix product: (L, 14) @ (14, 3) -> (L, 3).
BONE_MATRIX = np.zeros((len(BONES), NUM_KEYPOINTS))
for _i, (_a, _b) in enumerate(BONES):
    BONE_MATRIX[_i, KEYPOINT_INDEX[_a]] = -1.0
    BONE_MATRIX[_i, KEYPOINT_INDEX[_b]] = 1.0
BONE_MATRIX.setflags(write=False)
_BONE_GRAM = BONE_MATRIX.T @ BONE_MATRIX  # (14, 14): sum of squared bone lengths = tr(X^T G X)

# Part endpoints (proximal, distal) as weights over keypoints, for the flip signature.
_PART_WEIGHTS = np.zeros((len(PARTS), 2, NUM_KEYPOINTS))
for _i, _part in enumerate(PARTS):
    for _j, _end in enumerate((_part.proximal, _part.distal)):
        if _end in KEYPOINT_INDEX:
            _PART_WEIGHTS[_i, _j, KEYPOINT_INDEX[_end]] = 1.0
        else:  # mid_hip
            _PART_WEIGHTS[_i, _j, [LHIP, RHIP]] = 0.5


def canonicalize(
    keypoints_3d: npt.ArrayLike, up: npt.ArrayLike = (0.0, 0.0, 1.0)
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Express 3D poses in the body frame (mid-hip origin, hips along +y, z up).

    Only a rotation about ``up`` is removed, so a leaning pose keeps its lean.

    Args:
        keypoints_3d: (14, 3) or (N, 14, 3) [m], with ``up`` as the vertical.
        up: (3,) the vertical of the input frame.

    Returns:
        ``(canonical, rotation, origin)``: the poses in the body frame, the (3, 3)
        or (N, 3, 3) rotations input -> body frame and the (3,) or (N, 3) origins,
        so ``canonical = (X - origin) @ rotation.T``.
    """
    arr, batched = as_keypoints(keypoints_3d, dim=3, name="keypoints_3d")
    z = np.asarray(up, dtype=float)
    z = z / np.linalg.norm(z)
    origin = 0.5 * (arr[:, LHIP] + arr[:, RHIP])
    hip = arr[:, LHIP] - arr[:, RHIP]
    hip = hip - (hip @ z)[:, None] * z
    norm = np.linalg.norm(hip, axis=1, keepdims=True)
    if not (norm > 1e-9).all():
        raise InvalidKeypointsError("keypoints_3d: the hips coincide in the horizontal plane.")
    y = hip / norm
    x = np.cross(y, z)
    rot = np.stack([x, y, np.broadcast_to(z, x.shape)], axis=1)  # rows: body axes in input
    out = np.einsum("nij,nkj->nki", rot, arr - origin[:, None])
    if batched:
        return out, rot, origin
    return out[0], rot[0], origin[0]


def mirror_3d(keypoints_3d: npt.ArrayLike) -> np.ndarray:
    """Mirror body-frame poses left-right: negate y and swap the sides.

    Args:
        keypoints_3d: (14, 3) or (N, 14, 3) in the body frame.

    Returns:
        Array of the input's shape.
    """
    arr, batched = as_keypoints(keypoints_3d, dim=3, name="keypoints_3d")
    out = arr[:, MIRROR_PERMUTATION].copy()
    out[..., 1] *= -1.0
    return out if batched else out[0]


def flip_signature(keypoints_3d: npt.ArrayLike, camera: ProjectionCamera) -> tuple[int, ...]:
    """Which way each part points in depth, as seen by ``camera``.

    Args:
        keypoints_3d: (14, 3) body-frame pose [m].
        camera: The camera that sees it.

    Returns:
        One value per part in :data:`~humanoid_pose.skeleton.PARTS` order: +1 when
        the distal end is nearer the camera than the proximal end by more than a
        quarter of the part's length ("toward"), -1 when farther ("away"), 0 else.
    """
    ends = np.einsum("pek,kd->ped", _PART_WEIGHTS, np.asarray(keypoints_3d, dtype=float))
    pc = camera.to_camera(ends)
    dz = pc[:, 1, 2] - pc[:, 0, 2]
    length = np.linalg.norm(ends[:, 1] - ends[:, 0], axis=-1)
    sig = np.where(dz < -_FLIP_LEVEL * length, 1, np.where(dz > _FLIP_LEVEL * length, -1, 0))
    return tuple(int(v) for v in sig)


def describe_flips(signature: Sequence[int]) -> dict[str, str]:
    """Name the entries of a :func:`flip_signature`: part -> toward/away/level."""
    words = {1: "toward", -1: "away", 0: "level"}
    return {part.name: words[int(v)] for part, v in zip(PARTS, signature)}


def limb_flip(
    pose: np.ndarray, camera: ProjectionCamera, joints: Sequence[str], pivot: str
) -> np.ndarray:
    """Reflect some keypoints in depth about the plane through ``pivot`` facing the camera."""
    pc = camera.to_camera(pose)
    z0 = pc[KEYPOINT_INDEX[pivot], 2]
    for name in joints:
        i = KEYPOINT_INDEX[name]
        pc[i, 2] = 2.0 * z0 - pc[i, 2]
    return (pc - camera.translation) @ camera.rotation


LIMBS: tuple[tuple[str, tuple[str, ...]], ...] = (
    ("left_shoulder", ("left_elbow", "left_wrist")),
    ("right_shoulder", ("right_elbow", "right_wrist")),
    ("left_hip", ("left_knee", "left_ankle")),
    ("right_hip", ("right_knee", "right_ankle")),
    ("left_elbow", ("left_wrist",)),
    ("right_elbow", ("right_wrist",)),
    ("left_knee", ("left_ankle",)),
    ("right_knee", ("right_ankle",)),
)


def recanonicalize(
    pose: np.ndarray, camera: ProjectionCamera
) -> tuple[np.ndarray, ProjectionCamera]:
    """Re-express a pose in the exact body frame, moving the camera with it."""
    canon, rot, origin = canonicalize(pose)
    # X = rot^T canon + origin, so Xc = R rot^T canon + (R origin + t).
    new_cam = camera.replace(
        rotation=camera.rotation @ rot.T,
        translation=camera.to_camera(origin),
    )
    return canon, new_cam
