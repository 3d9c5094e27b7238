"""The report of one run: which figures of :mod:`humanoid_pose.run.html` it draws, from
which of the run's results, and the summary table the console prints.

:func:`write_run_report` writes ``report.html`` and ``figures/*.png`` into a run
folder; :func:`summary_table` is the plain-text summary of ``humanoid-pose learn``.
A loaded run (its results the records of :mod:`humanoid_pose.run.records`) draws the
same report as the run in memory that saved it, less the contact sheets, which
need the images: those and the still are embedded only as regular PNG files
(:func:`humanoid_pose.run.html.write_report` refuses links). Just over 300 lines:
the report of one run and its console summary share their rows.
"""

from __future__ import annotations

import logging
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from humanoid_pose._files import real_directory
from humanoid_pose.errors import HumanoidPoseError
from humanoid_pose.pictures.figures import (
    contact_sheet,
    plot_balance,
    plot_level_poses,
    plot_member_views,
    plot_pca,
    plot_purity,
    plot_silhouettes,
    plot_views_3d,
)
from humanoid_pose.robot.balance_report import (
    CONTACT_KEPT,
    MAX_CONTACT_SLIP,
    verdict_of,
    verdict_short,
)
from humanoid_pose.robot.pose_repair import MAX_REPAIR_DISTANCE
from humanoid_pose.run import html as report
from humanoid_pose.run.joint_table import joint_rows
from humanoid_pose.run.records import RunResult
from humanoid_pose.run.schema import balance_arrays, consensus_document

__all__ = ["summary_table", "verdict_sentence", "write_contact_sheets", "write_run_report"]

logger = logging.getLogger(__name__)

_REPORT_THUMBS = 16  # Images per contact sheet (final cluster, discarded).
_SHEETS = ("final_cluster", "discarded")


def write_contact_sheets(result: RunResult, out: Path) -> dict[str, Path]:
    """Thumbnails of final-cluster members (closest first) and of discarded poses.

    Needs the image records, so only a run in memory writes them; a loaded run
    keeps the sheets already in its folder.
    """
    a = result.arrays
    if not result.records or result.clustering is None or "plausible" not in a:
        return {}
    rows = np.flatnonzero(a["plausible"])  # plausible pose -> detection row
    pose_2d = result.pose_2d
    ranked = pose_2d.ranking() if hasattr(pose_2d, "ranking") else result.clustering.indices
    final = set(np.asarray(result.clustering.indices).tolist())
    discarded = [i for i in range(len(rows)) if i not in final]
    views = _member_views(result)
    paths = {}
    for name, chosen in zip(_SHEETS, (ranked, discarded)):
        images, skeletons, labels = [], [], []
        for i in list(chosen)[:_REPORT_THUMBS]:
            det = rows[i]
            rec = result.records[int(a["image_index"][det])]
            try:
                images.append(rec.load())
            except HumanoidPoseError as exc:  # Gone since estimation: leave it out.
                logger.warning("report: cannot reload %s: %s", rec.id, exc)
                continue
            skeletons.append(a["keypoints_px"][det])
            label = rec.id.rsplit("/", 1)[-1]
            if name == "final_cluster" and i in views:
                label = f"{label[:10]} {views[i]}"
            labels.append(label)
        if images:
            path = real_directory(out / "figures") / f"{name}_sheet.png"
            paths[path.name] = contact_sheet(images, skeletons, path, labels=labels)
    return paths


def _member_views(result: RunResult) -> dict[int, str]:
    """Plausible-pose index -> where the 3D pose says its photo was taken from
    ("12/-3": azimuth/elevation [deg]; "*" marks a view the fit set aside), short
    enough for a thumbnail's caption."""
    pose_3d = result.pose_3d
    members = None if pose_3d is None else getattr(pose_3d, "members", None)
    indices = np.asarray(result.clustering.indices, dtype=int)
    if members is None or len(members.azimuth) != len(indices):
        return {}
    out = {}
    for k, i in enumerate(indices):
        az, el = float(members.azimuth[k]), float(members.elevation[k])
        text = f"{az:.0f}/{el:.0f}" if np.isfinite(az) and np.isfinite(el) else "-"
        out[int(i)] = text if members.inlier[k] else f"{text}*"
    return out


