"""pose.json and pose.npz: what a run folder holds, made from a run's result.

``pose.json`` is a versioned document (:data:`SCHEMA`, :data:`SCHEMA_VERSION`);
``pose.npz`` holds the run's arrays under the names listed here. The loader
(:mod:`humanoid_pose.run_load`) reads every version up to this one.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

from humanoid_pose import __version__
from humanoid_pose._json import jsonable
from humanoid_pose.balance_report import verdict_of
from humanoid_pose.run_records import SavedClustering, SavedPose3D
from humanoid_pose.skeleton import KEYPOINTS

if TYPE_CHECKING:
    from humanoid_pose.learned import LearnedPose
    from humanoid_pose.lifting import Pose3D

__all__ = [
    "SCHEMA",
    "SCHEMA_VERSION",
    "balance_arrays",
    "consensus_document",
    "npz_arrays",
    "to_document",
]

SCHEMA = "humanoid-pose/learned-pose"
# 3: the 3D pose lifted from all member views, beside the approximate pose's.
# 4: the consensus step (clustering.consensus, swapped labels) and, for the rendered
#    library, purity and recall per level (clustering.levels[].purity, .recall).
SCHEMA_VERSION = 4

# The balance trajectory's arrays kept in pose.npz (as balance_<name>): the video and
# the balance figure of a reloaded run are drawn from them.
TRAJECTORY_ARRAYS = (
    "time",
    "qpos",
    "torso_height",
    "tilt",
    "com_margin",
    "phase",
    "reference_height",
)
MEMBER_ARRAYS = ("azimuth", "elevation", "residual_normalized", "inlier", "swapped", "weight")
# The run's own arrays (LearnedPose.arrays) that a loaded run keeps, beside the
# balance_* and views_* ones.
RUN_ARRAYS = (
    "keypoints_px",
    "image_index",
    "plausible",
    "normalized",
    "mirrored",
    "swapped",
    "features",
    "humanoid_keypoints_3d",
)


def to_document(result: LearnedPose) -> dict[str, Any]:
    """The ``pose.json`` document of a run (JSON-ready)."""
    clustering = None
    c = result.clustering
    if c is not None:
        clustering = {
            "converged": bool(c.converged),
            "threshold": float(c.threshold),
            "metric": getattr(c, "metric", "euclidean"),
            "reason": c.reason,
            # Which rule ended the hierarchy: "silhouette" (the paper's threshold),
            # "unimodal" (a split that was not significant), or why it did not converge.
            "stopping_rule": getattr(c, "stopping_rule", "silhouette"),
            "n_input": int(c.n_input),
            "final_size": len(c.indices),
            "levels": [
                {
                    "level": int(lv.level),
                    "kept_size": int(lv.kept_size),
                    "discarded_size": int(lv.discarded_size),
                    "kept_silhouette": float(lv.kept_silhouette),
                    "discarded_silhouette": float(lv.discarded_silhouette),
                    "silhouette_method": lv.silhouette_method,
                    **_level_scores(result, i),
                }
                for i, lv in enumerate(c.levels)
            ],
            "consensus": consensus_document(result),
            **_final_scores(result),
        }
    keypoints: dict[str, Any] = {}
    if result.pose_2d is not None:
        keypoints["approximate_2d"] = _tolist(result.pose_2d.keypoints)
        keypoints["median_2d"] = _tolist(result.pose_2d.median_keypoints)
    if result.pose_3d is not None:
        keypoints["lifted_3d"] = _tolist(result.pose_3d.keypoints)
    if result.pose_3d_approximate is not None:
        keypoints["lifted_3d_approximate"] = _tolist(result.pose_3d_approximate.keypoints)
    if "humanoid_keypoints_3d" in result.arrays:
        keypoints["humanoid_3d"] = _tolist(result.arrays["humanoid_keypoints_3d"])
    ik = result.ik
    return {
        "schema": SCHEMA,
        "schema_version": SCHEMA_VERSION,
        "package_version": __version__,
        "query": result.query,
        "source": result.source,
        "seed": result.seed,
        "threshold": result.threshold,
        "model": result.model,
        "converged": result.converged,
        "reason": result.reason,
        "upright": None if result.balance is None else bool(result.balance.upright),
        # upright / held / fell / collapsed / not held (humanoid_pose.physics.VERDICTS).
        "verdict": None if result.balance is None else verdict_of(result.balance)[0],
        "joint_targets": result.joint_targets,
        # Each target's joint range [rad], so the joint table needs no model.
        "joint_limits": None
        if result.joint_limits is None
        else {k: [float(lo), float(hi)] for k, (lo, hi) in result.joint_limits.items()},
        "qpos": _tolist(result.qpos),
        "keypoint_names": list(KEYPOINTS),
        "keypoints": keypoints,
        "lifting": _lifting_document(result),
        "ik": None
        if ik is None
        else {
            "converged": bool(ik.converged),
            "iterations": int(ik.iterations),
            "support": list(ik.support),
            "com_margin": float(ik.com_margin),
            "direction_error_deg": _tolist(np.degrees(ik.direction_error)),
        },
        "balance": None if result.balance is None else result.balance.to_dict(),
        "clustering": clustering,
        "counts": result.counts,
        "timings": {k: round(v, 4) for k, v in result.timings.items()},
        "provenance": result.images,
    }


def consensus_document(result: LearnedPose) -> dict[str, Any] | None:
    """pose.json's ``clustering.consensus``: what the consensus step made of the levels."""
    c = result.clustering
    if c is None:
        return None
    if isinstance(c, SavedClustering):  # A loaded run keeps its document.
        return None if c.consensus is None else dict(c.consensus)
    return {
        "size": len(c.indices),
        "hierarchy_size": len(c.clustering.indices),
        "selection": c.clustering.selection,
        "radius": jsonable(c.radius),
        "refinements": int(c.refinements),
        "silhouette": jsonable(c.consensus_silhouette),
        "swapped_labels": int(c.n_swapped),
        "swapped_labels_all": int(np.sum(c.swapped)),
        "mirrored": int(c.n_mirrored),
    }


