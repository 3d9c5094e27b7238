"""What one run learned, stage by stage, and its run folder.

:class:`LearnedPose` keeps every stage's result of :func:`~humanoid_pose.learn_pose`;
:meth:`LearnedPose.save` writes the run folder (:mod:`humanoid_pose.run.folder`)::

    pose.json     versioned schema: joint targets, keypoints, balance report, provenance
    pose.npz      the arrays: detected and normalized 2D poses, features, levels, 3D pose
    video.mp4     the humanoid moving into the pose and holding it (orbiting camera)
    still.png     one frame of the humanoid holding the pose
    report.html   self-contained report; its PNG figures sit in figures/

and :meth:`SavedRun.load` reads one back as a :class:`SavedRun`, each stage as the typed
record of :mod:`humanoid_pose.run.records` that stands for the live result.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from humanoid_pose.run import report as run_report
from humanoid_pose.run.folder import locked_run_folder, save_run
from humanoid_pose.run.load import read_run
from humanoid_pose.run.records import (
    SavedBalance,
    SavedClustering,
    SavedIK,
    SavedPose2D,
    SavedPose3D,
)
from humanoid_pose.run.schema import to_document

if TYPE_CHECKING:
    from humanoid_pose.consensus.approximate import ApproximatePose
    from humanoid_pose.consensus.find import ConsensusResult
    from humanoid_pose.images.sources.base import ImageRecord
    from humanoid_pose.lifting import Pose3D
    from humanoid_pose.robot.balance_report import BalanceReport
    from humanoid_pose.robot.retarget import IKResult

__all__ = ["LearnedPose", "SavedRun"]


@dataclass(frozen=True)
class _Run:
    """The fields and methods a run in memory and a loaded run share (see
    :class:`LearnedPose` for the fields)."""

    query: str
    source: str
    seed: int
    threshold: float
    model: str
    converged: bool
    reason: str
    joint_targets: dict[str, float] | None = None
    joint_limits: dict[str, tuple[float, float]] | None = None
    qpos: np.ndarray | None = None
    level_poses: np.ndarray | None = None
    images: list[dict[str, Any]] = field(default_factory=list)
    counts: dict[str, int] = field(default_factory=dict)
    timings: dict[str, float] = field(default_factory=dict)
    arrays: dict[str, np.ndarray] = field(default_factory=dict)
    records: list[ImageRecord] = field(default_factory=list, repr=False)
    scores: dict[str, Any] | None = None

    def to_dict(self) -> dict[str, Any]:
        """The ``pose.json`` document (JSON-ready)."""
        return to_document(self)

    def save(self, out_dir: str | Path, *, video: bool = True) -> dict[str, Path]:
        """Write the run folder (see the module docstring).

        The run owns the folder's run files: all are written into a fresh
        temporary folder inside it, then swapped in, and those of an earlier run
        that this one does not write are removed (other files stay).

        Args:
            out_dir: Folder to write; created if needed.
            video: Render ``video.mp4`` (needs an OpenGL backend).

        Returns:
            Name -> path of every file written.
        """
        return save_run(self, out_dir, video=video)

    def write_report(self, out_dir: str | Path) -> Path:
        """Write ``report.html`` and its figures into ``out_dir``; returns the HTML path.

        Holds the folder as :meth:`save` does: a run being saved there is not
        mixed into the report."""
        Path(out_dir).mkdir(parents=True, exist_ok=True)
        with locked_run_folder(out_dir):
            return run_report.write_run_report(self, out_dir)

    def summary_table(self, paths: Mapping[str, Path] | None = None) -> str:
        """A plain-text summary: counts, levels, silhouette, balance verdict, outputs."""
        return run_report.summary_table(self, paths)


@dataclass(frozen=True)
class LearnedPose(_Run):
    """Everything one run learned, stage by stage (frozen: built once, when its last
    stage is done; saving adds the video's and the report's times to ``timings``).

    Each stage field holds that stage's own result; a run read back from its folder
    is a :class:`SavedRun`, whose stage fields are the saved records of
    :mod:`humanoid_pose.run.records` (the same fields the report, the summary and
    the re-rendering read).

    Attributes:
        query: The keywords.
        source: The image source spec.
        converged: Whether the clustering found a consistent cluster. When False,
            ``pose_3d``, ``ik``, ``joint_targets``, ``qpos`` and ``balance`` are None.
        reason: Why the clustering stopped, in words.
        joint_targets: Actuated joint name -> target angle in [rad].
        joint_limits: Actuated joint name -> (lower, upper) range [rad] of the
            humanoid the targets are for (:mod:`humanoid_pose.run.joint_table`).
        qpos: The humanoid's configuration (nq,) holding the pose.
        pose_2d: The approximate pose of the final cluster (normalized box units).
        level_poses: The approximate pose at every clustering level, (L, 14, 2).
        pose_3d: The 3D skeleton the humanoid was driven into: lifted from all the
            final cluster's views (``method == "views"``) or from the approximate pose.
        pose_3d_approximate: The single-view lift of the approximate pose (the
            paper's route), computed beside the views' lift for the report.
        ik: The IK result.
        clustering: The consensus step's result
            (:class:`~humanoid_pose.consensus.find.ConsensusResult`: the hierarchy's every
            level, the consensus set in ``indices``, each pose's mirror and label
            choices).
        balance: The physics report (``balance.verdict``: upright / held / fell /
            collapsed / not held; ``balance.ok`` whether it stood or held).
        images: Provenance of every retrieved image (id, source, url, licence,
            attribution), with whether it yielded a plausible pose in the final cluster.
        counts: Images retrieved, with a person, plausible poses, in the final cluster.
        timings: Wall time per stage in [s].
        arrays: Named arrays of the run (detected poses, features, ...), saved to pose.npz.
        records: The image records (a run in memory only; the contact sheets need them).
        scores: Where the source knows each image's posture (the rendered library):
            ``purity`` and ``recall`` per level, ``final_purity``, ``final_recall``
            and ``n_target`` (see :func:`humanoid_pose.consensus.find.purity_recall`);
            None otherwise. Computed after the clustering, which never sees them.
    """

    pose_2d: ApproximatePose | None = None
    pose_3d: Pose3D | None = None
    pose_3d_approximate: Pose3D | None = None
    ik: IKResult | None = None
    clustering: ConsensusResult | None = None
    balance: BalanceReport | None = None

    @classmethod
    def load(cls, run_dir: str | Path) -> SavedRun:
        """Read a run folder written by :meth:`save` (:meth:`SavedRun.load`)."""
        return SavedRun.load(run_dir)


@dataclass(frozen=True)
class SavedRun(_Run):
    """A run read back from its folder: the fields of :class:`LearnedPose`, each stage
    as the typed record of :mod:`humanoid_pose.run.records` that stands for the live
    result (enough to re-render, rebuild the report, export or read the targets);
    ``records`` is empty (the image records are not saved)."""

    pose_2d: SavedPose2D | None = None
    pose_3d: SavedPose3D | None = None
    pose_3d_approximate: SavedPose3D | None = None
    ik: SavedIK | None = None
    clustering: SavedClustering | None = None
    balance: SavedBalance | None = None

    @classmethod
    def load(cls, run_dir: str | Path) -> SavedRun:
        """Read a run folder written by :meth:`LearnedPose.save`.

        Raises:
            FileNotFoundError: When ``pose.json`` is missing.
            RunFolderError: When the schema is unknown or newer than this package's,
                or a file or field is damaged (the message names the field).
        """
        return cls(**read_run(run_dir))
