"""Tests for humanoid_pose.consensus.clustering: silhouettes, binary clustering, approximate
pose."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.distance import cdist
from sklearn.metrics import silhouette_samples as sk_silhouette_samples

from humanoid_pose.consensus import clustering
from humanoid_pose.consensus.approximate import (
    ApproximatePose,
    approximate_pose,
    approximate_poses_per_level,
    circular_median,
)
from humanoid_pose.consensus.clustering import ClusteringResult, binary_silhouette_clustering
from humanoid_pose.consensus.mirror_alignment import (
    align_mirror_images,
    mirrored_features,
    swapped_features,
)
from humanoid_pose.consensus.silhouette import cluster_silhouettes, silhouette_samples
from humanoid_pose.errors import InvalidFeaturesError, InvalidKeypointsError
from humanoid_pose.skeleton import (
    KEYPOINT_INDEX,
    PART_INDEX,
    PARTS,
    feature_vector,
    mirror,
    normalize,
)
from tests.utils import STANDING_2D, assert_close, kp

# --- Synthetic poses: the standing pose with parts rotated about their proximal end. ---

_CHILDREN = {p.name: [q.name for q in PARTS if q.parent == p.name] for p in PARTS}


def _descendant_keypoints(part_name: str) -> list[int]:
    part = PARTS[PART_INDEX[part_name]]
    out = [KEYPOINT_INDEX[part.distal]]
    for child in _CHILDREN[part_name]:
        out += _descendant_keypoints(child)
    return sorted(set(out))


def posed(rotations: dict[str, float], base: np.ndarray = STANDING_2D) -> np.ndarray:
    """``base`` with each named limb part rotated by an angle in [rad] about its proximal end."""
    pose = base.copy()
    for part in PARTS:  # Parents first, so a child turns about its moved joint.
        angle = rotations.get(part.name, 0.0)
        if angle == 0.0:
            continue
        assert part.name != "torso", "posed() rotates limbs and head only"
        pivot = pose[KEYPOINT_INDEX[part.proximal]]
        c, s = np.cos(angle), np.sin(angle)
        rot = np.array([[c, -s], [s, c]])
        moved = _descendant_keypoints(part.name)
        pose[moved] = (pose[moved] - pivot) @ rot.T + pivot
    return pose


ARMS_UP = posed({"left_upper_arm": -2.6, "right_upper_arm": 2.6})
T_POSE = posed({"left_upper_arm": -1.5, "right_upper_arm": 1.5})
TREE = posed({"right_upper_leg": 1.2, "right_lower_leg": -2.4})
LUNGE = posed({"left_upper_leg": -0.9, "right_upper_leg": 0.6, "right_lower_leg": -0.5})
OTHER_POSES = (ARMS_UP, T_POSE, TREE, LUNGE)


def noisy_copies(pose: np.ndarray, n: int, rng: np.random.Generator, px: float) -> np.ndarray:
    """``n`` copies of ``pose`` with Gaussian noise of ``px`` [px] per coordinate."""
    return pose[None] + rng.normal(scale=px, size=(n, *pose.shape))


def random_poses(n: int, rng: np.random.Generator) -> np.ndarray:
    """Poses with every limb part rotated by an independent uniform angle (no majority)."""
    names = [p.name for p in PARTS if p.parent is not None]
    return np.stack(
        [posed(dict(zip(names, rng.uniform(-np.pi, np.pi, len(names))))) for _ in range(n)]
    )


def target_with_outliers(rng: np.random.Generator, n_target: int = 120, n_out: int = 80):
    """60 % noisy standing poses + 40 % outliers: other poses with random extra turns."""
    target = noisy_copies(STANDING_2D, n_target, rng, px=2.0)
    names = [p.name for p in PARTS if p.parent is not None]
    outliers = []
    for i in range(n_out):
        base = OTHER_POSES[i % len(OTHER_POSES)]
        turns = dict(zip(names, rng.normal(scale=0.35, size=len(names))))
        outliers.append(posed(turns, base) + rng.normal(scale=2.0, size=(14, 2)))
    keypoints = np.concatenate([target, np.stack(outliers)])
    order = rng.permutation(len(keypoints))  # Members must not be found by position.
    is_target = np.arange(len(keypoints)) < n_target
    return keypoints[order], is_target[order]


def test_all_names_resolve():
    for name in clustering.__all__:
        assert hasattr(clustering, name), name


def test_posed_keeps_part_lengths():
    pose = posed({"left_upper_arm": 1.0, "left_lower_arm": -0.5, "head": 0.3})
    a, b = kp("left_shoulder"), kp("left_elbow")
    assert np.isclose(
        np.linalg.norm(pose[a] - pose[b]), np.linalg.norm(STANDING_2D[a] - STANDING_2D[b])
    )
    assert_close(pose[kp("right_wrist")], STANDING_2D[kp("right_wrist")], 0.0, "untouched")


# --- Silhouettes ---


def test_silhouette_hand_computed():
    x = np.array([[0.0], [1.0], [10.0], [11.0], [13.0]])
    labels = [0, 0, 1, 1, 1]
    got = silhouette_samples(x, labels)
    # Point 0: a = 1, b = (10 + 11 + 13) / 3.  Point 2: a = (1 + 3) / 2, b = (10 + 9) / 2.
    b0 = 34 / 3
    assert got[0] == pytest.approx((b0 - 1) / b0, abs=1e-15)
    assert got[2] == pytest.approx((9.5 - 2) / 9.5, abs=1e-15)
    assert cluster_silhouettes(x, labels).mean[0] == pytest.approx(got[:2].mean(), abs=1e-15)


@pytest.mark.parametrize("k", [2, 3])
def test_exact_silhouette_matches_sklearn(rng, k):
    x = rng.normal(size=(400, 28))
    x[:150] += 1.5
    labels = rng.integers(0, k, len(x)) if k == 3 else (x[:, 0] > 0.7).astype(int)
    labels[7] = k  # A singleton cluster: its member gets 0, as in sklearn.
    want = sk_silhouette_samples(x, labels)
    # A tiny block forces many row/column blocks.
    got = silhouette_samples(x, labels, block_bytes=8 * 4096 * 10)
    assert_close(got, want, 1e-10, "silhouette vs sklearn")
    assert got[7] == 0.0


def test_exact_silhouette_with_duplicates_matches_exact_distances(rng):
    x = rng.normal(size=(120, 5))
    x[60:90] = x[60]  # Many identical points: their distances must be exactly 0.
    labels = (np.arange(120) >= 60).astype(int)
    want = sk_silhouette_samples(cdist(x, x), labels, metric="precomputed")
    assert_close(silhouette_samples(x, labels), want, 1e-12, "duplicates")


def test_sampled_silhouette_is_exact_when_sample_covers_clusters(rng):
    x = rng.normal(size=(600, 28))
    x[:200] += 1.0
    labels = np.arange(600) < 200
    exact = cluster_silhouettes(x, labels)
    full = cluster_silhouettes(x, labels, method="sampled", sample_size=600)
    assert full.method == "sampled" and exact.method == "exact"
    # Only the BLAS distance kernel differs from the exact path.
    assert_close(full.mean, exact.mean, 1e-9, "sampled with full sample")
    assert_close(full.standard_error, np.zeros(2), 0.0, "no sampling error")
    assert full.n_evaluated.tolist() == [400, 200]


def test_sampled_kernel_is_precise_far_from_the_origin(rng):
    # The BLAS kernel centres the data; without it |x|^2 ~ 3e11 would swamp distances ~7.
    x = rng.normal(size=(500, 28)) + 1e5
    labels = np.arange(500) < 200
    exact = cluster_silhouettes(x, labels).mean
    full = cluster_silhouettes(x, labels, method="sampled", sample_size=500).mean
    assert_close(full, exact, 1e-9, "offset data")


def test_sampled_silhouette_within_standard_errors_of_exact(rng):
    x = rng.normal(size=(4000, 28))
    x[:1500] += 0.8
    labels = (x[:, :3].sum(axis=1) > 1.2).astype(int)
    exact = cluster_silhouettes(x, labels).mean
    for seed in range(3):
        est = cluster_silhouettes(x, labels, method="sampled", sample_size=300, random_state=seed)
        assert (est.n_evaluated == 300).all()
        assert (est.standard_error > 0).all() and (est.standard_error < 0.02).all()
        # Tolerance: 4 standard errors (a 1-in-15,000 miss for a normal estimate).
        assert (np.abs(est.mean - exact) <= 4 * est.standard_error).all(), (est, exact)


def test_sampled_silhouette_standard_error_is_calibrated(rng):
    x = rng.normal(size=(4000, 28))
    x[:1500] += 0.8
    labels = (x[:, :3].sum(axis=1) > 1.2).astype(int)
    exact = cluster_silhouettes(x, labels).mean
    z = []
    for seed in range(12):
        # Reference sets of 400 < cluster sizes: a_i, b_i are estimates too.
        est = cluster_silhouettes(
            x, labels, method="sampled", sample_size=100, reference_size=400, random_state=seed
        )
        assert (est.n_reference == 400).all() and (est.n_evaluated == 100).all()
        z.append((est.mean - exact) / est.standard_error)
    z = np.array(z)
    # Every error within 4 standard errors; their RMS near 1 (a calibrated error bar).
    assert np.abs(z).max() <= 4.0, z
    assert 0.4 <= np.sqrt((z**2).mean()) <= 2.0, z


# --- Hierarchical binary clustering ---


def test_clustering_finds_target_among_outliers():
    rng = np.random.default_rng(1)
    keypoints, is_target = target_with_outliers(rng)
    features = feature_vector(normalize(keypoints))
    result = binary_silhouette_clustering(features, threshold=0.8)
    assert isinstance(result, ClusteringResult)
    assert result.converged, result.reason
    assert result.reason.startswith("converged at level")
    assert result.silhouette >= 0.8
    # Judged on the split that produced each kept cluster: earlier levels fell short.
    assert (result.kept_silhouettes[:-1] < 0.8).all()
    members = result.indices
    purity = is_target[members].mean()
    recall = is_target[members].sum() / is_target.sum()
    assert purity >= 0.95, purity
    assert recall >= 0.5, recall
    pose = approximate_pose(keypoints, members)
    # Tolerance: 0.02 box units, ~3.4 px of a 170 px person (the noise is 2 px).
    assert_close(pose.keypoints, normalize(STANDING_2D), 0.02, "approximate vs target")


def test_levels_partition_and_shrink():
    rng = np.random.default_rng(2)
    keypoints, _ = target_with_outliers(rng)
    result = binary_silhouette_clustering(feature_vector(normalize(keypoints)), threshold=0.95)
    previous = np.arange(result.n_input)
    assert result.n_levels >= 2
    for i, lv in enumerate(result.levels, start=1):
        assert lv.level == i
        assert lv.kept_size + lv.discarded_size == len(previous)
        both = np.sort(np.concatenate([lv.kept_indices, lv.discarded_indices]))
        assert np.array_equal(both, previous)
        assert lv.kept_silhouette >= lv.discarded_silhouette
        assert lv.silhouette_method == "exact" and lv.sample_size == len(previous)
        previous = lv.kept_indices
    assert np.array_equal(result.indices, previous)
    assert_close(result.kept_silhouettes, [lv.kept_silhouette for lv in result.levels], 0.0)


def test_no_consistent_majority_does_not_converge():
    rng = np.random.default_rng(3)
    features = feature_vector(normalize(random_poses(200, rng)))
    result = binary_silhouette_clustering(features, threshold=0.8, min_cluster_size=10)
    assert not result.converged
    assert "min_cluster_size=10" in result.reason, result.reason
    assert result.rejected is not None and result.rejected.kept_size < 10
    assert len(result.indices) >= 10
    assert (result.kept_silhouettes < 0.8).all()


def test_max_levels_stop():
    rng = np.random.default_rng(4)
    features = rng.normal(size=(300, 6))
    result = binary_silhouette_clustering(features, threshold=1.0, max_levels=2, min_cluster_size=1)
    assert not result.converged and result.n_levels == 2
    assert result.reason.startswith("max_levels=2 reached")
    assert np.array_equal(result.indices, result.levels[-1].kept_indices)


def test_singleton_split_keeps_the_blob(rng):
    features = rng.normal(scale=0.01, size=(50, 4))
    features[17] += 100.0  # One far outlier is peeled off alone.
    result = binary_silhouette_clustering(features, threshold=0.8, min_cluster_size=2)
    first = result.levels[0]
    assert first.discarded_indices.tolist() == [17]
    assert first.discarded_silhouette == 0.0  # Singleton convention.
    assert first.kept_silhouette > 0.99 and result.converged and result.n_levels == 1


def test_two_poses():
    features = np.array([[0.0, 0.0], [1.0, 1.0]])
    result = binary_silhouette_clustering(features)
    assert not result.converged and "min_cluster_size=5" in result.reason
    assert result.rejected.kept_silhouette == 0.0  # Two singletons.
    result = binary_silhouette_clustering(features, min_cluster_size=1)
    assert not result.converged and result.n_levels == 1
    assert result.reason == "cannot split fewer than 2 poses at level 2"
    assert result.indices.tolist() == [0]  # Tie of singletons: the lowest row is kept.


def test_tied_silhouettes_keep_the_larger_cluster():
    features = np.array([[10.0], [0.0], [10.0], [0.0], [10.0]])
    result = binary_silhouette_clustering(features, min_cluster_size=2)
    first = result.levels[0]
    assert first.kept_silhouette == first.discarded_silhouette == 1.0
    assert first.kept_indices.tolist() == [0, 2, 4]
    assert result.converged


def test_identical_poses_are_trivially_consistent():
    features = np.tile(np.arange(28.0), (30, 1))
    result = binary_silhouette_clustering(features)
    assert result.converged and result.n_levels == 0
    assert "identical" in result.reason
    assert np.array_equal(result.indices, np.arange(30))
    assert np.isnan(result.silhouette)


def test_identical_poses_after_a_split_have_silhouette_one(rng):
    features = np.zeros((40, 3))
    features[:10] = rng.normal(size=(10, 3)) * 5 + 50
    result = binary_silhouette_clustering(features, threshold=1.0)
    # a_i = 0 for identical members, so their cluster's silhouette is exactly 1.
    assert result.converged and result.n_levels == 1
    assert result.silhouette == 1.0
    assert np.array_equal(result.indices, np.arange(10, 40))


def test_min_cluster_size_refuses_split():
    rng = np.random.default_rng(5)
    features = rng.normal(size=(40, 3))
    features[:10] = 20.0 + 0.01 * rng.normal(size=(10, 3))  # A tight group of 10 wins.
    result = binary_silhouette_clustering(features, threshold=0.8, min_cluster_size=25)
    assert not result.converged and result.n_levels == 0
    assert result.rejected is not None
    assert np.array_equal(result.rejected.kept_indices, np.arange(10))
    assert result.rejected.kept_silhouette > 0.8  # Consistent, but too small.
    assert np.array_equal(result.indices, np.arange(40))
    assert "min_cluster_size=25 at level 1 (kept 10 of 40 poses" in result.reason


def test_same_seed_same_result_and_input_unmodified():
    rng = np.random.default_rng(6)
    keypoints, _ = target_with_outliers(rng)
    features = feature_vector(normalize(keypoints))
    before = features.copy()
    a = binary_silhouette_clustering(features, threshold=0.9, random_state=7)
    b = binary_silhouette_clustering(features, threshold=0.9, random_state=7)
    assert np.array_equal(features, before)
    assert np.array_equal(a.indices, b.indices) and a.reason == b.reason
    assert [lv.kept_silhouette for lv in a.levels] == [lv.kept_silhouette for lv in b.levels]
    with pytest.raises(ValueError):
        a.indices[0] = 1  # Results are frozen.


def test_auto_switches_from_sampled_to_exact():
    rng = np.random.default_rng(8)
    keypoints, is_target = target_with_outliers(rng, n_target=600, n_out=400)
    features = feature_vector(normalize(keypoints))
    result = binary_silhouette_clustering(
        features, threshold=0.9, exact_limit=700, sample_size=150, silhouette="auto"
    )
    methods = [lv.silhouette_method for lv in result.levels]
    assert methods[0] == "sampled" and result.levels[0].sample_size == 300
    assert result.levels[0].kept_silhouette_se > 0
    for lv in result.levels:
        n_split = lv.kept_size + lv.discarded_size
        assert lv.silhouette_method == ("exact" if n_split <= 700 else "sampled")
    exact = binary_silhouette_clustering(features, threshold=0.9, silhouette="exact")
    # Same k-means splits, so the first level's estimate must be near the exact value.
    lv_s, lv_e = result.levels[0], exact.levels[0]
    assert np.array_equal(lv_s.kept_indices, lv_e.kept_indices)
    assert abs(lv_s.kept_silhouette - lv_e.kept_silhouette) <= 4 * lv_s.kept_silhouette_se
    assert is_target[result.indices].mean() >= 0.95


@pytest.mark.parametrize(
    "features, match",
    [
        (np.zeros((0, 28)), "at least 2 poses"),
        (np.zeros((1, 28)), "at least 2 poses"),
        (np.zeros(28), r"shape \(N, D\)"),
        (np.zeros((4, 14, 2)), r"shape \(N, D\)"),
        (np.zeros((5, 0)), "at least one column"),
        (np.array([[0.0, 1.0], [np.nan, 2.0], [1.0, 1.0]]), "NaN or inf"),
    ],
)
def test_clustering_rejects_bad_features(features, match):
    with pytest.raises(InvalidFeaturesError, match=match):
        binary_silhouette_clustering(features)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"threshold": 1.5}, r"threshold must be a silhouette value in \[-1, 1\]"),
        ({"threshold": float("nan")}, "threshold"),
        ({"min_cluster_size": 0}, "min_cluster_size must be an integer >= 1"),
        ({"max_levels": 2.5}, "max_levels must be an integer >= 1"),
        ({"silhouette": "fast"}, "'auto', 'exact', 'sampled'"),
        ({"sample_size": 1}, "sample_size must be an integer >= 2"),
        ({"sample_size": 50, "reference_size": 20}, "reference_size must be an integer >= sample"),
        ({"n_init": 0}, "n_init"),
        ({"selection": "largest"}, "'silhouette', 'total'"),
    ],
)
def test_clustering_rejects_bad_parameters(rng, kwargs, match):
    with pytest.raises(ValueError, match=match):
        binary_silhouette_clustering(rng.normal(size=(20, 3)), **kwargs)


def test_silhouette_rejects_bad_labels(rng):
    x = rng.normal(size=(10, 2))
    with pytest.raises(InvalidFeaturesError, match=r"labels must have shape \(10,\)"):
        silhouette_samples(x, np.zeros(9))
    with pytest.raises(InvalidFeaturesError, match="between 2 and N-1"):
        silhouette_samples(x, np.zeros(10))
    with pytest.raises(ValueError, match="'exact', 'sampled'"):
        cluster_silhouettes(x, np.arange(10) % 2, method="approx")


# --- Circular median ---


def _arc_cost(angles, at):
    d = np.abs((np.asarray(angles) - at + np.pi) % (2 * np.pi) - np.pi)
    return d.sum()


def _angle_diff(a, b):
    return abs((a - b + np.pi) % (2 * np.pi) - np.pi)


def test_circular_median_across_plus_minus_pi():
    angles = [np.pi - 0.1, np.pi - 0.05, -np.pi + 0.02, -np.pi + 0.08, -np.pi + 0.1]
    # Sorted along the circle the middle one is pi + 0.02; the linear median is not.
    assert _angle_diff(circular_median(angles), -np.pi + 0.02) < 1e-12
    assert _angle_diff(np.median(angles), -np.pi + 0.02) > 0.05


def test_circular_median_minimises_arc_distance(rng):
    grid = np.linspace(-np.pi, np.pi, 20001)
    for n in (1, 2, 7, 50, 301):
        angles = rng.vonmises(2.5, 0.8, size=n)
        angles[: n // 5] = rng.uniform(-np.pi, np.pi, n // 5)  # Outliers.
        med = circular_median(angles)
        assert -np.pi <= med < np.pi
        best_grid = min(_arc_cost(angles, g) for g in grid)
        best_data = min(_arc_cost(angles, a) for a in angles)
        # Exact minimiser: no data angle does better (1e-9 [rad] round-off), grid agrees.
        assert _arc_cost(angles, med) <= best_data + 1e-9
        assert _arc_cost(angles, med) <= best_grid + 1e-9


def test_circular_median_ties_shift_and_mirror(rng):
    assert _angle_diff(circular_median([0.2, 0.4]), 0.3) < 1e-12  # Middle of a flat stretch.
    assert _angle_diff(circular_median([np.pi - 0.1, -np.pi + 0.1]), np.pi) < 1e-12
    assert circular_median([1.25]) == pytest.approx(1.25)
    angles = rng.vonmises(0.5, 3.0, size=40)
    med = circular_median(angles)
    for shift in (0.7, 3.0, -2.2):
        assert _angle_diff(circular_median(angles + shift), med + shift) < 1e-9
    assert _angle_diff(circular_median(np.pi - angles), np.pi - med) < 1e-9
    for bad in ([], [0.0, np.nan]):
        with pytest.raises(ValueError):
            circular_median(bad)


# --- Approximate pose ---


def test_single_member_cluster_equals_the_member():
    poses = np.stack([STANDING_2D, TREE, ARMS_UP])
    pose = approximate_pose(poses, np.array([1]))
    assert isinstance(pose, ApproximatePose)
    assert_close(pose.keypoints, normalize(TREE), 1e-12, "single member")
    assert_close(pose.median_keypoints, normalize(TREE), 0.0, "median of one")
    assert_close(pose.member_distances, [0.0], 1e-12)
    assert pose.member_indices.tolist() == [1]


def test_approximate_pose_of_noisy_copies(rng):
    poses = noisy_copies(TREE, 200, rng, px=2.0)
    pose = approximate_pose(poses)
    # Tolerance 0.01 box units (1.7 px of 170 px), for 2 px noise on 200 copies.
    assert_close(pose.keypoints, normalize(TREE), 0.01, "rebuilt")
    assert_close(pose.median_keypoints, normalize(TREE), 0.01, "median keypoints")


def test_median_resists_a_wrong_limb_in_a_minority(rng):
    good = noisy_copies(STANDING_2D, 70, rng, px=1.0)
    bad = noisy_copies(posed({"left_lower_arm": -1.6}), 30, rng, px=1.0)
    poses = np.concatenate([good, bad])
    pose = approximate_pose(poses)
    wrist = kp("left_wrist")
    target = normalize(STANDING_2D)[wrist]
    assert np.linalg.norm(pose.keypoints[wrist] - target) < 0.015
    # The mean would be dragged far off: the reason the paper takes medians.
    assert np.linalg.norm(normalize(poses)[:, wrist].mean(0) - target) > 0.05
    assert set(pose.closest(60).tolist()) <= set(range(70))


def _mirrored_part(name: str) -> str:
    for a, b in (("left_", "right_"), ("right_", "left_")):
        if name.startswith(a):
            return b + name[len(a) :]
    return name


PART_MIRROR = np.array([PART_INDEX[_mirrored_part(p.name)] for p in PARTS])


def test_approximate_pose_mirror_symmetry(rng):
    poses = np.concatenate(
        [noisy_copies(LUNGE, 25, rng, px=3.0), noisy_copies(TREE, 10, rng, px=3.0)]
    )
    pose = approximate_pose(poses)
    mirrored = approximate_pose(mirror(poses))
    # Tolerance: round-off only (1e-9 box units, 1e-9 [rad]).
    assert_close(mirrored.keypoints, mirror(pose.keypoints, axis_x=0.5), 1e-9, "mirror")
    assert_close(mirrored.part_lengths, pose.part_lengths[PART_MIRROR], 1e-12, "lengths")
    flipped = np.pi - pose.part_angles[PART_MIRROR]  # x -> -x turns atan2(y, x) into pi - it.
    diff = (mirrored.part_angles - flipped + np.pi) % (2 * np.pi) - np.pi
    assert_close(diff, np.zeros(10), 1e-9, "angles")
    assert_close(mirrored.member_distances, pose.member_distances, 1e-9, "distances")


def test_tilted_torso_carries_shoulders_and_hips():
    theta = 0.6
    c, s = np.cos(theta), np.sin(theta)
    tilted = (STANDING_2D - 100.0) @ np.array([[c, -s], [s, c]]).T  # Whole body tilted.
    pose = approximate_pose(np.stack([tilted, tilted + 5.0, tilted * 1.5]))
    assert_close(pose.keypoints, normalize(tilted), 1e-12, "tilted")


def test_ranking_puts_exact_copy_first(rng):
    poses = noisy_copies(STANDING_2D, 30, rng, px=3.0)
    poses[12] = STANDING_2D
    pose = approximate_pose(poses, np.arange(5, 30))
    assert pose.closest(1).tolist() == [12]
    ranking = pose.ranking()
    assert sorted(ranking.tolist()) == list(range(5, 30))
    d = dict(zip(pose.member_indices.tolist(), pose.member_distances))
    assert all(d[a] <= d[b] for a, b in zip(ranking[:-1], ranking[1:]))
    with pytest.raises(ValueError, match=r"k must be an integer in \[1, 25\]"):
        pose.closest(26)


def test_poses_per_level_sharpen():
    rng = np.random.default_rng(1)
    keypoints, _ = target_with_outliers(rng)
    result = binary_silhouette_clustering(feature_vector(normalize(keypoints)), threshold=0.8)
    per_level = approximate_poses_per_level(keypoints, result)
    assert len(per_level) == result.n_levels
    assert np.array_equal(per_level[-1].member_indices, result.indices)
    target = normalize(STANDING_2D)
    err_all = np.abs(approximate_pose(keypoints).keypoints - target).max()
    err_last = np.abs(per_level[-1].keypoints - target).max()
    assert err_last < err_all
    with pytest.raises(InvalidKeypointsError, match=r"shape \(200, 14, 2\)"):
        approximate_poses_per_level(keypoints[:10], result)


@pytest.mark.parametrize(
    "keypoints, indices, error, match",
    [
        (np.zeros((0, 14, 2)), None, InvalidKeypointsError, "empty batch"),
        (np.zeros((3, 13, 2)), None, InvalidKeypointsError, r"\(N, 14, 2\)"),
        (np.stack([STANDING_2D, STANDING_2D * np.nan]), None, InvalidKeypointsError, r"rows \[1\]"),
        (np.stack([STANDING_2D] * 3), np.array([0, 3]), ValueError, r"in \[0, 3\)"),
        (np.stack([STANDING_2D] * 3), np.array([], dtype=int), ValueError, "non-empty"),
        (np.stack([STANDING_2D] * 3), np.array([0.0, 1.0]), ValueError, "integer"),
        (np.stack([STANDING_2D, np.ones((14, 2))]), None, InvalidKeypointsError, "collapsed"),
    ],
)
def test_approximate_pose_rejects_bad_input(keypoints, indices, error, match):
    with pytest.raises(error, match=match):
        approximate_pose(keypoints, indices)


def test_nan_outside_the_cluster_is_ignored():
    poses = np.stack([STANDING_2D, STANDING_2D * np.nan, TREE])
    pose = approximate_pose(poses, np.array([0]))
    assert_close(pose.keypoints, normalize(STANDING_2D), 1e-12)


# ------------------------------------------------------------ squared Euclidean
@pytest.mark.parametrize("n_clusters", [2, 3])
def test_sqeuclidean_silhouette_matches_sklearn(n_clusters):
    from sklearn.metrics import silhouette_samples as sk_silhouette

    rng = np.random.default_rng(7)
    x = rng.normal(size=(90, 28))
    labels = rng.integers(n_clusters, size=90)
    ours = silhouette_samples(x, labels, metric="sqeuclidean")
    np.testing.assert_allclose(ours, sk_silhouette(x, labels, metric="sqeuclidean"), atol=1e-10)


def test_sqeuclidean_closed_form_matches_the_pairwise_sums(rng):
    """The closed form (cluster mean and scatter) against the pairwise sums and
    scikit-learn, on features far from the origin with duplicates and a
    singleton: within 1e-9 (``benchmarks/bench_clustering.py`` on 8,000 poses:
    1e-14 from scikit-learn, 6 ms against the pairwise 0.8 s)."""
    from sklearn.metrics import silhouette_samples as sk_silhouette

    from humanoid_pose.consensus import silhouette as sil

    x = 1e3 + rng.normal(size=(200, 28))
    x[10:20] = x[0]  # Duplicates.
    labels = rng.integers(3, size=200)
    labels[199] = 3  # A singleton cluster.
    codes, k = sil._as_labels(labels, len(x))
    rows = np.arange(len(x))
    closed = sil._sqeuclidean_sums_closed(x, codes, k, rows)
    onehot = np.eye(k)[codes]
    pairwise = ((x[:, None, :] - x[None, :, :]) ** 2).sum(axis=-1) @ onehot
    np.testing.assert_allclose(closed, pairwise, rtol=1e-9)
    ours = sil.silhouette_samples(x, labels, metric="sqeuclidean")
    np.testing.assert_allclose(ours, sk_silhouette(x, labels, metric="sqeuclidean"), atol=1e-9)
    assert ours[199] == 0.0


def test_auto_is_exact_at_any_size_for_squared_distances():
    rng = np.random.default_rng(8)
    keypoints, _ = target_with_outliers(rng, n_target=600, n_out=400)
    features = feature_vector(normalize(keypoints))
    result = binary_silhouette_clustering(
        features, threshold=0.9, exact_limit=100, silhouette="auto", metric="sqeuclidean"
    )
    assert {lv.silhouette_method for lv in result.levels} == {"exact"}


def test_sqeuclidean_sampled_equals_exact_when_the_sample_covers_the_clusters():
    rng = np.random.default_rng(8)
    x = np.concatenate([rng.normal(0, 1, (40, 28)), rng.normal(3, 1, (30, 28))])
    labels = np.repeat([0, 1], [40, 30])
    exact = cluster_silhouettes(x, labels, method="exact", metric="sqeuclidean")
    sampled = cluster_silhouettes(
        x, labels, method="sampled", sample_size=40, reference_size=40, metric="sqeuclidean"
    )
    np.testing.assert_allclose(sampled.mean, exact.mean, atol=1e-9)


def test_squared_distances_give_higher_silhouettes_on_one_blob():
    # One homogeneous blob: plain Euclidean splits stay far below 0.8, squared
    # ones are higher (why learn_pose uses "sqeuclidean"; see the module docstring).
    rng = np.random.default_rng(9)
    # Pose features vary along few directions: a 2-D blob embedded in 28-D.
    x = rng.normal(size=(300, 2)) @ rng.normal(size=(2, 28))
    eu = clustering.binary_silhouette_clustering(x, max_levels=1)
    sq = clustering.binary_silhouette_clustering(x, max_levels=1, metric="sqeuclidean")
    assert eu.metric == "euclidean" and sq.metric == "sqeuclidean"
    assert eu.levels[0].kept_silhouette < 0.45  # Measured 0.35 for a 2-D Gaussian.
    assert sq.levels[0].kept_silhouette > eu.levels[0].kept_silhouette + 0.1


@pytest.mark.parametrize("metric", ["cityblock", "", None])
def test_unknown_metric(metric):
    with pytest.raises(ValueError, match="metric"):
        clustering.binary_silhouette_clustering(np.eye(6), metric=metric)


# ---------------------------------------------------------------- mirror images
def _one_arm_up(rng, n, mirrored):
    from humanoid_pose.skeleton import mirror

    pose = STANDING_2D.copy()
    pose[6] = [90.0, 10.0]  # The left wrist raised high to the side.
    out = []
    for _ in range(n):
        p = pose + rng.normal(0, 1.0, size=(14, 2))
        out.append(mirror(p, axis_x=50.0) if mirrored else p)
    return out


def test_mirror_alignment_flips_the_minority_handedness():
    rng = np.random.default_rng(11)
    batch = np.stack(_one_arm_up(rng, 7, False) + _one_arm_up(rng, 4, True))
    before = batch.copy()
    aligned = align_mirror_images(batch)
    np.testing.assert_array_equal(batch, before)
    assert aligned.mirrored.tolist() == [False] * 7 + [True] * 4
    # After alignment all members raise the same (left) wrist: one consistent group.
    wrist_x = aligned.keypoints[:, KEYPOINT_INDEX["left_wrist"], 0]
    assert np.ptp(wrist_x) < 0.05
    # Aligning again changes nothing.
    again = align_mirror_images(aligned.keypoints)
    assert not again.mirrored.any()


def test_mirror_alignment_keeps_one_handedness():
    """Tree pose on the right leg only: nothing to align, so nothing may be flipped.

    The pose is asymmetric (its mirror image is 0.2 box units away), so a flip
    changes the result; a symmetric pose would pass whatever the alignment did."""
    rng = np.random.default_rng(12)
    batch = TREE + rng.normal(0, 0.5, size=(9, 14, 2))
    truth = normalize(TREE)
    assert np.abs(mirror(truth, axis_x=0.5) - truth).max() > 0.2  # Flips are visible.
    aligned = align_mirror_images(batch)
    assert not aligned.mirrored.any()
    np.testing.assert_allclose(aligned.keypoints, normalize(batch), atol=1e-12)
    assert_close(approximate_pose(aligned.keypoints).keypoints, truth, atol=0.02)


@pytest.mark.parametrize("bad", [np.zeros((3, 13, 2)), np.full((3, 14, 2), np.nan)])
def test_mirror_alignment_bad_input(bad):
    with pytest.raises(ValueError):
        align_mirror_images(bad)


def test_swapped_and_mirrored_features_are_the_features_of_the_swapped_and_mirrored_poses(rng):
    poses = normalize(random_poses(6, rng))
    f = feature_vector(poses)
    from humanoid_pose.skeleton import MIRROR_PERMUTATION

    assert_close(swapped_features(f), feature_vector(poses[:, MIRROR_PERMUTATION]), 1e-12)
    assert_close(mirrored_features(f), feature_vector(mirror(poses, axis_x=0.5)), 1e-12)
    assert not np.allclose(swapped_features(f), f)  # Asymmetric poses: it moves.


def test_approximate_pose_of_more_members_than_its_median_sample(rng):
    """Above 100,000 members the medians come from a seeded sample: the pose stays
    within 2e-3 box units of the noise-free one (noise 0.5 px of 170), and every
    member still gets its distance."""
    n = 120_000
    poses = TREE[None] + rng.normal(scale=0.5, size=(n, 14, 2))
    pose = approximate_pose(normalize(poses), normalized=True)
    assert len(pose.member_distances) == n
    assert_close(pose.keypoints, normalize(TREE), atol=2e-3)
    small = approximate_pose(poses[:1000])
    assert_close(
        small.keypoints, approximate_pose(normalize(poses[:1000]), normalized=True).keypoints, 1e-12
    )
