"""Tests of reach_drake.stats against scipy and hand-computed examples."""

import itertools

import numpy as np
import pytest
from scipy import stats as st

from reach_drake import stats


def brute_force_p(data):
    """Permutation p of the Friedman statistic by enumerating every within-row permutation."""
    data = np.asarray(data, dtype=float)
    obs = stats.friedman_statistic(data)
    rows = [list(itertools.permutations(row)) for row in data]
    hits = total = 0
    for combo in itertools.product(*rows):
        total += 1
        hits += stats.friedman_statistic(np.array(combo)) >= obs - 1e-9
    return hits / total


def test_friedman_matches_scipy_with_and_without_ties():
    rng = np.random.default_rng(0)
    for data in (rng.normal(size=(10, 4)), rng.integers(1, 6, size=(10, 4)).astype(float),
                 rng.normal(size=(7, 3))):
        ref = st.friedmanchisquare(*data.T)
        out = stats.friedman(data, n_resamples=2000)
        assert out["chi2"] == pytest.approx(ref.statistic)
        assert out["p"] == pytest.approx(ref.pvalue)
        n, k = data.shape
        assert out["kendall_w"] == pytest.approx(ref.statistic / (n * (k - 1)))


def test_friedman_hand_computed_example():
    # three participants all rank the conditions the same: R = (3, 6, 9),
    # chi2 = 12 / (3 * 3 * 4) * 126 - 3 * 3 * 4 = 6, W = 1; the exact p is the share
    # of the 6^3 within-row permutations that all agree: 6 / 216 = 1/36
    data = np.array([[1.0, 2.0, 3.0], [10.0, 20.0, 30.0], [0.1, 0.2, 0.3]])
    out = stats.friedman(data)
    assert out["chi2"] == pytest.approx(6.0)
    assert out["kendall_w"] == pytest.approx(1.0)
    assert out["p"] == pytest.approx(np.exp(-3.0))  # chi2(2) survival at 6
    assert out["permutation_method"] == "exact"
    assert out["p_permutation"] == pytest.approx(1 / 36)


def test_exact_permutation_p_equals_brute_force_enumeration_with_ties():
    rng = np.random.default_rng(1)
    for shape in ((4, 3), (2, 4)):
        data = rng.integers(0, 3, size=shape).astype(float)  # many ties
        p, method = stats.friedman_permutation_p(data, exact=True)
        assert method == "exact"
        assert p == pytest.approx(brute_force_p(data), abs=1e-12)


def test_monte_carlo_permutation_p_is_seeded_and_close_to_exact():
    rng = np.random.default_rng(2)
    data = rng.normal(size=(10, 4)) + np.array([0.0, 0.3, 0.6, 0.9])
    exact, m1 = stats.friedman_permutation_p(data)
    assert m1 == "exact"  # k = 4, n = 10: 81^3 cells
    mc_a, m2 = stats.friedman_permutation_p(data, exact=False, n_resamples=20000, seed=5)
    mc_b, _ = stats.friedman_permutation_p(data, exact=False, n_resamples=20000, seed=5)
    assert m2 == "monte_carlo" and mc_a == mc_b
    se = np.sqrt(exact * (1 - exact) / 20000)
    assert abs(mc_a - exact) < 5 * se + 1e-4


def test_holm_hand_computed():
    np.testing.assert_allclose(stats.holm([0.01, 0.04, 0.03]), [0.03, 0.06, 0.06])
    np.testing.assert_allclose(stats.holm([0.5, 0.6]), [1.0, 1.0])
    with pytest.raises(ValueError):
        stats.holm([0.2, 1.5])


def test_wilcoxon_posthoc_matches_scipy_and_holm():
    rng = np.random.default_rng(3)
    data = rng.normal(size=(10, 3)) + np.array([0.0, 1.0, 1.2])
    out = stats.wilcoxon_posthoc(data, ["a", "b", "c"])
    assert list(out) == ["a_vs_b", "a_vs_c", "b_vs_c"]
    raw = [st.wilcoxon(data[:, i], data[:, j]).pvalue for i, j in ((0, 1), (0, 2), (1, 2))]
    np.testing.assert_allclose([v["p"] for v in out.values()], raw)
    np.testing.assert_allclose([v["p_holm"] for v in out.values()], stats.holm(raw))
    # identical columns: no evidence, p = 1
    same = stats.wilcoxon_posthoc(np.column_stack([data[:, 0], data[:, 0]]), ["x", "y"])
    assert same["x_vs_y"]["p"] == 1.0


def test_bad_data_is_rejected_with_the_cell():
    with pytest.raises(ValueError, match="row 1, column 0"):
        stats.friedman([[1.0, 2.0], [np.nan, 1.0]])
    with pytest.raises(ValueError, match="shape"):
        stats.friedman([1.0, 2.0, 3.0])
