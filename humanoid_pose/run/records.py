"""The stage results of a run read back from its folder, as typed records.

A loaded run has what ``pose.json`` and ``pose.npz`` keep, not every field of the
stage results that wrote them (no cameras, no lift candidates, no hierarchy), so
each stage comes back as a frozen record with the fields the report, the summary
table and the re-rendering read, named as on the live result.

:class:`RunResult` is what the run folder's writers and the report read of a run,
live or loaded (:class:`~humanoid_pose.run.learned.LearnedPose` is one): they take that
protocol, so they do not import the result they save, and the result can import them.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np

if TYPE_CHECKING:
    from humanoid_pose.consensus.approximate import ApproximatePose
    from humanoid_pose.consensus.find import ConsensusResult
    from humanoid_pose.images.sources.base import ImageRecord
    from humanoid_pose.lifting import Pose3D
    from humanoid_pose.robot.balance_report import BalanceReport
    from humanoid_pose.robot.retarget import IKResult

__all__ = [
    "RunResult",
    "SavedBalance",
    "SavedClustering",
    "SavedIK",
    "SavedLevel",
    "SavedMembers",
    "SavedPose2D",
    "SavedPose3D",
    "SavedTrajectory",
]


@dataclass(frozen=True)
class SavedLevel:
    """One level of the clustering hierarchy (``clustering.levels[]``)."""

    level: int
    kept_size: int
    discarded_size: int
    kept_silhouette: float
    discarded_silhouette: float
    silhouette_method: str
    kept_indices: np.ndarray | None = None
    """Rows of the plausible poses kept at this level (pose.npz), if saved."""


@dataclass(frozen=True)
class SavedClustering:
    """The consensus step as saved (the live one is a ConsensusResult)."""

    converged: bool
    threshold: float
    metric: str
    reason: str
    n_input: int
    indices: np.ndarray
    """(n,) rows of the plausible poses in the final cluster."""
    levels: tuple[SavedLevel, ...]
    consensus: Mapping[str, Any] | None = None
    """pose.json's ``clustering.consensus`` (schema 4; None before)."""
    stopping_rule: str = "silhouette"
    """Which rule ended the hierarchy (``ClusteringResult.stopping_rule``; runs
    saved before it was written: ``"silhouette"``)."""


@dataclass(frozen=True)
class SavedPose2D:
    """The approximate pose of the final cluster (normalized box units)."""

    keypoints: np.ndarray
    median_keypoints: np.ndarray


@dataclass(frozen=True)
class SavedMembers:
    """Each final-cluster member's view as the 3D pose explains it (pose.npz ``views_*``)."""

    azimuth: np.ndarray
    elevation: np.ndarray
    residual_normalized: np.ndarray
    inlier: np.ndarray
    swapped: np.ndarray
    weight: np.ndarray


@dataclass(frozen=True)
class SavedPose3D:
    """A lifted 3D skeleton [m] and how it was lifted."""

    keypoints: np.ndarray
    method: str
    reprojection_error: float | None
    reprojection_error_normalized: float | None = None
    members: SavedMembers | None = None
    candidates: tuple[()] = ()
    """Not saved; empty, as the live result's field is read by ``len``."""
    noise: float | None = None
    """The 2D noise the lift assumed (None: not recorded, or a method without one)."""
    ambiguity: str | None = None
    """Why the views hardly decided the pose (``Pose3D.ambiguity``); None if they did."""
    depth_source: tuple[str, ...] | None = None
    """Per keypoint, what decided its depth (``Pose3D.depth_source``); None if not saved."""


@dataclass(frozen=True)
class SavedIK:
    """The IK result that drove the humanoid (after any balance repair)."""

    qpos: np.ndarray
    joint_targets: dict[str, float]
    support: tuple[str, ...]
    com_margin: float
    iterations: int
    converged: bool
    direction_error: np.ndarray
    """Per-part direction error [rad]."""


@dataclass(frozen=True)
class SavedTrajectory:
    """The balance check's simulation, the arrays the video and its figure are drawn from."""

    time: np.ndarray
    qpos: np.ndarray
    torso_height: np.ndarray | None
    tilt: np.ndarray | None
    com_margin: np.ndarray | None
    phase: np.ndarray | None
    reference_height: np.ndarray | None
    phase_names: tuple[str, ...]
    phase_starts: np.ndarray
    model_name: str
    model_path: str


@dataclass(frozen=True)
class SavedBalance:
    """The physics report as saved: its verdict fields and the whole document."""

    upright: bool
    fell_at: float | None
    fell_phase: str | None
    phases: tuple[Mapping[str, Any], ...]
    repaired: bool
    duration: float | None
    document: Mapping[str, Any] = field(repr=False)
    trajectory: SavedTrajectory | None = None
    verdict: str = ""
    verdict_at: float | None = None
    verdict_phase: str | None = None

    def to_dict(self) -> dict[str, Any]:
        """pose.json's ``balance``, as it was read."""
        return dict(self.document)


class RunResult(Protocol):
    """What saving, loading and the report read of one run (live or loaded).

    The fields of :class:`~humanoid_pose.run.learned.LearnedPose`, which documents them;
    each stage is its live result in a run in memory, its saved record above in a
    loaded one.
    """

    query: str
    source: str
    seed: int
    threshold: float
    model: str
    converged: bool
    reason: str
    joint_targets: dict[str, float] | None
    joint_limits: dict[str, tuple[float, float]] | None
    qpos: np.ndarray | None
    pose_2d: ApproximatePose | SavedPose2D | None
    level_poses: np.ndarray | None
    pose_3d: Pose3D | SavedPose3D | None
    pose_3d_approximate: Pose3D | SavedPose3D | None
    ik: IKResult | SavedIK | None
    clustering: ConsensusResult | SavedClustering | None
    balance: BalanceReport | SavedBalance | None
    images: list[dict[str, Any]]
    counts: dict[str, int]
    timings: dict[str, float]
    arrays: dict[str, np.ndarray]
    records: list[ImageRecord]
    scores: dict[str, Any] | None
