"""The consensus step as one call: detected 2D poses -> the cluster that agrees.

:func:`find_consensus` runs, over (N, 14, 2) detected keypoints [px], what the
paper's section 4 does in several calls, and goes past it where contaminated sets
shaped like search results (about half the posture, the rest related postures,
random limbs, and detections whose left/right labels the estimator swapped) broke
it:

1. **normalize** every pose into the unified box and, with ``mirror_invariant``,
   bring it to the majority's handedness
   (:func:`~humanoid_pose.consensus.mirror_alignment.align_mirror_images`);
2. **left/right labels per detection**: a pose whose label-swapped version (left
   and right keypoints exchanged, positions kept) has a feature vector nearer to
   the reference than its own by more than ``swap_margin`` (relative) is swapped
   back. The reference is first the per-feature median of all poses, later the
   consensus median (step 4). Mirror alignment does not catch this: it reflects
   whole images;
3. **hierarchical binary clustering** (Figure 5,
   :func:`~humanoid_pose.consensus.clustering.binary_silhouette_clustering`) with the
   ``selection="total"`` rule: of the two clusters of a split, the one whose
   members' silhouettes sum higher is kept (size x average), so a small, very
   tight minority cannot win a split on its average alone; with ``split_alpha``
   (default) a split is first tested for being a cut through one normal cluster
   (G-means, :mod:`~humanoid_pose.consensus.unimodality`), and a set whose split is not
   significant is one posture and ends the hierarchy, converged: the paper's
   rule separates a posture from outliers but splits a set that is all the
   posture until it falls below the minimum cluster size;
4. **consensus set** (beyond the paper): the hierarchy stops at the first level
   whose kept cluster reaches the silhouette threshold, and with squared-Euclidean
   silhouettes that is often level 1, where a third of the kept cluster can still
   be related postures, while good members of the posture were discarded at
   earlier splits. From the hierarchy's final cluster ``C``, with ``m`` its
   per-feature median and ``r = radius_factor * median_{i in C} |f_i - m|``, the
   consensus set is every pose within ``r`` of ``m``; ``m`` is re-estimated on the
   set (and each pose's labels re-checked against it) until the set no longer
   changes (at most ``max_refinements`` rounds); ``r`` stays fixed, so the set
   cannot grow without bound. It is applied only when the hierarchy converged
   (after a unimodal stop at level 0, ``C`` is every pose).
   The first split is the coarsest "the posture or not": a pose it sent to the
   other side is not taken back when it is clearly nearer the mean of that side
   than ``m`` (squared distance to ``m`` at least ``rival_ratio`` times that to
   the mean); poses discarded at later splits (the posture seen otherwise) are
   judged by the radius alone. Without that test the squat's set on the rendered
   library took back the weak lunge and standing poses its first split had set
   apart (purity 0.82);
   4b. with the poses' 3D keypoints (BlazePose's world keypoints), the **joint-angle
   check** (:mod:`~humanoid_pose.consensus.joint_angles`): a member three of whose
   knee, elbow and hip angles lie far from the set's takes another posture's shape
   (goddess pose among warrior IIs: purity 0.83 -> 0.90 on the real-photo set);
5. the **approximate pose** (section 4.3) of the consensus set and of every level.

Rows are kept in input order throughout: ``indices`` index the input. Ground
truth never enters; :func:`purity_recall` scores a result against it afterwards.

Over CONTRIBUTING.md's 300 lines because it is one step: the label check, the consensus
set and the result that carries the hierarchy's levels belong to
:func:`find_consensus` (the paper's parts it calls live in
:mod:`~humanoid_pose.consensus.clustering`, :mod:`~humanoid_pose.consensus.silhouette`,
:mod:`~humanoid_pose.consensus.approximate` and :mod:`~humanoid_pose.consensus.mirror_alignment`).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
import numpy.typing as npt

from humanoid_pose.consensus.approximate import ApproximatePose, approximate_pose
from humanoid_pose.consensus.clustering import (
    DEFAULT_THRESHOLD,
    ClusteringLevel,
    ClusteringResult,
    binary_silhouette_clustering,
)
from humanoid_pose.consensus.joint_angles import (
    DEFAULT_ANGLE_LIMIT,
    angle_outliers,
    joint_angles,
)
from humanoid_pose.consensus.mirror_alignment import (
    align_mirror_images,
    reference_median,
    squared_distances,
    swapped_features,
)
from humanoid_pose.consensus.silhouette import DEFAULT_EXACT_LIMIT, cluster_silhouettes
from humanoid_pose.consensus.unimodality import DEFAULT_MAX_UNIMODAL_SPREAD, DEFAULT_SPLIT_ALPHA
from humanoid_pose.errors import InvalidKeypointsError
from humanoid_pose.skeleton import MIRROR_PERMUTATION, as_keypoints, feature_vector, normalize

__all__ = [
    "DEFAULT_RADIUS_FACTOR",
    "DEFAULT_RIVAL_RATIO",
    "DEFAULT_SWAP_MARGIN",
    "ConsensusResult",
    "LevelScores",
    "SideChoice",
    "find_consensus",
    "canonicalize_sides",
    "purity_recall",
]

_log = logging.getLogger(__name__)

# Consensus radius in medians of the hierarchy's final cluster's distances to its
# median. On the rendered library (300 images, every catalog posture) 2.0 kept
# purity >= 0.97 but recall fell to 0.63 on lunge; 3.0 let squat and tree pose
# grow into their related postures (purity 0.58, 0.84).
DEFAULT_RADIUS_FACTOR = 2.5
# A pose's labels are swapped back when the swapped version is nearer the
# reference by more than this share of its own distance (near ties, e.g. side
# views whose left and right overlap, stay as detected).
DEFAULT_SWAP_MARGIN = 0.1
# A pose the first split discarded stays out of the consensus set when its squared
# distance to the set's median is at least this many times its squared distance to
# the mean of the side it was discarded into (1.5: about 1.22 times farther). On
# the rendered library at 300 images (seed 0) squat's purity is 0.99 at 1.2, 0.97
# at 1.5 and 0.94 at 2.0 (0.82 without the test); star's recall is 0.80 at 1.0
# and 0.84 from 1.2 up; the other postures do not change.
DEFAULT_RIVAL_RATIO = 1.5
_MAX_REFINEMENTS = 10  # Rounds of the consensus set; on the library it settled in 2-6.


class SideChoice(NamedTuple):
    """Poses with their left/right labels as :func:`canonicalize_sides` chose them."""

    keypoints: np.ndarray
    """(N, 14, 2) the poses, each as given or with its labels swapped."""
    swapped: np.ndarray
    """(N,) True where the labels were swapped."""
    features: np.ndarray
    """(N, 28) feature vectors of ``keypoints``."""


def canonicalize_sides(
    keypoints: npt.ArrayLike,
    reference: npt.ArrayLike | None = None,
    *,
    margin: float = DEFAULT_SWAP_MARGIN,
    n_iter: int = 10,
    features: npt.ArrayLike | None = None,
) -> SideChoice:
    """Swap back the left/right labels of detections that have them swapped.

    A detection with swapped labels keeps every keypoint where it is but calls
    the left wrist the right one (and so on). Its feature vector is then far
    from the posture's, while that of its label-swapped version (the keypoints
    permuted by :data:`~humanoid_pose.skeleton.MIRROR_PERMUTATION`) is near. A
    pose is swapped when the swapped version's features are nearer to the
    reference than its own by more than ``margin`` of its own distance.

    Args:
        keypoints: (N, 14, 2) normalized poses without missing keypoints.
        reference: (28,) features to compare against; None: the per-feature
            median of the current choices, re-estimated until no choice changes
            (at most ``n_iter`` rounds; the first is the poses as given).
        margin: Relative gain a swap must bring, in [0, 1).
        n_iter: Largest number of rounds when ``reference`` is None, >= 1.
        features: (N, 28) feature vectors of ``keypoints`` when already known
            (saves computing them); those of the swapped poses are a column
            permutation of them
            (:func:`~humanoid_pose.consensus.mirror_alignment.swapped_features`).

    Returns:
        A :class:`SideChoice`. The input is not modified. Above 100,000 poses
        each median reference is taken over a seeded sample of 100,000.

    Raises:
        InvalidKeypointsError: On a wrong shape or missing keypoints.
        ValueError: On a margin outside [0, 1), a bad reference or ``n_iter`` < 1.
    """
    arr, _ = as_keypoints(keypoints, dim=2)
    if not np.isfinite(arr).all():
        raise InvalidKeypointsError("keypoints must have no missing (NaN) keypoint.")
    if not (np.isfinite(margin) and 0.0 <= margin < 1.0):
        raise ValueError(f"margin must lie in [0, 1). Got {margin!r}.")
    if not (isinstance(n_iter, int | np.integer) and n_iter >= 1):
        raise ValueError(f"n_iter must be an integer >= 1. Got {n_iter!r}.")
    f_as_is = feature_vector(arr) if features is None else np.asarray(features, dtype=float)
    if f_as_is.shape != (len(arr), 28):
        raise ValueError(f"features must have shape ({len(arr)}, 28). Got {f_as_is.shape}.")
    f_swapped = swapped_features(f_as_is)
    if reference is not None:
        ref = np.asarray(reference, dtype=float)
        if ref.shape != (f_as_is.shape[1],) or not np.isfinite(ref).all():
            raise ValueError(
                f"reference must be a finite vector of shape ({f_as_is.shape[1]},). "
                f"Got {ref.shape}."
            )
        rounds = 1
    else:
        ref = reference_median(f_as_is)
        rounds = int(n_iter)
    choice = np.zeros(len(arr), dtype=bool)
    sq_as_is, sq_swapped = (f_as_is**2).sum(axis=1), (f_swapped**2).sum(axis=1)
    keep = (1.0 - margin) ** 2
    for i in range(rounds):
        d_as_is = squared_distances(f_as_is, sq_as_is, ref)
        d_swapped = squared_distances(f_swapped, sq_swapped, ref)
        new_choice = d_swapped < keep * d_as_is
        if i > 0 and np.array_equal(new_choice, choice):
            break
        choice = new_choice
        if reference is None:
            ref = reference_median(np.where(choice[:, None], f_swapped, f_as_is))
    out = arr.copy()
    out[choice] = arr[choice][:, MIRROR_PERMUTATION]
    return SideChoice(out, choice, np.where(choice[:, None], f_swapped, f_as_is))


class LevelScores(NamedTuple):
    """Purity and recall of every level and of the final cluster, against ground truth."""

    purity: np.ndarray
    """(n_levels,) share of each level's kept cluster that is the target."""
    recall: np.ndarray
    """(n_levels,) share of the target poses in each level's kept cluster."""
    final_purity: float
    """Purity of the final (consensus) cluster; NaN when it is empty."""
    final_recall: float
    """Recall of the final cluster; NaN when there is no target pose."""
    n_target: int
    """Number of input poses that are the target."""


