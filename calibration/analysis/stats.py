"""The statistics every verdict of the report calls: tests on paired differences over units,
on paired binary outcomes, their multiplicity adjustment, prediction intervals and power.

A *unit* is one independent pair (a dataset × seed of two cells; an episode of two twins).
Every function takes plain arrays and is checked against scipy or a closed form
(``tests/test_stats.py``).

- :func:`sign_test`, :func:`exact_sign_p`: the exact binomial test of the signs (ties dropped);
  on discordant pairs it is McNemar's exact test.
- :func:`t_test`, :func:`t_interval`: the one-sample t-test of the mean difference and its
  interval; :func:`bootstrap_interval`: the expanded percentile bootstrap interval the verdicts
  follow (the t interval for normal differences, the bootstrap's shape for skewed ones).
- :func:`cmh_test`: the Cochran–Mantel–Haenszel test of 2 × 2 tables stratified by unit.
- :func:`bh_adjust`: Benjamini–Hochberg adjusted p-values of one family.
- :func:`prediction_interval`: where one more seed would fall (t, n − 1 degrees of freedom).
- :func:`t_units_for_power`, :func:`sign_units_for_power`: the units a test needs for a given
  power at an observed effect.

Why the sign test beside the t-test, not Wilcoxon's signed-rank test: the differences' scale
varies by dataset (a mean |ΔESV| gap of 0.2 on HOTEL beside 0.002 on ZARA), so ranking
magnitudes across datasets weighs the datasets where calibration errs most, and the
signed-rank null (differences symmetric about 0) is not credible across such units. The sign
test asks only whether the claimed direction holds in more units than chance, assuming nothing
but independent units. Its cost is power: 4 units give p ≥ 0.125.
"""

from __future__ import annotations

import numpy as np
from scipy.stats import binom, binomtest, chi2, nct, norm
from scipy.stats import t as student_t

ALPHA = 0.05
POWER = 0.8
#: the most units a power search looks at (beyond: "more than MAX_UNITS")
MAX_UNITS = 10_000


def exact_sign_p(wins: int, trials: int, alternative: str = "two-sided") -> float:
    """Exact binomial p-value of ``wins`` of ``trials`` at ½ (1 when no trial): McNemar's exact
    test on discordant pairs, the sign test on non-zero differences. ``alternative``:
    ``two-sided`` or ``greater`` (more wins than chance)."""
    return float(binomtest(wins, trials, 0.5, alternative=alternative).pvalue) if trials else 1.0


def sign_test(diff: np.ndarray, expect: int) -> dict:
    """The two-sided sign test of ``diff [units]``: the units of the sign ``expect`` (+1 / −1)
    among the non-zero ones, against ½."""
    as_claimed = int((np.sign(diff) == expect).sum())
    opposite = int((np.sign(diff) == -expect).sum())
    return {
        "as_claimed": as_claimed,
        "opposite": opposite,
        "ties": len(diff) - as_claimed - opposite,
        "p_sign": exact_sign_p(as_claimed, as_claimed + opposite),
    }


def t_test(diff: np.ndarray) -> float:
    """Two-sided p of the one-sample t-test of mean 0 for ``diff [n]`` (NaN below 2 units or
    without spread beyond float rounding: the statistic is undefined)."""
    n = len(diff)
    sd = float(np.std(diff, ddof=1)) if n > 1 else 0.0
    if n < 2 or sd <= 1e-12 * np.abs(diff).max():
        return np.nan
    statistic = float(np.mean(diff)) / (sd / np.sqrt(n))
    return float(2 * student_t.sf(abs(statistic), n - 1))


def t_interval(diff: np.ndarray, level: float = 0.95) -> tuple[float, float]:
    """The t interval of the mean of ``diff [n]``: mean ± t_{n−1}·s/√n (NaN below 2 units)."""
    n = len(diff)
    if n < 2:
        return np.nan, np.nan
    half = student_t.ppf(1 - (1 - level) / 2, n - 1) * np.std(diff, ddof=1) / np.sqrt(n)
    mean = float(np.mean(diff))
    return mean - half, mean + half


def prediction_interval(values: np.ndarray, level: float = 0.95) -> tuple[float, float]:
    """Where one more draw falls, for normal ``values [n]``: mean ± t_{n−1}·s·√(1 + 1/n)
    (NaN below 2 values)."""
    n = len(values)
    if n < 2:
        return np.nan, np.nan
    q = student_t.ppf(1 - (1 - level) / 2, n - 1)
    half = q * np.std(values, ddof=1) * np.sqrt(1 + 1 / n)
    mean = float(np.mean(values))
    return mean - half, mean + half


def bootstrap_interval(
    differences: np.ndarray, n_boot: int = 20000, seed: int = 0, level: float = 0.95
) -> tuple[float, float]:
    """Expanded percentile bootstrap interval of the mean of ``differences [n]`` (pairs
    resampled; their order does not matter).

    A plain percentile interval is too narrow for a dozen units: it has the spread of the
    normal quantile and the n-denominator standard deviation. Its tails are widened so that,
    for normal differences, it is the t interval (Hesterberg's expanded percentile interval:
    tail Φ(−√(n/(n−1))·q), q the t quantile at 1 − (1 − level)/2 with n − 1 degrees of
    freedom); with hundreds of pairs the widening vanishes."""
    x, n = np.sort(differences), len(differences)
    means = x[np.random.default_rng(seed).integers(0, n, (n_boot, n))].mean(1)
    tail = norm.cdf(-np.sqrt(n / (n - 1)) * student_t.ppf(1 - (1 - level) / 2, n - 1))
    low, high = np.quantile(means, [tail, 1 - tail])
    return float(low), float(high)


