"""Helpers for the development set of real photos (``../shared/data/real_postures``).

Shared by ``benchmarks/bench_real_photos.py`` and ``tests/test_real_postures.py``:
where the set is, contaminated sets made like search results (a temporary folder
of symbolic links, named ``<posture folder>__<file>`` so the truth is in the
name; the photos are never copied), a run's purity and recall against that
truth, and PA-MPJPE against the catalog posture (the better of it and its
mirror) with the flat guess beside it.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from humanoid_pose.lifting import pa_mpjpe
from humanoid_pose.robot.catalog import posture_keypoints

REPO = Path(__file__).resolve().parents[1]
DEV_SET = Path(
    os.environ.get("HUMANOID_POSE_REAL_POSTURES", REPO.parent / "shared" / "data" / "real_postures")
)
QUERIES = {  # query -> (folder, catalog posture or None)
    "tree pose": ("tree_pose", "tree pose"),
    "warrior pose": ("warrior_pose", "warrior ii"),
    "goddess pose": ("goddess_pose", None),
    "downward dog": ("downward_dog", None),
}
IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png", ".webp", ".bmp")
TARGET_SHARE = 0.55  # The posture's share of a contaminated set (the "about 55 %").


def available() -> bool:
    """Whether the development set is here (every posture folder with photos)."""
    return all(any(_photos(DEV_SET / folder)) for folder, _ in QUERIES.values())


def _photos(folder: Path) -> list[Path]:
    if not folder.is_dir():
        return []
    return sorted(p for p in folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)


def contaminated_folder(query: str, root: Path, seed: int = 0) -> Path:
    """A folder source for ``query``: its photos (55 %) and the other postures' (45 %, evenly).

    Args:
        query: One of :data:`QUERIES`.
        root: An empty folder to make it in (e.g. a temporary directory).
        seed: Which of the other postures' photos are drawn.

    Returns:
        ``root``; ``folder:root`` with ``query`` reads ``root/<folder>``, whose
        links are named ``<origin folder>__<file>``.
    """
    folder, _ = QUERIES[query]
    rng = np.random.default_rng(seed)
    own = _photos(DEV_SET / folder)
    others = [f for q, (f, _) in QUERIES.items() if q != query]
    n_other = int(round(len(own) * (1 - TARGET_SHARE) / TARGET_SHARE))
    out = root / folder
    out.mkdir(parents=True, exist_ok=False)
    picks = [(folder, p) for p in own]
    for i, other in enumerate(others):
        pool = _photos(DEV_SET / other)
        n = n_other // len(others) + (i < n_other % len(others))
        picks += [(other, pool[j]) for j in sorted(rng.choice(len(pool), n, replace=False))]
    for origin, photo in picks:
        (out / f"{origin}__{photo.name}").symlink_to(photo.resolve())
    return root


def truth_of_members(result, folder: str) -> tuple[np.ndarray, np.ndarray]:
    """(is_target per plausible pose, final-cluster indices) of a run on a contaminated set."""
    a = result.arrays
    rows = np.flatnonzero(a["plausible"])
    ids = [result.records[int(a["image_index"][r])].id for r in rows]
    # Pure sets' ids are "<folder>/<file>", contaminated ones "<folder>/<origin>__<file>".
    target = np.array([Path(i).name.split("__")[0] == folder if "__" in i else True for i in ids])
    return target, np.asarray(result.clustering.indices)


def purity_recall(result, folder: str) -> tuple[float, float]:
    """Final-cluster purity and recall against the photos' folders (NaN when not converged)."""
    if not result.converged:
        return float("nan"), float("nan")
    target, final = truth_of_members(result, folder)
    hits = int(target[final].sum())
    return hits / max(len(final), 1), hits / max(int(target.sum()), 1)


def catalog_pa_mpjpe(keypoints: np.ndarray, posture: str) -> float:
    """PA-MPJPE [m] of a 3D pose against the catalog posture, the better of it and its mirror."""
    return min(
        float(pa_mpjpe(keypoints, posture_keypoints(posture, mirrored=m))) for m in (False, True)
    )


def flat_guess(pose_2d: np.ndarray) -> np.ndarray:
    """The trivial lift: the approximate 2D pose in a vertical plane, no depth, (14, 3)."""
    k = np.asarray(pose_2d, dtype=float)
    return np.column_stack([np.zeros(len(k)), k[:, 0], -k[:, 1]])


def free_foot_gap(keypoints: np.ndarray) -> float:
    """Distance [m] from the higher ankle to the other leg's thigh or shin (tree pose: the
    sole at the standing leg; the catalog tree pose's is 0.11 m, skeleton lines)."""
    from humanoid_pose.skeleton import KEYPOINT_INDEX as i

    k = np.asarray(keypoints, dtype=float)
    free = "left" if k[i["left_ankle"], 2] > k[i["right_ankle"], 2] else "right"
    stand = "right" if free == "left" else "left"
    p = k[i[f"{free}_ankle"]]

    def to_segment(a: np.ndarray, b: np.ndarray) -> float:
        ab = b - a
        t = float(np.clip((p - a) @ ab / (ab @ ab), 0.0, 1.0))
        return float(np.linalg.norm(p - (a + t * ab)))

    hip, knee, ankle = (k[i[f"{stand}_{n}"]] for n in ("hip", "knee", "ankle"))
    return min(to_segment(hip, knee), to_segment(knee, ankle))
