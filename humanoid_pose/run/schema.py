"""pose.json and pose.npz: what a run folder holds, made from a run's result.

``pose.json`` is a versioned document (:data:`SCHEMA`, :data:`SCHEMA_VERSION`)
described once, by :class:`PoseDocument`: :func:`to_document` checks what it writes
against it and the loader (:mod:`humanoid_pose.run.load`) reads every version up to
this one through it; its JSON Schema ships as
``humanoid_pose/data/schemas/pose.schema.json`` (``humanoid-pose schema pose``).
``pose.npz`` holds the run's arrays under the names listed here.

Strict everywhere (no string read as a number, no NaN or infinity where a number is
meant: the writer writes NaN as null), unknown fields refused except in three open
records kept verbatim for the report: the balance report's figures beyond those read
back, a motion phase's, and an image's provenance (a source of one's own may add to
it). Sections added by later versions are optional, so older files still load.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Annotated, Any, Literal

import numpy as np
from pydantic import AfterValidator, BaseModel, ConfigDict, Field

from humanoid_pose import __version__
from humanoid_pose._json import jsonable
from humanoid_pose.robot.balance_report import VERDICTS, verdict_of
from humanoid_pose.run.records import RunResult, SavedClustering, SavedPose3D
from humanoid_pose.skeleton import KEYPOINTS

if TYPE_CHECKING:
    from humanoid_pose.lifting import Pose3D

__all__ = [
    "SCHEMA",
    "SCHEMA_VERSION",
    "PoseDocument",
    "balance_arrays",
    "consensus_document",
    "npz_arrays",
    "pose_json_schema",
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


# ---------------------------------------------------------------- the schema
_Finite = Annotated[float, Field(allow_inf_nan=False)]
_Count = Annotated[int, Field(ge=0)]
# humanoid_pose.lifting.DEPTH_SOURCES, spelled out: reading a run folder does not
# import the lifting (MuJoCo, mink).
DEPTH_SOURCES = ("views", "people", "prior")
_MAX_QPOS = 500  # Longest qpos a run may hold: a free joint and a few hundred joints.


def _rows(n: int, width: int, item: Any = _Finite) -> Any:
    """An (n, width) array as JSON: n lists of ``width`` numbers."""
    row = Annotated[list[item], Field(min_length=width, max_length=width)]
    return Annotated[list[row], Field(min_length=n, max_length=n)]


def _ordered(pair: list[float]) -> list[float]:
    if pair[0] > pair[1]:
        raise ValueError("must be [lower, upper] with lower <= upper")
    return pair


class _Section(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True, frozen=True)


class _Record(BaseModel):
    """An open record: the fields named here are checked, others kept as written."""

    model_config = ConfigDict(extra="allow", strict=True, frozen=True)


class LevelDoc(_Section):
    """One level of the hierarchical binary clustering (section 4)."""

    level: Annotated[int, Field(ge=1)]
    kept_size: _Count
    discarded_size: _Count
    kept_silhouette: _Finite
    discarded_silhouette: _Finite
    silhouette_method: str
    purity: _Finite | None = None  # Schema 4, a source that knows the postures.
    recall: _Finite | None = None


class ConsensusDoc(_Section):
    """What the consensus step made of the levels (schema 4)."""

    size: _Count
    hierarchy_size: _Count
    swapped_labels: _Count
    selection: str | None = None
    radius: _Finite | None = None
    refinements: _Count | None = None
    silhouette: _Finite | None = None
    swapped_labels_all: _Count | None = None
    mirrored: _Count | None = None
    # Taken out by the joint-angle check (consensus.joint_angles); absent before it.
    angle_outliers: _Count | None = None


class ClusteringDoc(_Section):
    converged: bool
    threshold: _Finite
    metric: str = "euclidean"
    reason: str
    stopping_rule: str = "silhouette"
    n_input: _Count
    final_size: _Count | None = None
    levels: list[LevelDoc]
    consensus: ConsensusDoc | None = None
    purity: _Finite | None = None
    recall: _Finite | None = None
    n_target: _Count = 0


class KeypointsDoc(_Section):
    """The poses of the run [px] and [m]."""

    approximate_2d: _rows(14, 2) | None = None
    median_2d: _rows(14, 2) | None = None
    lifted_3d: _rows(14, 3) | None = None
    lifted_3d_approximate: _rows(14, 3) | None = None
    humanoid_3d: _rows(14, 3, _Finite | None) | None = None


class MembersDoc(_Section):
    count: _Count
    inliers: _Count
    swapped_labels: _Count


class LiftDoc(_Section):
    """One lift: its method, errors and what decided its depth."""

    method: str
    reprojection_error: _Finite | None
    reprojection_error_normalized: _Finite | None = None
    candidates: _Count | None = None
    noise: _Finite | None = None
    ambiguity: str | None = None
    depth_source: (
        Annotated[list[Literal[DEPTH_SOURCES]], Field(min_length=14, max_length=14)] | None
    ) = None  # type: ignore[valid-type]
    members: MembersDoc | None = None


class LiftingDoc(LiftDoc):
    """Which lift drove the humanoid (``used``), and both lifts."""

    used: Literal["views", "approximate"] | None = None
    views: LiftDoc | None = None
    approximate: LiftDoc | None = None


class IKDoc(_Section):
    converged: bool
    iterations: _Count
    support: list[str]
    com_margin: _Finite
    direction_error_deg: Annotated[list[_Finite | None], Field(max_length=100)]


class PhaseDoc(_Record):
    name: str
    start: _Finite


class BalanceDoc(_Record):
    """The balance report: the fields read back typed, the rest kept for the report."""

    upright: bool
    fell_at: _Finite | None = None
    fell_phase: str | None = None
    phases: list[PhaseDoc] = []
    repaired: bool = False
    duration: _Finite | None = None
    model_path: str = ""
    verdict: Literal[VERDICTS + ("",)] | None = None  # type: ignore[valid-type]
    verdict_at: _Finite | None = None
    verdict_phase: str | None = None


class ProvenanceDoc(_Record):
    """Where an image came from: id, source, url, licence, attribution."""

    id: str | None = None
    source: str | None = None
    url: str | None = None
    licence: str | None = None
    attribution: str | None = None
    in_final_cluster: bool | None = None
    duplicate_of: str | None = None


class PoseDocument(_Section):
    """``pose.json`` (``humanoid-pose/learned-pose``, versions 1 to 4)."""

    schema_name: Literal["humanoid-pose/learned-pose"] = Field(alias="schema")
    schema_version: Annotated[int, Field(ge=1, le=SCHEMA_VERSION)]
    package_version: str | None = None
    query: str
    source: str
    seed: int
    threshold: _Finite
    model: str
    converged: bool
    reason: str
    upright: bool | None = None
    verdict: Literal[VERDICTS] | None = None  # type: ignore[valid-type]
    joint_targets: dict[str, _Finite] | None = None
    joint_limits: (
        dict[
            str,
            Annotated[list[_Finite], Field(min_length=2, max_length=2), AfterValidator(_ordered)],
        ]
        | None
    ) = None
    qpos: Annotated[list[_Finite], Field(min_length=7, max_length=_MAX_QPOS)] | None = None
    keypoint_names: list[str] | None = None
    keypoints: KeypointsDoc | None = None
    lifting: LiftingDoc | None = None
    ik: IKDoc | None = None
    balance: BalanceDoc | None = None
    clustering: ClusteringDoc | None = None
    counts: dict[str, _Count] | None = None
    timings: dict[str, _Finite] | None = None
    provenance: list[ProvenanceDoc] = []


def pose_json_schema() -> dict[str, Any]:
    """pose.json's JSON Schema (draft 2020-12), as shipped in
    ``humanoid_pose/data/schemas/pose.schema.json``."""
    return {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        **PoseDocument.model_json_schema(by_alias=True),
    }


def to_document(result: RunResult) -> dict[str, Any]:
    """The ``pose.json`` document of a run (JSON-ready), checked against
    :class:`PoseDocument` (a failure is a bug in the writer, raised as such)."""
    doc = jsonable(_document(result))
    PoseDocument.model_validate(doc)
    return doc


def _document(result: RunResult) -> dict[str, Any]:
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
        # upright / held / fell / collapsed / not held
        # (humanoid_pose.robot.balance_report.VERDICTS).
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


def consensus_document(result: RunResult) -> dict[str, Any] | None:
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
        "angle_outliers": int(c.angle_outliers),
    }


def npz_arrays(result: RunResult) -> dict[str, np.ndarray]:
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


def balance_arrays(result: RunResult) -> dict[str, np.ndarray]:
    """The balance trajectory's arrays as ``balance_<name>`` (empty without one)."""
    traj = None if result.balance is None else result.balance.trajectory
    if traj is None:
        return {}
    return {
        f"balance_{n}": np.asarray(getattr(traj, n))
        for n in TRAJECTORY_ARRAYS
        if getattr(traj, n, None) is not None
    }


def _level_scores(result: RunResult, i: int) -> dict[str, float]:
    """Purity and recall of level ``i`` (0-based), where ground truth exists."""
    sc = result.scores
    if not sc:
        return {}
    return {"purity": float(sc["purity"][i]), "recall": float(sc["recall"][i])}


def _final_scores(result: RunResult) -> dict[str, Any]:
    sc = result.scores
    if not sc:
        return {}
    return {
        "purity": jsonable(sc["final_purity"]),
        "recall": jsonable(sc["final_recall"]),
        "n_target": int(sc["n_target"]),
    }


def _lifting_document(result: RunResult) -> dict[str, Any] | None:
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
