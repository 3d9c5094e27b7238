"""Mirror images: poses brought to one handedness before clustering.

A posture with sides appears in images in both mirror images, and the person's
own left and right swap between them; :func:`align_mirror_images` mirrors the
poses of the minority handedness (see there). The feature-space helpers
(:func:`swapped_features`, :func:`mirrored_features`, :func:`squared_distances`,
:func:`reference_median`) serve the consensus step's side choice too.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import numpy.typing as npt

from humanoid_pose._arrays import readonly
from humanoid_pose.errors import InvalidKeypointsError
from humanoid_pose.skeleton import (
    MIRROR_PERMUTATION,
    NUM_KEYPOINTS,
    NUM_PARTS,
    as_keypoints,
    feature_vector,
    mirror,
    normalize,
)

__all__ = [
    "MirrorAlignment",
    "align_mirror_images",
    "swapped_features",
    "mirrored_features",
    "squared_distances",
    "reference_median",
]

# A reference median over more poses than this is taken over a seeded sample of
# this many (its error, ~1e-3 box units, is far below a pose's spread).
_REFERENCE_ROWS = 100_000
# Relative difference of squared distances below which a pose and its mirror tie.
_TIE_TOLERANCE = 1e-12


def _feature_permutation() -> np.ndarray:
    """Columns of the features of the label-swapped pose, in the pose's own features.

    Found numerically from a random pose and checked on a second one, so it
    follows :func:`~humanoid_pose.skeleton.feature_vector` whatever its layout.
    """
    rng = np.random.default_rng(0)
    poses = rng.random((2, NUM_KEYPOINTS, 2))
    f, g = feature_vector(poses), feature_vector(poses[:, MIRROR_PERMUTATION])
    perm = np.array([int(np.argmin(np.abs(f[0] - v))) for v in g[0]])
    if not np.allclose(f[:, perm], g, rtol=0, atol=1e-12):
        raise RuntimeError("feature_vector does not permute under a left/right swap.")
    return perm


_SWAP_COLUMNS = _feature_permutation()
# The x coordinates of the part centres: the first 2 * NUM_PARTS values are (x, y) pairs.
_CENTRE_X = np.arange(0, 2 * NUM_PARTS, 2)


def swapped_features(features: npt.ArrayLike) -> np.ndarray:
    """Feature vectors of the same poses with left and right labels swapped.

    ``swapped_features(feature_vector(p)) == feature_vector(p[:, MIRROR_PERMUTATION])``
    (a column permutation, no keypoints needed).

    Args:
        features: (N, 28) or (28,) feature vectors.

    Returns:
        Array of the input's shape.
    """
    return np.asarray(features, dtype=float)[..., _SWAP_COLUMNS]


def mirrored_features(features: npt.ArrayLike) -> np.ndarray:
    """Feature vectors of the mirror images of normalized poses.

    ``mirrored_features(feature_vector(p)) == feature_vector(mirror(p, axis_x=0.5))``
    for normalized poses ``p``: the label swap's permutation, with each part
    centre's x reflected about the box centre (x -> 1 - x).

    Args:
        features: (N, 28) or (28,) feature vectors of normalized poses.

    Returns:
        Array of the input's shape.
    """
    out = swapped_features(features).copy()
    out[..., _CENTRE_X] = 1.0 - out[..., _CENTRE_X]
    return out


def squared_distances(features: np.ndarray, sq_norms: np.ndarray, point: np.ndarray) -> np.ndarray:
    """(N,) squared distances of ``features`` to ``point`` from their squared norms:
    ``|f|^2 - 2 f.p + |p|^2``, one BLAS product instead of an (N, D) difference.

    Rounding error is ~1e-15 of ``|f|^2``: compare with a tolerance above it.
    """
    return np.maximum(sq_norms - 2.0 * (features @ point) + float(point @ point), 0.0)


def reference_median(features: np.ndarray, rows: int = _REFERENCE_ROWS) -> np.ndarray:
    """Per-feature median, over a seeded sample of ``rows`` poses when there are more."""
    if len(features) > rows:
        pick = np.random.default_rng(0).choice(len(features), size=rows, replace=False)
        features = features[np.sort(pick)]
    return np.median(features, axis=0)


class MirrorAlignment(NamedTuple):
    """Poses brought to one handedness by :func:`align_mirror_images`."""

    keypoints: np.ndarray
    """(N, 14, 2) the poses, each as given or mirrored, in the normalized box."""
    mirrored: np.ndarray
    """(N,) True where the pose was mirrored."""
    reference: np.ndarray
    """(28,) the feature vector the poses were aligned to (a per-feature median)."""
    features: np.ndarray | None = None
    """(N, 28) feature vectors of ``keypoints``."""


def align_mirror_images(keypoints: npt.ArrayLike, n_iter: int = 10) -> MirrorAlignment:
    """Bring every pose to the handedness of the majority, mirroring where needed.

    A posture with sides (tree pose on the left or the right leg, warrior II
    facing either way) appears in images in both mirror images, and the
    person's own left and right swap between them. Clustering and the
    per-part medians of the approximate pose would then mix the two, e.g.
    average a bent left leg with a straight one. This goes past the paper:
    every pose is normalized and replaced by its mirror image
    (:func:`~humanoid_pose.skeleton.mirror` about the box centre x = 0.5, which
    swaps left and right keypoints) when the mirror image's feature vector is
    nearer to a reference, the per-feature median of the current choices;
    repeated until no choice changes (at most ``n_iter`` rounds). The first
    reference is the median of the poses as given, so a majority handedness
    wins. Deterministic. Above 100,000 poses each reference is the median of
    a seeded sample of 100,000.

    Args:
        keypoints: (N, 14, 2) poses without missing keypoints, in any unit.
        n_iter: Largest number of reassignment rounds, >= 1.

    Returns:
        A :class:`MirrorAlignment`.

    Raises:
        InvalidKeypointsError: On a wrong shape or missing keypoints.
        ValueError: If ``n_iter`` < 1.
    """
    if not (isinstance(n_iter, int | np.integer) and n_iter >= 1):
        raise ValueError(f"n_iter must be an integer >= 1. Got {n_iter!r}.")
    arr, _ = as_keypoints(keypoints, dim=2)
    if not np.isfinite(arr).all():
        raise InvalidKeypointsError("keypoints must have no missing (NaN) keypoint.")
    poses = normalize(arr)
    f_as_is = feature_vector(poses)
    f_mirror = mirrored_features(f_as_is)
    choice = np.zeros(len(poses), dtype=bool)
    reference = reference_median(f_as_is)
    sq_as_is, sq_mirror = (f_as_is**2).sum(axis=1), (f_mirror**2).sum(axis=1)
    for _ in range(int(n_iter)):
        d_as_is = squared_distances(f_as_is, sq_as_is, reference)
        d_mirror = squared_distances(f_mirror, sq_mirror, reference)
        # Below the rounding of the squared distances a pose is its own mirror image.
        new_choice = d_mirror < d_as_is - _TIE_TOLERANCE * (1.0 + sq_as_is)
        if np.array_equal(new_choice, choice) and _ > 0:
            break
        choice = new_choice
        reference = reference_median(np.where(choice[:, None], f_mirror, f_as_is))
    aligned = poses.copy()
    if choice.any():
        aligned[choice] = mirror(poses[choice], axis_x=0.5)
    features = np.where(choice[:, None], f_mirror, f_as_is)
    return MirrorAlignment(
        readonly(aligned), readonly(choice), readonly(reference), readonly(features)
    )
