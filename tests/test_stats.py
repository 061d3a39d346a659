"""The report's statistics against independent references: scipy's tests, the textbook
Cochran–Mantel–Haenszel example worked by hand, and the power tables of the t-test."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.stats import binomtest, chi2_contingency, false_discovery_control, ttest_1samp
from scipy.stats import t as student_t

from calibration.analysis import stats


def test_sign_test_is_scipys_binomial_test():
    diff = np.array([-0.1] * 10 + [0.2, 0.05, 0.0])
    out = stats.sign_test(diff, expect=-1)
    assert (out["as_claimed"], out["opposite"], out["ties"]) == (10, 2, 1)
    assert out["p_sign"] == pytest.approx(binomtest(10, 12, 0.5).pvalue)
    assert out["p_sign"] == pytest.approx(158 / 4096)  # 2 · (1 + 12 + 66) / 2¹²
    assert stats.exact_sign_p(9, 12, "greater") == pytest.approx(
        binomtest(9, 12, 0.5, alternative="greater").pvalue
    )
    assert stats.exact_sign_p(0, 0) == 1.0


def test_t_test_and_t_interval_are_scipys():
    x = np.random.default_rng(0).normal(0.3, 1.0, 12)
    assert stats.t_test(x) == pytest.approx(ttest_1samp(x, 0.0).pvalue, rel=1e-12)
    low, high = stats.t_interval(x)
    ref = student_t.interval(0.95, 11, loc=x.mean(), scale=x.std(ddof=1) / math.sqrt(12))
    assert (low, high) == pytest.approx(ref, rel=1e-12)
    assert math.isnan(stats.t_test(np.full(5, 0.011)))  # no spread: undefined
    assert math.isnan(stats.t_test(np.array([1.0]))) and math.isnan(stats.t_interval([1.0])[0])


def test_prediction_interval_for_one_more_seed():
    x = np.array([0.110, 0.195, 0.054])  # mean 0.1197, s 0.0710
    low, high = stats.prediction_interval(x)
    half = student_t.ppf(0.975, 2) * x.std(ddof=1) * math.sqrt(1 + 1 / 3)
    assert (low, high) == pytest.approx((x.mean() - half, x.mean() + half))
    assert half == pytest.approx(0.3527, abs=1e-3)  # 4.303 · 0.0710 · 1.155
    # it holds one more normal draw 95 % of the time (the t interval of the mean does not)
    rng = np.random.default_rng(1)
    inside = []
    for _ in range(4000):
        seeds, more = rng.normal(size=6), rng.normal()
        lo, hi = stats.prediction_interval(seeds)
        inside.append(lo <= more <= hi)
    assert 0.94 <= np.mean(inside) <= 0.96


def test_bh_adjustment_is_scipys_false_discovery_control():
    p = np.random.default_rng(2).uniform(0, 0.2, 17)
    assert stats.bh_adjust(p) == pytest.approx(false_discovery_control(p, method="bh"))
    with_nan = np.array([0.01, np.nan, 0.04, 0.03])
    adjusted = stats.bh_adjust(with_nan)
    assert math.isnan(adjusted[1])  # no test: not counted in the family
    assert adjusted[[0, 2, 3]] == pytest.approx(false_discovery_control([0.01, 0.04, 0.03]))
    assert np.isnan(stats.bh_adjust(np.array([np.nan]))).all()


def test_cmh_on_a_hand_computed_two_by_two_by_two_example():
    # stratum 1: a b c d = 10 5 / 4 11 (N 30); stratum 2: 6 4 / 3 7 (N 20)
    tables = np.array([[[10, 5], [4, 11]], [[6, 4], [3, 7]]])
    # E a: 15·14/30 = 7, 10·9/20 = 4.5; Var a: 15·15·14·16/(900·29) = 1.931034,
    # 10·10·9·11/(400·19) = 1.302632; (16 − 11.5)² / 3.233666 = 6.262243
    out = stats.cmh_test(tables)
    assert out["statistic"] == pytest.approx(20.25 / (1.9310345 + 1.3026316), rel=1e-6)
    assert out["p"] == pytest.approx(0.012335, abs=1e-5)
    # MH odds ratio: (10·11/30 + 6·7/20) / (5·4/30 + 4·3/20) = 5.766667 / 1.266667
    assert out["odds_ratio"] == pytest.approx(5.7666667 / 1.2666667)
    assert out["strata"] == 2


def test_cmh_of_one_stratum_is_pearsons_chi_square_times_n_minus_one_over_n():
    table = np.array([[12, 8], [5, 15]])
    pearson = chi2_contingency(table, correction=False).statistic
    assert stats.cmh_test(table[None])["statistic"] == pytest.approx(pearson * 39 / 40)
    same = stats.cmh_test(np.array([[[3, 0], [0, 0]], [[1, 0], [0, 0]]]))
    assert math.isnan(same["p"])  # no variance in any stratum: nothing to test


def test_units_for_power_match_the_t_tests_power_tables():
    # one-sample two-sided t-test at 0.05, power 0.8 (Cohen's tables, G*Power):
    # d = 0.2 → 199, 0.5 → 34, 0.8 → 15
    assert [stats.t_units_for_power(d) for d in (0.2, 0.5, 0.8)] == [199, 34, 15]
    assert stats.t_power(34, 0.5) >= 0.8 > stats.t_power(33, 0.5)
    assert stats.t_units_for_power(-0.5) == 34 and math.isnan(stats.t_units_for_power(0.0))
    # the power itself, by simulation of the test at 15 units and d = 0.8
    rng = np.random.default_rng(3)
    rejected = [ttest_1samp(rng.normal(0.8, 1, 15), 0).pvalue < 0.05 for _ in range(4000)]
    assert np.mean(rejected) == pytest.approx(stats.t_power(15, 0.8), abs=0.02)


def test_sign_test_power_sums_the_binomial_over_the_rejection_region():
    # 10 units: the exact test rejects at 0.05 for 0, 1, 9, 10 wins (p = 0.0215); at a share
    # of 0.9 the power is P(9) + P(10) + P(0) + P(1)
    n, q = 10, 0.9
    reject = [k for k in range(n + 1) if binomtest(k, n, 0.5).pvalue < 0.05]
    assert reject == [0, 1, 9, 10]
    power = sum(math.comb(n, k) * q**k * (1 - q) ** (n - k) for k in reject)
    assert stats.sign_power(n, q) == pytest.approx(power)
    needed = stats.sign_units_for_power(q)
    assert stats.sign_power(int(needed), q) >= 0.8
    assert all(stats.sign_power(m, q) < 0.8 for m in range(1, int(needed)))
    assert math.isnan(stats.sign_units_for_power(0.5))
