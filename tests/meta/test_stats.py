"""The comparison's statistics: Student-t CDF / quantile, confidence intervals, Welch and paired t-tests."""

from __future__ import annotations

import math

import pytest

from uavswarm.meta.stats import mean_ci, paired_t_test, t_cdf, t_ppf, welch_t_test


@pytest.mark.parametrize("df, q, expected", [
    (1, 0.975, 12.706204736),   # tables of Student's t
    (2, 0.975, 4.302652730),
    (4, 0.975, 2.776445105),
    (9, 0.975, 2.262157163),
    (30, 0.95, 1.697260887),
    (1, 0.75, 1.0),             # Cauchy: tan(pi/4)
])
def test_t_quantiles_match_the_tables(df, q, expected):
    assert t_ppf(q, df) == pytest.approx(expected, rel=1e-8)
    assert t_cdf(expected, df) == pytest.approx(q, rel=1e-9)


def test_t_cdf_closed_forms():
    """df = 1 is Cauchy (1/2 + atan(t)/pi), df = 2 has CDF 1/2 + t / (2 sqrt(2 + t^2))."""
    for t in (-7.5, -1.0, -0.2, 0.0, 0.3, 2.0, 40.0):
        assert t_cdf(t, 1) == pytest.approx(0.5 + math.atan(t) / math.pi, abs=1e-12)
        assert t_cdf(t, 2) == pytest.approx(0.5 + t / (2 * math.sqrt(2 + t * t)), abs=1e-12)
    assert t_cdf(math.inf, 3) == 1.0 and t_cdf(-math.inf, 3) == 0.0
    assert t_ppf(0.025, 4) == pytest.approx(-t_ppf(0.975, 4))


def test_against_scipy_where_installed():
    stats = pytest.importorskip("scipy.stats")
    for df in (1, 1.7, 3, 4, 8.25, 30, 200):
        for t in (-3.1, -0.4, 0.0, 1.2, 2.5, 9.0):
            assert t_cdf(t, df) == pytest.approx(float(stats.t.cdf(t, df)), abs=1e-12)
        for q in (0.6, 0.9, 0.975, 0.995):
            assert t_ppf(q, df) == pytest.approx(float(stats.t.ppf(q, df)), rel=1e-9)
    a, b = [12.0, 30.5, 0.0, 44.0, 18.0], [0.0, 3.0, 1.5, 0.0, 6.0]
    ref = stats.ttest_ind(a, b, equal_var=False)
    t, df, p = welch_t_test(a, b)
    assert (t, p) == pytest.approx((float(ref.statistic), float(ref.pvalue)), rel=1e-9)
    ref = stats.ttest_rel(a, b)
    assert paired_t_test(a, b)[::2] == pytest.approx((float(ref.statistic), float(ref.pvalue)), rel=1e-9)


def test_mean_ci_by_hand():
    """Five seeds 60..100: s = sqrt(250) = 15.811, half = 2.7764 * 15.811 / sqrt(5) = 19.632."""
    mean, half = mean_ci([70.0, 80.0, 90.0, 60.0, 100.0])
    assert mean == 80.0 and half == pytest.approx(2.776445105 * math.sqrt(250.0) / math.sqrt(5.0), rel=1e-9)
    assert mean_ci([3.0, 3.0, 3.0]) == (3.0, 0.0)
    m, h = mean_ci([5.0])
    assert m == 5.0 and math.isnan(h)
    with pytest.raises(ValueError, match="values is empty"):
        mean_ci([])
    with pytest.raises(ValueError, match="level=1.5"):
        mean_ci([1.0, 2.0], level=1.5)


def test_welch_by_hand():
    """a = 1..4 (mean 2.5, s^2 = 5/3), b = 2, 4, .., 10 (mean 6, s^2 = 10):
    se^2 = 5/12 + 2, t = -3.5 / sqrt(29/12), df = se^4 / ((5/12)^2/3 + 2^2/4)."""
    t, df, p = welch_t_test([1.0, 2.0, 3.0, 4.0], [2.0, 4.0, 6.0, 8.0, 10.0])
    se2 = 5 / 12 + 2
    assert t == pytest.approx(-3.5 / math.sqrt(se2), rel=1e-12)
    assert df == pytest.approx(se2**2 / ((5 / 12) ** 2 / 3 + 1.0), rel=1e-12)
    assert p == pytest.approx(2 * t_cdf(t, df), rel=1e-12)
    assert 0.05 < p < 0.1
    # no spread in either arm: equal means are no evidence of a difference, unequal ones are
    assert welch_t_test([0.0, 0.0, 0.0], [0.0, 0.0])[2] == 1.0
    assert welch_t_test([50.0, 50.0], [0.0, 0.0])[2] == 0.0
    with pytest.raises(ValueError, match="at least two values per arm"):
        welch_t_test([1.0], [1.0, 2.0])


def test_paired_by_hand():
    """Differences 2, 3, 1, 3: mean 2.25, s^2 = 0.9167, t = 2.25 / sqrt(0.9167 / 4) = 4.700, df 3."""
    t, df, p = paired_t_test([3.0, 5.0, 4.0, 6.0], [1.0, 2.0, 3.0, 3.0])
    assert t == pytest.approx(2.25 / math.sqrt((11 / 12) / 4), rel=1e-12) and df == 3.0
    assert p == pytest.approx(0.018219854743, rel=1e-9)
    with pytest.raises(ValueError, match="as many values"):
        paired_t_test([1.0, 2.0], [1.0])
