"""The approximate pose of a cluster (paper section 4.3).

Each part's median orientation (a circular median, :func:`circular_median`) and
median length, independently per part, rebuilt from the torso down the tree of
Table 1. See :func:`approximate_pose`.

One concept over 300 lines: the exact circular median and the rebuilding of the
pose from the torso down.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt

from humanoid_pose._arrays import readonly
from humanoid_pose.errors import InvalidKeypointsError
from humanoid_pose.skeleton import (
    KEYPOINT_INDEX,
    KEYPOINTS,
    MID_HIP,
    NUM_KEYPOINTS,
    NUM_PARTS,
    PART_INDEX,
    PARTS,
    as_keypoints,
    normalize,
    part_endpoints,
)

if TYPE_CHECKING:  # Annotation only: the result type of the clustering.
    from humanoid_pose.consensus.clustering import ClusteringResult

__all__ = ["ApproximatePose", "approximate_pose", "approximate_poses_per_level", "circular_median"]


def _wrap(angle: np.ndarray | float) -> np.ndarray:
    """Wrap angles to [-pi, pi)."""
    return (np.asarray(angle) + np.pi) % (2.0 * np.pi) - np.pi


def _arc_cost(angles: np.ndarray, at: float) -> float:
    return float(np.abs(_wrap(angles - at)).sum())


def circular_median(angles: npt.ArrayLike) -> float:
    """Circular median: the angle minimising the sum of arc distances to ``angles``.

    By hand: scipy has the circular mean and variance (``scipy.stats.circmean``) but
    no circular median, which the paper's per-joint median of angles needs.

    The cost ``sum_j |wrap(alpha - theta_j)|`` is piecewise linear in ``alpha``
    with convex kinks only at the data, so a minimiser is always a data angle;
    it is found exactly in O(n log n) from prefix sums over the sorted angles.
    When several data angles tie (an even count, like the linear median), the
    circular mean of the tied angles is returned if it is itself a minimiser
    (the middle of a flat stretch), otherwise the tied angle nearest the data's
    circular mean (then the smallest). So ``circular_median(pi - a)`` is
    ``pi - circular_median(a)`` (mirror symmetry) and a shift of all angles
    shifts the median.

    Args:
        angles: Angles in [rad], any shape, at least one, all finite.

    Returns:
        The median in [rad], in [-pi, pi).

    Raises:
        ValueError: If ``angles`` is empty or not finite.
    """
    a = np.asarray(angles, dtype=float).ravel()
    if a.size == 0:
        raise ValueError("angles must hold at least one angle. Got an empty array.")
    if not np.isfinite(a).all():
        raise ValueError("angles must be finite.")
    s = np.sort(_wrap(a))
    n = len(s)
    prefix = np.concatenate([[0.0], np.cumsum(s)])
    two_pi = 2.0 * np.pi
    # Partition the sorted data around each candidate c = s[k] into
    # [.., c-pi) | [c-pi, c) | [c, c+pi] | (c+pi, ..); each block has one arc formula.
    i_a = np.searchsorted(s, s - np.pi, side="left")
    i_c = np.searchsorted(s, s, side="left")
    i_b = np.searchsorted(s, s + np.pi, side="right")
    n_l2, s_l2 = i_a, prefix[i_a]
    n_l1, s_l1 = i_c - i_a, prefix[i_c] - prefix[i_a]
    n_r1, s_r1 = i_b - i_c, prefix[i_b] - prefix[i_c]
    n_r2, s_r2 = n - i_b, prefix[n] - prefix[i_b]
    cost = (
        (s * n_l1 - s_l1)
        + (s_r1 - s * n_r1)
        + (two_pi * n_r2 - s_r2 + s * n_r2)
        + (two_pi * n_l2 - s * n_l2 + s_l2)
    )
    tol = 1e-10 * n * np.pi
    best = cost.min()
    tied = np.unique(s[cost <= best + tol])
    if len(tied) == 1:
        return float(tied[0])
    mean_tied = np.arctan2(np.sin(tied).sum(), np.cos(tied).sum())
    if np.hypot(np.sin(tied).sum(), np.cos(tied).sum()) > 1e-9 and (
        _arc_cost(s, mean_tied) <= best + tol
    ):
        return float(_wrap(mean_tied))
    sin_all, cos_all = np.sin(s).sum(), np.cos(s).sum()
    if np.hypot(sin_all, cos_all) > 1e-9:
        centre = np.arctan2(sin_all, cos_all)
        return float(tied[np.argmin(np.abs(_wrap(tied - centre)))])
    return float(tied[0])


@dataclass(frozen=True)
class ApproximatePose:
    """The approximate pose of a cluster (paper section 4.3), in the normalized box.

    All coordinates are in normalized box units (see
    :func:`~humanoid_pose.skeleton.normalize`), image axes (x right, y down).
    """

    keypoints: np.ndarray
    """(14, 2) the pose rebuilt from the median part orientations and lengths."""
    median_keypoints: np.ndarray
    """(14, 2) per-keypoint, per-coordinate median position over the members."""
    part_angles: np.ndarray
    """(10,) circular median orientation of each part (proximal -> distal), in
    [rad] in image axes (``atan2(dy, dx)``, y down), in Table 1's order."""
    part_lengths: np.ndarray
    """(10,) median length of each part, in box units."""
    member_indices: np.ndarray
    """(n,) input rows of the members."""
    member_distances: np.ndarray
    """(n,) RMS keypoint distance of each normalized member to ``keypoints``, in
    box units: ``sqrt(mean_k |p_k - q_k|^2)`` over the 14 keypoints."""

    def __post_init__(self) -> None:
        shapes = {
            "keypoints": (NUM_KEYPOINTS, 2),
            "median_keypoints": (NUM_KEYPOINTS, 2),
            "part_angles": (NUM_PARTS,),
            "part_lengths": (NUM_PARTS,),
        }
        for name, shape in shapes.items():
            arr = np.asarray(getattr(self, name), dtype=float)
            if arr.shape != shape:
                raise ValueError(f"{name} must have shape {shape}. Got {arr.shape}.")
            object.__setattr__(self, name, readonly(arr))
        idx = np.asarray(self.member_indices)
        dist = np.asarray(self.member_distances, dtype=float)
        if idx.ndim != 1 or idx.size == 0 or not np.issubdtype(idx.dtype, np.integer):
            raise ValueError(
                "member_indices must be a non-empty 1-D integer array. "
                f"Got shape {idx.shape}, {idx.dtype}."
            )
        if dist.shape != idx.shape:
            raise ValueError(
                f"member_distances must have shape {idx.shape} like member_indices. "
                f"Got {dist.shape}."
            )
        object.__setattr__(self, "member_indices", readonly(idx))
        object.__setattr__(self, "member_distances", readonly(dist))

    def ranking(self) -> np.ndarray:
        """(n,) member input rows, closest to the approximate pose first (stable on ties)."""
        return self.member_indices[np.argsort(self.member_distances, kind="stable")]

    def closest(self, k: int = 1) -> np.ndarray:
        """The input rows of the ``k`` members closest to the approximate pose.

        Raises:
            ValueError: If ``k`` is not an integer in [1, n].
        """
        n = len(self.member_indices)
        if not (isinstance(k, int | np.integer) and 1 <= k <= n):
            raise ValueError(f"k must be an integer in [1, {n}]. Got {k!r}.")
        return self.ranking()[:k]


