"""What a lift returns: the pose, its camera and the competing solutions."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from humanoid_pose.errors import InvalidKeypointsError, UnknownNameError
from humanoid_pose.lifting.camera import ProjectionCamera
from humanoid_pose.lifting.frames import describe_flips, flip_signature
from humanoid_pose.skeleton import NUM_KEYPOINTS

__all__ = [
    "DEPTH_SOURCES",
    "METHODS",
    "LiftCandidate",
    "MemberViews",
    "Pose3D",
    "frozen_array",
    "make_candidate",
    "rank_candidates",
]

METHODS: tuple[str, ...] = ("pmp", "kinematic", "blazepose")
DEPTH_SOURCES: tuple[str, ...] = ("views", "people", "prior")
"""What decided a keypoint's depth (``Pose3D.depth_source``): the members' views,
people's depth (their BlazePose world keypoints,
:func:`~humanoid_pose.lifting.people.depth_from_people`), or the fit's priors."""
_PRIOR_SCORE_WEIGHT = 0.5  # Weight of implausibility against reprojection in the score.
_CANDIDATE_MARGIN = 0.05  # Candidates within this score of the best are "nearly as good".
_MAX_CANDIDATES = 8
_DEDUP_DISTANCE = 0.03  # Candidates closer than this mean joint distance [m] are one.


def frozen_array(name: str, value: Any, shape: tuple[int, ...]) -> np.ndarray:
    arr = np.array(value, dtype=float)
    if arr.shape != shape:
        raise InvalidKeypointsError(f"{name} must have shape {shape}. Got {arr.shape}.")
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True)
class LiftCandidate:
    """One local solution of a lift (a depth-flip hypothesis).

    Attributes:
        keypoints: (14, 3) body-frame pose [m].
        camera: The camera found with it.
        score: Objective, lower is better: normalized reprojection RMS plus the
            weighted implausibility (distance to the nearest corpus pose relative
            to body height).
        reprojection_error: RMS over visible keypoints [input units].
        flip_signature: See :func:`flip_signature`.
    """

    keypoints: np.ndarray
    camera: ProjectionCamera
    score: float
    reprojection_error: float
    flip_signature: tuple[int, ...]

    def __post_init__(self) -> None:
        object.__setattr__(
            self, "keypoints", frozen_array("keypoints", self.keypoints, (NUM_KEYPOINTS, 3))
        )


@dataclass(frozen=True)
class MemberViews:
    """How each member photograph of a cluster sees the shared 3D pose.

    Attributes:
        cameras: One camera per member (None where the member was unusable), body
            -> camera, in that member's input units.
        azimuth: (N,) where each photo was taken from, around the body [deg]: 0 in
            front of the body, +90 on its left side, +-180 behind; NaN if unusable.
        elevation: (N,) the camera's height angle seen from the mid-hip point
            [deg], positive above; NaN if unusable.
        residual: (N,) RMS reprojection distance of the member's keypoints under
            its camera [input units]; NaN if unusable.
        residual_normalized: (N,) the same over the member's 2D extent.
        inlier: (N,) bool, members the pose was fitted to.
        swapped: (N,) bool, members whose left/right labels were found swapped (a
            detector error, not a mirrored image) and were swapped back.
        weight: (N,) the robust weight each member had in the final fit.
    """

    cameras: tuple[ProjectionCamera | None, ...]
    azimuth: np.ndarray
    elevation: np.ndarray
    residual: np.ndarray
    residual_normalized: np.ndarray
    inlier: np.ndarray
    swapped: np.ndarray
    weight: np.ndarray

    def __post_init__(self) -> None:
        n = len(self.cameras)
        for name in ("azimuth", "elevation", "residual", "residual_normalized", "weight"):
            object.__setattr__(self, name, frozen_array(name, getattr(self, name), (n,)))
        for name in ("inlier", "swapped"):
            arr = np.array(getattr(self, name), dtype=bool)
            if arr.shape != (n,):
                raise InvalidKeypointsError(f"{name} must have shape ({n},). Got {arr.shape}.")
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)

    def __len__(self) -> int:
        return len(self.cameras)


