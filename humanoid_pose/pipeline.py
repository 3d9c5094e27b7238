"""The whole job: keyword -> images -> 2D skeletons -> clustering -> 3D -> IK -> physics.

:func:`learn_pose` joins the stages; each stage lives in its own module and is
called here only through its public API. :class:`LearnedPose` keeps every
stage's result, and :meth:`LearnedPose.save` writes the run folder::

    pose.json     versioned schema: joint targets, keypoints, balance report, provenance
    pose.npz      the arrays: detected and normalized 2D poses, features, levels, 3D pose
    video.mp4     the humanoid moving into the pose and holding it (orbiting camera)
    still.png     one frame of the humanoid holding the pose
    report.html   self-contained report; its PNG figures sit in figures/
"""

from __future__ import annotations

import json
import logging
import os
import time
from collections.abc import Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from itertools import islice
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from humanoid_pose import __version__
from humanoid_pose._json import jsonable, write_json_atomic
from humanoid_pose.errors import HumanoidPoseError, InvalidKeypointsError, UnknownNameError

__all__ = [
    "SCHEMA",
    "SCHEMA_VERSION",
    "NoPoseFoundError",
    "LearnedPose",
    "learn_pose",
    "Retrieved",
    "retrieve_detections",
    "default_cache_dir",
    "render_saved_pose",
]

logger = logging.getLogger(__name__)

SCHEMA = "humanoid-pose/learned-pose"
# 3: the 3D pose lifted from all member views, beside the approximate pose's.
# 4: the consensus step (clustering.consensus, swapped labels) and, for the rendered
#    library, purity and recall per level (clustering.levels[].purity, .recall).
SCHEMA_VERSION = 4

_REPORT_THUMBS = 16  # Images per contact sheet (final cluster, discarded).
# The balance trajectory's arrays kept in pose.npz (as balance_<name>): the video and
# the balance figure of a reloaded run are drawn from them.
_TRAJECTORY_ARRAYS = (
    "time",
    "qpos",
    "torso_height",
    "tilt",
    "com_margin",
    "phase",
    "reference_height",
)
_MEMBER_ARRAYS = ("azimuth", "elevation", "residual_normalized", "inlier", "swapped", "weight")
_MIN_KEYPOINT_CONFIDENCE = 0.1  # BlazePose visibility below which a keypoint is missing.
# Silhouette distance of learn_pose: squared Euclidean reproduces the paper's
# convergence at 0.8 (see humanoid_pose.clustering's module docstring).
_SILHOUETTE_METRIC = "sqeuclidean"
# Expected 2D error of the approximate pose, as a fraction of the body height, told
# to the lifting: BlazePose error plus the blend of views makes it noisy, and a fit
# told 0 turns that noise into depth. On the rendered library (800 images) 0.02 gave
# PA-MPJPE warrior 84 -> 33 mm, standing 96 -> 24 mm, tree 159 -> 135 mm (measured
# with the Gaussian joint prior that preceded the Cauchy one).
_LIFT_NOISE = 0.02
LIFT_METHODS: tuple[str, ...] = ("views", "approximate", "default", "kinematic", "pmp", "blazepose")
"""What ``learn_pose(lift_method=...)`` accepts: the views' lift, or a single-view one."""


class NoPoseFoundError(HumanoidPoseError):
    """Nothing to cluster: no images, no person found, or fewer than 2 plausible poses."""

    exit_code = 3


def default_cache_dir() -> Path:
    """``$HUMANOID_POSE_CACHE``, else ``$XDG_CACHE_HOME/humanoid-pose``, else ``~/.cache/...``."""
    env = os.environ.get("HUMANOID_POSE_CACHE")
    if env:
        return Path(env)
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base) / "humanoid-pose"


