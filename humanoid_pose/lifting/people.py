"""Depth from people: when the photographs do not decide depth, what people do.

:func:`~humanoid_pose.lifting.lift_views` resolves depth from the members' views
when they surround the body. Photographs of real people in a posture are almost
all taken from the front (the development set of real photos: the tree pose's
22 members within +-6 deg of the front, warrior II's 42 within 2-8 deg), and then
the views constrain only the image plane: depth is whatever the fit's priors, the
humanoid's joint ranges, make of it. Measured there, those priors put warrior
II's feet 0.5-0.7 m in front of the hips with the torso leaning back (it fell)
and the tree pose's free foot behind the body (115 mm PA-MPJPE from the catalog
posture, the free ankle 0.38 m from the standing leg).

BlazePose's world landmarks are a 3D estimate per photo learned from real people
(Bazarevsky et al. 2020: GHUM fits to real images). Alone they are poor (per
photo 86-105 mm from the catalog posture, in-plane errors included), but their
*depth* is people's depth. :func:`depth_from_people` keeps what the photos show
(the members' approximate pose in the image plane) and takes each keypoint's
depth from the members' world landmarks, aligned to one another and reduced to
a per-keypoint median, scaled to the pose by the image-plane fit.

Which keypoints' depth came from where is returned per keypoint
(``Pose3D.depth_source``): ``"views"`` when the members' azimuths spread over at
least :data:`MIN_DECIDING_SPREAD`, ``"people"`` when the world landmarks gave
it, ``"prior"`` when neither (no member had that keypoint's landmark).
"""

from __future__ import annotations

import dataclasses
import warnings

import numpy as np
import numpy.typing as npt

from humanoid_pose._deprecated import moved_names
from humanoid_pose.errors import InvalidKeypointsError
from humanoid_pose.lifting.camera import fit_camera
from humanoid_pose.lifting.frames import canonicalize, flip_signature
from humanoid_pose.lifting.metrics import similarity_transform
from humanoid_pose.lifting.results import Pose3D
from humanoid_pose.skeleton import MIRROR_PERMUTATION, NUM_KEYPOINTS

__all__ = [
    "MIN_DECIDING_SPREAD",
    "view_spread",
    "world_median",
    "members_world",
    "depth_from_people",
    "umeyama_rotation",
]

# Names that lived here before 0.2; each has one home now (see _deprecated).
__getattr__ = moved_names(
    __name__,
    {
        "DEPTH_SOURCES": "humanoid_pose.lifting.results",
    },
)

MIN_DECIDING_SPREAD = 30.0
"""Spread of the members' azimuths [deg] (10th to 90th percentile) from which
the views decide depth: two views 30 deg apart triangulate a keypoint to about
twice its 2D error (bench_views)."""
_ALIGN_ROUNDS = 5  # Rounds of aligning the members to their median and re-taking it.
_MIN_LANDMARKS = 8  # Fewest keypoints a member's world landmarks must have to align.


