"""Hierarchical binary clustering and the approximate pose (paper section 4).

The paper (Al-Hami & Lakaemper, section 4 and Figure 5) filters the plausible
poses of a query down to one *consistent* cluster:

1. split the current set of poses in two with k-means (``n_clusters=2``) on the
   28-value feature vectors (Table 2);
2. compute the silhouette value of every member (equation 3, Euclidean)
   ``s_i = (b_i - a_i) / max(a_i, b_i)``, with ``a_i`` the mean distance to the
   other members of its own cluster and ``b_i`` the mean distance to the members
   of the other cluster, and average it per cluster;
3. keep the cluster with the higher average ("more consistent"), discard the
   other, and repeat on the kept cluster until its average silhouette is at
   least the threshold ``t`` (0.8 in the paper).

Reading of the paper, made precise here:

* The stopping value is the kept cluster's average silhouette *on the split that
  produced it* (Figure 10 plots, per level, the average silhouettes of the
  selected and the discarded cluster, and the process stops at the first level
  whose selected value exceeds 0.8). The kept cluster is not re-split to judge it.
* "Exceeds" is taken as ``>=``.
* A member of a singleton cluster has silhouette 0 (the convention of
  :func:`sklearn.metrics.silhouette_samples`), so a split that peels off one pose
  gives that pose's cluster an average of 0.
* Ties between the two cluster averages keep the larger cluster, then the one
  holding the lowest input row.
* ``selection="total"`` (beyond the paper, what :func:`~humanoid_pose.consensus.find.find_consensus`
  uses) keeps instead the cluster whose members' silhouettes *sum* higher (size x
  average): the paper's average alone lets a small, very tight minority win, e.g.
  the dozen detections whose left/right labels the estimator swapped, which are
  alike among themselves. Under the total a cluster of ``m`` poses beats one of
  ``n > m`` only if its average is more than ``n / m`` times higher.
* Two more stops make every run end: a split whose kept cluster would have fewer
  than ``min_cluster_size`` poses is refused (the result is the set before that
  split, not converged), and at most ``max_levels`` splits are made. A set whose
  poses are all identical cannot be split; it is returned as trivially
  consistent (converged).

Distance of the silhouette (``metric``): equation 3 reads "average Euclidean
distance", and ``"euclidean"`` is the default here. ``"sqeuclidean"`` (squared
Euclidean, the default of MATLAB's ``silhouette`` and the quantity k-means itself
minimises) is offered because it is what reproduces the paper's reported
behaviour: on the rendered library, splits of one homogeneous posture give plain
Euclidean silhouettes of about 0.3-0.6 at every level, so the 0.8 threshold is
almost never reached, while squared distances reach it within a few levels
(``benchmarks/bench_clustering.py`` and ``examples/paper_experiments.py`` print
both). :func:`humanoid_pose.learn_pose` uses ``"sqeuclidean"`` for that reason.

At the paper's scale (hundreds to a few thousand poses) the silhouette is exact.
For up to millions of poses no N x N matrix is formed: the *sampled* silhouette
(:func:`cluster_silhouettes`) evaluates, per cluster (stratified), a seeded
random sample of up to ``sample_size`` members, with ``a_i`` and ``b_i`` their
mean distances to a seeded reference sample of up to ``reference_size`` members
of each cluster (the full cluster when smaller, and then ``a_i``, ``b_i`` are
exact). The cluster average is the sample mean; its standard error (evaluation
sampling plus a jackknife for the reference sampling) is stored with each level,
and the stopping test compares the estimate itself with the threshold. Cost per
level: O(m R D) for the silhouette, independent of N once the clusters exceed
the reference size.

The split itself is scikit-learn's Lloyd ``KMeans(n_clusters=2)`` with k-means++
seeding at every size (MiniBatchKMeans is not needed: one 2-means restart on a
million 28-D poses took 1.3-2.8 s, 4-6 Lloyd iterations, on 2 shared cores,
where MiniBatchKMeans took 8 s); restarts default to 4 up to 100,000 poses and
1 above.

The approximate pose (section 4.3) summarises a cluster: each part's median
orientation (a circular median) and median length, independently per part,
rebuilt from the torso down the tree of Table 1. See :func:`approximate_pose`.

The silhouette lives in :mod:`humanoid_pose.consensus.silhouette`, the approximate pose in
:mod:`humanoid_pose.consensus.approximate` and the mirror-image alignment in
:mod:`humanoid_pose.consensus.mirror_alignment`, the consensus step that builds on this loop in
:mod:`humanoid_pose.consensus.find`; each name is imported from its own module (the old
paths through this one warn, see :mod:`humanoid_pose._deprecated`).
This module is the split loop and its stopping rules: one concept, over 300 lines
with the reading of the paper above.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt
from sklearn.cluster import KMeans
from threadpoolctl import threadpool_limits

from humanoid_pose._arrays import readonly
from humanoid_pose._deprecated import moved_names
from humanoid_pose.consensus.silhouette import (
    DEFAULT_EXACT_LIMIT,
    DEFAULT_REFERENCE_SIZE,
    DEFAULT_SAMPLE_SIZE,
    SILHOUETTE_METHODS,
    check_features,
    check_metric,
    check_sample_sizes,
    partition_silhouettes,
)
from humanoid_pose.consensus.unimodality import MIN_TEST_SIZE, check_split_alpha, split_p_value

__all__ = [
    "SELECTION_RULES",
    "DEFAULT_THRESHOLD",
    "DEFAULT_MIN_CLUSTER_SIZE",
    "DEFAULT_MAX_LEVELS",
    "STOPPING_RULES",
    "ClusteringLevel",
    "ClusteringResult",
    "binary_silhouette_clustering",
]

# Names that lived here before 0.2; each has one home now (see _deprecated).
__getattr__ = moved_names(
    __name__,
    {
        "ApproximatePose": "humanoid_pose.consensus.approximate",
        "ClusterSilhouettes": "humanoid_pose.consensus.silhouette",
        "ConsensusResult": "humanoid_pose.consensus.find",
        "MirrorAlignment": "humanoid_pose.consensus.mirror_alignment",
        "SILHOUETTE_METRICS": "humanoid_pose.consensus.silhouette",
        "align_mirror_images": "humanoid_pose.consensus.mirror_alignment",
        "approximate_pose": "humanoid_pose.consensus.approximate",
        "approximate_poses_per_level": "humanoid_pose.consensus.approximate",
        "circular_median": "humanoid_pose.consensus.approximate",
        "cluster_silhouettes": "humanoid_pose.consensus.silhouette",
        "find_consensus": "humanoid_pose.consensus.find",
        "mirrored_features": "humanoid_pose.consensus.mirror_alignment",
        "reference_median": "humanoid_pose.consensus.mirror_alignment",
        "silhouette_samples": "humanoid_pose.consensus.silhouette",
        "squared_distances": "humanoid_pose.consensus.mirror_alignment",
        "swapped_features": "humanoid_pose.consensus.mirror_alignment",
    },
)

_log = logging.getLogger(__name__)

SELECTION_RULES = ("silhouette", "total")
DEFAULT_THRESHOLD = 0.8  # The paper's stopping silhouette (section 5, Figure 10).
DEFAULT_MIN_CLUSTER_SIZE = 5  # Fewer poses than this make no representative cluster.
DEFAULT_MAX_LEVELS = 20  # The paper needed at most 9 levels.
STOPPING_RULES = (
    "silhouette", "unimodal", "identical",
    "diffuse", "min_cluster_size", "max_levels", "too_few",
)  # fmt: skip
"""What can end :func:`binary_silhouette_clustering` (``ClusteringResult.stopping_rule``)."""
# k-means restarts when n_init is None: a few on small sets, one above this size
# (a 2-means split of a million 28-D poses takes ~2 s per restart on 2 cores).
_N_INIT_SMALL = 4
_N_INIT_LARGE_ABOVE = 100_000
# Up to this many poses a level runs single-threaded: on small sets OpenMP/BLAS
# thread start-up and spin-waiting cost more than the work (k-means of 1,000 poses
# measured 30x slower with 2 threads on 2 busy cores).
_SINGLE_THREAD_UP_TO = 100_000


@dataclass(frozen=True)
class ClusteringLevel:
    """One split of the hierarchical binary clustering (one level of Figure 5)."""

    level: int
    """1-based level number."""
    kept_indices: np.ndarray
    """(n_kept,) sorted input rows of the selected (more consistent) cluster."""
    discarded_indices: np.ndarray
    """(n_discarded,) sorted input rows of the discarded cluster."""
    kept_silhouette: float
    """Average silhouette of the kept cluster on this split, in [-1, 1]."""
    discarded_silhouette: float
    """Average silhouette of the discarded cluster on this split, in [-1, 1]."""
    silhouette_method: str
    """``"exact"`` or ``"sampled"``."""
    sample_size: int
    """Number of members whose silhouette was evaluated (both clusters)."""
    reference_size: int = 0
    """Number of members the distances were averaged over (both clusters); the
    split's size when exact or when no cluster was subsampled."""
    kept_silhouette_se: float = 0.0
    """Standard error of ``kept_silhouette`` (0 when exact)."""
    discarded_silhouette_se: float = 0.0
    """Standard error of ``discarded_silhouette`` (0 when exact)."""
    split_p_value: float = float("nan")
    """p-value of the G-means test that this split cut one normal cluster
    (:func:`~humanoid_pose.consensus.unimodality.split_p_value`); NaN when not tested."""

    def __post_init__(self) -> None:
        for name in ("kept_indices", "discarded_indices"):
            arr = np.asarray(getattr(self, name))
            if arr.ndim != 1 or not np.issubdtype(arr.dtype, np.integer):
                raise ValueError(
                    f"{name} must be a 1-D integer array. Got shape {arr.shape}, {arr.dtype}."
                )
            object.__setattr__(self, name, readonly(arr))
        if self.silhouette_method not in ("exact", "sampled"):
            raise ValueError(
                f"silhouette_method must be 'exact' or 'sampled'. Got {self.silhouette_method!r}."
            )

    @property
    def kept_size(self) -> int:
        """Number of poses in the kept cluster."""
        return len(self.kept_indices)

    @property
    def discarded_size(self) -> int:
        """Number of poses in the discarded cluster."""
        return len(self.discarded_indices)


