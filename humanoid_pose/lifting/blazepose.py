"""Baseline lift: a robust median of the cluster members' BlazePose world keypoints.

Every member is aligned to a reference (Umeyama rotation + translation), the
per-keypoint median is taken, and the camera is fitted to the 2D pose.
"""

from __future__ import annotations

import numpy as np

from humanoid_pose.errors import InvalidKeypointsError
from humanoid_pose.lifting.camera import fit_camera
from humanoid_pose.lifting.frames import canonicalize
from humanoid_pose.lifting.results import LiftCandidate, make_candidate

__all__ = ["lift_blazepose", "umeyama_rotation"]


def umeyama_rotation(src: np.ndarray, dst: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rotation and translation (no scale) aligning src (K,3) to dst (K,3)."""
    ms, md = src.mean(axis=0), dst.mean(axis=0)
    h = (src - ms).T @ (dst - md)
    u, _, vt = np.linalg.svd(h)
    d = np.sign(np.linalg.det(vt.T @ u.T))
    rot = vt.T @ np.diag([1.0, 1.0, d]) @ u.T
    return rot, md - rot @ ms


def lift_blazepose(
    pose_2d: np.ndarray,
    visible: np.ndarray,
    world: np.ndarray,
    model: str,
    focal: float | None,
    pp: np.ndarray,
    norm: float,
    up: np.ndarray,
) -> tuple[LiftCandidate, ...]:
    # Members with any missing keypoint cannot be aligned on all joints; use the rest.
    ok = np.isfinite(world).all(axis=(1, 2))
    if not ok.any():
        raise InvalidKeypointsError("world_keypoints: no member has all 14 keypoints finite.")
    members = world[ok]
    reference = members[0]
    for _ in range(3):  # Align to the current median, recompute the median.
        aligned = []
        for m in members:
            rot, t = umeyama_rotation(m, reference)
            aligned.append(m @ rot.T + t)
        reference = np.median(np.asarray(aligned), axis=0)
    pose = canonicalize(reference, up=up)[0]
    cam = fit_camera(
        pose[visible], pose_2d[visible], model=model, focal_length=focal, principal_point=pp
    )
    proj = cam.project(pose[visible]) - pose_2d[visible]
    err = float(np.sqrt(np.mean(np.sum(proj**2, axis=1))))
    return (make_candidate(pose, cam, err, norm, 0.0),)