def _scores(members: np.ndarray, target: np.ndarray) -> tuple[float, float]:
    hits = int(target[members].sum())
    purity = hits / len(members) if len(members) else float("nan")
    recall = hits / int(target.sum()) if target.any() else float("nan")
    return purity, recall


@dataclass(frozen=True)
class ConsensusResult:
    """Outcome of :func:`find_consensus`.

    Exposes the attributes of a :class:`~humanoid_pose.consensus.clustering.ClusteringResult`
    (``indices``, ``levels``, ``converged``, ``reason``, ``threshold``,
    ``metric``, ``n_input``, ``silhouette``, ...) so it can stand where one did;
    ``indices`` is the consensus set, ``clustering`` the hierarchy behind it.
    """

    indices: np.ndarray
    """(n,) sorted input rows of the final cluster (the consensus set)."""
    clustering: ClusteringResult
    """The hierarchical binary clustering (its ``indices``: the hierarchy's final cluster)."""
    keypoints: np.ndarray
    """(N, 14, 2) every input pose normalized, mirror-aligned and with its labels
    as chosen (box units); ``keypoints[indices]`` are the members."""
    features: np.ndarray
    """(N, 28) feature vectors of ``keypoints``."""
    mirrored: np.ndarray
    """(N,) True where the pose was mirrored to the majority's handedness."""
    swapped: np.ndarray
    """(N,) True where the pose's left/right labels were swapped back."""
    approximate_pose: ApproximatePose
    """The approximate pose of the final cluster."""
    level_poses: tuple[ApproximatePose, ...]
    """The approximate pose of each level's kept cluster (Figures 6-8)."""
    consensus_silhouette: float
    """Average silhouette of the final cluster against all other poses (the
    partition final cluster / rest, with ``metric``; exact up to 10,000 poses,
    sampled above); NaN when undefined."""
    radius: float
    """Consensus radius in feature units (NaN when the set was not refined)."""
    refinements: int
    """Rounds the consensus set took (0 when not refined)."""
    angle_outliers: int = 0
    """Poses the joint-angle check (step 4b) took out of the consensus set."""

    def __post_init__(self) -> None:
        n = self.clustering.n_input
        idx = np.asarray(self.indices)
        if idx.ndim != 1 or not np.issubdtype(idx.dtype, np.integer):
            raise ValueError(f"indices must be a 1-D integer array. Got {idx.shape} {idx.dtype}.")
        shapes = {"keypoints": (n, 14, 2), "mirrored": (n,), "swapped": (n,)}
        for name, shape in shapes.items():
            arr = np.asarray(getattr(self, name))
            if arr.shape != shape:
                raise ValueError(f"{name} must have shape {shape}. Got {arr.shape}.")
        for name in ("indices", "keypoints", "features", "mirrored", "swapped"):
            arr = np.array(getattr(self, name))
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)
        object.__setattr__(self, "level_poses", tuple(self.level_poses))

    # The ClusteringResult surface, so the pipeline and report read either.
    @property
    def levels(self) -> tuple[ClusteringLevel, ...]:
        """The hierarchy's accepted splits, level 1 first."""
        return self.clustering.levels

    @property
    def converged(self) -> bool:
        """Whether the hierarchy reached the silhouette threshold."""
        return self.clustering.converged

    @property
    def reason(self) -> str:
        """Why the hierarchy stopped, and what the consensus set made of it."""
        c = self.clustering
        reason = c.reason
        if self.refinements:
            reason += (
                f"; consensus set of {len(self.indices) + self.angle_outliers} poses within "
                f"radius {self.radius:.3f} of the median (hierarchy: {len(c.indices)})"
            )
        if self.angle_outliers:
            reason += f"; {self.angle_outliers} bending a joint unlike the set taken out"
        return reason

    @property
    def stopping_rule(self) -> str:
        """Which rule ended the hierarchy (``ClusteringResult.stopping_rule``)."""
        return self.clustering.stopping_rule

    @property
    def threshold(self) -> float:
        return self.clustering.threshold

    @property
    def metric(self) -> str:
        return self.clustering.metric

    @property
    def n_input(self) -> int:
        return self.clustering.n_input

    @property
    def n_levels(self) -> int:
        return self.clustering.n_levels

    @property
    def silhouette(self) -> float:
        """The last level's kept silhouette (the hierarchy's stopping value)."""
        return self.clustering.silhouette

    @property
    def kept_silhouettes(self) -> np.ndarray:
        return self.clustering.kept_silhouettes

    @property
    def discarded_silhouettes(self) -> np.ndarray:
        return self.clustering.discarded_silhouettes

    @property
    def member_keypoints(self) -> np.ndarray:
        """(n, 14, 2) the final cluster's normalized, aligned poses (for the lifting)."""
        return self.keypoints[self.indices]

    @property
    def n_swapped(self) -> int:
        """Members of the final cluster whose labels were swapped back."""
        return int(self.swapped[self.indices].sum())

    @property
    def n_mirrored(self) -> int:
        """Members of the final cluster that were mirrored."""
        return int(self.mirrored[self.indices].sum())