@dataclass(frozen=True)
class ClusteringResult:
    """Outcome of :func:`binary_silhouette_clustering`.

    A failure is an answer: when no consistent cluster was found, ``converged``
    is False, ``reason`` says why, and ``indices`` is the last kept set.
    """

    indices: np.ndarray
    """(n_final,) sorted input rows of the final cluster."""
    levels: tuple[ClusteringLevel, ...]
    """Accepted splits, level 1 first."""
    converged: bool
    """Whether the final cluster's average silhouette reached ``threshold``."""
    threshold: float
    """Silhouette threshold used."""
    reason: str
    """Why the clustering stopped, in words."""
    n_input: int
    """Number of input poses."""
    rejected: ClusteringLevel | None = field(default=None)
    """The last split computed but refused (its kept cluster was smaller than
    ``min_cluster_size``), kept for debugging; None otherwise."""
    metric: str = "euclidean"
    """Distance of the silhouette: ``"euclidean"`` or ``"sqeuclidean"``."""
    selection: str = "silhouette"
    """Which cluster each split kept: ``"silhouette"`` (higher average) or ``"total"``."""
    stopping_rule: str = "silhouette"
    """Which rule ended the clustering: ``"silhouette"`` (the paper's threshold),
    ``"unimodal"`` (the set's split was not significant: one posture),
    ``"identical"``; or, not converged, ``"diffuse"`` (one blob too spread out to
    be a posture), ``"min_cluster_size"``, ``"max_levels"`` or ``"too_few"``."""

    def __post_init__(self) -> None:
        if self.stopping_rule not in STOPPING_RULES:
            raise ValueError(
                f"stopping_rule must be one of {', '.join(map(repr, STOPPING_RULES))}. "
                f"Got {self.stopping_rule!r}."
            )
        idx = np.asarray(self.indices)
        if idx.ndim != 1 or not np.issubdtype(idx.dtype, np.integer):
            raise ValueError(f"indices must be a 1-D integer array. Got {idx.shape} {idx.dtype}.")
        if idx.size and (idx.min() < 0 or idx.max() >= self.n_input):
            raise ValueError(f"indices must lie in [0, n_input={self.n_input}).")
        object.__setattr__(self, "indices", readonly(idx))
        object.__setattr__(self, "levels", tuple(self.levels))

    @property
    def n_levels(self) -> int:
        """Number of accepted splits."""
        return len(self.levels)

    @property
    def silhouette(self) -> float:
        """Average silhouette of the final cluster (NaN when no split was accepted)."""
        return self.levels[-1].kept_silhouette if self.levels else float("nan")

    @property
    def kept_silhouettes(self) -> np.ndarray:
        """(n_levels,) kept-cluster silhouette per level (Figure 10, selected)."""
        return np.array([lv.kept_silhouette for lv in self.levels])

    @property
    def discarded_silhouettes(self) -> np.ndarray:
        """(n_levels,) discarded-cluster silhouette per level (Figure 10, discarded)."""
        return np.array([lv.discarded_silhouette for lv in self.levels])