def cmh_test(tables: np.ndarray) -> dict:
    """The Cochran–Mantel–Haenszel test of ``tables [K, 2, 2]`` (stratum k: rows = the two
    groups, columns = event / no event), without continuity correction: is the odds ratio 1
    within every stratum? Strata of one observation carry no information and are skipped.

    ``statistic`` = (Σ a_k − Σ E a_k)² / Σ Var a_k, χ²₁ under the null, with
    E a_k = n1_k m1_k / N_k and Var a_k = n1_k n2_k m1_k m2_k / (N_k² (N_k − 1)); ``odds_ratio``
    is the Mantel–Haenszel estimate Σ (a_k d_k / N_k) / Σ (b_k c_k / N_k)."""
    t = np.asarray(tables, float).reshape(-1, 2, 2)
    t = t[t.sum((1, 2)) > 1]
    a, b, c, d = t[:, 0, 0], t[:, 0, 1], t[:, 1, 0], t[:, 1, 1]
    total = a + b + c + d
    n1, n2, m1, m2 = a + b, c + d, a + c, b + d
    expected = n1 * m1 / total
    variance = n1 * n2 * m1 * m2 / (total**2 * (total - 1))
    if not variance.sum():
        return {"statistic": np.nan, "p": np.nan, "odds_ratio": np.nan, "strata": len(t)}
    statistic = (a.sum() - expected.sum()) ** 2 / variance.sum()
    below = (b * c / total).sum()
    odds = (a * d / total).sum() / below if below else np.inf
    p = float(chi2.sf(statistic, 1))
    return {"statistic": float(statistic), "p": p, "odds_ratio": float(odds), "strata": len(t)}


def bh_adjust(p: np.ndarray) -> np.ndarray:
    """Benjamini–Hochberg adjusted p-values of one family ``p [m]`` (NaNs are no tests: kept
    NaN, not counted in m): p_(i) · m / i, made monotone from the largest down, capped at 1."""
    p = np.asarray(p, float)
    out = np.full_like(p, np.nan)
    have = np.flatnonzero(np.isfinite(p))
    if not len(have):
        return out
    order = have[np.argsort(p[have], kind="stable")]
    m = len(order)
    scaled = p[order] * m / np.arange(1, m + 1)
    out[order] = np.minimum(1.0, np.minimum.accumulate(scaled[::-1])[::-1])
    return out


def t_power(n: int, effect: float, alpha: float = ALPHA) -> float:
    """Power of the two-sided one-sample t-test at level ``alpha`` with ``n`` units when the
    true mean is ``effect`` standard deviations (the noncentral t)."""
    q = student_t.ppf(1 - alpha / 2, n - 1)
    shift = effect * np.sqrt(n)
    return float(nct.sf(q, n - 1, shift) + nct.cdf(-q, n - 1, shift))


def t_units_for_power(
    effect: float, power: float = POWER, alpha: float = ALPHA, limit: int = MAX_UNITS
) -> float:
    """The fewest units (≥ 2) for which the two-sided t-test has ``power`` at a true mean of
    ``effect`` standard deviations (NaN for no effect; inf beyond ``limit``)."""
    if not np.isfinite(effect) or effect == 0:
        return np.nan
    z = (norm.ppf(1 - alpha / 2) + norm.ppf(power)) / abs(effect)
    n = max(2, int(z**2) - 2)  # the normal approximation's n less a margin: t needs more
    while t_power(n, effect, alpha) < power:
        n += 1
        if n > limit:
            return np.inf
    return float(n)


def sign_power(n: int, share: float, alpha: float = ALPHA) -> float:
    """Power of the two-sided exact sign test at level ``alpha`` over ``n`` non-zero units when
    a unit has the claimed sign with probability ``share``."""
    wins = np.arange(n + 1)
    p = np.minimum(1.0, 2 * binom.cdf(np.minimum(wins, n - wins), n, 0.5))  # symmetric at ½
    return float(binom.pmf(wins[p < alpha], n, share).sum())


def sign_units_for_power(
    share: float, power: float = POWER, alpha: float = ALPHA, limit: int = MAX_UNITS
) -> float:
    """The fewest non-zero units for which the exact sign test has ``power`` when a unit has
    the claimed sign with probability ``share`` (NaN at ½; inf beyond ``limit``). The search
    starts below the normal approximation's n, which the exact test never beats by half."""
    if not np.isfinite(share) or share == 0.5:
        return np.nan
    spread = norm.ppf(1 - alpha / 2) * 0.5 + norm.ppf(power) * np.sqrt(share * (1 - share))
    approx = (spread / (share - 0.5)) ** 2
    if approx > 2 * limit:
        return np.inf
    for n in range(max(1, int(approx / 2)), limit + 1):
        if sign_power(n, share, alpha) >= power:
            return float(n)
    return np.inf