def purity_recall(result: ConsensusResult | ClusteringResult, target: npt.ArrayLike) -> LevelScores:
    """Score a clustering against ground truth: purity and recall per level and final.

    Args:
        result: A :class:`ConsensusResult` or a
            :class:`~humanoid_pose.consensus.clustering.ClusteringResult`.
        target: (N,) True for the input poses that are the posture sought.

    Returns:
        A :class:`LevelScores`.

    Raises:
        ValueError: When ``target`` is not (N,) for the result's N inputs.
    """
    t = np.asarray(target, dtype=bool)
    if t.shape != (result.n_input,):
        raise ValueError(f"target must have shape ({result.n_input},). Got {t.shape}.")
    per_level = [_scores(np.asarray(lv.kept_indices), t) for lv in result.levels]
    final = _scores(np.asarray(result.indices), t)
    return LevelScores(
        purity=np.array([p for p, _ in per_level]),
        recall=np.array([r for _, r in per_level]),
        final_purity=final[0],
        final_recall=final[1],
        n_target=int(t.sum()),
    )


def find_consensus(
    keypoints_2d: npt.ArrayLike,
    *,
    threshold: float = DEFAULT_THRESHOLD,
    metric: str = "sqeuclidean",
    mirror_invariant: bool = True,
    canonicalize: bool = True,
    selection: str = "total",
    radius_factor: float | None = DEFAULT_RADIUS_FACTOR,
    swap_margin: float = DEFAULT_SWAP_MARGIN,
    rival_ratio: float | None = DEFAULT_RIVAL_RATIO,
    split_alpha: float | None = DEFAULT_SPLIT_ALPHA,
    world_keypoints: npt.ArrayLike | None = None,
    angle_limit: float | None = DEFAULT_ANGLE_LIMIT,
    random_state: int = 0,
    **clustering_kwargs,
) -> ConsensusResult:
    """The consensus step: the final cluster of poses that agree, and its approximate pose.

    See the module docstring for the steps and why each goes past the paper.

    Args:
        keypoints_2d: (N, 14, 2) detected poses in [px] (or any unit), N >= 2,
            without missing keypoints (filter implausible poses first).
        threshold: Silhouette at which the hierarchy stops (the paper: 0.8).
        metric: Distance of the silhouette: ``"sqeuclidean"`` (default, as
            :func:`~humanoid_pose.learn_pose` uses) or ``"euclidean"``.
        mirror_invariant: Bring every pose to the majority's handedness first.
        canonicalize: Swap back left/right labels per detection (step 2).
        selection: ``"total"`` (default) or ``"silhouette"`` (the paper's rule);
            see :func:`~humanoid_pose.consensus.clustering.binary_silhouette_clustering`.
        radius_factor: Consensus radius in medians of the hierarchy's final
            cluster's distances to its median (step 4), > 0; None returns the
            hierarchy's final cluster.
        swap_margin: Relative gain a label swap must bring, in [0, 1).
        rival_ratio: > 0; a pose the first split discarded stays out of the
            consensus set when its squared distance to the set's median is at
            least ``rival_ratio`` times its squared distance to the mean of the
            discarded side (step 4); None: the radius alone decides.
        split_alpha: Significance level of the hierarchy's unimodality stop
            (:mod:`~humanoid_pose.consensus.unimodality`): a set whose 2-means split is
            not significant is one posture and ends the hierarchy, converged, so
            a set that is all the posture converges, provided it is compact
            (spread at most ``max_unimodal_spread``, default
            :data:`~humanoid_pose.consensus.unimodality.DEFAULT_MAX_UNIMODAL_SPREAD`, which
            ``clustering_kwargs`` may override). None: the paper's silhouette
            rule alone.
        world_keypoints: (N, 14, 3) each pose's 3D keypoints [m] as its estimator
            gave them (BlazePose world keypoints, NaN where missing), for the
            joint-angle check (step 4b); None: no check.
        angle_limit: > 0; with ``world_keypoints``, a member of the consensus set
            three of whose knee, elbow and hip angles are more than this many robust
            deviations from the set's median is taken out
            (:func:`~humanoid_pose.consensus.joint_angles.angle_outliers`); None: no
            check.
        random_state: Seed of k-means and of the sampled silhouette.
        **clustering_kwargs: Passed on to
            :func:`~humanoid_pose.consensus.clustering.binary_silhouette_clustering`
            (``min_cluster_size``, ``max_levels``, ``silhouette``, ...).

    Returns:
        A :class:`ConsensusResult`. When the hierarchy does not converge,
        ``converged`` is False, ``reason`` says why and ``indices`` is the
        hierarchy's last kept set.

    Raises:
        InvalidKeypointsError: On a wrong shape or missing keypoints.
        InvalidFeaturesError: With fewer than 2 poses.
        ValueError: On out-of-range parameters.
    """
    if radius_factor is not None and not (np.isfinite(radius_factor) and radius_factor > 0):
        raise ValueError(f"radius_factor must be None or > 0. Got {radius_factor!r}.")
    if rival_ratio is not None and not (np.isfinite(rival_ratio) and rival_ratio > 0):
        raise ValueError(f"rival_ratio must be None or > 0. Got {rival_ratio!r}.")
    if angle_limit is not None and not (np.isfinite(angle_limit) and angle_limit > 0):
        raise ValueError(f"angle_limit must be None or > 0. Got {angle_limit!r}.")
    arr, batched = as_keypoints(keypoints_2d, dim=2)
    if world_keypoints is not None:
        world = np.asarray(world_keypoints, dtype=float)
        if world.shape != (len(arr), 14, 3):
            raise InvalidKeypointsError(
                f"world_keypoints must have shape ({len(arr)}, 14, 3), one per pose. "
                f"Got {world.shape}."
            )
    if not batched:
        raise InvalidKeypointsError(
            f"keypoints_2d must have shape (N, 14, 2). Got {np.shape(keypoints_2d)}."
        )
    if not np.isfinite(arr).all():
        bad = np.flatnonzero(~np.isfinite(arr).all(axis=(1, 2)))[:5].tolist()
        raise InvalidKeypointsError(
            f"keypoints_2d must have no missing keypoint; rows {bad} hold NaN or inf. "
            "Drop implausible poses first."
        )
    if mirror_invariant:
        alignment = align_mirror_images(arr)
        poses, mirrored = np.array(alignment.keypoints), np.array(alignment.mirrored)
        features = np.array(alignment.features)
    else:
        poses, mirrored = normalize(arr), np.zeros(len(arr), dtype=bool)
        features = feature_vector(poses)
    swapped = np.zeros(len(arr), dtype=bool)
    if canonicalize:
        poses, swapped, features = canonicalize_sides(poses, margin=swap_margin, features=features)
    hierarchy = binary_silhouette_clustering(
        features,
        threshold=threshold,
        random_state=random_state,
        metric=metric,
        selection=selection,
        split_alpha=split_alpha,
        **{"max_unimodal_spread": DEFAULT_MAX_UNIMODAL_SPREAD, **clustering_kwargs},
    )
    members = np.asarray(hierarchy.indices)
    radius, rounds = float("nan"), 0
    if hierarchy.converged and radius_factor is not None and len(members) >= 2:
        first = (
            hierarchy.levels[0].discarded_indices
            if rival_ratio is not None and hierarchy.levels
            else None
        )
        members, poses, features, swapped, radius, rounds = _consensus_set(
            poses,
            features,
            swapped,
            members,
            radius_factor,
            swap_margin,
            canonicalize,
            first,
            rival_ratio,
        )
    n_angle_out = 0
    if hierarchy.converged and world_keypoints is not None and angle_limit is not None:
        # Step 4b: the members' 3D joints, labelled as their 2D poses now are.
        angles = joint_angles(world, relabel=mirrored ^ swapped)
        out = angle_outliers(angles, members, angle_limit)
        if (~out).sum() >= 2:
            members, n_angle_out = members[~out], int(out.sum())
    sil = float("nan")
    if 0 < len(members) < len(arr):
        labels = np.zeros(len(arr), dtype=int)
        labels[members] = 1
        if len(arr) >= 3:
            exact = len(arr) <= DEFAULT_EXACT_LIMIT or metric == "sqeuclidean"
            method = "exact" if exact else "sampled"
            sil = float(
                cluster_silhouettes(
                    features, labels, method=method, metric=metric, random_state=random_state
                ).mean[1]
            )
    level_poses = tuple(
        approximate_pose(poses, lv.kept_indices, normalized=True) for lv in hierarchy.levels
    )
    result = ConsensusResult(
        indices=np.sort(members).astype(np.intp),
        clustering=hierarchy,
        keypoints=poses,
        features=features,
        mirrored=mirrored,
        swapped=swapped,
        approximate_pose=approximate_pose(poses, np.sort(members).astype(np.intp), normalized=True),
        level_poses=level_poses,
        consensus_silhouette=sil,
        radius=radius,
        refinements=rounds,
        angle_outliers=n_angle_out,
    )
    _log.info(
        "Consensus of %d poses: %d members (%d swapped back, %d mirrored); %s",
        len(arr),
        len(result.indices),
        result.n_swapped,
        result.n_mirrored,
        result.reason,
    )
    return result