def umeyama_rotation(src: np.ndarray, dst: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rotation and translation (no scale) aligning src (K,3) to dst (K,3)."""
    rot, _, shift = similarity_transform(src, dst, scale=False)
    return rot, shift


def view_spread(azimuth: npt.ArrayLike) -> float:
    """10th-to-90th-percentile range of view azimuths [deg], around their circular median.

    Args:
        azimuth: (N,) [deg], NaN ignored.

    Returns:
        The range in [0, 360) [deg]; 0 with fewer than 2 finite azimuths.
    """
    a = np.asarray(azimuth, dtype=float)
    a = a[np.isfinite(a)]
    if len(a) < 2:
        return 0.0
    centre = np.degrees(np.angle(np.mean(np.exp(1j * np.radians(a)))))
    rel = (a - centre + 180.0) % 360.0 - 180.0
    lo, hi = np.percentile(rel, [10, 90])
    return float(hi - lo)


def members_world(
    world_keypoints: npt.ArrayLike,
    mirrored: npt.ArrayLike | None = None,
    swapped: npt.ArrayLike | None = None,
) -> np.ndarray:
    """Members' world keypoints brought to the handedness and labels of their 2D poses.

    Args:
        world_keypoints: (N, 14, 3) BlazePose world keypoints [m] in the
            viewer-aligned frame of :mod:`humanoid_pose.images.estimation` (x towards
            the camera, y right, z up), NaN where missing.
        mirrored: (N,) bool, members whose image was mirrored for the clustering
            (:func:`~humanoid_pose.consensus.mirror_alignment.align_mirror_images`).
        swapped: (N,) bool, members whose left/right labels were swapped back
            (the consensus step's or the views fit's), positions kept.

    Returns:
        (N, 14, 3) a copy, mirrored ones reflected (y negated, sides exchanged),
        swapped ones relabelled.
    """
    w = np.array(world_keypoints, dtype=float)
    if w.ndim != 3 or w.shape[1:] != (NUM_KEYPOINTS, 3):
        raise InvalidKeypointsError(f"world_keypoints must be (N, 14, 3). Got {w.shape}.")
    for flags, reflect in ((mirrored, True), (swapped, False)):
        if flags is None:
            continue
        f = np.asarray(flags, dtype=bool)
        if f.shape != (len(w),):
            raise ValueError(f"mirrored and swapped must be ({len(w)},) bool. Got {f.shape}.")
        w[f] = w[f][:, MIRROR_PERMUTATION]
        if reflect:
            w[f, :, 1] *= -1.0
    return w


def world_median(world: npt.ArrayLike, rounds: int = _ALIGN_ROUNDS) -> np.ndarray:
    """Per-keypoint median of the members' world keypoints, each rigidly aligned to it.

    Args:
        world: (N, 14, 3) [m] (:func:`members_world`), NaN where missing.
        rounds: Rounds of aligning every member to the median and re-taking it.

    Returns:
        (14, 3) [m] in the frame of the member with the most keypoints; NaN for
        a keypoint no member has.

    Raises:
        InvalidKeypointsError: When no member has 8 or more keypoints.
    """
    w = np.asarray(world, dtype=float)
    counts = np.isfinite(w).all(axis=2).sum(axis=1)
    if not len(w) or counts.max() < _MIN_LANDMARKS:
        raise InvalidKeypointsError(
            f"world keypoints: no member has {_MIN_LANDMARKS} or more keypoints."
        )
    reference = w[int(np.argmax(counts))]
    for _ in range(rounds):
        aligned = np.full_like(w, np.nan)
        for i, m in enumerate(w):
            ok = np.isfinite(m).all(axis=1) & np.isfinite(reference).all(axis=1)
            if ok.sum() < _MIN_LANDMARKS:
                continue
            rot, t = umeyama_rotation(m[ok], reference[ok])
            aligned[i] = m @ rot.T + t
        with np.errstate(all="ignore"), warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # All-NaN keypoints stay NaN.
            reference_new = np.nanmedian(aligned, axis=0)
        reference = np.where(np.isfinite(reference_new), reference_new, reference)
    return reference


def depth_from_people(
    pose: Pose3D,
    pose_2d: npt.ArrayLike,
    world: npt.ArrayLike | None,
    *,
    min_spread: float = MIN_DECIDING_SPREAD,
) -> Pose3D:
    """The pose with each keypoint's depth from people where the views do not decide it.

    Where the members' views all come from about one side, the image plane is
    all they show: the pose is then the approximate pose (their per-joint
    median) in the image plane, each keypoint at the depth of the members'
    world-keypoint median (:func:`world_median`), the two joined by the
    similarity (rotation in the image plane, scale) that fits the median's
    image-plane coordinates to the approximate pose's. A fit of the views' own
    image plane is not used: with depth free it trades a leg's length in the
    image for its camera's elevation (warrior II's shins came out half as long).

    Args:
        pose: A lift of the members (:func:`~humanoid_pose.lifting.lift_views`).
        pose_2d: (14, 2) the members' approximate pose, image y down, in the
            members' handedness (normalized box units or [px]).
        world: (N, 14, 3) the members' world keypoints [m] in their 2D poses'
            handedness and labels (:func:`members_world`), or None.
        min_spread: Azimuth spread of the inlier members [deg] from which the
            views decide depth (:func:`view_spread`).

    Returns:
        A :class:`Pose3D` in the body frame [m], ``depth_source`` per keypoint:
        the pose unchanged (``"views"``) when the views decide, or without usable
        world keypoints (``"prior"``); else the approximate pose with people's
        depth (``"people"``; ``"prior"`` for a keypoint no member's landmarks
        had, which keeps the lift's depth), its camera refitted to ``pose_2d``
        and no ``ambiguity`` (the views' rival was a depth they did not decide).
    """
    spread = np.nan
    if pose.members is not None:
        spread = view_spread(pose.members.azimuth[pose.members.inlier])
    if np.isfinite(spread) and spread >= min_spread:
        return dataclasses.replace(pose, depth_source=("views",) * NUM_KEYPOINTS)
    u = np.asarray(pose_2d, dtype=float)
    if u.shape != (NUM_KEYPOINTS, 2):
        raise InvalidKeypointsError(f"pose_2d must have shape (14, 2). Got {u.shape}.")
    median = None
    if world is not None:
        w = np.asarray(world, dtype=float)
        if w.ndim == 3 and len(w) and np.isfinite(w).all(axis=2).sum(axis=1).max() >= 8:
            median = world_median(w)
    if median is None or not np.isfinite(u).all():
        return dataclasses.replace(pose, depth_source=("prior",) * NUM_KEYPOINTS)
    # The viewer-aligned frame of the world keypoints: x towards the camera, y
    # right, z up; the image's (right, up) is its (y, z).
    has = np.isfinite(median).all(axis=1)
    image = np.column_stack([u[:, 0], -u[:, 1]])
    # Least-squares similarity image -> the median's (y, z) (Umeyama in 2D, no reflection).
    rot2, scale, _ = similarity_transform(image[has], median[has, 1:])
    plane = (image - image[has].mean(axis=0)) @ rot2.T * scale + median[has, 1:].mean(axis=0)
    # Where no member had the keypoint's landmark, the lift's depth (in the frame
    # of the others, by a rigid fit of the lift to the combined pose).
    depth = np.where(has, median[:, 0], 0.0)
    combined = np.column_stack([depth, plane])
    if not has.all():
        rot, t = umeyama_rotation(pose.keypoints[has], combined[has])
        combined[~has, 0] = (pose.keypoints[~has] @ rot.T + t)[:, 0]
    canon = canonicalize(combined)[0]
    camera = fit_camera(canon, u)
    rms = float(np.sqrt(np.mean(np.sum((camera.project(canon) - u) ** 2, axis=1))))
    extent = float(np.ptp(u, axis=0).max()) or 1.0
    signature = flip_signature(canon, camera)
    first = dataclasses.replace(
        pose.candidates[0],
        keypoints=canon,
        camera=camera,
        flip_signature=signature,
        reprojection_error=rms,
    )
    return dataclasses.replace(
        pose,
        keypoints=canon,
        camera=camera,
        candidates=(first, *pose.candidates[1:]),
        flip_signature=signature,
        reprojection_error=rms,
        reprojection_error_normalized=rms / extent,
        depth_source=tuple("people" if h else "prior" for h in has),
        # The views' rival concerned the depth they could not decide; people's
        # depth decided it, and depth_source says so.
        ambiguity=None,
    )
