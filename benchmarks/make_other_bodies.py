"""Regenerate ``tests/data/other_bodies.npz``: a small fixed set of other bodies' poses.

Contents (arrays of the ``.npz``):

* ``poses`` (M, 14, 3) float64 [m], z up, :data:`humanoid_pose.skeleton.KEYPOINTS` order;
* ``names`` (M,) str: ``deepmimic/<clip>/<frame>``, ``cmu/<i>``, ``hand/<posture>``;
* ``varied`` (M,) bool: whether :func:`bodies.vary_proportions` was applied;
* ``factors`` (M, 9) float64: the applied size and group factors
  (:func:`bodies.draw_proportions`), NaN where ``varied`` is False.

The rows are built by :func:`bodies.other_body_arrays` (``tests/bodies.py``, which
``tests/test_bodies.py`` also calls to check that the shipped file regenerates).

Rows: 40 DeepMimic frames (3 from each of the first 10 clips in alphabetical
order and 2 from each of the other 5, evenly spaced in the clip), each with
varied proportions (spread 0.2, size 0.85-1.15); 20 CMU samples
(``bodies.cmu_poses(20, seed)``) with the CMU model's own proportions; the six
hand-made poses (:data:`bodies.ADULT_SEGMENTS` proportions, unvaried).

Needs pybullet's wheel (see :func:`bodies.find_pybullet_wheel`).

Run:  python benchmarks/make_other_bodies.py [--wheel PATH] [--seed N] [--out PATH]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # The repository: tests' helpers.

import numpy as np  # noqa: E402

from tests import bodies  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--wheel", default=None, help="pybullet wheel or a folder holding it")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=bodies.SHIPPED_SET)
    args = parser.parse_args()
    arrays = bodies.other_body_arrays(args.wheel, args.seed)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(args.out, **arrays)
    print(f"wrote {args.out}: {len(arrays['names'])} poses, {args.out.stat().st_size} bytes")


if __name__ == "__main__":
    main()