def write_run_report(result: RunResult, out_dir: str | Path) -> Path:
    """Write ``report.html`` and its figures into ``out_dir``; returns the HTML path.

    ``figures/`` is made a real folder (a symlink there is removed, its target
    untouched) and every figure is written through a temporary file.
    """
    # Lifting pulls in SciPy's optimizers: imported only where a report compares lifts.
    from humanoid_pose import lifting

    out = Path(out_dir)
    fig_dir = real_directory(out / "figures")
    figures: list[report.Figure] = []
    a = {**result.arrays, **balance_arrays(result)}  # A run in memory has not saved them.
    c = result.clustering
    if "features" in a and c is not None:
        kept = np.zeros(len(a["features"]), dtype=bool)
        kept[np.asarray(c.indices, dtype=int)] = True
        figures.append(
            report.Figure(
                "Poses in feature space (Fig. 4)",
                plot_pca(a["features"], kept, fig_dir / "pca.png"),
                "First three principal components of the 28-value features of every "
                "plausible pose; the final cluster in blue.",
            )
        )
    if c is not None and c.levels:
        figures.append(
            report.Figure(
                "Average silhouette per level (Fig. 10)",
                plot_silhouettes(
                    [x.kept_silhouette for x in c.levels],
                    [x.discarded_silhouette for x in c.levels],
                    result.threshold,
                    fig_dir / "silhouettes.png",
                ),
                f"Selected and discarded clusters; the run stops at {result.threshold:g}.",
            )
        )
    sc = result.scores
    if sc and len(sc["purity"]):
        figures.append(
            report.Figure(
                "Purity and recall per level",
                plot_purity(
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
    if result.level_poses is not None and len(result.level_poses):
        figures.append(
            report.Figure(
                "Approximate pose at every level (Figs. 6-8)",
                plot_level_poses(result.level_poses, fig_dir / "levels.png"),
                "Per-part circular median orientation and median length, rebuilt from "
                "the torso down.",
            )
        )
    for name in _SHEETS:
        sheet = fig_dir / f"{name}_sheet.png"
        if sheet.is_symlink() or sheet.exists():  # write_report embeds regular files only.
            title = "Images in the final cluster" if name == "final_cluster" else "Discarded images"
            caption = "Detected skeletons drawn on each image" + (
                "; beside each name, where the 3D pose puts its camera: azimuth/elevation "
                "[deg] (* an outlier view the fit set aside)."
                if name == "final_cluster" and result.pose_3d is not None
                else "."
            )
            figures.append(report.Figure(title, sheet, caption))
    if result.pose_3d is not None:
        figures += _lifting_figures(result, fig_dir, lifting.procrustes_align)
    still = out / "still.png"
    has_still = result.converged and result.ik is not None and os.path.lexists(still)
    video = out / "video.mp4"
    if "balance_time" in a:
        figures.append(_balance_figure(result, a, fig_dir))
    content = report.ReportContent(
        title=f"humanoid-pose: {result.query!r}",
        verdict=verdict_sentence(result),
        video=video if has_still and os.path.lexists(video) else None,
        still=still if has_still else None,
        joints=joint_rows(result.joint_targets, result.joint_limits)
        if result.joint_targets
        else [],
        summary=_report_summary(result),
        figures=figures,
        attributions=[img for img in result.images if img.get("in_final_cluster")] or result.images,
    )
    return report.write_report(content, out / "report.html")


def _lifting_figures(result: RunResult, fig_dir: Path, align: Any) -> list[report.Figure]:
    pose_3d, approx = result.pose_3d, result.pose_3d_approximate
    views = pose_3d.method == "views"
    compare = align(approx.keypoints, pose_3d.keypoints) if views and approx is not None else None
    caption = (
        "Lifted from every photo of the final cluster, each with its own camera "
        "(solid), beside the single-view lift of the approximate pose (dashed, "
        "aligned by a similarity)."
        if compare is not None
        else f"Lifted from the approximate pose with method {pose_3d.method!r}."
    )
    depth = getattr(pose_3d, "depth_source", None) or ()
    people = "people" in depth
    if compare is not None and people:
        caption = (
            f"The final cluster's approximate pose with the depth of people: for "
            f"{depth.count('people')} of 14 keypoints the median of the members' "
            "BlazePose world keypoints, as their views, all from about one side, do not "
            "decide depth (solid); beside it the single-view lift of the approximate "
            "pose (dashed, aligned by a similarity)."
        )
    figures = [
        report.Figure(
            "3D skeleton (Fig. 9)",
            plot_views_3d(
                pose_3d.keypoints,
                fig_dir / "skeleton_3d.png",
                compare=compare,
                labels=("depth from people" if people else "all views", "approximate pose"),
            ),
            caption,
        )
    ]
    members = pose_3d.members
    if views and members is not None:
        n_in = int(np.sum(members.inlier))
        figures.append(
            report.Figure(
                "Where each photo of the cluster was taken from",
                plot_member_views(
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
    return figures


def _balance_figure(result: RunResult, a: Mapping[str, np.ndarray], fig_dir: Path) -> report.Figure:
    b = result.balance
    phases = [(p["name"], float(p["start"])) for p in (b.phases if b is not None else ())]
    floor = a.get("balance_reference_height")
    return report.Figure(
        "Balance in physics, from standing into the pose and held",
        plot_balance(
            a["balance_time"],
            a["balance_torso_height"],
            a["balance_tilt"],
            a["balance_com_margin"],
            fig_dir / "balance.png",
            height_floor=None if floor is None else 0.85 * np.asarray(floor),
            tilt_limit_deg=20.0,
            phases=phases,
            fell_at=None if b is None else b.fell_at,
        ),
        "Torso height (dotted: 85 % of the planned height, the fall line), tilt "
        "from the planned torso direction and centre-of-mass margin to the "
        "support polygon, over the one simulation the video shows; grey lines "
        "start the phases.",
    )


_PHASE_WORDS = {  # What the humanoid is doing in each phase of its motion.
    "settle": "standing still before the motion",
    "crouch": "crouching",
    "hands down": "putting the hands down on the floor",
    "onto the hands": "moving its weight onto the hands",
    "kneel down": "kneeling down",
    "left hand forward": "moving the left hand forward",
    "right hand forward": "moving the right hand forward",
    "all fours": "getting onto all fours",
    "left leg back": "stretching the left leg back",
    "right leg back": "stretching the right leg back",
    "lie back": "lying back",
    "sit down": "sitting down",
    "weight shift": "shifting its weight",
    "swing": "lifting the free foot",
    "step": "stepping out",
    "land": "landing the step",
    "into pose": "moving into the pose",
    "hold": "holding the pose",
}


def verdict_sentence(result: RunResult) -> str:
    """What happened, in one sentence: held or fell (when, in which phase), and
    whether a repair was needed (the report's first line)."""
    if not result.converged:
        return f"No consistent pose was found in the images: {result.reason}."
    b = result.balance
    if b is None:
        return "A pose was learned; it was not checked in physics."
    doc = b.to_dict()
    repair = doc.get("repair") or {}
    hold = doc.get("hold_duration")
    held = f" for {float(hold):g} s" if isinstance(hold, int | float) else ""
    verdict, when, phase = verdict_of(b)
    floor = doc.get("floor") or {}
    if verdict in ("collapsed", "not held"):
        what = _floor_failure(floor)
        at = f" {float(when):.1f} s into the motion, in the {phase}" if when is not None else ""
        return f"Reached the floor but {verdict}{at}: {what}."
    if verdict in ("held", "upright"):
        text = f"Moved into the pose from standing and held it{held}"
        if verdict == "held":
            slip = floor.get("max_slip")
            on = ", ".join(str(p).replace("_", " ") for p in floor.get("required", []))
            text += f" on the {on}" if on else ""
            text += f" (largest slip {1000 * float(slip):.0f} mm)" if slip is not None else ""
        if b.repaired:
            why = repair.get("reason")
            what = repair.get("description")
            text += f", after a repair: the pose as lifted {why or 'fell'}" + (
                f"; {what.rstrip('.')}" if what else ""
            )
        return text + "."
    if b.fell_at is not None:
        doing = _PHASE_WORDS.get(str(b.fell_phase), f"in phase {b.fell_phase!r}")
        text = f"Fell {b.fell_at:.1f} s into the motion from standing, while {doing}"
        if repair.get("attempted"):
            text += (
                " (no posture change within "
                f"{1000 * MAX_REPAIR_DISTANCE:.0f} mm of the lifted pose held either)"
            )
        return text + "."
    return "Did not stay upright in the motion from standing."


def _floor_failure(floor: Mapping[str, Any]) -> str:
    """Why a floor posture was not held, from pose.json's ``balance.floor``."""
    unplanned = floor.get("unplanned_contacts") or {}
    if unplanned:
        parts = ", ".join(str(p).replace("_", " ") for p in unplanned)
        return f"the {parts} touched the floor, which its support does not name"
    share = floor.get("touching_share") or {}
    lost = [p for p, v in share.items() if float(v) < CONTACT_KEPT]
    if lost:
        return "the " + ", ".join(str(p).replace("_", " ") for p in lost) + " left the floor"
    slip = floor.get("max_slip")
    if slip is not None and float(slip) >= MAX_CONTACT_SLIP:
        return f"its contacts slipped {1000 * float(slip):.0f} mm"
    return "the pose was not reached or a joint left its range"


def _report_summary(result: RunResult) -> dict[str, object]:
    verdict = "no balance check"
    b = result.balance
    if b is not None:
        verdict = verdict_short(b)
    consensus = consensus_document(result)
    summary: dict[str, object] = {
        "query": result.query,
        "source": result.source,
        "converged": result.converged,
        "reason": result.reason,
        **{f"images {k}": v for k, v in result.counts.items()},
        "levels": 0 if result.clustering is None else len(result.clustering.levels),
        **(
            {"stopping rule": getattr(result.clustering, "stopping_rule", "silhouette")}
            if result.clustering is not None
            else {}
        ),
        **({"consensus": consensus_row(consensus)} if consensus else {}),
        **({"purity / recall": scores_row(result.scores)} if result.scores else {}),
        "lifted": "no 3D pose" if result.pose_3d is None else lifted_row(result),
        "balance": verdict,
    }
    summary.update({f"time {k} [s]": f"{v:.2f}" for k, v in result.timings.items()})
    return summary


def summary_table(result: RunResult, paths: Mapping[str, Path] | None = None) -> str:
    """A plain-text summary: counts, levels, silhouette, balance verdict, outputs."""
    rows = [("query", result.query), ("source", result.source)]
    rows += [(f"images {k}", str(v)) for k, v in result.counts.items()]
    c = result.clustering
    if c is not None:
        rows.append(("stopping rule", getattr(c, "stopping_rule", "silhouette")))
    if c is not None and c.levels:
        rows.append(("clustering levels", str(len(c.levels))))
        rows.append(("final silhouette", f"{c.levels[-1].kept_silhouette:.3f}"))
    consensus = consensus_document(result)
    if consensus:
        rows.append(("consensus", consensus_row(consensus)))
    if result.scores:
        rows.append(("purity / recall", scores_row(result.scores)))
    rows.append(("converged", f"{result.converged} ({result.reason})"))
    if result.pose_3d is not None:
        rows.append(("lifted", lifted_row(result)))
    b = result.balance
    if b is not None:
        rows.append(("balance", verdict_short(b)))
        if b.phases:  # The motion the video shows, from standing.
            motion = ", ".join(f"{p['name']} {float(p['start']):.1f} s" for p in b.phases)
            rows.append(("motion", motion + (" (repaired)" if b.repaired else "")))
    rows += [(f"time {k}", f"{v:.2f} s") for k, v in result.timings.items()]
    for name, path in (paths or {}).items():
        rows.append((name, str(path)))
    width = max(len(k) for k, _ in rows)
    return "\n".join(f"{k:<{width}}  {v}" for k, v in rows)


def lifted_row(result: RunResult) -> str:
    """How the 3D pose was lifted, in words (summary table and report)."""
    pose_3d = result.pose_3d
    members = None if pose_3d is None else pose_3d.members
    if pose_3d is not None and pose_3d.method == "views" and members is not None:
        row = (
            f"from {len(members.inlier)} views ({int(np.sum(members.inlier))} inliers, "
            f"{int(np.sum(members.swapped))} labels swapped back)"
        )
        depth = getattr(pose_3d, "depth_source", None)
        if depth is not None:
            counts = {k: depth.count(k) for k in ("views", "people", "prior") if k in depth}
            row += "; depth from " + ", ".join(f"{k} ({n} keypoints)" for k, n in counts.items())
        ambiguity = pose_3d.ambiguity
        return row if ambiguity is None else f"{row}; {ambiguity}"
    return f"from the approximate pose ({None if pose_3d is None else pose_3d.method})"


def consensus_row(c: Mapping[str, Any]) -> str:
    """The consensus step in words (summary table and report)."""
    return (
        f"{c['size']} poses (hierarchy {c['hierarchy_size']}; radius {c['radius']:.3f}, "
        f"{c['refinements']} rounds), {c['swapped_labels']} labels swapped back, "
        f"silhouette {c['silhouette']:.3f}"
        if c.get("radius") is not None
        else f"{c['size']} poses (not refined), {c['swapped_labels']} labels swapped back"
    )


def scores_row(sc: Mapping[str, Any]) -> str:
    """Purity / recall per level, then of the final cluster."""
    levels = ", ".join(f"{p:.2f}/{r:.2f}" for p, r in zip(sc["purity"], sc["recall"]))
    return (
        f"final {sc['final_purity']:.3f} / {sc['final_recall']:.3f} "
        f"(levels {levels or '-'}; {sc['n_target']} posture images)"
    )
