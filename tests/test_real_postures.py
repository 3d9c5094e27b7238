"""Learning postures from real photographs of real people (the development set).

Data: ``../shared/data/real_postures`` (``tests/real_photos.py``; 194 photos
of many people in four postures, read from there, never copied). CI sets
``HUMANOID_POSE_REQUIRE_DATA``: a missing set fails there instead of skipping.
Figures of every posture, pure and contaminated: ``benchmarks/bench_real_photos.py``
and ``docs/real_photos.md``.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

from humanoid_pose import learn_pose
from humanoid_pose.consensus.find import find_consensus
from humanoid_pose.pipeline import retrieve_detections
from humanoid_pose.skeleton import DEFAULT_SIGMA, KEYPOINT_INDEX, is_plausible, mid_hip
from tests import real_photos as rp

pytestmark = pytest.mark.slow  # Each learns from tens of real photos.


@pytest.fixture(scope="module")
def dev_set() -> str:
    if not rp.available():
        if os.environ.get("HUMANOID_POSE_REQUIRE_DATA"):
            pytest.fail(f"No development set of real photos under {rp.DEV_SET}.")
        pytest.skip(f"No development set of real photos under {rp.DEV_SET}.")
    return f"folder:{rp.DEV_SET}"


@pytest.fixture(scope="module")
def cache(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("real-postures-cache")


def _consensus(query: str, source: str, cache: Path, **kw):
    """The consensus as learn_pose finds it (with BlazePose's world keypoints)."""
    r = retrieve_detections(query, source, 300, cache_dir=cache, workers=2, progress=False)
    keypoints = r.detections.keypoints
    plausible = is_plausible(keypoints, DEFAULT_SIGMA)
    ids = [str(i) for i in r.detections.record_ids[plausible]]
    world = r.detections.world_keypoints[plausible]
    result = find_consensus(keypoints[plausible], world_keypoints=world, **kw)
    return result, ids, keypoints[plausible]


@pytest.mark.parametrize("query", ["downward dog", "warrior pose"])
def test_a_set_that_is_all_the_posture_converges(dev_set, cache, query):
    """Seen failing on the paper's rule alone: 7 levels, then below the minimum
    cluster size. The split of a set of one posture is not significant (G-means)."""
    result, ids, keypoints = _consensus(query, dev_set, cache)
    assert result.converged and result.stopping_rule == "unimodal", result.reason
    assert len(result.indices) >= 0.8 * len(ids)
    paper = find_consensus(keypoints, split_alpha=None)
    assert not paper.converged  # The paper's rule: no consensus (measured: level 6).


def _purity_recall(result, ids: list[str], folder: str) -> tuple[float, float]:
    target = np.array([Path(i).name.startswith(f"{folder}__") for i in ids])
    final = result.indices
    return float(target[final].mean()), float(target[final].sum() / target.sum())


@pytest.mark.parametrize("query", ["tree pose", "warrior pose"])
def test_a_contaminated_set_keeps_its_purity(dev_set, cache, tmp_path, query):
    """The posture 55 %, the other three 45 % (seed 0). Measured: tree pose purity
    0.96, recall 0.96; warrior II 0.90, 0.98. Seen failing without the consensus
    set's joint-angle check: warrior II 0.83 (9 goddess photos kept, their back knee
    and hip bent where warrior II's are straight)."""
    folder = rp.QUERIES[query][0]
    root = rp.contaminated_folder(query, tmp_path)
    result, ids, _ = _consensus(query, f"folder:{root}", cache)
    assert result.converged, result.reason
    purity, recall = _purity_recall(result, ids, folder)
    assert purity >= 0.9 and recall >= 0.8, (purity, recall, result.reason)
    if query == "warrior pose":
        unchecked, _, _ = _consensus(query, f"folder:{root}", cache, angle_limit=None)
        assert _purity_recall(unchecked, ids, folder)[0] < 0.9


@pytest.fixture(scope="module")
def tree(dev_set, cache):
    return learn_pose("tree pose", source=dev_set, cache_dir=cache, workers=2, progress=False)


def test_tree_pose_from_real_photos(tree):
    """Frontal photos: depth from people (the members' BlazePose world keypoints).
    Measured: 72 mm PA-MPJPE from the catalog tree pose (before: 115 mm, the free
    foot 0.38 m from the standing leg, behind the body), the approximate pose's
    single-view lift 91, the flat guess 84; the free ankle 0.17 m from the
    standing leg's skeleton line (the catalog's 0.11 m); upright from standing."""
    p = tree.pose_3d
    assert p.depth_source == ("people",) * 14
    pa = rp.catalog_pa_mpjpe(p.keypoints, "tree pose")
    flat = rp.catalog_pa_mpjpe(rp.flat_guess(tree.pose_2d.keypoints), "tree pose")
    assert pa < 0.08 and pa < flat, (pa, flat)
    assert rp.free_foot_gap(p.keypoints) < 0.25
    assert tree.balance.upright, tree.balance.fell_phase
    doc = tree.to_dict()
    assert doc["lifting"]["depth_source"] == ["people"] * 14
    assert doc["clustering"]["stopping_rule"] in ("silhouette", "unimodal")


@pytest.fixture(scope="module")
def warrior(dev_set, cache):
    return learn_pose("warrior pose", source=dev_set, cache_dir=cache, workers=2, progress=False)


def test_warrior_ii_stands_upright_over_its_hips(warrior):
    """Before: the fit's priors put the feet 0.5-0.7 m in front of the hips with the
    torso leaning back. With people's depth the neck is over the mid-hip point."""
    k = warrior.pose_3d.keypoints
    torso = k[KEYPOINT_INDEX["neck"]] - mid_hip(k)
    assert np.degrees(np.arctan2(np.linalg.norm(torso[:2]), torso[2])) < 10.0
    feet = k[[KEYPOINT_INDEX["left_ankle"], KEYPOINT_INDEX["right_ankle"]], 0]
    assert np.abs(feet).max() < 0.3  # [m] in front of or behind the hips.


def test_warrior_ii_holds_from_standing(warrior):
    """Seen failing before the repair changed the motion first (a strict xfail):
    the 1.07 m step out fell in the landing, the foot planned to hover where it
    was lifted (the step keyframe's search found no share of the way reached).
    Measured: the motion changes alone still fall in the landing; the CoM-weight
    repairs fall or move the pose past the bound (one held 270 mm from the lifted
    pose before the bound applied to them); the feet 30 % nearer their hips hold,
    the largest tilt 14 deg, the pose 52 mm from the lifted one."""
    b = warrior.balance
    assert b.upright, (b.fell_at, b.fell_phase)
    assert b.repair["pa_mpjpe"] <= 0.08
    changes = [a for a in b.repair["attempts"] if "motion_change" in a]
    assert changes and all(a["longest_step"] for a in changes)


def test_the_mirrored_photos_give_the_same_tree_pose(tree, cache, tmp_path):
    """Invariance on real photos: every photo flipped left-right (written to a
    temporary folder, never kept) gives the same posture, the pose or its mirror
    image (the mirror alignment brings the members to one handedness; here the
    same one). Measured: 71 mm from the catalog (72 unflipped), 14 mm from the
    unflipped set's pose, 154 mm from its mirror image."""
    import cv2

    from humanoid_pose.lifting import mirror_3d, pa_mpjpe

    out = tmp_path / "tree_pose"
    out.mkdir()
    for photo in sorted((rp.DEV_SET / "tree_pose").iterdir()):
        image = cv2.imread(str(photo))
        if image is not None:
            cv2.imwrite(str(out / f"{photo.stem}.png"), image[:, ::-1])
    flipped = learn_pose(
        "tree pose",
        source=f"folder:{tmp_path}",
        cache_dir=cache,
        workers=2,
        progress=False,
        balance_duration=2.0,
    )
    k, kf = tree.pose_3d.keypoints, flipped.pose_3d.keypoints
    pa, pa_f = (rp.catalog_pa_mpjpe(x, "tree pose") for x in (k, kf))
    assert abs(pa_f - pa) < 0.01, (pa, pa_f)
    assert min(pa_mpjpe(kf, k), pa_mpjpe(kf, mirror_3d(k))) < 0.03
    assert flipped.balance.upright
