"""Section 5 of Al-Hami & Lakaemper on the built-in rendered library.

For "warrior pose", "tree pose", "standing pose" and "sitting" (800 images each,
as the paper's 700-900), prints the clustering levels needed and the average
silhouette of the selected and discarded clusters per level (Figure 10) beside
the paper's outcome (warrior 5 levels, tree 9, standing 9, sitting fails), with
both readings of equation 3's distance: squared Euclidean (what learn_pose uses)
and plain Euclidean; and the learned 3D pose's PA-MPJPE against the catalog
posture the library drew from, lifted from all the cluster's views and from the
approximate pose, beside the flat guess; and, from the library's ground truth
(which the clustering never sees), the purity and recall of every level's kept
cluster and of the final consensus set. Saves a run folder with a video for each learned pose under
``examples/out/paper/<query>/``.

    python examples/paper_experiments.py [--images 800] [--no-video]
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")  # Read once, when mujoco is imported.

import numpy as np  # noqa: E402

from humanoid_pose import learn_pose
from humanoid_pose.consensus import clustering

OUT = Path(__file__).parent / "out" / "paper"
PAPER = {
    "warrior pose": "converged after 5 levels",
    "tree pose": "converged after 9 levels",
    "standing pose": "converged after 9 levels",
    "sitting": "no consistent cluster",
}


def _levels(result, scores=None) -> str:
    """One line per level; with ``scores`` (LearnedPose.scores) its purity and recall."""
    rows = []
    for i, lv in enumerate(result.levels):
        row = (
            f"    level {lv.level}: kept {lv.kept_size:4d} (silhouette {lv.kept_silhouette:+.3f})"
            f"  discarded {lv.discarded_size:4d} ({lv.discarded_silhouette:+.3f})"
        )
        if scores:
            row += f"  purity {scores['purity'][i]:.3f} recall {scores['recall'][i]:.3f}"
        rows.append(row)
    if scores:
        rows.append(
            f"    final ({len(result.indices)} poses): purity {scores['final_purity']:.3f} "
            f"recall {scores['final_recall']:.3f} of {scores['n_target']} posture images"
        )
    return "\n".join(rows) if rows else "    (no split)"


def _errors(result) -> str:
    """PA-MPJPE [mm] of the lifts against the catalog posture the library drew from."""
    from humanoid_pose.lifting import flat_lift, mirror_3d, pa_mpjpe
    from humanoid_pose.robot.catalog import get_posture, posture_keypoints

    gt = posture_keypoints(get_posture(result.query))

    def err(pose) -> float:  # Either mirror image: the library shows both.
        return 1000.0 * min(pa_mpjpe(pose, gt), pa_mpjpe(pose, mirror_3d(gt)))

    views = result.pose_3d if result.pose_3d.method == "views" else None
    parts = []
    if views is not None:
        m = views.members
        parts.append(
            f"all views {err(views.keypoints):.0f} mm ({int(m.inlier.sum())} of {len(m)} "
            "members inliers)"
        )
    parts.append(f"approximate pose {err(result.pose_3d_approximate.keypoints):.0f} mm")
    parts.append(f"flat guess {err(flat_lift(result.pose_2d.keypoints)):.0f} mm")
    return "PA-MPJPE against the catalog posture: " + ", ".join(parts)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--images", type=int, default=800)
    parser.add_argument("--no-video", action="store_true")
    args = parser.parse_args()
    for query, paper in PAPER.items():
        result = learn_pose(query, n_images=args.images, seed=0, progress=False)
        c = result.clustering
        print(f"\n=== {query!r}: paper: {paper}")
        print(
            f"  ours ({c.metric}): {'converged' if c.converged else 'did not converge'} after "
            f"{c.n_levels} levels, {len(c.indices)} of {c.n_input} plausible poses kept; {c.reason}"
        )
        print(_levels(c, result.scores))
        euclid = clustering.binary_silhouette_clustering(
            result.arrays["features"], threshold=result.threshold, random_state=result.seed
        )
        print(
            f"  plain Euclidean: {'converged' if euclid.converged else 'did not converge'} after "
            f"{euclid.n_levels} levels; kept silhouettes "
            f"{np.round(euclid.kept_silhouettes, 3).tolist()}"
        )
        if result.pose_3d is not None:
            print(f"  3D pose: {_errors(result)}")
        b = result.balance
        if b is not None:
            verdict = "upright" if b.upright else f"FELL at {b.fell_at:.2f} s ({b.fell_phase})"
            phases = ", ".join(p["name"] for p in b.phases)
            print(
                f"  humanoid, from standing ({phases}): {verdict}; lowest torso "
                f"{b.min_torso_height:.2f} m{'; repaired' if b.repaired else ''}"
            )
        paths = result.save(OUT / query.replace(" ", "_"), video=not args.no_video)
        print(f"  saved {paths['pose.json'].parent}")


if __name__ == "__main__":  # Worker processes are spawned: keep the work under this guard.
    main()
