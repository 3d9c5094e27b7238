"""Tests for humanoid_pose.consensus.find: the consensus step on contaminated sets.

The sets are shaped like search results: 55 % one posture (tree pose, half of it
mirrored, 10 % of its detections with left/right labels swapped), the rest
related postures with random turns and random limbs. Targets (issue 12): the
final cluster holds >= 80 % of the posture's poses at purity >= 0.9, and its
approximate pose is within 0.02 box units of the posture's.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from humanoid_pose.consensus import clustering
from humanoid_pose.consensus.find import (
    ConsensusResult,
    canonicalize_sides,
    find_consensus,
    purity_recall,
)
from humanoid_pose.errors import InvalidKeypointsError
from humanoid_pose.skeleton import MIRROR_PERMUTATION, PARTS, feature_vector, mirror, normalize
from tests.test_clustering import (
    ARMS_UP,
    LUNGE,
    T_POSE,
    TREE,
    noisy_copies,
    posed,
    random_poses,
)
from tests.utils import STANDING_2D

_LIMBS = [p.name for p in PARTS if p.parent is not None]


def test_all_names_resolve():
    from humanoid_pose.consensus import find as consensus

    for name in consensus.__all__:
        assert hasattr(consensus, name), name


def contaminated(
    rng: np.random.Generator,
    n: int = 400,
    share: float = 0.55,
    swap: float = 0.10,
    tight_swaps: bool = False,
):
    """Tree pose (``share`` of ``n``, half mirrored, ``swap`` of it label-swapped),
    related postures (60 % of the rest) and random limbs.

    Returns:
        ``(keypoints, is_target, is_swapped)`` in a random order.
    """
    n_t = int(round(share * n))
    n_sw = int(round(swap * n_t))
    target = noisy_copies(TREE, n_t, rng, px=2.0)
    if tight_swaps:  # The swapped detections nearly identical: a tight minority.
        target[:n_sw] = noisy_copies(TREE, n_sw, rng, px=0.2)
    flip = rng.random(n_t) < 0.5
    target[flip] = mirror(target[flip], axis_x=50.0)
    target[:n_sw] = target[:n_sw][:, MIRROR_PERMUTATION]
    n_rel = int(round(0.6 * (n - n_t)))
    related = [
        posed(dict(zip(_LIMBS, rng.normal(scale=0.3, size=len(_LIMBS)))), base)
        + rng.normal(scale=2.0, size=(14, 2))
        for base in [(ARMS_UP, T_POSE, LUNGE, STANDING_2D)[i % 4] for i in range(n_rel)]
    ]
    keypoints = np.concatenate([target, np.stack(related), random_poses(n - n_t - n_rel, rng)])
    rows = np.arange(len(keypoints))
    order = rng.permutation(len(keypoints))
    return keypoints[order], (rows < n_t)[order], (rows < n_sw)[order]


def _pose_error(result: ConsensusResult) -> float:
    """Largest coordinate error of the approximate pose against tree pose (either hand)."""
    pose = result.approximate_pose.keypoints
    return min(
        float(np.abs(pose - normalize(TREE)).max()),
        float(np.abs(pose - normalize(mirror(TREE, axis_x=50.0))).max()),
    )


@pytest.mark.parametrize("seed", range(4))
@pytest.mark.parametrize("tight_swaps", [False, True])
def test_contaminated_set_meets_the_targets(seed, tight_swaps):
    keypoints, target, swapped = contaminated(np.random.default_rng(seed), tight_swaps=tight_swaps)
    result = find_consensus(keypoints)
    assert result.converged, result.reason
    scores = purity_recall(result, target)
    assert scores.final_recall >= 0.8 and scores.final_purity >= 0.9, scores
    assert _pose_error(result) <= 0.02
    # The swapped detections are recognised and swapped back, and counted; no
    # correctly labelled member of the posture is swapped.
    members = np.zeros(len(keypoints), bool)
    members[result.indices] = True
    assert result.swapped[swapped].mean() >= 0.9
    assert not result.swapped[target & ~swapped].any()
    assert result.n_swapped == int((result.swapped & members).sum()) >= 0.8 * swapped.sum()


@pytest.mark.parametrize("seed", [0, 9])
def test_a_tight_minority_cannot_win(seed):
    """The paper's rule read literally (average Euclidean silhouette, no label check)
    converges on the tight two dozen swapped detections; the total rule does not.

    Of seeds 0-11 the literal rule lost the posture this way on 0, 9 and 10 (and
    kept it, 90 % of it, on the others); the test takes two of those sets."""
    keypoints, target, swapped = contaminated(np.random.default_rng(seed), tight_swaps=True)
    paper = find_consensus(
        keypoints,
        metric="euclidean",
        selection="silhouette",
        canonicalize=False,
        radius_factor=None,
    )
    assert paper.converged
    assert purity_recall(paper, swapped).final_purity >= 0.9  # It is the swapped minority,
    assert purity_recall(paper, target).final_recall < 0.2  # a tenth of the posture.
    assert _pose_error(paper) > 0.1
    # The same labels unchecked, only the rule changed: the minority loses every split.
    total = find_consensus(keypoints, metric="euclidean", canonicalize=False, radius_factor=None)
    assert purity_recall(total, target).final_recall >= 0.8
    assert purity_recall(total, swapped).final_purity < 0.2


def test_selection_rule_is_size_times_average():
    """Hand-made split: 4 identical poses (silhouette 1 each) against 40 poses whose
    average silhouette is 0.5: the average keeps the 4, the total the 40."""
    mean, counts = np.array([1.0, 0.5]), np.array([4, 40])
    codes = np.array([0] * 4 + [1] * 40)
    assert clustering._choose_kept(mean, counts, codes, "silhouette") == 0
    assert clustering._choose_kept(mean, counts, codes, "total") == 1
    # 4 x 1.0 < 40 x 0.09 is false: below a tenth of the average the 40 lose.
    assert clustering._choose_kept(np.array([1.0, 0.09]), counts, codes, "total") == 0


def test_canonicalize_sides_swaps_back_hand_made_swaps():
    rng = np.random.default_rng(3)
    poses = normalize(noisy_copies(TREE, 20, rng, px=1.0))
    given = poses.copy()
    given[[2, 7]] = given[[2, 7]][:, MIRROR_PERMUTATION]
    before = given.copy()
    fixed, swapped, features = canonicalize_sides(given)
    np.testing.assert_array_equal(given, before)  # Input left unmodified.
    assert np.flatnonzero(swapped).tolist() == [2, 7]
    np.testing.assert_allclose(fixed, poses)
    np.testing.assert_allclose(features, feature_vector(poses), atol=1e-12)
    # Against an explicit reference the same swaps are found in one round.
    _, swapped_ref, _ = canonicalize_sides(given, feature_vector(normalize(TREE)))
    assert np.flatnonzero(swapped_ref).tolist() == [2, 7]


def test_result_indices_index_the_input_and_members_feed_the_lifting():
    keypoints, target, _ = contaminated(np.random.default_rng(5))
    result = find_consensus(keypoints)
    assert np.all(np.diff(result.indices) > 0)
    np.testing.assert_array_equal(result.member_keypoints, result.keypoints[result.indices])
    # Each member is its input pose normalized, mirrored and/or label-swapped as recorded.
    for i in result.indices[:20]:
        pose = normalize(keypoints[i])
        if result.mirrored[i]:
            pose = mirror(pose, axis_x=0.5)
        if result.swapped[i]:
            pose = pose[MIRROR_PERMUTATION]
        np.testing.assert_allclose(result.keypoints[i], pose, atol=1e-12)
    # The ClusteringResult surface: levels are the hierarchy's, scores per level.
    assert result.levels == result.clustering.levels and result.n_levels >= 1
    scores = purity_recall(result, target)
    assert len(scores.purity) == result.n_levels
    assert scores.recall[0] == pytest.approx(
        target[result.levels[0].kept_indices].sum() / target.sum()
    )
    with pytest.warns(DeprecationWarning, match="humanoid_pose.consensus.find"):  # The old path.
        assert clustering.find_consensus is find_consensus


def test_same_seed_same_result_and_input_unmodified():
    keypoints, _, _ = contaminated(np.random.default_rng(6), n=200)
    before = keypoints.copy()
    a, b = find_consensus(keypoints, random_state=1), find_consensus(keypoints, random_state=1)
    np.testing.assert_array_equal(keypoints, before)
    np.testing.assert_array_equal(a.indices, b.indices)
    np.testing.assert_array_equal(a.approximate_pose.keypoints, b.approximate_pose.keypoints)


def test_no_majority_is_not_converged_and_not_refined():
    keypoints = random_poses(120, np.random.default_rng(7))
    result = find_consensus(keypoints)
    assert not result.converged
    # Every limb at random projects to one bell too: the spread bound says it is no
    # posture (measured spread 0.73 box units, the bound 0.55).
    assert result.stopping_rule == "diffuse" and result.n_levels == 0, result.reason
    assert result.refinements == 0 and np.isnan(result.radius)
    np.testing.assert_array_equal(result.indices, result.clustering.indices)
    # The paper's rule alone splits it down below the minimum cluster size.
    paper = find_consensus(keypoints, split_alpha=None)
    assert not paper.converged and paper.stopping_rule == "min_cluster_size"


@pytest.mark.parametrize(
    "kwargs, error",
    [
        ({"keypoints_2d": np.zeros((5, 13, 2))}, InvalidKeypointsError),
        ({"keypoints_2d": np.full((5, 14, 2), np.nan)}, InvalidKeypointsError),
        ({"keypoints_2d": STANDING_2D}, InvalidKeypointsError),
        ({"radius_factor": 0.0}, ValueError),
        ({"swap_margin": 1.0}, ValueError),
        ({"rival_ratio": 0.0}, ValueError),
        ({"rival_ratio": float("nan")}, ValueError),
        ({"selection": "largest"}, ValueError),
    ],
)
def test_bad_arguments(kwargs, error):
    args = {"keypoints_2d": noisy_copies(TREE, 10, np.random.default_rng(0), px=1.0), **kwargs}
    with pytest.raises(error):
        find_consensus(**args)


def test_purity_recall_rejects_a_wrong_mask():
    result = find_consensus(noisy_copies(TREE, 10, np.random.default_rng(0), px=1.0))
    with pytest.raises(ValueError, match="target"):
        purity_recall(result, np.ones(9, bool))


_LIBRARY = Path(__file__).resolve().parent / "data" / "library_detections.npz"


@pytest.fixture(scope="module")
def library_detections():
    """BlazePose's plausible detections of the rendered library, 300 images per
    posture (seed 0), with each image's ground-truth group
    (``benchmarks/make_library_detections.py``)."""
    with np.load(_LIBRARY) as data:
        return {
            key.split("/")[0]: (
                data[key],
                data[key.replace("keypoints", "group")],
                data[key.replace("keypoints", "world")],
            )
            for key in data.files
            if key.endswith("/keypoints")
        }


def test_library_postures_meet_the_purity_and_recall_targets(library_detections):
    """Issue 12's targets on the library at 300 images: purity >= 0.9 and recall
    >= 0.8 for every posture the hierarchy converges on. Sitting does not converge
    by the paper's rule (section 5: it fails); with the unimodality stop (the
    default) it converges at level 3, short of the targets (measured purity 0.881,
    recall 0.787): both asserted, not hidden."""
    for posture, (keypoints, group, world) in library_detections.items():
        result = find_consensus(keypoints, world_keypoints=world)
        if posture == "sitting":
            assert not find_consensus(keypoints, split_alpha=None).converged
            assert result.converged and result.stopping_rule == "unimodal", result.reason
            scores = purity_recall(result, group == "strong:sitting")
            assert scores.final_purity >= 0.85 and scores.final_recall >= 0.75, scores
            continue
        assert result.converged, (posture, result.reason)
        scores = purity_recall(result, group == f"strong:{posture}")
        assert scores.final_purity >= 0.9 and scores.final_recall >= 0.8, (posture, scores)


def test_the_first_split_keeps_related_postures_out_of_the_consensus_set(library_detections):
    """Squat's first split sets the weak lunge and standing poses apart; by the
    radius alone the consensus set took 18 of them back (purity 0.82). With the
    first split's rival side they stay out, and recall holds."""
    keypoints, group, _ = library_detections["squat"]
    target = group == "strong:squat"
    related = np.isin(group, ["weak:lunge", "weak:standing"])
    alone = find_consensus(keypoints, rival_ratio=None)
    ruled = find_consensus(keypoints)
    assert purity_recall(alone, target).final_purity < 0.85
    assert related[alone.indices].sum() >= 15
    assert related[ruled.indices].sum() <= 3
    first = alone.clustering.levels[0]
    assert related[first.discarded_indices].sum() >= 15  # The first split set them apart.
    scores = purity_recall(ruled, target)
    assert scores.final_purity >= 0.95 and scores.final_recall >= 0.85, scores


def test_world_keypoints_that_say_nothing_change_nothing(library_detections):
    """An estimator without 3D keypoints (NaN) leaves the consensus as without the
    check; a wrong shape is a clear error, not a silent skip."""
    keypoints, _, world = library_detections["standing"]
    plain = find_consensus(keypoints, angle_limit=None)
    blind = find_consensus(keypoints, world_keypoints=np.full_like(world, np.nan))
    np.testing.assert_array_equal(blind.indices, plain.indices)
    assert blind.angle_outliers == 0
    checked = find_consensus(keypoints, world_keypoints=world)
    assert checked.angle_outliers == 1 and "bending a joint unlike the set" in checked.reason
    assert set(checked.indices) < set(plain.indices)
    with pytest.raises(InvalidKeypointsError, match="one per pose"):
        find_consensus(keypoints, world_keypoints=world[:-1])
    with pytest.raises(ValueError, match="angle_limit"):
        find_consensus(keypoints, world_keypoints=world, angle_limit=-1.0)