@dataclass
class LearnedPose:
    """Everything one run learned, stage by stage.

    Attributes:
        query: The keywords.
        source: The image source spec.
        converged: Whether the clustering found a consistent cluster. When False,
            ``pose_3d``, ``ik``, ``joint_targets``, ``qpos`` and ``balance`` are None.
        reason: Why the clustering stopped, in words.
        joint_targets: Actuated joint name -> target angle in [rad].
        qpos: The humanoid's configuration (nq,) holding the pose.
        pose_2d: The approximate pose of the final cluster (normalized box units).
        level_poses: The approximate pose at every clustering level, (L, 14, 2).
        pose_3d: The 3D skeleton the humanoid was driven into: lifted from all the
            final cluster's views (``method == "views"``) or from the approximate pose.
        pose_3d_approximate: The single-view lift of the approximate pose (the
            paper's route), computed beside the views' lift for the report.
        ik: The IK result.
        clustering: The consensus step's result
            (:class:`~humanoid_pose.consensus.ConsensusResult`: the hierarchy's every
            level, the consensus set in ``indices``, each pose's mirror and label
            choices).
        balance: The physics report (``balance.upright`` is the verdict).
        images: Provenance of every retrieved image (id, source, url, licence,
            attribution), with whether it yielded a plausible pose in the final cluster.
        counts: Images retrieved, with a person, plausible poses, in the final cluster.
        timings: Wall time per stage in [s].
        arrays: Named arrays of the run (detected poses, features, ...), saved to pose.npz.
        scores: Where the source knows each image's posture (the rendered library):
            ``purity`` and ``recall`` per level, ``final_purity``, ``final_recall``
            and ``n_target`` (see :func:`humanoid_pose.consensus.purity_recall`);
            None otherwise. Computed after the clustering, which never sees them.
    """

    query: str
    source: str
    seed: int
    threshold: float
    model: str
    converged: bool
    reason: str
    joint_targets: dict[str, float] | None = None
    qpos: np.ndarray | None = None
    pose_2d: Any = None
    level_poses: np.ndarray | None = None
    pose_3d: Any = None
    pose_3d_approximate: Any = None
    ik: Any = None
    clustering: Any = None
    balance: Any = None
    images: list[dict[str, Any]] = field(default_factory=list)
    counts: dict[str, int] = field(default_factory=dict)
    timings: dict[str, float] = field(default_factory=dict)
    arrays: dict[str, np.ndarray] = field(default_factory=dict)
    records: list[Any] = field(default_factory=list, repr=False)
    scores: dict[str, Any] | None = None

    # ----------------------------------------------------------------- output
    def to_dict(self) -> dict[str, Any]:
        """The ``pose.json`` document (JSON-ready)."""
        clustering = None
        if self.clustering is not None:
            clustering = {
                "converged": bool(self.clustering.converged),
                "threshold": float(self.clustering.threshold),
                "metric": getattr(self.clustering, "metric", "euclidean"),
                "reason": self.clustering.reason,
                "n_input": int(self.clustering.n_input),
                "final_size": len(self.clustering.indices),
                "levels": [
                    {
                        "level": int(lv.level),
                        "kept_size": int(lv.kept_size),
                        "discarded_size": int(lv.discarded_size),
                        "kept_silhouette": float(lv.kept_silhouette),
                        "discarded_silhouette": float(lv.discarded_silhouette),
                        "silhouette_method": lv.silhouette_method,
                        **self._level_scores(i),
                    }
                    for i, lv in enumerate(self.clustering.levels)
                ],
                "consensus": self._consensus_dict(),
                **self._final_scores(),
            }
        keypoints: dict[str, Any] = {}
        if self.pose_2d is not None:
            keypoints["approximate_2d"] = _tolist(self.pose_2d.keypoints)
            keypoints["median_2d"] = _tolist(self.pose_2d.median_keypoints)
        if self.pose_3d is not None:
            keypoints["lifted_3d"] = _tolist(self.pose_3d.keypoints)
        if self.pose_3d_approximate is not None:
            keypoints["lifted_3d_approximate"] = _tolist(self.pose_3d_approximate.keypoints)
        if "humanoid_keypoints_3d" in self.arrays:
            keypoints["humanoid_3d"] = _tolist(self.arrays["humanoid_keypoints_3d"])
        balance = self.balance.to_dict() if self.balance is not None else None
        return {
            "schema": SCHEMA,
            "schema_version": SCHEMA_VERSION,
            "package_version": __version__,
            "query": self.query,
            "source": self.source,
            "seed": self.seed,
            "threshold": self.threshold,
            "model": self.model,
            "converged": self.converged,
            "reason": self.reason,
            "upright": None if self.balance is None else bool(self.balance.upright),
            "joint_targets": self.joint_targets,
            "qpos": _tolist(self.qpos),
            "keypoint_names": list(_keypoint_names()),
            "keypoints": keypoints,
            "lifting": self._lifting_dict(),
            "ik": None
            if self.ik is None
            else {
                "converged": bool(self.ik.converged),
                "iterations": int(self.ik.iterations),
                "support": list(self.ik.support),
                "com_margin": float(self.ik.com_margin),
                "direction_error_deg": _tolist(np.degrees(self.ik.direction_error)),
            },
            "balance": balance,
            "clustering": clustering,
            "counts": self.counts,
            "timings": {k: round(v, 4) for k, v in self.timings.items()},
            "provenance": self.images,
        }

    def _level_scores(self, i: int) -> dict[str, float]:
        """Purity and recall of level ``i`` (0-based), where ground truth exists."""
        sc = self.scores
        if not sc:
            return {}
        return {"purity": float(sc["purity"][i]), "recall": float(sc["recall"][i])}

    def _final_scores(self) -> dict[str, Any]:
        sc = self.scores
        if not sc:
            return {}
        return {
            "purity": jsonable(sc["final_purity"]),
            "recall": jsonable(sc["final_recall"]),
            "n_target": int(sc["n_target"]),
        }

    def _consensus_dict(self) -> dict[str, Any] | None:
        """pose.json's ``clustering.consensus``: what the consensus step made of the levels."""
        c = self.clustering
        if getattr(c, "clustering", None) is None:  # A loaded run keeps its document.
            return getattr(c, "consensus", None)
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

    def _lifting_dict(self) -> dict[str, Any] | None:
        """pose.json's ``lifting``: which lift drove the humanoid, and both lifts."""
        if self.pose_3d is None:
            return None

        def describe(pose: Any) -> dict[str, Any]:
            out = {
                "method": pose.method,
                "reprojection_error": jsonable(pose.reprojection_error),
                "reprojection_error_normalized": jsonable(
                    getattr(pose, "reprojection_error_normalized", None)
                ),
                "candidates": len(getattr(pose, "candidates", ()) or ()),
            }
            members = getattr(pose, "members", None)
            if members is not None:
                out["members"] = {
                    "count": len(members.inlier),
                    "inliers": int(np.sum(members.inlier)),
                    "swapped_labels": int(np.sum(members.swapped)),
                }
            return out

        approx = self.pose_3d_approximate
        return {
            "used": "views" if self.pose_3d.method == "views" else "approximate",
            **describe(self.pose_3d),
            "views": describe(self.pose_3d) if self.pose_3d.method == "views" else None,
            "approximate": describe(approx) if approx is not None else None,
        }

    def save(self, out_dir: str | Path, *, video: bool = True) -> dict[str, Path]:
        """Write the run folder (see the module docstring).

        Args:
            out_dir: Folder to write; created if needed. Existing files are replaced.
            video: Render ``video.mp4`` (needs an OpenGL backend).

        Returns:
            Name -> path of every file written.
        """
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        paths: dict[str, Path] = {}
        if self.converged and self.ik is not None:
            t0 = time.perf_counter()
            paths.update(self._render_outputs(out, video=video))
            self.timings["video" if video else "still"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        paths.update(self._write_contact_sheets(out))
        paths["report.html"] = self.write_report(out)
        self.timings["report"] = time.perf_counter() - t0
        np.savez_compressed(out / "pose.npz", **self._npz_arrays())
        paths["pose.npz"] = out / "pose.npz"
        write_json_atomic(out / "pose.json", self.to_dict())
        paths["pose.json"] = out / "pose.json"
        return paths

    def _npz_arrays(self) -> dict[str, np.ndarray]:
        arrays = dict(self.arrays)
        if self.qpos is not None:
            arrays["qpos"] = np.asarray(self.qpos)
        if self.pose_2d is not None:
            arrays["approximate_pose_2d"] = np.asarray(self.pose_2d.keypoints)
            arrays["median_pose_2d"] = np.asarray(self.pose_2d.median_keypoints)
        if self.level_poses is not None:
            arrays["level_poses_2d"] = np.asarray(self.level_poses)
        if self.pose_3d is not None:
            arrays["pose_3d"] = np.asarray(self.pose_3d.keypoints)
        if self.pose_3d_approximate is not None:
            arrays["pose_3d_approximate"] = np.asarray(self.pose_3d_approximate.keypoints)
        members = getattr(self.pose_3d, "members", None)
        if members is not None:  # One entry per member of the final cluster.
            for name in _MEMBER_ARRAYS:
                arrays[f"views_{name}"] = np.asarray(getattr(members, name))
        if self.clustering is not None:
            arrays["final_cluster"] = np.asarray(self.clustering.indices, dtype=np.int64)
            hierarchy = getattr(self.clustering, "clustering", None)
            if hierarchy is not None:
                arrays["hierarchy_cluster"] = np.asarray(hierarchy.indices, dtype=np.int64)
            for lv in self.clustering.levels:
                arrays[f"level_{lv.level}_kept"] = np.asarray(lv.kept_indices, dtype=np.int64)
        arrays.update(self._balance_arrays())
        return arrays

    def _balance_arrays(self) -> dict[str, np.ndarray]:
        """The balance trajectory's arrays as ``balance_<name>`` (empty without one)."""
        traj = getattr(self.balance, "trajectory", None) if self.balance is not None else None
        if traj is None:
            return {}
        return {
            f"balance_{n}": np.asarray(getattr(traj, n))
            for n in _TRAJECTORY_ARRAYS
            if getattr(traj, n, None) is not None
        }

    def _write_contact_sheets(self, out: Path) -> dict[str, Path]:
        """Thumbnails of final-cluster members (closest first) and of discarded poses.

        Needs the image records, so only a run in memory writes them; a loaded run
        keeps the sheets already in its folder.
        """
        from humanoid_pose import report

        a = self.arrays
        if not self.records or self.clustering is None or "plausible" not in a:
            return {}
        rows = np.flatnonzero(a["plausible"])  # plausible pose -> detection row
        members = self.pose_2d.ranking() if self.pose_2d is not None else self.clustering.indices
        final = set(np.asarray(self.clustering.indices).tolist())
        discarded = [i for i in range(len(rows)) if i not in final]
        paths = {}
        for name, chosen in (("final_cluster", members), ("discarded", discarded)):
            images, skeletons, labels = [], [], []
            for i in list(chosen)[:_REPORT_THUMBS]:
                det = rows[i]
                rec = self.records[int(a["image_index"][det])]
                try:
                    images.append(rec.load())
                except HumanoidPoseError as exc:  # Gone since estimation: leave it out.
                    logger.warning("report: cannot reload %s: %s", rec.id, exc)
                    continue
                skeletons.append(a["keypoints_px"][det])
                labels.append(rec.id.rsplit("/", 1)[-1])
            if images:
                path = out / "figures" / f"{name}_sheet.png"
                paths[path.name] = report.contact_sheet(images, skeletons, path, labels=labels)
        return paths

    def _render_outputs(self, out: Path, *, video: bool) -> dict[str, Path]:
        """The still and the video, both drawn from the balance check's trajectory:
        the picture is the motion the verdict describes, not a re-simulation."""
        from humanoid_pose import render
        from humanoid_pose.model import load_humanoid

        humanoid = load_humanoid(self.model)
        traj = getattr(self.balance, "trajectory", None) if self.balance is not None else None
        held = self.qpos if traj is None else np.asarray(traj.qpos)[-1]
        paths = {"still.png": out / "still.png"}
        render.render_still(humanoid, held, path=out / "still.png")
        if video and traj is not None:
            render.render_pose_video(traj, out / "video.mp4", humanoid=humanoid)
            paths["video.mp4"] = out / "video.mp4"
        return paths

    def write_report(self, out_dir: str | Path) -> Path:
        """Write ``report.html`` and its figures into ``out_dir``; returns the HTML path."""
        from humanoid_pose import lifting, report

        out = Path(out_dir)
        fig_dir = out / "figures"
        figures: list[report.Figure] = []
        a = {**self.arrays, **self._balance_arrays()}  # A run in memory has not saved them.
        if "features" in a and self.clustering is not None:
            kept = np.zeros(len(a["features"]), dtype=bool)
            kept[np.asarray(self.clustering.indices, dtype=int)] = True
            figures.append(
                report.Figure(
                    "Poses in feature space (Fig. 4)",
                    report.plot_pca(a["features"], kept, fig_dir / "pca.png"),
                    "First three principal components of the 28-value features of every "
                    "plausible pose; the final cluster in blue.",
                )
            )
        if self.clustering is not None and self.clustering.levels:
            lv = self.clustering.levels
            figures.append(
                report.Figure(
                    "Average silhouette per level (Fig. 10)",
                    report.plot_silhouettes(
                        [x.kept_silhouette for x in lv],
                        [x.discarded_silhouette for x in lv],
                        self.threshold,
                        fig_dir / "silhouettes.png",
                    ),
                    f"Selected and discarded clusters; the run stops at {self.threshold:g}.",
                )
            )
        if self.scores and len(self.scores["purity"]):
            sc = self.scores
            figures.append(
                report.Figure(
                    "Purity and recall per level",
                    report.plot_purity(
                        sc["purity"],
                        sc["recall"],
                        fig_dir / "purity.png",
                        final=(sc["final_purity"], sc["final_recall"]),
                    ),
                    "Share of each level's kept cluster that shows the queried posture "
                    "(purity) and share of the posture's plausible images it holds "
                    f"(recall, of {sc['n_target']}), from the rendered library's ground "
                    "truth, which the clustering never sees; last: the consensus set.",
                )
            )
        if self.level_poses is not None and len(self.level_poses):
            figures.append(
                report.Figure(
                    "Approximate pose at every level (Figs. 6-8)",
                    report.plot_level_poses(self.level_poses, fig_dir / "levels.png"),
                    "Per-part circular median orientation and median length, rebuilt from "
                    "the torso down.",
                )
            )
        for name in ("final_cluster", "discarded"):
            sheet = out / f"figures/{name}_sheet.png"
            if sheet.exists():
                figures.append(
                    report.Figure(
                        "Images in the final cluster"
                        if name == "final_cluster"
                        else "Discarded images",
                        sheet,
                        "Detected skeletons drawn on each image.",
                    )
                )
        if self.pose_3d is not None:
            approx = self.pose_3d_approximate
            views = self.pose_3d.method == "views"
            compare = None
            if views and approx is not None:
                compare = lifting.procrustes_align(approx.keypoints, self.pose_3d.keypoints)
            caption = (
                "Lifted from every photo of the final cluster, each with its own camera "
                "(solid), beside the single-view lift of the approximate pose (dashed, "
                "aligned by a similarity)."
                if compare is not None
                else f"Lifted from the approximate pose with method {self.pose_3d.method!r}."
            )
            figures.append(
                report.Figure(
                    "3D skeleton (Fig. 9)",
                    report.plot_views_3d(
                        self.pose_3d.keypoints,
                        fig_dir / "skeleton_3d.png",
                        compare=compare,
                        labels=("all views", "approximate pose"),
                    ),
                    caption,
                )
            )
            members = getattr(self.pose_3d, "members", None)
            if views and members is not None:
                n_in = int(np.sum(members.inlier))
                figures.append(
                    report.Figure(
                        "Where each photo of the cluster was taken from",
                        report.plot_member_views(
                            members.azimuth,
                            members.elevation,
                            members.inlier,
                            fig_dir / "member_views.png",
                            swapped=members.swapped,
                        ),
                        f"Camera of each member as the 3D pose explains it: {n_in} of "
                        f"{len(members.inlier)} inliers, {int(np.sum(members.swapped))} "
                        "with left/right labels swapped back.",
                    )
                )
        if (out / "still.png").exists():
            figures.append(report.Figure("The humanoid holding the pose", out / "still.png"))
        if "balance_time" in a:
            b = self.balance
            phases = [(p["name"], float(p["start"])) for p in (getattr(b, "phases", None) or ())]
            floor = a.get("balance_reference_height")
            figures.append(
                report.Figure(
                    "Balance in physics, from standing into the pose and held",
                    report.plot_balance(
                        a["balance_time"],
                        a["balance_torso_height"],
                        a["balance_tilt"],
                        a["balance_com_margin"],
                        fig_dir / "balance.png",
                        height_floor=None if floor is None else 0.85 * np.asarray(floor),
                        tilt_limit_deg=20.0,
                        phases=phases,
                        fell_at=getattr(b, "fell_at", None),
                    ),
                    "Torso height (dotted: 85 % of the planned height, the fall line), tilt "
                    "from the planned torso direction and centre-of-mass margin to the "
                    "support polygon, over the one simulation the video shows; grey lines "
                    "start the phases.",
                )
            )
        verdict = "no balance check"
        if self.balance is not None:
            b = self.balance
            verdict = "upright" if b.upright else f"fell at {b.fell_at:.2f} s ({b.fell_phase})"
        summary: dict[str, object] = {
            "query": self.query,
            "source": self.source,
            "converged": self.converged,
            "reason": self.reason,
            **{f"images {k}": v for k, v in self.counts.items()},
            "levels": 0 if self.clustering is None else len(self.clustering.levels),
            **(
                {"consensus": _consensus_row(c)}
                if self.clustering is not None and (c := self._consensus_dict())
                else {}
            ),
            **({"purity / recall": _scores_row(self.scores)} if self.scores else {}),
            "lifted": "no 3D pose" if self.pose_3d is None else self._lifted_row(),
            "balance": verdict,
        }
        summary.update({f"time {k} [s]": f"{v:.2f}" for k, v in self.timings.items()})
        content = report.ReportContent(
            title=f"humanoid-pose: {self.query!r}",
            summary=summary,
            figures=figures,
            attributions=[img for img in self.images if img.get("in_final_cluster")] or self.images,
        )
        return report.write_report(content, out / "report.html")

    def _lifted_row(self) -> str:
        """How the 3D pose was lifted, in words (summary table and report)."""
        members = getattr(self.pose_3d, "members", None)
        if self.pose_3d.method == "views" and members is not None:
            n = len(members.inlier)
            return (
                f"from {n} views ({int(np.sum(members.inlier))} inliers, "
                f"{int(np.sum(members.swapped))} labels swapped back)"
            )
        return f"from the approximate pose ({self.pose_3d.method})"

    def summary_table(self, paths: Mapping[str, Path] | None = None) -> str:
        """A plain-text summary: counts, levels, silhouette, balance verdict, outputs."""
        rows = [("query", self.query), ("source", self.source)]
        rows += [(f"images {k}", str(v)) for k, v in self.counts.items()]
        if self.clustering is not None and self.clustering.levels:
            last = self.clustering.levels[-1]
            rows.append(("clustering levels", str(len(self.clustering.levels))))
            rows.append(("final silhouette", f"{last.kept_silhouette:.3f}"))
        consensus = self._consensus_dict() if self.clustering is not None else None
        if consensus:
            rows.append(("consensus", _consensus_row(consensus)))
        if self.scores:
            rows.append(("purity / recall", _scores_row(self.scores)))
        rows.append(("converged", f"{self.converged} ({self.reason})"))
        if self.pose_3d is not None:
            rows.append(("lifted", self._lifted_row()))
        if self.balance is not None:
            b = self.balance
            fell = f"FELL at {b.fell_at:.2f} s ({b.fell_phase})" if b.fell_at is not None else ""
            rows.append(("balance", "upright" if b.upright else fell or "FELL"))
            phases = getattr(b, "phases", None) or ()
            if phases:  # The motion the video shows, from standing.
                motion = ", ".join(f"{p['name']} {float(p['start']):.1f} s" for p in phases)
                rows.append(("motion", motion + (" (repaired)" if b.repaired else "")))
        rows += [(f"time {k}", f"{v:.2f} s") for k, v in self.timings.items()]
        for name, path in (paths or {}).items():
            rows.append((name, str(path)))
        width = max(len(k) for k, _ in rows)
        return "\n".join(f"{k:<{width}}  {v}" for k, v in rows)

    @classmethod
    def load(cls, run_dir: str | Path) -> LearnedPose:
        """Read a run folder written by :meth:`save`.

        The stage results come back as plain records (attribute access like the
        originals): enough to re-render, rebuild the report or read the targets.

        Raises:
            FileNotFoundError: When ``pose.json`` is missing.
            HumanoidPoseError: When the schema is unknown or newer than this package's.
        """
        run = Path(run_dir)
        doc = json.loads((run / "pose.json").read_text(encoding="utf-8"))
        if doc.get("schema") != SCHEMA or int(doc.get("schema_version", 0)) > SCHEMA_VERSION:
            raise HumanoidPoseError(
                f"{run / 'pose.json'} has schema {doc.get('schema')!r} version "
                f"{doc.get('schema_version')!r}; this package reads {SCHEMA!r} up to "
                f"version {SCHEMA_VERSION}."
            )
        arrays: dict[str, np.ndarray] = {}
        if (run / "pose.npz").exists():
            with np.load(run / "pose.npz") as npz:
                arrays = {k: npz[k] for k in npz.files}
        return _from_document(doc, arrays)


# ---------------------------------------------------------------------- loading
class _Record:
    """Attribute access over a loaded JSON mapping (a stand-in for a stage result)."""

    def __init__(self, **kwargs: Any) -> None:
        self.__dict__.update(kwargs)

    def to_dict(self) -> dict[str, Any]:
        return dict(self.__dict__.get("_document", {}))


def _from_document(doc: Mapping[str, Any], arrays: dict[str, np.ndarray]) -> LearnedPose:
    clustering = None
    if doc.get("clustering"):
        c = doc["clustering"]
        levels = tuple(
            _Record(kept_indices=arrays.get(f"level_{lv['level']}_kept"), **lv)
            for lv in c["levels"]
        )
        clustering = _Record(
            converged=c["converged"],
            threshold=c["threshold"],
            metric=c.get("metric", "euclidean"),
            reason=c["reason"],
            n_input=c["n_input"],
            indices=arrays.get("final_cluster", np.zeros(0, dtype=np.int64)),
            levels=levels,
            consensus=c.get("consensus"),  # Schema 4; None before.
        )
    kp = doc.get("keypoints", {})
    pose_2d = None
    if "approximate_2d" in kp:
        pose_2d = _Record(
            keypoints=np.asarray(kp["approximate_2d"]),
            median_keypoints=np.asarray(kp.get("median_2d", kp["approximate_2d"])),
        )
    pose_3d = pose_3d_approximate = None
    lifting_doc = doc.get("lifting") or {}
    if "lifted_3d" in kp and lifting_doc:
        members = None
        if all(f"views_{n}" in arrays for n in _MEMBER_ARRAYS):
            members = _Record(**{n: arrays[f"views_{n}"] for n in _MEMBER_ARRAYS})
        pose_3d = _Record(
            keypoints=np.asarray(kp["lifted_3d"]),
            method=lifting_doc["method"],
            reprojection_error=lifting_doc["reprojection_error"],
            candidates=(),
            members=members,
        )
    if "lifted_3d_approximate" in kp and lifting_doc.get("approximate"):
        pose_3d_approximate = _Record(
            keypoints=np.asarray(kp["lifted_3d_approximate"]),
            method=lifting_doc["approximate"]["method"],
            reprojection_error=lifting_doc["approximate"]["reprojection_error"],
            candidates=(),
        )
    ik = None
    if doc.get("ik"):
        i = doc["ik"]
        ik = _Record(
            qpos=np.asarray(doc["qpos"]),
            joint_targets=dict(doc["joint_targets"]),
            support=tuple(i["support"]),
            com_margin=i["com_margin"],
            iterations=i["iterations"],
            converged=i["converged"],
            direction_error=np.radians(np.asarray(i["direction_error_deg"])),
        )
    balance = None
    if doc.get("balance"):
        balance = _Record(_document=doc["balance"], **doc["balance"])
        if "balance_time" in arrays:
            a = arrays
            phases = doc["balance"].get("phases") or []
            balance.trajectory = _Record(
                **{n: arrays[f"balance_{n}"] for n in _TRAJECTORY_ARRAYS if f"balance_{n}" in a},
                phase_names=tuple(p["name"] for p in phases),
                phase_starts=np.array([p["start"] for p in phases], dtype=float),
                model_name=doc["model"],
                model_path=doc["balance"].get("model_path", ""),
            )
    scores = None
    c = doc.get("clustering") or {}
    if "purity" in c:  # Schema 4, a run whose source knew the postures.
        scores = {
            "purity": np.array([lv.get("purity", np.nan) for lv in c["levels"]], dtype=float),
            "recall": np.array([lv.get("recall", np.nan) for lv in c["levels"]], dtype=float),
            "final_purity": np.nan if c["purity"] is None else float(c["purity"]),
            "final_recall": np.nan if c["recall"] is None else float(c["recall"]),
            "n_target": int(c.get("n_target", 0)),
        }
    return LearnedPose(
        query=doc["query"],
        source=doc["source"],
        seed=int(doc["seed"]),
        threshold=float(doc["threshold"]),
        model=doc["model"],
        converged=bool(doc["converged"]),
        reason=doc["reason"],
        joint_targets=doc.get("joint_targets"),
        qpos=None if doc.get("qpos") is None else np.asarray(doc["qpos"]),
        pose_2d=pose_2d,
        level_poses=arrays.get("level_poses_2d"),
        pose_3d=pose_3d,
        pose_3d_approximate=pose_3d_approximate,
        ik=ik,
        clustering=clustering,
        balance=balance,
        scores=scores,
        images=list(doc.get("provenance", [])),
        counts=dict(doc.get("counts", {})),
        timings=dict(doc.get("timings", {})),
        arrays={
            k: v
            for k, v in arrays.items()
            if k
            in (
                "keypoints_px",
                "image_index",
                "plausible",
                "normalized",
                "mirrored",
                "swapped",
                "features",
                "humanoid_keypoints_3d",
            )
            or k.startswith(("balance_", "views_"))
        },
    )


# ------------------------------------------------------------------- utilities
def _consensus_row(c: Mapping[str, Any]) -> str:
    """The consensus step in words (summary table and report)."""
    return (
        f"{c['size']} poses (hierarchy {c['hierarchy_size']}; radius {c['radius']:.3f}, "
        f"{c['refinements']} rounds), {c['swapped_labels']} labels swapped back, "
        f"silhouette {c['silhouette']:.3f}"
        if c.get("radius") is not None
        else f"{c['size']} poses (not refined), {c['swapped_labels']} labels swapped back"
    )


def _scores_row(sc: Mapping[str, Any]) -> str:
    """Purity / recall per level, then of the final cluster."""
    levels = ", ".join(f"{p:.2f}/{r:.2f}" for p, r in zip(sc["purity"], sc["recall"]))
    return (
        f"final {sc['final_purity']:.3f} / {sc['final_recall']:.3f} "
        f"(levels {levels or '-'}; {sc['n_target']} posture images)"
    )


def _ground_truth_target(records: Sequence[Any], record_ids: Sequence[Any]) -> np.ndarray | None:
    """(n,) True where a detection's image shows the queried posture, when the source
    knows (the rendered library's ``ground_truth.group == "strong"``); else None."""
    by_id = {r.id: r for r in records}
    target = []
    for rid in record_ids:
        rec = by_id.get(str(rid))
        truth = None if rec is None else rec.metadata.get("ground_truth")
        if not isinstance(truth, Mapping) or "group" not in truth:
            return None
        target.append(truth["group"] == "strong")
    return np.asarray(target, dtype=bool)


def _keypoint_names() -> Sequence[str]:
    from humanoid_pose.skeleton import KEYPOINTS

    return KEYPOINTS


def _tolist(x: Any) -> Any:
    if x is None:
        return None
    return np.asarray(x, dtype=float).round(6).tolist()


@contextmanager
def _timed(timings: dict[str, float], stage: str):
    t0 = time.perf_counter()
    try:
        yield
    finally:
        timings[stage] = timings.get(stage, 0.0) + time.perf_counter() - t0
        logger.info("stage %s: %.2f s", stage, timings[stage])


# --------------------------------------------------------------------- the job
def _make_source(source: str, seed: int, cache_dir: Path):
    from humanoid_pose.sources import get_source

    kind = source.partition(":")[0]
    if kind == "library":
        return get_source(source, seed=seed)
    if kind in ("openverse", "wikimedia"):
        return get_source(source, cache_dir=cache_dir / "web")
    return get_source(source)


def _estimator_factory():
    import functools

    from humanoid_pose.estimation import BlazePoseEstimator

    # BlazePose's visibility is low for self-occluded wrists and ankles whose
    # positions are still usable (on library renders: median error 5-6 % of the
    # body height at visibility 0.1-0.5 against 17 % below 0.1), and a keypoint
    # made NaN rejects the whole pose in the plausibility filter.
    return functools.partial(BlazePoseEstimator, min_keypoint_confidence=_MIN_KEYPOINT_CONFIDENCE)


class Retrieved(NamedTuple):
    """What :func:`retrieve_detections` found: the images and their detected people."""

    records: list[Any]
    """The image records, in the source's order."""
    detections: Any
    """:class:`~humanoid_pose.posedb.PoseArrays` of this estimator for those records."""
    summary: Any
    """The :class:`~humanoid_pose.extraction.ExtractionSummary` of the estimation."""


def retrieve_detections(
    query: str,
    source: str = "library",
    n_images: int = 300,
    *,
    seed: int = 0,
    cache_dir: str | Path | None = None,
    workers: int | None = None,
    progress: bool = True,
    timings: dict[str, float] | None = None,
) -> Retrieved:
    """The first stages of :func:`learn_pose`: search the images, estimate their poses.

    Estimates are kept in the pose database under ``cache_dir``, so a second call
    estimates nothing.

    Args:
        query: Posture keywords.
        source: Image source spec (see :func:`learn_pose`).
        n_images: Images to retrieve.
        seed: Seed of the rendered library.
        cache_dir: Pose database and downloads (default :func:`default_cache_dir`).
        workers: Estimator processes (None: every core; 0: in this process).
        progress: Show progress bars.
        timings: Where to add the wall time of ``search`` and ``estimation`` [s].

    Returns:
        A :class:`Retrieved`.

    Raises:
        NoPoseFoundError: When the source returns no images.
    """
    from humanoid_pose.extraction import ANNOTATION_ESTIMATOR, DETECTIONS_KEY, extract_poses
    from humanoid_pose.posedb import PoseDatabase

    timings = {} if timings is None else timings
    cache = Path(cache_dir) if cache_dir is not None else default_cache_dir()
    cache.mkdir(parents=True, exist_ok=True)
    src = _make_source(source, seed, cache)
    with _timed(timings, "search"):
        records = list(islice(src.search(query, n_images), n_images))
    if not records:
        raise NoPoseFoundError(f"The source {source!r} returned no images for {query!r}.")

    db = PoseDatabase(cache / "poses.sqlite")
    try:
        with _timed(timings, "estimation"):
            summary = extract_poses(
                records, _estimator_factory(), db, workers=workers, progress=progress, tag=query
            )
        ids = [r.id for r in records]
        # Only this estimator's results: the database also keeps other estimators'
        # (and older versions') answers for the same images.
        annotated = all(r.metadata.get(DETECTIONS_KEY) is not None for r in records)
        detections = db.query(
            estimator=ANNOTATION_ESTIMATOR if annotated else summary.estimator,
            version=None if annotated else summary.version,
            source=records[0].source if len({r.source for r in records}) == 1 else None,
            record_ids=ids,
        )
    finally:
        db.close()
    logger.info("extraction: %s", summary)
    return Retrieved(records, detections, summary)


def learn_pose(
    query: str,
    source: str = "library",
    n_images: int = 300,
    model: str | Path | None = None,
    threshold: float = 0.8,
    seed: int = 0,
    cache_dir: str | Path | None = None,
    workers: int | None = None,
    progress: bool = True,
    *,
    sigma: float | None = None,
    lift_method: str = "views",
    balance_duration: float = 5.0,
    silhouette_metric: str = _SILHOUETTE_METRIC,
    mirror_invariant: bool = True,
    lift_noise: float = _LIFT_NOISE,
) -> LearnedPose:
    """Learn the pose a keyword names, end to end.

    keyword -> images (``source``) -> 2D skeletons (BlazePose, cached in a pose
    database) -> plausibility filter -> consensus (mirror alignment, left/right
    labels, hierarchical binary clustering, consensus set:
    :func:`humanoid_pose.consensus.find_consensus`) -> approximate pose -> 3D
    skeleton -> mink IK -> physics balance check.

    Worker processes are spawned for the estimator: call this from under
    ``if __name__ == "__main__":`` in a script.

    Args:
        query: Posture keywords, e.g. ``"tree pose"``.
        source: ``"library"`` (rendered offline, the default), ``"folder:PATH"``,
            ``"coco:PATH"``, ``"openverse"`` or ``"wikimedia"``.
        n_images: Images to retrieve.
        model: MJCF humanoid to drive: None or ``"humanoid"`` for
            ``models/humanoid.xml``, ``"dm_suite"``, ``"cmu"`` or a path.
        threshold: Silhouette threshold that ends the clustering (the paper: 0.8).
        seed: Seed of the rendered library and of k-means.
        cache_dir: Pose database and downloads (default :func:`default_cache_dir`).
        workers: Estimator processes (None: every core; 0: in this process).
        progress: Show progress bars.
        sigma: Plausibility threshold in normalized box units (default
            :data:`~humanoid_pose.skeleton.DEFAULT_SIGMA`).
        lift_method: ``"views"`` (default): one 3D pose fitted to every member of
            the final cluster, each with its own camera
            (:func:`humanoid_pose.lifting.lift_views`); ``"approximate"``: the
            paper's single-view lift of the approximate pose; or a single-view
            method of :func:`humanoid_pose.lifting.lift` (``"kinematic"``,
            ``"pmp"``, ``"blazepose"``) for that lift. The approximate pose's lift is
            computed either way, for the report.
        lift_noise: Expected 2D error of the approximate pose (and of each member)
            as a fraction of the body height, passed to the lifts as ``noise``.
        balance_duration: How long the physics check holds the pose after moving
            into it from standing [s].
        silhouette_metric: ``"sqeuclidean"`` (default) or ``"euclidean"`` (equation 3
            read literally); see :mod:`humanoid_pose.clustering` for why.
        mirror_invariant: Bring every pose to the majority's handedness before
            clustering (:func:`~humanoid_pose.clustering.align_mirror_images`), so
            a tree pose on the left leg and one on the right count as one posture.

    Returns:
        The :class:`LearnedPose`. When the clustering finds no consistent cluster
        (the paper's "sitting" case), ``converged`` is False, ``reason`` says why,
        and there is no 3D pose, IK or balance report.

    Raises:
        UnknownNameError: For an unknown source, keyword (rendered library) or model.
        NoPoseFoundError: No images, nobody detected, or fewer than 2 plausible poses.
        SourceError: When the source fails (network, unreadable folder).
    """
    from humanoid_pose import lifting, physics, retarget
    from humanoid_pose.consensus import find_consensus, purity_recall
    from humanoid_pose.model import load_humanoid
    from humanoid_pose.skeleton import DEFAULT_SIGMA, is_plausible

    if not isinstance(query, str) or not query.strip():
        raise ValueError(f"query must be a non-empty string. Got {query!r}.")
    if n_images < 1:
        raise ValueError(f"n_images must be at least 1. Got {n_images}.")
    if lift_method not in LIFT_METHODS:
        raise UnknownNameError("lifting method", lift_method, LIFT_METHODS)
    sigma = DEFAULT_SIGMA if sigma is None else sigma
    cache = Path(cache_dir) if cache_dir is not None else default_cache_dir()
    cache.mkdir(parents=True, exist_ok=True)
    timings: dict[str, float] = {}

    humanoid = load_humanoid(model)  # Fail early on a bad model, before any estimation.
    records, detections, summary = retrieve_detections(
        query, source, n_images, seed=seed, cache_dir=cache, workers=workers,
        progress=progress, timings=timings,
    )  # fmt: skip
    ids = [r.id for r in records]

    with _timed(timings, "filter"):
        kp_px = detections.keypoints
        plausible = is_plausible(kp_px, sigma) if len(kp_px) else np.zeros(0, dtype=bool)
        n_plausible = int(plausible.sum())
    counts = {
        "retrieved": len(records),
        "with_person": int(summary.with_person),
        "skipped": int(summary.skipped),
        "detections": int(len(kp_px)),
        "plausible": n_plausible,
    }
    if n_plausible < 2:
        raise NoPoseFoundError(
            f"Only {n_plausible} plausible pose(s) among {len(records)} images for {query!r} "
            f"({summary}); at least 2 are needed to cluster."
        )
    with _timed(timings, "clustering"):
        clustering = find_consensus(
            kp_px[plausible],
            threshold=threshold,
            metric=silhouette_metric,
            mirror_invariant=mirror_invariant,
            random_state=seed,
        )
        normalized = clustering.keypoints
        level_poses = np.array([p.keypoints for p in clustering.level_poses]).reshape(-1, 14, 2)
        pose_2d = clustering.approximate_pose
    counts["final_cluster"] = len(clustering.indices)
    # Evaluation only, after the clustering: the library knows each image's posture.
    target = _ground_truth_target(records, detections.record_ids[plausible])
    scores = None if target is None else purity_recall(clustering, target)._asdict()

    # Provenance: every retrieved image, flagged when one of its poses is in the final cluster.
    plausible_rows = np.flatnonzero(plausible)
    final_rows = set(plausible_rows[clustering.indices].tolist())
    in_final = {str(detections.record_ids[i]) for i in final_rows}
    images = []
    for r in records:
        entry = r.provenance()
        entry["in_final_cluster"] = r.id in in_final
        images.append(entry)

    position = {rid: i for i, rid in enumerate(ids)}
    arrays = {
        "keypoints_px": kp_px,
        "image_index": np.array(
            [position.get(str(x), -1) for x in detections.record_ids], dtype=np.int64
        ),
        "plausible": plausible,
        "normalized": normalized,
        "mirrored": np.asarray(clustering.mirrored),
        "swapped": np.asarray(clustering.swapped),
        "features": np.asarray(clustering.features),
    }
    result = LearnedPose(
        query=query,
        source=source,
        seed=seed,
        threshold=threshold,
        model=str(model) if model is not None else "humanoid",
        converged=bool(clustering.converged),
        reason=clustering.reason,
        pose_2d=pose_2d,
        level_poses=level_poses,
        clustering=clustering,
        images=images,
        counts=counts,
        timings=timings,
        arrays=arrays,
        records=records,
        scores=scores,
    )
    if not clustering.converged:
        return result

    with _timed(timings, "lifting"):
        world = detections.world_keypoints[plausible][clustering.indices]
        world = world if np.isfinite(world).all(axis=(1, 2)).any() else None
        single = "default" if lift_method in ("views", "approximate") else lift_method
        approximate_3d = lifting.lift(
            pose_2d.keypoints,
            method=single,
            world_keypoints=world,
            humanoid=humanoid,
            noise=lift_noise,
        )
        pose_3d = approximate_3d
        if lift_method == "views":
            # The members are phone photos seen from a few metres: their lenses (a
            # typical focal length, the image centre) carried into the box units.
            rows = clustering.indices
            sizes = np.asarray(detections.image_sizes[plausible][rows], dtype=float)
            lens = {}
            if len(rows) and (sizes > 0).all():
                focal, principal = lifting.box_lenses(
                    kp_px[plausible][rows],
                    sizes,
                    lifting.TYPICAL_FOCAL_RATIO * sizes.max(axis=1),
                    clustering.mirrored[rows],
                )
                lens = {"focal_length": focal, "principal_point": principal}
            try:
                pose_3d = lifting.lift_views(
                    clustering.member_keypoints,
                    noise=lift_noise,
                    humanoid=humanoid,
                    initial=approximate_3d.keypoints,
                    **lens,
                )
            except InvalidKeypointsError as err:  # Fewer than 2 usable members.
                logger.warning(
                    "lifting from the views failed (%s); using the approximate pose", err
                )
    result.pose_3d_approximate = approximate_3d
    with _timed(timings, "ik"):
        ik = retarget.solve_ik(pose_3d.keypoints, humanoid)
    with _timed(timings, "physics"):
        balance = physics.check_balance(ik, humanoid, duration=balance_duration)
    final_ik = balance.ik  # The repaired IK when the balance check had to repair it.
    result.pose_3d = pose_3d
    result.ik = final_ik
    result.joint_targets = dict(final_ik.joint_targets)
    result.qpos = np.asarray(final_ik.qpos)
    result.balance = balance
    result.arrays["humanoid_keypoints_3d"] = np.asarray(final_ik.keypoints)
    return result


def render_saved_pose(
    pose_json: str | Path, out: str | Path, *, model: str | Path | None = None
) -> Path:
    """Re-render a saved pose, optionally on another humanoid.

    On the run's own humanoid the saved balance trajectory is drawn again (the
    same arrays as the run's video). On another humanoid the saved 3D keypoints
    of the humanoid holding the pose are retargeted onto ``model`` (mink IK),
    and that humanoid's own balance check (from standing, into the pose, held)
    is drawn; a fall is logged and shown, not hidden.

    Args:
        pose_json: A run's ``pose.json`` (or its folder).
        out: ``.mp4`` for a video, ``.png`` for a still.
        model: Humanoid to drive (default: the one the run used).

    Returns:
        The path written.

    Raises:
        HumanoidPoseError: When the run learned no pose, or ``out`` has another suffix.
    """
    from humanoid_pose import physics, render, retarget
    from humanoid_pose.model import load_humanoid

    pose_json = Path(pose_json)
    run_dir = pose_json if pose_json.is_dir() else pose_json.parent
    learned = LearnedPose.load(run_dir)
    out = Path(out)
    if out.suffix.lower() not in (".mp4", ".png"):
        raise HumanoidPoseError(f"--out must end in .mp4 or .png. Got {out.name!r}.")
    keypoints = learned.arrays.get("humanoid_keypoints_3d")
    if keypoints is None and learned.pose_3d is not None:
        keypoints = learned.pose_3d.keypoints
    if keypoints is None:
        raise HumanoidPoseError(f"{run_dir} holds no learned pose to render ({learned.reason}).")
    same_model = model is None or str(model) == learned.model
    humanoid = load_humanoid(model if model is not None else learned.model)
    out.parent.mkdir(parents=True, exist_ok=True)
    saved = getattr(learned.balance, "trajectory", None) if learned.balance is not None else None
    if same_model and saved is not None and getattr(saved, "qpos", None) is not None:
        # The run's own simulation, drawn again: the same arrays as its video.
        if out.suffix.lower() == ".png":
            render.render_still(humanoid, np.asarray(saved.qpos)[-1], path=out)
        else:
            render.render_pose_video(saved, out, humanoid=humanoid)
        return out
    support = learned.ik.support if learned.ik is not None else None
    ik = retarget.solve_ik(keypoints, humanoid, support=support or None)
    balance = physics.check_balance(ik, humanoid)
    if not balance.upright:
        logger.warning(
            "%s on %s fell at %.2f s (%s); the video shows the fall.",
            learned.query,
            humanoid.name,
            balance.fell_at,
            balance.fell_phase,
        )
    if out.suffix.lower() == ".png":
        render.render_still(humanoid, balance.trajectory.qpos[-1], path=out)
        return out
    render.render_pose_video(balance.trajectory, out, humanoid=humanoid)
    return out
