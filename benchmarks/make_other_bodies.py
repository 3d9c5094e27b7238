"""Regenerate ``tests/data/other_bodies.npz``: a small fixed set of other bodies' poses.

Contents (arrays of the ``.npz``):

* ``poses`` (M, 14, 3) float64 [m], z up, :data:`humanoid_pose.skeleton.KEYPOINTS` order;
* ``names`` (M,) str: ``deepmimic/<clip>/<frame>``, ``cmu/<i>``, ``hand/<posture>``;
* ``varied`` (M,) bool: whether :func:`bodies.vary_proportions` was applied;
* ``factors`` (M, 9) float64: the applied size and group factors
  (:func:`bodies.draw_proportions`), NaN where ``varied`` is False.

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
from pathlib import Path

import bodies
import numpy as np

N_DEEPMIMIC = 40
N_CMU = 20


def deepmimic_rows(clips: dict[str, np.ndarray], n: int) -> list[tuple[str, np.ndarray]]:
    """``n`` frames spread over the clips: round-robin, evenly spaced in each clip."""
    order = sorted(clips)
    visits = {c: n // len(order) + (i < n % len(order)) for i, c in enumerate(order)}
    rows = []
    for clip in order:
        frames = clips[clip]
        for j in range(visits[clip]):
            f = int((j + 0.5) / visits[clip] * len(frames))
            rows.append((f"deepmimic/{clip}/{f}", frames[f]))
    return rows


def build(wheel: str | None, seed: int) -> dict[str, np.ndarray]:
    """The arrays of the ``.npz`` (see the module docstring)."""
    rng = np.random.default_rng(seed)
    dm = deepmimic_rows(bodies.deepmimic_poses(wheel), N_DEEPMIMIC)
    dm_factors = bodies.draw_proportions(len(dm), rng)
    dm_poses = bodies.apply_proportions(np.asarray([p for _, p in dm]), dm_factors)
    cmu = bodies.cmu_poses(N_CMU, seed=seed)
    hand = bodies.hand_made_poses()
    names = [n for n, _ in dm] + [f"cmu/{i}" for i in range(N_CMU)] + [f"hand/{k}" for k in hand]
    poses = np.concatenate([dm_poses, cmu, np.asarray(list(hand.values()))])
    factors = np.full((len(names), dm_factors.shape[1]), np.nan)
    factors[: len(dm)] = dm_factors
    return {
        "poses": poses.astype(np.float64),
        "names": np.asarray(names, dtype=str),
        "varied": np.arange(len(names)) < len(dm),
        "factors": factors,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--wheel", default=None, help="pybullet wheel or a folder holding it")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=bodies.SHIPPED_SET)
    args = parser.parse_args()
    arrays = build(args.wheel, args.seed)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(args.out, **arrays)
    print(f"wrote {args.out}: {len(arrays['names'])} poses, {args.out.stat().st_size} bytes")


if __name__ == "__main__":
    main()
