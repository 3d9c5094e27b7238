"""Baseline lift: a robust median of the cluster members' BlazePose world keypoints.

Every member is aligned to a reference (Umeyama rotation + translation), the
per-keypoint median is taken, and the camera is fitted to the 2D pose.
"""

from __future__ import annotations

import numpy as np

from humanoid_pose._deprecated import moved_names
from humanoid_pose.errors import InvalidKeypointsError
from humanoid_pose.lifting.camera import fit_camera
from humanoid_pose.lifting.frames import canonicalize
from humanoid_pose.lifting.people import world_median
from humanoid_pose.lifting.results import LiftCandidate, make_candidate

__all__ = [
    "lift_blazepose",
]

# Names that lived here before 0.2; each has one home now (see _deprecated).
__getattr__ = moved_names(
    __name__,
    {
        "umeyama_rotation": "humanoid_pose.lifting.people",
    },
)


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
    # Three rounds of aligning to the median and re-taking it, as this lift has had.
    reference = world_median(world[ok], rounds=3)
    pose = canonicalize(reference, up=up)[0]
    cam = fit_camera(
        pose[visible], pose_2d[visible], model=model, focal_length=focal, principal_point=pp
    )
    proj = cam.project(pose[visible]) - pose_2d[visible]
    err = float(np.sqrt(np.mean(np.sum(proj**2, axis=1))))
    return (make_candidate(pose, cam, err, norm, 0.0),)
