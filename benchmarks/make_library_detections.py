"""Regenerate ``tests/data/library_detections.npz``: BlazePose on the rendered library.

The consensus step's issue-12 targets are stated on the rendered library at 300
images (seed 0): per catalog posture, purity >= 0.9 and recall >= 0.8 of the final
cluster. Estimating 2,700 images takes minutes; this file keeps what
``learn_pose`` clusters (the plausible detections, in pixels) with each image's
ground-truth group, so a test can check the targets in a second.

Contents, per standing catalog posture ``P`` (the query; the floor postures' library
is the floor-postures issue's):

* ``P/keypoints`` (n, 14, 2) float32 [px]: the plausible detections
  (``skeleton.is_plausible`` at ``DEFAULT_SIGMA``) of ``retrieve_detections(P,
  "library", 300, seed=0)`` with BlazePose full, as ``learn_pose`` passes them to
  ``find_consensus``, rounded to 0.01 px;
* ``P/world`` (n, 14, 3) float32 [m]: BlazePose's world keypoints of the same
  detections (the consensus set's joint-angle check), rounded to 0.1 mm;
* ``P/group`` (n,) str: ``"<group>:<posture>"`` of the image's ground truth
  (``strong:<P>`` is the posture; ``weak:<related>``, ``outlier:None``).

Run:  python benchmarks/make_library_detections.py [--images N] [--out PATH] [--cache-dir DIR]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from humanoid_pose.pipeline import retrieve_detections
from humanoid_pose.robot.catalog import CATALOG
from humanoid_pose.robot.floor import is_floor_support
from humanoid_pose.skeleton import DEFAULT_SIGMA, is_plausible

OUT = Path(__file__).resolve().parents[1] / "tests" / "data" / "library_detections.npz"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--images", type=int, default=300)
    parser.add_argument("--out", type=Path, default=OUT)
    parser.add_argument("--cache-dir", type=Path, default=None)
    args = parser.parse_args()
    arrays = {}
    for posture in (p for p, entry in CATALOG.items() if not is_floor_support(entry.support)):
        records, detections, *_ = retrieve_detections(
            posture, "library", args.images, seed=0, cache_dir=args.cache_dir, progress=False
        )
        plausible = is_plausible(detections.keypoints, DEFAULT_SIGMA)
        by_id = {r.id: r for r in records}
        groups = []
        for rid in detections.record_ids[plausible]:
            truth = by_id[str(rid)].metadata["ground_truth"]
            groups.append(f"{truth['group']}:{truth.get('posture')}")
        arrays[f"{posture}/keypoints"] = np.round(detections.keypoints[plausible], 2).astype(
            np.float32
        )
        arrays[f"{posture}/world"] = np.round(detections.world_keypoints[plausible], 4).astype(
            np.float32
        )
        arrays[f"{posture}/group"] = np.array(groups)
        print(f"{posture}: {len(records)} images, {int(plausible.sum())} plausible detections")
    np.savez_compressed(args.out, **arrays)
    print(f"wrote {args.out} ({args.out.stat().st_size / 1024:.0f} KiB)")


if __name__ == "__main__":
    main()