def _consensus_set(
    poses: np.ndarray,
    features: np.ndarray,
    swapped: np.ndarray,
    seed_members: np.ndarray,
    radius_factor: float,
    swap_margin: float,
    canonicalize: bool,
    first_discarded: np.ndarray | None = None,
    rival_ratio: float | None = None,
):
    """Step 4: every pose within a fixed radius of the set's median, to a fixed point;
    a pose of ``first_discarded`` not when its squared distance to the median is at
    least ``rival_ratio`` times that to the mean of those poses."""
    was_swapped = swapped.copy()
    rival = None
    if first_discarded is not None and len(first_discarded) and rival_ratio is not None:
        rival = features[first_discarded].mean(axis=0)
        discarded_first = np.zeros(len(poses), dtype=bool)
        discarded_first[first_discarded] = True
    median = np.median(features[seed_members], axis=0)
    radius = radius_factor * float(
        np.median(np.linalg.norm(features[seed_members] - median, axis=1))
    )
    inside = np.zeros(len(poses), dtype=bool)
    inside[seed_members] = True
    rounds = 0
    # Features of every pose with its labels as detected, and swapped.
    f_as_detected = np.where(swapped[:, None], swapped_features(features), features)
    f_swapped = swapped_features(f_as_detected)
    sq_as, sq_sw = (f_as_detected**2).sum(axis=1), (f_swapped**2).sum(axis=1)
    keep = (1.0 - swap_margin) ** 2
    while rounds < _MAX_REFINEMENTS:
        rounds += 1
        d_as = squared_distances(f_as_detected, sq_as, median)
        if canonicalize:  # Labels re-checked against the consensus median.
            d_sw = squared_distances(f_swapped, sq_sw, median)
            swapped = d_sw < keep * d_as
            d2 = np.where(swapped, d_sw, d_as)
        else:
            d2 = d_as
        features = np.where(swapped[:, None], f_swapped, f_as_detected)
        new_inside = d2 <= radius**2
        if rival is not None:
            d_rival = ((features - rival) ** 2).sum(axis=1)
            new_inside &= ~(discarded_first & (rival_ratio * d_rival <= d2))
        if new_inside.sum() < 2:  # The radius holds no set: keep the hierarchy's.
            break
        if np.array_equal(new_inside, inside):
            break
        inside = new_inside
        median = np.median(features[inside], axis=0)
    # The poses as detected (up to mirroring), with the labels finally chosen.
    relabel = swapped != was_swapped
    poses = poses.copy()
    poses[relabel] = poses[relabel][:, MIRROR_PERMUTATION]
    return np.flatnonzero(inside), poses, features, swapped, radius, rounds