def binary_silhouette_clustering(
    features: npt.ArrayLike,
    threshold: float = DEFAULT_THRESHOLD,
    min_cluster_size: int = DEFAULT_MIN_CLUSTER_SIZE,
    max_levels: int = DEFAULT_MAX_LEVELS,
    random_state: int = 0,
    *,
    silhouette: str = "auto",
    sample_size: int = DEFAULT_SAMPLE_SIZE,
    reference_size: int = DEFAULT_REFERENCE_SIZE,
    exact_limit: int = DEFAULT_EXACT_LIMIT,
    n_init: int | None = None,
    metric: str = "euclidean",
    selection: str = "silhouette",
    split_alpha: float | None = None,
    max_unimodal_spread: float | None = None,
) -> ClusteringResult:
    """Hierarchical binary clustering with the silhouette criterion (Figure 5).

    At each level the current set is split by ``KMeans(n_clusters=2)``; the
    cluster with the higher average silhouette is kept, the other discarded.
    The run stops when the kept cluster's average silhouette (on the split that
    produced it) is at least ``threshold`` (converged), when the kept cluster
    would have fewer than ``min_cluster_size`` poses (that split is refused and
    stored in ``rejected``), after ``max_levels`` splits, or when the remaining
    poses are all identical (converged: trivially consistent). See the module
    docstring for the exact reading of the paper.

    Args:
        features: (N, D) pose feature vectors, e.g. :func:`~humanoid_pose.skeleton.feature_vector`
            of normalized poses, N >= 2, all finite.
        threshold: Average silhouette at which a kept cluster is consistent, in [-1, 1].
        min_cluster_size: Smallest kept cluster a split may produce, >= 1.
        max_levels: Largest number of splits, >= 1.
        random_state: Seed for k-means and the silhouette samples; the same seed
            gives the same result.
        silhouette: ``"exact"``, ``"sampled"`` (see :func:`cluster_silhouettes`),
            or ``"auto"``: exact while the set being split has at most
            ``exact_limit`` poses, sampled above; always exact for
            ``metric="sqeuclidean"`` (its closed form costs O(N D)).
        sample_size: Members per cluster evaluated by the sampled silhouette.
        reference_size: Members per cluster the sampled silhouette averages
            distances over (>= ``sample_size``).
        exact_limit: Largest set for which ``"auto"`` uses the exact silhouette.
        n_init: k-means restarts per split; None picks 4 up to 100,000 poses and
            1 above (plain Lloyd k-means with k-means++ seeding at every size).
        metric: Distance of the silhouette: ``"euclidean"`` (equation 3, the
            default) or ``"sqeuclidean"`` (see the module docstring for why it is
            offered). k-means itself always minimises squared Euclidean distances.
        selection: Which cluster of a split is kept: ``"silhouette"`` (the paper:
            the higher average silhouette) or ``"total"`` (the higher sum of
            silhouettes, size x average, so a tight minority cannot win; see the
            module docstring).
        split_alpha: Beyond the paper: significance level of the G-means test
            (:mod:`humanoid_pose.consensus.unimodality`), in (0, 1). Before each split is
            accepted, the set's projection onto the split's axis is tested for
            normality; a set whose split is not significant (p > ``split_alpha``,
            at least :data:`~humanoid_pose.consensus.unimodality.MIN_TEST_SIZE` poses) is
            one posture and ends the clustering, converged (``stopping_rule
            "unimodal"``), so a set that is all one posture converges. None (the
            default): the paper's silhouette rule alone.
        max_unimodal_spread: With ``split_alpha``: a set whose split is not
            significant is one posture only when its spread (median distance of
            its poses to their per-feature median, feature units) is at most
            this; above it the set is one diffuse blob (every limb at random
            also projects to a bell) and the clustering ends unconverged
            (``stopping_rule "diffuse"``). None: no bound.

    Returns:
        A :class:`ClusteringResult`.

    Raises:
        InvalidFeaturesError: On features of a wrong shape, with fewer than 2
            rows, or with non-finite values.
        ValueError: On out-of-range parameters or an unknown silhouette method.
    """
    x = check_features(features)
    if not (np.isfinite(threshold) and -1.0 <= threshold <= 1.0):
        raise ValueError(f"threshold must be a silhouette value in [-1, 1]. Got {threshold!r}.")
    for name, value in (("min_cluster_size", min_cluster_size), ("max_levels", max_levels)):
        if not (isinstance(value, int | np.integer) and value >= 1):
            raise ValueError(f"{name} must be an integer >= 1. Got {value!r}.")
    if silhouette not in SILHOUETTE_METHODS:
        raise ValueError(
            f"silhouette must be one of {', '.join(map(repr, SILHOUETTE_METHODS))}. "
            f"Got {silhouette!r}."
        )
    check_sample_sizes(sample_size, reference_size)
    check_metric(metric)
    if selection not in SELECTION_RULES:
        raise ValueError(
            f"selection must be one of {', '.join(map(repr, SELECTION_RULES))}. Got {selection!r}."
        )
    if not (isinstance(exact_limit, int | np.integer) and exact_limit >= 0):
        raise ValueError(f"exact_limit must be an integer >= 0. Got {exact_limit!r}.")
    if n_init is not None and not (isinstance(n_init, int | np.integer) and n_init >= 1):
        raise ValueError(f"n_init must be None or an integer >= 1. Got {n_init!r}.")
    split_alpha = check_split_alpha(split_alpha)
    if max_unimodal_spread is not None and not (
        np.isfinite(max_unimodal_spread) and max_unimodal_spread > 0
    ):
        raise ValueError(f"max_unimodal_spread must be None or > 0. Got {max_unimodal_spread!r}.")

    rng = np.random.default_rng(random_state)
    current = np.arange(len(x))
    levels: list[ClusteringLevel] = []
    threshold = float(threshold)

    def result(
        converged: bool, reason: str, rule: str, rejected: ClusteringLevel | None = None
    ) -> ClusteringResult:
        _log.info("Binary clustering of %d poses: %s", len(x), reason)
        return ClusteringResult(
            current,
            tuple(levels),
            converged,
            threshold,
            reason,
            len(x),
            rejected,
            metric,
            selection,
            rule,
        )

    for level in range(1, max_levels + 1):
        xc = x if len(current) == len(x) else x[current]  # No copy of a million rows.
        if len(current) < 2:
            return result(False, f"cannot split fewer than 2 poses at level {level}", "too_few")
        if not np.ptp(xc, axis=0).any():
            return result(
                True,
                f"the {len(current)} remaining poses are identical at level {level}: "
                "trivially consistent",
                "identical",
            )
        seed = int(rng.integers(2**31 - 1))
        inits = (
            n_init
            if n_init is not None
            else (_N_INIT_SMALL if len(current) <= _N_INIT_LARGE_ABOVE else 1)
        )
        method = silhouette
        if method == "auto":  # The squared distance's exact sums are O(N D): any size.
            exact = len(current) <= exact_limit or metric == "sqeuclidean"
            method = "exact" if exact else "sampled"
        threads = 1 if len(current) <= _SINGLE_THREAD_UP_TO else None
        with threadpool_limits(limits=threads):
            kmeans = KMeans(n_clusters=2, n_init=inits, random_state=seed)
            codes = kmeans.fit_predict(xc).astype(np.intp)
            counts = np.bincount(codes, minlength=2)
            if counts.min() == 0:  # Only when fewer than 2 distinct points remain.
                return result(
                    True, f"k-means found one cluster at level {level}: consistent", "identical"
                )
            p_split = float("nan")
            if split_alpha is not None and len(current) >= MIN_TEST_SIZE:
                a2, p_split = split_p_value(xc, codes)
                if p_split > split_alpha:
                    spread = float(np.median(np.linalg.norm(xc - np.median(xc, axis=0), axis=1)))
                    test = (
                        f"their 2-means split is not significant (Anderson-Darling "
                        f"A*2 = {a2:.2f}, p = {p_split:.2g} > {split_alpha:g})"
                    )
                    if max_unimodal_spread is not None and spread > max_unimodal_spread:
                        return result(
                            False,
                            f"the {len(current)} poses left at level {level - 1} are one "
                            f"diffuse blob, not a posture: {test}, but their spread "
                            f"{spread:.3f} exceeds {max_unimodal_spread:g}",
                            "diffuse",
                        )
                    return result(
                        True,
                        f"the {len(current)} poses left at level {level - 1} are one "
                        f"posture: {test}",
                        "unimodal",
                    )
            rng_level = np.random.default_rng(seed)
            sil = partition_silhouettes(
                xc, codes, 2, method, sample_size, reference_size, rng_level, metric
            )
        keep = _choose_kept(sil.mean, counts, codes, selection)
        lv = ClusteringLevel(
            level=level,
            kept_indices=current[codes == keep],
            discarded_indices=current[codes != keep],
            kept_silhouette=float(sil.mean[keep]),
            discarded_silhouette=float(sil.mean[1 - keep]),
            silhouette_method=method,
            sample_size=int(sil.n_evaluated.sum()),
            reference_size=int(sil.n_reference.sum()),
            kept_silhouette_se=float(sil.standard_error[keep]),
            discarded_silhouette_se=float(sil.standard_error[1 - keep]),
            split_p_value=p_split,
        )
        _log.debug(
            "Level %d (%s): kept %d (silhouette %.3f +- %.3f), discarded %d (%.3f)",
            level,
            method,
            lv.kept_size,
            lv.kept_silhouette,
            lv.kept_silhouette_se,
            lv.discarded_size,
            lv.discarded_silhouette,
        )
        if lv.kept_size < min_cluster_size:
            return result(
                False,
                f"cluster would fall below min_cluster_size={min_cluster_size} at level "
                f"{level} (kept {lv.kept_size} of {len(current)} poses, silhouette "
                f"{lv.kept_silhouette:.3f} vs threshold {threshold})",
                "min_cluster_size",
                rejected=lv,
            )
        levels.append(lv)
        current = lv.kept_indices
        if lv.kept_silhouette >= threshold:
            return result(
                True,
                f"converged at level {level} (kept silhouette {lv.kept_silhouette:.3f} "
                f">= threshold {threshold})",
                "silhouette",
            )
    return result(
        False,
        f"max_levels={max_levels} reached (kept silhouette {levels[-1].kept_silhouette:.3f} "
        f"< threshold {threshold})",
        "max_levels",
    )


def _choose_kept(
    mean: np.ndarray, counts: np.ndarray, codes: np.ndarray, selection: str = "silhouette"
) -> int:
    """The cluster to keep: higher average (or total) silhouette, then larger, then lowest row."""
    score = mean * counts if selection == "total" else mean
    if score[0] != score[1]:
        return int(np.argmax(score))
    if counts[0] != counts[1]:
        return int(np.argmax(counts))
    return int(codes[0])
