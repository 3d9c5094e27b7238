"""Tests for humanoid_pose.consensus.unimodality: the G-means test of one cluster."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import stats

from humanoid_pose.consensus.clustering import binary_silhouette_clustering
from humanoid_pose.consensus.unimodality import (
    DEFAULT_SPLIT_ALPHA,
    anderson_darling_normal,
    anderson_darling_p_value,
    split_p_value,
    split_projection,
)


@pytest.mark.filterwarnings("ignore::FutureWarning")  # scipy's p-value method notice.
@pytest.mark.parametrize("n", [8, 30, 200])
def test_statistic_is_scipys_with_stephens_correction(rng, n):
    x = rng.normal(size=n) * 3.0 + 1.0
    a2, _ = anderson_darling_normal(x)
    expected = stats.anderson(x, dist="norm").statistic * (1 + 4 / n - 25 / n**2)
    assert a2 == pytest.approx(expected, rel=1e-9)


@pytest.mark.parametrize(
    ("statistic", "p"),
    # Stephens' critical values of A*2, mean and variance estimated (case 3).
    [(0.631, 0.10), (0.752, 0.05), (0.873, 0.025), (1.035, 0.01)],
)
def test_p_value_at_stephens_critical_values(statistic, p):
    assert anderson_darling_p_value(statistic) == pytest.approx(p, rel=0.05)


def test_p_value_falls_with_the_statistic():
    p = [anderson_darling_p_value(a) for a in np.linspace(0.0, 5.0, 200)]
    assert p[0] == pytest.approx(1.0, abs=1e-3) and p[-1] < 1e-10
    assert np.all(np.diff(p) <= 1e-12)
    # G-means' alpha = 1e-4 is A*2 = 1.8692 (Hamerly & Elkan 2003), within 10 %.
    assert anderson_darling_p_value(1.8692) == pytest.approx(1e-4, rel=0.1)


def test_normal_samples_pass_and_the_false_alarm_rate_is_the_level(rng):
    # 2000 normal samples of 50: p is uniform, so about 5 % fall below 0.05.
    p = np.array([anderson_darling_normal(rng.normal(size=50))[1] for _ in range(2000)])
    assert 0.035 < np.mean(p < 0.05) < 0.065
    assert np.mean(p < DEFAULT_SPLIT_ALPHA) < 0.002


def test_two_humps_fail(rng):
    x = np.concatenate([rng.normal(-3, 1, 60), rng.normal(3, 1, 40)])
    a2, p = anderson_darling_normal(x)
    assert a2 > 3 and p < 1e-6


def test_affine_invariance(rng):
    x = rng.standard_t(4, size=80)
    assert anderson_darling_normal(x) == pytest.approx(anderson_darling_normal(-7 * x + 40))


def test_bad_samples():
    with pytest.raises(ValueError, match="at least 3 finite"):
        anderson_darling_normal([1.0, 2.0])
    with pytest.raises(ValueError, match="at least 3 finite"):
        anderson_darling_normal([1.0, np.nan, 2.0, 3.0])
    with pytest.raises(ValueError, match="no spread"):
        anderson_darling_normal([2.0] * 10)


def test_projection_onto_the_split_axis():
    x = np.array([[0.0, 0.0], [0.0, 2.0], [4.0, 0.0], [4.0, 2.0]])
    codes = np.array([0, 0, 1, 1])
    # The means (0, 1) and (4, 1) are 4 apart: x projects to 0 and 1 in those units.
    assert_proj = split_projection(x, codes)
    assert np.allclose(assert_proj, [0, 0, 1, 1])
    with pytest.raises(ValueError, match="both clusters"):
        split_projection(x, np.zeros(4, dtype=int))
    with pytest.raises(ValueError, match="same mean"):
        split_projection(np.ones((4, 2)), codes)
    with pytest.raises(ValueError, match=r"\(n, D\)"):
        split_projection(x, codes[:3])


def test_one_blob_in_28_dimensions_is_one_cluster_and_two_are_two(rng):
    from sklearn.cluster import KMeans

    blob = rng.normal(size=(120, 28))
    codes = KMeans(2, n_init=4, random_state=0).fit_predict(blob)
    assert split_p_value(blob, codes)[1] > DEFAULT_SPLIT_ALPHA
    two = np.concatenate([blob[:70], blob[70:] + 3.0])
    codes = KMeans(2, n_init=4, random_state=0).fit_predict(two)
    assert split_p_value(two, codes)[1] < 1e-8


# --- The unimodality stop in binary_silhouette_clustering. ---


def test_one_posture_converges_at_level_zero(rng):
    # Without the stop the paper's rule splits one blob until too few are left.
    blob = rng.normal(size=(100, 28)) * 0.1
    paper = binary_silhouette_clustering(blob, metric="sqeuclidean")
    assert not paper.converged and paper.stopping_rule == "min_cluster_size"
    result = binary_silhouette_clustering(blob, metric="sqeuclidean", split_alpha=1e-4)
    assert result.converged and result.stopping_rule == "unimodal"
    assert result.n_levels == 0 and len(result.indices) == 100
    assert "not significant" in result.reason


def test_outliers_are_split_off_before_the_posture_is_found_unimodal(rng):
    posture = rng.normal(size=(70, 28)) * 0.1
    outliers = rng.normal(size=(30, 28)) * 0.1 + 1.0
    result = binary_silhouette_clustering(
        np.concatenate([posture, outliers]),
        metric="sqeuclidean",
        selection="total",
        split_alpha=1e-4,
    )
    assert result.converged
    assert set(result.indices.tolist()) == set(range(70))
    assert result.levels[0].split_p_value < 1e-8
    # Level 1 reached the silhouette threshold, or the next split was not significant.
    assert result.stopping_rule in ("silhouette", "unimodal")


def test_default_is_the_papers_rule_and_bad_alpha_is_refused(rng):
    x = rng.normal(size=(40, 28))
    result = binary_silhouette_clustering(x)
    assert result.stopping_rule != "unimodal"
    assert all(np.isnan(lv.split_p_value) for lv in result.levels)
    for bad in (0.0, 1.0, -0.1, float("nan")):
        with pytest.raises(ValueError, match="split_alpha"):
            binary_silhouette_clustering(x, split_alpha=bad)
