"""The consensus set's joint-angle check: members whose 3D joints bend unlike the set's.

Table 2's features are where the parts' centres lie in the image box. Two wide
stances with the arms out, warrior II and goddess pose, differ there mostly in two
forearms, so on a search-like set (the development set's warrior II at 55 %, the
rest tree, goddess and downward dog) the consensus set kept 9 goddess photos
(purity 0.83). How the joints bend tells them apart at once: warrior II's back knee
is straight, goddess pose bends both. In the image that angle depends on the view
(a seated body's knee looks straight from the front and bent from the side: on the
rendered library a 2D-angle check dropped 0.1 of sitting's recall), so the angles
are taken from each detection's BlazePose world keypoints, which are 3D.

:func:`joint_angles` gives the interior angles of :data:`ANGLES` (knees, elbows,
hips between the torso side and the thigh); :func:`angle_outliers` flags the members
of a set three of whose angles are more than ``limit`` robust deviations from the
set's per-angle median.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from humanoid_pose.errors import InvalidKeypointsError
from humanoid_pose.skeleton import KEYPOINT_INDEX, MIRROR_PERMUTATION, NUM_KEYPOINTS

__all__ = [
    "ANGLES",
    "DEFAULT_ANGLE_LIMIT",
    "DEFAULT_MIN_ANGLES",
    "MIN_ANGLE_DEVIATION",
    "angle_outliers",
    "joint_angles",
]

ANGLES = (
    ("left_hip", "left_knee", "left_ankle"),
    ("right_hip", "right_knee", "right_ankle"),
    ("left_shoulder", "left_elbow", "left_wrist"),
    ("right_shoulder", "right_elbow", "right_wrist"),
    ("left_shoulder", "left_hip", "left_knee"),
    ("right_shoulder", "right_hip", "right_knee"),
)
"""(end, vertex, end) keypoints of each angle, the angle being at the vertex. Not the
shoulders: how high the arms are raised is a posture's variant (the tree pose's hands
over the head or at the chest, both in the development set), which the check must
not split."""

DEFAULT_ANGLE_LIMIT = 3.5
"""Robust deviations (1.4826 MAD) from the set's median beyond which an angle is out.
With :data:`DEFAULT_MIN_ANGLES`, measured on the development set (4 postures, pure
and contaminated) and the rendered library (9 postures, 300 images): at 3.5 the
contaminated warrior II's purity goes from 0.83 to 0.90 and every member the library
loses is of another posture (its recall unchanged everywhere); at 4 warrior II keeps
0.85, at 5 0.83 (none out)."""

DEFAULT_MIN_ANGLES = 3
"""A member is out when at least this many of its angles are: another posture bends
several joints otherwise (goddess pose's back knee and hip, and the elbows of its
raised arms), where one or two angles alone are most often joints BlazePose placed
wrong (with 2 at 4 deviations the library's tree pose, arms raised and lunge lost
one or two members of the posture each, and the lunge learned at 200 images, one
member fewer, lifted 58 mm from the catalog instead of 29; with 1, lunge and sitting
lost 0.04 and 0.06 of their recall)."""

MIN_ANGLE_DEVIATION = np.deg2rad(10.0)
"""The robust deviation is at least this [rad]: a set that holds a joint alike in
every member (the straight legs of standing) does not drop a member over a few
degrees of the estimator's noise."""


def joint_angles(
    world_keypoints: npt.ArrayLike, relabel: npt.ArrayLike | None = None
) -> np.ndarray:
    """The interior angles of :data:`ANGLES` of each pose.

    Args:
        world_keypoints: (N, 14, 3) 3D keypoints [m] (BlazePose world keypoints or
            any 3D pose), NaN where missing.
        relabel: (N,) bool, poses whose left and right labels are exchanged first
            (the consensus step's mirrored XOR swapped: interior angles do not
            change under a reflection, only the sides' names do); None: none.

    Returns:
        (N, len(ANGLES)) angles in [rad], in [0, pi]; NaN where a keypoint is
        missing or a bone has no length.
    """
    w = np.array(world_keypoints, dtype=float)
    if w.ndim != 3 or w.shape[1:] != (NUM_KEYPOINTS, 3):
        raise InvalidKeypointsError(f"world_keypoints must be (N, 14, 3). Got {w.shape}.")
    if relabel is not None:
        flags = np.asarray(relabel, dtype=bool)
        if flags.shape != (len(w),):
            raise ValueError(f"relabel must be ({len(w)},) bool. Got {flags.shape}.")
        w[flags] = w[flags][:, MIRROR_PERMUTATION]
    i = KEYPOINT_INDEX
    out = np.empty((len(w), len(ANGLES)))
    for k, (a, b, c) in enumerate(ANGLES):
        u = w[:, i[a]] - w[:, i[b]]
        v = w[:, i[c]] - w[:, i[b]]
        norms = np.linalg.norm(u, axis=1) * np.linalg.norm(v, axis=1)
        with np.errstate(invalid="ignore", divide="ignore"):
            cos = np.einsum("ij,ij->i", u, v) / norms
        out[:, k] = np.where(norms > 0, np.arccos(np.clip(cos, -1.0, 1.0)), np.nan)
    return out


def angle_outliers(
    angles: npt.ArrayLike,
    members: npt.ArrayLike,
    limit: float = DEFAULT_ANGLE_LIMIT,
    min_deviation: float = MIN_ANGLE_DEVIATION,
    min_angles: int = DEFAULT_MIN_ANGLES,
) -> np.ndarray:
    """Which of ``members`` bend a joint unlike the rest of them.

    Per angle, the members' median and robust deviation (1.4826 times the median
    absolute deviation, at least ``min_deviation``); a member is an outlier when
    at least ``min_angles`` of its angles are more than ``limit`` deviations from
    the median. Angles a member lacks (NaN) do not count against it, and an angle
    fewer than half of the members have is not judged.

    Args:
        angles: (N, A) angles [rad] (:func:`joint_angles`).
        members: (n,) rows of the set.
        limit: > 0, in robust deviations.
        min_deviation: > 0, the least robust deviation [rad].
        min_angles: >= 1, how many angles must be out.

    Returns:
        (n,) bool, aligned with ``members``: True for an outlier.
    """
    if not (np.isfinite(limit) and limit > 0):
        raise ValueError(f"limit must be a positive number. Got {limit!r}.")
    if not (np.isfinite(min_deviation) and min_deviation > 0):
        raise ValueError(f"min_deviation must be a positive number. Got {min_deviation!r}.")
    if isinstance(min_angles, bool) or not isinstance(min_angles, int) or min_angles < 1:
        raise ValueError(f"min_angles must be an integer >= 1. Got {min_angles!r}.")
    a = np.asarray(angles, dtype=float)[np.asarray(members, dtype=np.intp)]
    if a.ndim != 2:
        raise ValueError(f"angles must be (N, A). Got {np.shape(angles)}.")
    count = np.zeros(len(a), dtype=int)
    for k in range(a.shape[1]):
        col = a[:, k]
        has = np.isfinite(col)
        if 2 * has.sum() < len(col) or not has.any():
            continue
        median = np.median(col[has])
        deviation = max(1.4826 * float(np.median(np.abs(col[has] - median))), min_deviation)
        count += has & (np.abs(col - median) > limit * deviation)
    return count >= min_angles