def npz_arrays(result: LearnedPose) -> dict[str, np.ndarray]:
    """The arrays of ``pose.npz``."""
    arrays = dict(result.arrays)
    if result.qpos is not None:
        arrays["qpos"] = np.asarray(result.qpos)
    if result.pose_2d is not None:
        arrays["approximate_pose_2d"] = np.asarray(result.pose_2d.keypoints)
        arrays["median_pose_2d"] = np.asarray(result.pose_2d.median_keypoints)
    if result.level_poses is not None:
        arrays["level_poses_2d"] = np.asarray(result.level_poses)
    if result.pose_3d is not None:
        arrays["pose_3d"] = np.asarray(result.pose_3d.keypoints)
        members = result.pose_3d.members
        if members is not None:  # One entry per member of the final cluster.
            for name in MEMBER_ARRAYS:
                arrays[f"views_{name}"] = np.asarray(getattr(members, name))
    if result.pose_3d_approximate is not None:
        arrays["pose_3d_approximate"] = np.asarray(result.pose_3d_approximate.keypoints)
    c = result.clustering
    if c is not None:
        arrays["final_cluster"] = np.asarray(c.indices, dtype=np.int64)
        if not isinstance(c, SavedClustering):
            arrays["hierarchy_cluster"] = np.asarray(c.clustering.indices, dtype=np.int64)
        for lv in c.levels:
            if lv.kept_indices is not None:
                arrays[f"level_{lv.level}_kept"] = np.asarray(lv.kept_indices, dtype=np.int64)
    arrays.update(balance_arrays(result))
    return arrays


def balance_arrays(result: LearnedPose) -> dict[str, np.ndarray]:
    """The balance trajectory's arrays as ``balance_<name>`` (empty without one)."""
    traj = None if result.balance is None else result.balance.trajectory
    if traj is None:
        return {}
    return {
        f"balance_{n}": np.asarray(getattr(traj, n))
        for n in TRAJECTORY_ARRAYS
        if getattr(traj, n, None) is not None
    }


def _level_scores(result: LearnedPose, i: int) -> dict[str, float]:
    """Purity and recall of level ``i`` (0-based), where ground truth exists."""
    sc = result.scores
    if not sc:
        return {}
    return {"purity": float(sc["purity"][i]), "recall": float(sc["recall"][i])}


def _final_scores(result: LearnedPose) -> dict[str, Any]:
    sc = result.scores
    if not sc:
        return {}
    return {
        "purity": jsonable(sc["final_purity"]),
        "recall": jsonable(sc["final_recall"]),
        "n_target": int(sc["n_target"]),
    }


def _lifting_document(result: LearnedPose) -> dict[str, Any] | None:
    """pose.json's ``lifting``: which lift drove the humanoid, and both lifts."""
    pose_3d = result.pose_3d
    if pose_3d is None:
        return None

    def describe(pose: Pose3D | SavedPose3D) -> dict[str, Any]:
        out = {
            "method": pose.method,
            "reprojection_error": jsonable(pose.reprojection_error),
            "reprojection_error_normalized": jsonable(pose.reprojection_error_normalized),
            "candidates": len(pose.candidates or ()),
            "noise": jsonable(pose.noise),
            "ambiguity": pose.ambiguity,
            # Per keypoint: "views", "people" (the members' BlazePose depth) or
            # "prior"; null when not assessed (a single-view lift).
            "depth_source": (
                None if getattr(pose, "depth_source", None) is None else list(pose.depth_source)
            ),
        }
        members = pose.members
        if members is not None:
            out["members"] = {
                "count": len(members.inlier),
                "inliers": int(np.sum(members.inlier)),
                "swapped_labels": int(np.sum(members.swapped)),
            }
        return out

    approx = result.pose_3d_approximate
    views = pose_3d.method == "views"
    return {
        "used": "views" if views else "approximate",
        **describe(pose_3d),
        "views": describe(pose_3d) if views else None,
        "approximate": describe(approx) if approx is not None else None,
    }


def _tolist(x: Any) -> Any:
    if x is None:
        return None
    return np.asarray(x, dtype=float).round(6).tolist()