_NECK = KEYPOINT_INDEX["neck"]
# Above this many members the approximate pose's medians use a seeded sample of this many.
_MEDIAN_ROWS = 100_000
_SHOULDERS = np.array([KEYPOINT_INDEX["left_shoulder"], KEYPOINT_INDEX["right_shoulder"]])
_HIPS = np.array([KEYPOINT_INDEX["left_hip"], KEYPOINT_INDEX["right_hip"]])
_TORSO = PART_INDEX["torso"]


def _torso_frame(direction: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unit torso axis u (neck -> mid-hip) and its perpendicular w = rot90(u), (..., 2) each."""
    norm = np.linalg.norm(direction, axis=-1, keepdims=True)
    u = np.divide(direction, norm, out=np.zeros_like(direction), where=norm > 0)
    u[(norm[..., 0] == 0)] = (0.0, 1.0)  # A zero torso points down the image.
    w = np.stack([-u[..., 1], u[..., 0]], axis=-1)
    return u, w


def approximate_pose(
    keypoints: npt.ArrayLike,
    indices: npt.ArrayLike | None = None,
    *,
    normalized: bool = False,
) -> ApproximatePose:
    """The approximate pose of a cluster (section 4.3).

    Every member is first normalized (:func:`~humanoid_pose.skeleton.normalize`,
    which leaves already-normalized poses unchanged). Then, independently per
    part, the circular median (:func:`circular_median`) of the part's absolute
    orientation in the image and the median of its length are taken. The pose
    is rebuilt from the torso down Table 1's tree:

    * the neck at the members' median neck position; the mid-hip at the torso's
      median orientation and length from it;
    * shoulders and hips are not ends of the 10 parts, so each is placed at the
      median of its offset (from the neck, resp. the mid-hip) measured in each
      member's torso frame (axis neck -> mid-hip and its perpendicular), so a
      tilted torso carries them along;
    * every other part from its (already placed) proximal end, e.g. the elbow
      from the shoulder, the wrist from the elbow, the head from the neck.

    Above 100,000 members the medians are taken over a seeded sample of
    100,000 of them (their error, ~1e-4 box units for a pose spread of 0.02, is
    far below the spread); ``member_distances`` are computed for every member.

    Args:
        keypoints: (N, 14, 2) poses, in [px] or normalized; the members must
            have no missing keypoint.
        indices: (n,) input rows of the cluster members (e.g.
            :attr:`ClusteringResult.indices`); None takes all rows.
        normalized: True when the poses are already normalized (skips
            :func:`~humanoid_pose.skeleton.normalize`, which would leave them as
            they are).

    Returns:
        An :class:`ApproximatePose`. For one member it equals that member.

    Raises:
        InvalidKeypointsError: On a wrong shape, or members with NaN/inf or
            collapsed keypoints.
        ValueError: On empty, non-integer or out-of-range indices.
    """
    arr, _ = as_keypoints(keypoints, dim=2)
    if indices is None:
        idx = np.arange(len(arr))
    else:
        idx = np.asarray(indices)
        if idx.ndim != 1 or idx.size == 0 or not np.issubdtype(idx.dtype, np.integer):
            raise ValueError(
                f"indices must be a non-empty 1-D integer array. Got shape {idx.shape}, "
                f"dtype {idx.dtype}."
            )
        if idx.min() < 0 or idx.max() >= len(arr):
            raise ValueError(
                f"indices must lie in [0, {len(arr)}) for {len(arr)} poses. "
                f"Got values in [{idx.min()}, {idx.max()}]."
            )
    members = arr[idx]
    finite = np.isfinite(members).all(axis=(1, 2))
    if not finite.all():
        bad = idx[~finite][:5].tolist()
        raise InvalidKeypointsError(
            f"Cluster members must have all 14 keypoints; rows {bad} hold NaN or inf."
        )
    if not normalized:
        members = normalize(members)
    everyone = members
    if len(members) > _MEDIAN_ROWS:  # The medians from a seeded sample.
        pick = np.random.default_rng(0).choice(len(members), size=_MEDIAN_ROWS, replace=False)
        members = members[np.sort(pick)]
    ends = part_endpoints(members)  # (n, 10, 2, 2)
    vec = ends[:, :, 1] - ends[:, :, 0]
    angles_all = np.arctan2(vec[..., 1], vec[..., 0])
    lengths_all = np.linalg.norm(vec, axis=-1)
    part_angles = np.array([circular_median(angles_all[:, p]) for p in range(NUM_PARTS)])
    part_lengths = np.median(lengths_all, axis=0)
    directions = np.stack([np.cos(part_angles), np.sin(part_angles)], axis=-1)

    # Offsets of shoulders from the neck and hips from the mid-hip, in each member's torso frame.
    neck_m = members[:, _NECK]
    mid_hip_m = ends[:, _TORSO, 1]
    u_m, w_m = _torso_frame(mid_hip_m - neck_m)

    def median_offset(points: np.ndarray, origin: np.ndarray) -> np.ndarray:
        off = points - origin[:, None]
        local = np.stack([(off * u_m[:, None]).sum(-1), (off * w_m[:, None]).sum(-1)], axis=-1)
        return np.median(local, axis=0)  # (2, 2): per keypoint (along u, along w)

    shoulder_off = median_offset(members[:, _SHOULDERS], neck_m)
    hip_off = median_offset(members[:, _HIPS], mid_hip_m)

    out = np.full((NUM_KEYPOINTS, 2), np.nan)
    placed = {"neck": np.median(neck_m, axis=0)}
    out[_NECK] = placed["neck"]
    placed[MID_HIP] = placed["neck"] + part_lengths[_TORSO] * directions[_TORSO]
    u, w = _torso_frame(directions[_TORSO])
    for kp, off, origin in zip(
        (*_SHOULDERS, *_HIPS), (*shoulder_off, *hip_off), ("neck", "neck", MID_HIP, MID_HIP)
    ):
        out[kp] = placed[origin] + off[0] * u + off[1] * w
        placed[KEYPOINTS[kp]] = out[kp]
    for p, part in enumerate(PARTS):  # Parents precede children in Table 1's order.
        if part.parent is None:
            continue
        placed[part.distal] = placed[part.proximal] + part_lengths[p] * directions[p]
        out[KEYPOINT_INDEX[part.distal]] = placed[part.distal]

    diff = everyone - out[None]
    member_distances = np.sqrt((diff**2).sum(-1).mean(-1))
    return ApproximatePose(
        keypoints=out,
        median_keypoints=np.median(members, axis=0),
        part_angles=part_angles,
        part_lengths=part_lengths,
        member_indices=idx,
        member_distances=member_distances,
    )


def approximate_poses_per_level(
    keypoints: npt.ArrayLike, result: ClusteringResult
) -> list[ApproximatePose]:
    """One approximate pose per clustering level, to show it sharpen (Figures 6-8).

    Element ``i`` summarises the cluster kept at level ``i + 1``
    (``result.levels[i].kept_indices``). The pose of all inputs, before any
    split, is ``approximate_pose(keypoints)``.

    Args:
        keypoints: (N, 14, 2) the poses whose features were clustered, in the
            same row order (N = ``result.n_input``).
        result: The clustering of those poses.

    Returns:
        A list of ``len(result.levels)`` :class:`ApproximatePose`.

    Raises:
        InvalidKeypointsError: On a wrong shape or a row count other than
            ``result.n_input``.
    """
    arr, batched = as_keypoints(keypoints, dim=2)
    if not batched or len(arr) != result.n_input:
        raise InvalidKeypointsError(
            f"keypoints must have shape ({result.n_input}, 14, 2), the clustered poses. "
            f"Got {np.shape(keypoints)}."
        )
    return [approximate_pose(arr, lv.kept_indices) for lv in result.levels]