@dataclass(frozen=True)
class Pose3D:
    """A lifted 3D pose.

    Attributes:
        keypoints: (14, 3) in the body frame [m]: origin at the mid-hip point, z
            up, +y the body's left (right hip -> left hip), +x forward.
        camera: The estimated camera (body -> camera).
        reprojection_error: RMS distance between projected and given visible
            keypoints [input units].
        reprojection_error_normalized: The same divided by the longest side of the
            given pose's bounding box (normalized box units).
        method: The method that produced it.
        candidates: The competing solutions, best first; ``candidates[0]`` is
            this solution.
        flip_signature: See :func:`flip_signature`.
        visible: (14,) bool, keypoints the input had.
        score: The best candidate's score.
        members: For a lift of many views (:func:`~humanoid_pose.lifting.lift_views`),
            each member's camera, residual and inlier flag; None for one view.
        fallback: Why this is the flat pose (``method == "flat"``) rather than the
            method's solution, which reprojected too badly to be trusted; the
            solutions follow the flat pose in ``candidates``. None otherwise.
        noise: The 2D noise the fit assumed (std per coordinate over the body's 2D
            height, the lift's ``noise``); None for methods that take none
            (``"pmp"``, ``"blazepose"``).
        ambiguity: For a lift of many views, why the views hardly decide the pose:
            another pose (``candidates[1]``, at least 50 mm away; most often the
            depth reflection that scaled orthographic views cannot rule out)
            explains the members within 3 % of the cost. None when they decide,
            and for one view.
        depth_source: Per keypoint, what decided its depth: ``"views"``,
            ``"people"`` or ``"prior"`` (:data:`DEPTH_SOURCES`); None when not
            assessed (a single-view lift: its priors).
    """

    keypoints: np.ndarray
    camera: ProjectionCamera
    reprojection_error: float
    reprojection_error_normalized: float
    method: str
    candidates: tuple[LiftCandidate, ...]
    flip_signature: tuple[int, ...]
    visible: np.ndarray
    score: float = 0.0
    members: MemberViews | None = None
    fallback: str | None = None
    noise: float | None = None
    ambiguity: str | None = None
    depth_source: tuple[str, ...] | None = None

    def __post_init__(self) -> None:
        object.__setattr__(
            self, "keypoints", frozen_array("keypoints", self.keypoints, (NUM_KEYPOINTS, 3))
        )
        if self.depth_source is not None:
            src = tuple(self.depth_source)
            if len(src) != NUM_KEYPOINTS or not set(src) <= set(DEPTH_SOURCES):
                raise ValueError(
                    f"depth_source must be 14 of {DEPTH_SOURCES}. Got {self.depth_source!r}."
                )
            object.__setattr__(self, "depth_source", src)
        vis = np.array(self.visible, dtype=bool)
        if vis.shape != (NUM_KEYPOINTS,):
            raise InvalidKeypointsError(f"visible must have shape (14,). Got {vis.shape}.")
        vis.setflags(write=False)
        object.__setattr__(self, "visible", vis)
        if self.method not in METHODS + ("flat", "views"):
            raise UnknownNameError("lifting method", self.method, METHODS)

    @property
    def flips(self) -> dict[str, str]:
        """:attr:`flip_signature` by part name."""
        return describe_flips(self.flip_signature)


def make_candidate(
    pose: np.ndarray, camera: ProjectionCamera, error: float, norm: float, implausibility: float
) -> LiftCandidate:
    score = error / norm + _PRIOR_SCORE_WEIGHT * implausibility
    return LiftCandidate(pose, camera, float(score), float(error), flip_signature(pose, camera))


def rank_candidates(candidates: list[LiftCandidate]) -> tuple[LiftCandidate, ...]:
    ordered = sorted(candidates, key=lambda c: c.score)
    kept: list[LiftCandidate] = []
    for cand in ordered:
        if cand.score > ordered[0].score + _CANDIDATE_MARGIN:
            break
        dup = any(
            np.linalg.norm(cand.keypoints - k.keypoints, axis=1).mean() < _DEDUP_DISTANCE
            for k in kept
        )
        if not dup:
            kept.append(cand)
        if len(kept) >= _MAX_CANDIDATES:
            break
    return tuple(kept)
