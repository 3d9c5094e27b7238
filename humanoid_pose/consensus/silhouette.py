"""Silhouette values (paper equation 3), exact or estimated from samples.

``s_i = (b_i - a_i) / max(a_i, b_i)``, with ``a_i`` the mean distance of member
``i`` to the other members of its own cluster and ``b_i`` the mean distance to the
members of the nearest other cluster; the hierarchical binary clustering
(:mod:`humanoid_pose.consensus.clustering`) keeps the cluster whose average is higher and
stops once it reaches the threshold.

:func:`silhouette_samples` is exact: O(N^2 D) time with memory bounded by blocks for
the Euclidean distance, O(N D k) for the squared one, whose sums over a cluster have
a closed form from its mean and scatter (8,000 poses: 15 ms instead of 3.1 s).
:func:`cluster_silhouettes` gives each cluster's average, exactly or, for up to
millions of poses, from seeded samples with a standard error (see there).
Distances: ``"euclidean"`` (equation 3) or ``"sqeuclidean"`` (what reproduces the
paper's reported behaviour, see :mod:`humanoid_pose.consensus.clustering`).

One concept over 300 lines: the sampled estimator, with its jackknife standard
error, is most of it.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import numpy.typing as npt
from scipy.spatial.distance import cdist

from humanoid_pose.errors import InvalidFeaturesError

__all__ = [
    "SILHOUETTE_METHODS",
    "SILHOUETTE_METRICS",
    "DEFAULT_SAMPLE_SIZE",
    "DEFAULT_REFERENCE_SIZE",
    "DEFAULT_EXACT_LIMIT",
    "ClusterSilhouettes",
    "silhouette_samples",
    "cluster_silhouettes",
    "partition_silhouettes",
    "check_features",
    "check_metric",
    "check_sample_sizes",
]

SILHOUETTE_METHODS = ("auto", "exact", "sampled")
SILHOUETTE_METRICS = ("euclidean", "sqeuclidean")
DEFAULT_SAMPLE_SIZE = 1000  # Members per cluster whose silhouette the sampled method evaluates.
DEFAULT_REFERENCE_SIZE = 20_000  # Members per cluster it averages distances over.
DEFAULT_EXACT_LIMIT = 10_000  # "auto" uses the exact silhouette up to this many poses.

# Bytes of one block of pairwise distances; bounds the silhouette's working memory.
_BLOCK_BYTES = 32 * 2**20
# Parts of a subsampled reference set for the jackknife standard error.
_JACKKNIFE_PARTS = 10
# Column block of the sampled kernel: (m x 1024) float64 blocks stay cache-friendly.
_SAMPLED_BLOCK = 1024


def check_features(features: npt.ArrayLike, name: str = "features") -> np.ndarray:
    """``features`` as a float (N, D) array of at least 2 finite rows and 1 column.

    Raises:
        InvalidFeaturesError: Naming ``name``, the shape expected and the one given.
    """
    arr = np.asarray(features, dtype=float)
    if arr.ndim != 2:
        raise InvalidFeaturesError(
            f"{name} must have shape (N, D), one row per pose. Got {arr.shape}."
        )
    if arr.shape[0] < 2:
        raise InvalidFeaturesError(
            f"{name} must hold at least 2 poses to be split in two. Got {arr.shape[0]}."
        )
    if arr.shape[1] == 0:
        raise InvalidFeaturesError(f"{name} must have at least one column. Got {arr.shape}.")
    finite = np.isfinite(arr).all(axis=1)
    if not finite.all():
        bad = np.flatnonzero(~finite)
        raise InvalidFeaturesError(
            f"{name} must be finite: {len(bad)} rows hold NaN or inf "
            f"(first: {bad[:5].tolist()}). Drop implausible poses first."
        )
    return arr


def _as_labels(labels: npt.ArrayLike, n: int) -> tuple[np.ndarray, int]:
    lab = np.asarray(labels)
    if lab.shape != (n,):
        raise InvalidFeaturesError(f"labels must have shape ({n},). Got {lab.shape}.")
    uniq, codes = np.unique(lab, return_inverse=True)
    if not 2 <= len(uniq) <= n - 1:
        raise InvalidFeaturesError(
            f"labels must name between 2 and N-1={n - 1} clusters. Got {len(uniq)}."
        )
    return codes.astype(np.intp), len(uniq)


def _silhouette_from_sums(
    sums: np.ndarray, own: np.ndarray, counts: np.ndarray, own_others: np.ndarray | None = None
) -> np.ndarray:
    """Equation 3 from per-cluster distance sums.

    Args:
        sums: (m, k) sum of distances from each evaluated point to each cluster.
        own: (m,) cluster of each evaluated point.
        counts: (k,) number of points each sum runs over.
        own_others: (m,) number of points other than itself in each point's own
            sum; default ``counts[own] - 1`` (the point is among them).

    Returns:
        (m,) silhouette values; 0 where a point has no other member in its cluster.
    """
    m = len(own)
    rows = np.arange(m)
    own_count = counts[own] - 1 if own_others is None else own_others
    with np.errstate(divide="ignore", invalid="ignore"):
        a = sums[rows, own] / own_count
        means = sums / counts[None, :]
    means[rows, own] = np.inf
    b = means.min(axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        s = (b - a) / np.maximum(a, b)
    s[own_count == 0] = 0.0
    # a == b == 0 (identical points split apart) is no evidence either way.
    return np.nan_to_num(s, nan=0.0, posinf=0.0, neginf=0.0)


def silhouette_samples(
    features: npt.ArrayLike,
    labels: npt.ArrayLike,
    *,
    block_bytes: int = _BLOCK_BYTES,
    metric: str = "euclidean",
) -> np.ndarray:
    """Exact silhouette value of every sample (equation 3, Euclidean).

    Matches :func:`sklearn.metrics.silhouette_samples` (members of singleton
    clusters get 0), computed in blocks of at most ``block_bytes`` of distances,
    so memory stays O(N D + block) for any N; time is O(N^2 D) (O(N D k) for
    ``"sqeuclidean"``, from each cluster's mean and scatter). Distances are
    evaluated from coordinate differences (:func:`scipy.spatial.distance.cdist`),
    not from ``|x|^2 + |y|^2 - 2 x.y``, so duplicates are exactly 0 apart.

    Args:
        features: (N, D) feature vectors, N >= 3.
        labels: (N,) cluster labels, between 2 and N-1 distinct values.
        block_bytes: Upper bound of one distance block in [bytes].
        metric: ``"euclidean"`` (equation 3) or ``"sqeuclidean"``.

    Returns:
        (N,) silhouette values in [-1, 1].

    Raises:
        InvalidFeaturesError: On a wrong shape, non-finite values, or labels that
            name fewer than 2 or more than N-1 clusters.
    """
    check_metric(metric)
    x = check_features(features)
    codes, k = _as_labels(labels, len(x))
    counts = np.bincount(codes, minlength=k)
    sums = _cluster_distance_sums_exact(x, codes, k, np.arange(len(x)), block_bytes, metric)
    return _silhouette_from_sums(sums, codes, counts)


def check_metric(metric: str) -> None:
    """Raise ValueError, listing :data:`SILHOUETTE_METRICS`, for an unknown metric."""
    if metric not in SILHOUETTE_METRICS:
        raise ValueError(
            f"metric must be one of {', '.join(map(repr, SILHOUETTE_METRICS))}. Got {metric!r}."
        )


def _cluster_distance_sums_exact(
    x: np.ndarray,
    codes: np.ndarray,
    k: int,
    rows: np.ndarray,
    block_bytes: int,
    metric: str = "euclidean",
) -> np.ndarray:
    """(len(rows), k) sums of exact distances from x[rows] to every cluster."""
    if metric == "sqeuclidean":
        return _sqeuclidean_sums_closed(x, codes, k, rows)
    n = len(x)
    onehot = np.zeros((n, k))
    onehot[np.arange(n), codes] = 1.0
    sums = np.zeros((len(rows), k))
    row_chunk = min(len(rows), 4096)
    col_block = max(64, block_bytes // (8 * max(row_chunk, 1)))
    for r0 in range(0, len(rows), row_chunk):
        xr = x[rows[r0 : r0 + row_chunk]]
        for c0 in range(0, n, col_block):
            d = cdist(xr, x[c0 : c0 + col_block], metric=metric)
            sums[r0 : r0 + row_chunk] += d @ onehot[c0 : c0 + col_block]
    return sums


def _sqeuclidean_sums_closed(
    x: np.ndarray, codes: np.ndarray, k: int, rows: np.ndarray
) -> np.ndarray:
    """(len(rows), k) sums of squared distances from x[rows] to every cluster, exact.

    ``sum_j |x_i - x_j|^2 = n_c |x_i - mu_c|^2 + sum_j |x_j - mu_c|^2`` over the
    members ``j`` of cluster ``c`` (mean ``mu_c``): O(N D k) time instead of the
    pairwise O(N^2 D), from coordinate differences to the means, so the rounding is
    that of the data's spread (agrees with the pairwise sums to ~1e-12 relative).
    """
    counts = np.bincount(codes, minlength=k).astype(float)
    sums = np.empty((len(rows), k))
    xr = x[rows]
    for c in range(k):
        members = x[codes == c]
        mu = members.mean(axis=0)
        scatter = float(((members - mu) ** 2).sum())
        sums[:, c] = counts[c] * ((xr - mu) ** 2).sum(axis=1) + scatter
    return sums


def _group_distance_sums_fast(
    x: np.ndarray,
    rows: np.ndarray,
    cols: np.ndarray,
    groups: np.ndarray,
    n_groups: int,
    metric: str = "euclidean",
) -> np.ndarray:
    """(len(rows), n_groups) sums of distances from x[rows] to x[cols], per column group.

    Squared distances come from one BLAS product of augmented, centred
    coordinates ``[y, |y|^2, 1] . [-2 z, 1, |z|^2]``; centring keeps the
    cancellation error of ``|y - z|^2`` near machine precision of the data's
    spread. A row's distance to itself (the same input row among ``cols``) is
    set to exactly 0. Memory: one (len(rows), 1024) block.
    """
    mu = x[cols].mean(axis=0) if len(cols) < len(x) else x.mean(axis=0)
    y = x[rows] - mu
    ya = np.hstack([y, (y * y).sum(axis=1, keepdims=True), np.ones((len(y), 1))])
    sums = np.zeros((len(rows), n_groups))
    order = np.argsort(rows, kind="stable")  # To find each row among the columns.
    sorted_rows = rows[order]
    block = np.empty((len(rows), _SAMPLED_BLOCK))
    contiguous = len(cols) == len(x) and bool((cols == np.arange(len(x))).all())
    for c0 in range(0, len(cols), _SAMPLED_BLOCK):
        cb = cols[c0 : c0 + _SAMPLED_BLOCK]
        z = (x[c0 : c0 + len(cb)] if contiguous else x[cb]) - mu
        za = np.hstack([-2.0 * z, np.ones((len(z), 1)), (z * z).sum(axis=1, keepdims=True)])
        d = block[:, : len(z)]
        np.matmul(ya, za.T, out=d)
        np.maximum(d, 0.0, out=d)
        if metric == "euclidean":
            np.sqrt(d, out=d)
        # Columns equal to an evaluated row: zero that row's self-distance.
        pos = np.searchsorted(sorted_rows, cb)
        hit = (pos < len(rows)) & (sorted_rows[np.minimum(pos, len(rows) - 1)] == cb)
        d[order[pos[hit]], np.flatnonzero(hit)] = 0.0
        onehot = np.zeros((len(z), n_groups))
        onehot[np.arange(len(z)), groups[c0 : c0 + len(z)]] = 1.0
        sums += d @ onehot
    return sums


class ClusterSilhouettes(NamedTuple):
    """Average silhouette of each cluster of a partition."""

    mean: np.ndarray
    """(k,) average silhouette of each cluster (exact, or the sample mean)."""
    standard_error: np.ndarray
    """(k,) standard error of ``mean``: 0 where every member was evaluated."""
    n_evaluated: np.ndarray
    """(k,) number of members whose silhouette was computed."""
    n_reference: np.ndarray
    """(k,) number of members the distances ``a_i``, ``b_i`` were averaged over."""
    method: str
    """``"exact"`` or ``"sampled"``."""


def cluster_silhouettes(
    features: npt.ArrayLike,
    labels: npt.ArrayLike,
    *,
    method: str = "exact",
    sample_size: int = DEFAULT_SAMPLE_SIZE,
    reference_size: int = DEFAULT_REFERENCE_SIZE,
    random_state: int | None = 0,
    metric: str = "euclidean",
) -> ClusterSilhouettes:
    """Average silhouette per cluster, exact or estimated from samples.

    ``"exact"`` averages :func:`silhouette_samples` over each cluster.

    ``"sampled"`` never forms an N x N matrix. Per cluster ``c`` of size
    ``n_c`` it draws (seeded, without replacement) a *reference* set of
    ``r_c = min(reference_size, n_c)`` members and, inside it, an *evaluation*
    set of ``m_c = min(sample_size, r_c)`` members. Each evaluated member's
    ``a_i`` and ``b_i`` are its mean distances to the reference sets (its own
    cluster's without itself), so they are exact whenever ``n_c <= reference_size``.
    The cluster average is the mean of the evaluated silhouettes. Its standard
    error combines the evaluation sampling,
    ``std(s) / sqrt(m_c) * sqrt((n_c - m_c) / (n_c - 1))``, with the reference
    sampling, estimated by a delete-a-group jackknife over 10 random parts of
    every subsampled reference set. Cost: O(m R D) time for ``m`` evaluated and
    ``R`` reference members in all, O(m * 1024) memory. Distances come from a
    BLAS product: they agree with exact differences to ~1e-12 relative, except
    between near-duplicates (absolute error up to ~1e-8 times the spread).

    Args:
        features: (N, D) feature vectors, N >= 3.
        labels: (N,) cluster labels (2 to N-1 distinct values).
        method: ``"exact"`` or ``"sampled"``.
        sample_size: Members evaluated per cluster by ``"sampled"``, >= 2.
        reference_size: Members per cluster the distances are averaged over by
            ``"sampled"``, >= ``sample_size``.
        random_state: Seed of the samples.
        metric: ``"euclidean"`` (equation 3) or ``"sqeuclidean"``.

    Returns:
        A :class:`ClusterSilhouettes`, clusters ordered as ``np.unique(labels)``.

    Raises:
        InvalidFeaturesError: On bad features or labels.
        ValueError: On an unknown method or bad sample sizes.
    """
    if method not in ("exact", "sampled"):
        raise ValueError(f"method must be one of 'exact', 'sampled'. Got {method!r}.")
    check_sample_sizes(sample_size, reference_size)
    check_metric(metric)
    x = check_features(features)
    codes, k = _as_labels(labels, len(x))
    rng = np.random.default_rng(random_state)
    return partition_silhouettes(x, codes, k, method, sample_size, reference_size, rng, metric)


def check_sample_sizes(sample_size: int, reference_size: int) -> None:
    """Raise ValueError unless 2 <= ``sample_size`` <= ``reference_size`` (integers)."""
    if not (isinstance(sample_size, int | np.integer) and sample_size >= 2):
        raise ValueError(f"sample_size must be an integer >= 2. Got {sample_size!r}.")
    if not (isinstance(reference_size, int | np.integer) and reference_size >= sample_size):
        raise ValueError(
            f"reference_size must be an integer >= sample_size={sample_size}. "
            f"Got {reference_size!r}."
        )


def partition_silhouettes(
    x: np.ndarray,
    codes: np.ndarray,
    k: int,
    method: str,
    sample_size: int,
    reference_size: int,
    rng: np.random.Generator,
    metric: str = "euclidean",
) -> ClusterSilhouettes:
    """:func:`cluster_silhouettes` of features and codes already checked.

    Args:
        x: (N, D) features (see :func:`check_features`).
        codes: (N,) cluster of each row, 0 to ``k - 1``, every cluster non-empty.
        k: Number of clusters.
        method: ``"exact"`` or ``"sampled"``.
        sample_size: Members evaluated per cluster by ``"sampled"``.
        reference_size: Members per cluster the distances are averaged over.
        rng: Source of the samples.
        metric: ``"euclidean"`` or ``"sqeuclidean"``.

    Returns:
        A :class:`ClusterSilhouettes`.
    """
    counts = np.bincount(codes, minlength=k)
    if method == "exact":
        s = _silhouette_from_sums(
            _cluster_distance_sums_exact(x, codes, k, np.arange(len(x)), _BLOCK_BYTES, metric),
            codes,
            counts,
        )
        mean = np.bincount(codes, weights=s, minlength=k) / counts
        return ClusterSilhouettes(mean, np.zeros(k), counts.copy(), counts.copy(), "exact")

    n_parts = _JACKKNIFE_PARTS
    cols, groups, rows, row_cols = [], [], [], []
    subsampled = np.zeros(k, dtype=bool)
    offset = 0
    for c in range(k):
        members = np.flatnonzero(codes == c)
        if len(members) > reference_size:
            subsampled[c] = True
            ref = np.sort(rng.choice(members, size=reference_size, replace=False))
            part = rng.permutation(len(ref)) % n_parts
        else:
            ref = members
            part = np.full(len(ref), n_parts)  # Slot n_parts: never left out.
        pick = np.sort(rng.choice(len(ref), size=min(sample_size, len(ref)), replace=False))
        cols.append(ref)
        groups.append(c * (n_parts + 1) + part)
        rows.append(ref[pick])
        row_cols.append(offset + pick)
        offset += len(ref)
    cols_all, groups_all = np.concatenate(cols), np.concatenate(groups)
    rows_all, row_cols_all = np.concatenate(rows), np.concatenate(row_cols)
    own = codes[rows_all]
    n_ref = np.array([len(r) for r in cols])
    n_eval = np.array([len(r) for r in rows])

    sums_g = _group_distance_sums_fast(
        x, rows_all, cols_all, groups_all, k * (n_parts + 1), metric
    ).reshape(len(rows_all), k, n_parts + 1)
    sums = sums_g.sum(axis=-1)
    s = _silhouette_from_sums(sums, own, n_ref)

    def per_cluster_mean(values: np.ndarray) -> np.ndarray:
        return np.bincount(own, weights=values, minlength=k) / n_eval

    mean = per_cluster_mean(s)
    se2 = np.zeros(k)
    for c in range(k):
        sc = s[own == c]
        if 1 < len(sc) < counts[c]:
            fpc = (counts[c] - len(sc)) / (counts[c] - 1)
            se2[c] = sc.var(ddof=1) / len(sc) * fpc
    if subsampled.any():
        part_counts = np.stack(
            [np.bincount(g % (n_parts + 1), minlength=n_parts + 1) for g in groups]
        )
        own_part = groups_all[row_cols_all] % (n_parts + 1)
        replicates = np.empty((n_parts, k))
        for b in range(n_parts):
            keep = subsampled[:, None] & (np.arange(n_parts + 1) == b)[None, :]
            counts_b = n_ref - (part_counts * keep).sum(axis=1)
            sums_b = sums - (sums_g * keep[None]).sum(axis=-1)
            # Left out with its part, a member is no longer among its own references.
            own_others = counts_b[own] - np.where(subsampled[own] & (own_part == b), 0, 1)
            replicates[b] = per_cluster_mean(
                _silhouette_from_sums(sums_b, own, counts_b, own_others)
            )
        se2 += (n_parts - 1) / n_parts * ((replicates - replicates.mean(axis=0)) ** 2).sum(axis=0)
    return ClusterSilhouettes(mean, np.sqrt(se2), n_eval, n_ref, "sampled")
