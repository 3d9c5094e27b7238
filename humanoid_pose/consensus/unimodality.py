"""Is a 2-means split real? The G-means test of one cluster (Hamerly & Elkan 2003).

The paper's rule (section 4) splits until a kept cluster's silhouette reaches 0.8.
That separates a posture from outliers, but a set that is *all* one posture, with
the natural variation of many people, has nothing to separate: k-means still cuts
it in two, the silhouette of a cut through one blob stays near 0.5 (squared
Euclidean), and the hierarchy splits level after level until it falls below the
minimum cluster size. Measured on the development set of real photos
(``docs/real_photos.md``): downward dog (51 poses) and warrior II (46) both ended
so, at level 6 with 4 to 6 poses left.

G-means answers "is this one cluster?" without a scale to calibrate: project the
set onto the axis joining its two k-means centres and test that projection for
normality with the Anderson-Darling statistic (mean and variance estimated,
Stephens' case 3). One posture's variation projects to a bell; two postures, or
a posture and its outliers, to two humps. The test is scale-free, so it carries
over from the rendered library (varied cameras and bodies, spread 0.13-0.41 box
units) to real photos (mostly frontal, 0.06-0.12), where an absolute spread
threshold would have to be tuned to each.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

__all__ = [
    "DEFAULT_MAX_UNIMODAL_SPREAD",
    "DEFAULT_SPLIT_ALPHA",
    "MIN_TEST_SIZE",
    "anderson_darling_normal",
    "check_split_alpha",
    "anderson_darling_p_value",
    "split_projection",
    "split_p_value",
]

# G-means level of the clustering's unimodality stop (Hamerly & Elkan 2003 use
# 1e-4). On the development set of real photos, pure warrior II and downward dog
# splits test at p 0.3-0.6 (one posture: they now converge at level 0); every
# first split of the rendered library tests below 1e-8 (A*2 >= 3.7), so the
# library is unchanged but for star (level 2 instead of 4) and sitting, which
# now converges (level 3, purity 0.95).
DEFAULT_SPLIT_ALPHA = 1e-4
# Spread bound of the unimodality stop in the consensus' feature space (median
# distance to the per-feature median, normalized box units): a set whose split is
# not significant is one posture only when it is this compact. Measured (after
# mirror alignment and label checks): pure real sets 0.12 (warrior II, downward
# dog) to 0.46 (goddess); the library's queried postures alone 0.13 (arms
# raised) to 0.41 (sitting); poses with every limb at random 0.73.
DEFAULT_MAX_UNIMODAL_SPREAD = 0.55
MIN_TEST_SIZE = 8
"""Fewest poses the test is run on: below it the statistic says nothing."""


def check_split_alpha(split_alpha: object) -> float | None:
    """``split_alpha`` as a float in (0, 1), or None; a clear ValueError otherwise."""
    if split_alpha is None:
        return None
    if (
        isinstance(split_alpha, bool)
        or not isinstance(split_alpha, int | float | np.integer | np.floating)
        or not 0.0 < split_alpha < 1.0
    ):
        raise ValueError(f"split_alpha must be None or in (0, 1). Got {split_alpha!r}.")
    return float(split_alpha)


def anderson_darling_normal(x: npt.ArrayLike) -> tuple[float, float]:
    """Anderson-Darling test that ``x`` is normal, mean and variance estimated.

    Args:
        x: (n,) samples, n >= 3, not all equal.

    Returns:
        ``(statistic, p_value)``: the statistic with Stephens' small-sample
        correction ``A*^2 = A^2 (1 + 4/n - 25/n^2)`` and its p-value by D'Agostino
        & Stephens' (1986, Table 4.9) approximation, in [0, 1]. G-means' level
        1e-4 is ``A*^2 = 1.8692``.

    Raises:
        ValueError: With fewer than 3 finite samples or no spread.
    """
    v = np.asarray(x, dtype=float).ravel()
    if len(v) < 3 or not np.isfinite(v).all():
        raise ValueError(f"x must hold at least 3 finite samples. Got {v.shape}.")
    sd = v.std(ddof=1)
    if not sd > 0:
        raise ValueError("x has no spread: every sample is equal.")
    from scipy.special import log_ndtr

    z = np.sort((v - v.mean()) / sd)
    n = len(z)
    i = np.arange(1, n + 1)
    # log Phi(z_i) + log(1 - Phi(z_{n+1-i})), stable in the tails.
    a2 = -n - np.mean((2 * i - 1) * (log_ndtr(z) + log_ndtr(-z[::-1])))
    a2 = float(a2 * (1.0 + 4.0 / n - 25.0 / n**2))
    return a2, anderson_darling_p_value(a2)


def anderson_darling_p_value(statistic: float) -> float:
    """p-value of a corrected Anderson-Darling statistic ``A*^2`` (case 3: mean and
    variance estimated), by D'Agostino & Stephens' (1986, Table 4.9) approximation.

    Args:
        statistic: ``A*^2`` >= 0, as :func:`anderson_darling_normal` returns it.

    Returns:
        The p-value in [0, 1]; e.g. 0.05 at ``A*^2 = 0.752``, 0.01 at 1.035.
    """
    a2 = float(statistic)
    if a2 >= 0.6:
        p = np.exp(1.2937 - 5.709 * a2 + 0.0186 * a2**2)
    elif a2 >= 0.34:
        p = np.exp(0.9177 - 4.279 * a2 - 1.38 * a2**2)
    elif a2 >= 0.2:
        p = 1.0 - np.exp(-8.318 + 42.796 * a2 - 59.938 * a2**2)
    else:
        p = 1.0 - np.exp(-13.436 + 101.14 * a2 - 223.73 * a2**2)
    return float(np.clip(p, 0.0, 1.0))


def split_projection(x: npt.ArrayLike, codes: npt.ArrayLike) -> np.ndarray:
    """Each row of ``x`` projected onto the axis joining the two clusters' means.

    Args:
        x: (n, D) points.
        codes: (n,) cluster of each point, 0 or 1, both present.

    Returns:
        (n,) the projections, in units of the distance between the means.

    Raises:
        ValueError: On mismatched shapes, a missing cluster or equal means.
    """
    pts = np.asarray(x, dtype=float)
    c = np.asarray(codes)
    if pts.ndim != 2 or c.shape != (len(pts),):
        raise ValueError(f"x must be (n, D) and codes (n,). Got {pts.shape} and {c.shape}.")
    if not ((c == 0).any() and (c == 1).any()):
        raise ValueError("codes must hold both clusters 0 and 1.")
    axis = pts[c == 1].mean(axis=0) - pts[c == 0].mean(axis=0)
    length2 = float(axis @ axis)
    if not length2 > 0:
        raise ValueError("the two clusters have the same mean.")
    return pts @ axis / length2


def split_p_value(x: npt.ArrayLike, codes: npt.ArrayLike) -> tuple[float, float]:
    """``(A*^2, p)`` of the hypothesis that a 2-means split cut one normal cluster.

    A small p (below the test's level) says the split is real: the projection onto
    the axis of the split is not one bell.

    Args:
        x: (n, D) points, n >= :data:`MIN_TEST_SIZE` for a meaningful answer.
        codes: (n,) the split, 0 or 1.

    Returns:
        The Anderson-Darling statistic and p-value of :func:`anderson_darling_normal`.
    """
    return anderson_darling_normal(split_projection(x, codes))
