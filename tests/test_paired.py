"""Claim C2 episode by episode: McNemar's exact test, the paired collision-rate interval, and
C2 over units (SR differences per dataset × seed, the CMH test stratified by unit)."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest
from scipy.stats import norm
from scipy.stats import t as student_t
from synthetic import run_row

from calibration.analysis.noise import c2_tests, decide
from calibration.analysis.paired import (
    c2_sentences,
    c2_statistics,
    c2_unit_pairs,
    paired_outcomes,
    unit_success,
    unit_tables,
)
from calibration.analysis.stats import bootstrap_interval, cmh_test


def _twin(tmp_path, loss: str, outcomes: list[str], dataset: str = "eth", seed: str = "0"):
    """A usable run row whose paper-protocol planner folder holds ``outcomes``."""
    folder = tmp_path / f"{loss}-{dataset}-{seed}"
    folder.mkdir()
    pd.DataFrame(
        {
            "dataset": dataset,
            "scenario": [f"s/{i // 4:03d}" for i in range(len(outcomes))],
            "pair": [f"p{i % 4}" for i in range(len(outcomes))],
            "protocol": "paper",
            "outcome": outcomes,
            "steps": 10,
        }
    ).to_csv(folder / "episodes.csv", index=False)
    return run_row(loss, seed, dataset, plan_dir=str(folder), plan_strict_dir=None)


def test_mcnemar_exact_and_paired_collision_difference(tmp_path):
    # 12 pairs: 9 where only CDF succeeded (NLL collided), 1 where only NLL did (CDF timed
    # out), 2 where both succeeded.
    nll = ["collision"] * 9 + ["success"] * 3
    cdf = ["success"] * 9 + ["timeout"] + ["success"] * 2
    runs = pd.DataFrame([_twin(tmp_path, "nll", nll), _twin(tmp_path, "cdf", cdf)])
    assert len(paired_outcomes(runs, "plan")) == 12
    stats = c2_statistics(c2_unit_pairs(runs), n_boot=2000).set_index(["protocol", "architecture"])
    row = stats.loc[("paper", "vlstm")]
    assert (row["nll_only"], row["cdf_only"], row["pairs"]) == (1, 9, 12)
    # exact two-sided binomial at ½ among the 10 discordant pairs: 2 · (1 + 10) / 2¹⁰
    assert row["p_success"] == pytest.approx(2 * (1 + 10) / 2**10)
    assert row["success_significant"]
    assert row["cr_difference"] == pytest.approx(-9 / 12)
    assert row["cr_low"] <= -9 / 12 <= row["cr_high"] < 0 and row["collision_significant"]
    assert ("strict", "vlstm") not in stats.index  # no strict episodes were planned
    (line,) = c2_sentences(stats.reset_index())
    assert "VLSTM (`paper`, 12 episode pairs)" in line and "**significant** at 0.05" in line


def test_identical_twins_are_not_significant(tmp_path):
    outcomes = ["success", "collision", "timeout", "success"] * 3
    runs = pd.DataFrame(
        [_twin(tmp_path, "nll", outcomes), _twin(tmp_path, "cdf", outcomes)]
        + [_twin(tmp_path, "mhd", ["collision"] * 12)]  # not a twin of the claim
    )
    row = c2_statistics(c2_unit_pairs(runs)).iloc[0]
    assert row["p_success"] == 1.0 and not row["success_significant"]
    assert row["cr_difference"] == row["cr_low"] == row["cr_high"] == 0.0
    assert not row["collision_significant"]


def test_c2_over_units_beside_the_pooled_test(tmp_path):
    """Three units (ETH seeds 0, 1, HOTEL seed 0) of 12 episodes: CDF succeeds more in two,
    less in one. Per unit the SR difference; the CMH test on the units' loss × success tables
    (hand-computed below); McNemar pooled over every pair."""
    plans = {
        ("eth", "0"): (["success"] * 6 + ["collision"] * 6, ["success"] * 9 + ["timeout"] * 3),
        ("eth", "1"): (["success"] * 4 + ["collision"] * 8, ["success"] * 6 + ["collision"] * 6),
        ("hotel", "0"): (["success"] * 10 + ["timeout"] * 2, ["success"] * 9 + ["timeout"] * 3),
    }
    runs = pd.DataFrame(
        [
            _twin(tmp_path, loss, outcomes, dataset, seed)
            for (dataset, seed), pair in plans.items()
            for loss, outcomes in zip(("nll", "cdf"), pair, strict=True)
        ]
    )
    pairs = c2_unit_pairs(runs)
    mine = pairs[("paper", "vlstm")]
    diff = unit_success(mine)
    assert diff.to_dict() == pytest.approx(
        {
            ("eth", "in_distribution", "0"): 3 / 12,
            ("eth", "in_distribution", "1"): 2 / 12,
            ("hotel", "in_distribution", "0"): -1 / 12,
        }
    )
    tables = unit_tables(mine)  # rows CDF, NLL; columns success, other
    assert tables.tolist() == [[[9, 3], [6, 6]], [[6, 6], [4, 8]], [[9, 3], [10, 2]]]
    # Σ a = 24; E a = 12·15/24 + 12·10/24 + 12·19/24 = 22; Var a = Σ 12·12·m1·m2/(24²·23)
    var = sum(144 * m1 * (24 - m1) / (576 * 23) for m1 in (15, 10, 19))
    cmh = cmh_test(tables)
    assert cmh["statistic"] == pytest.approx(4 / var)
    rows = decide(pd.DataFrame(c2_tests(pairs, c2_statistics(pairs), pd.DataFrame())))
    units, pooled, stratified = rows.itertuples()
    assert units.test == "t" and units.units == 3 and units.mean_difference == pytest.approx(1 / 9)
    assert units.outcome == "inconclusive"  # 3 units: fewer than the verdicts' 6
    assert (pooled.test, pooled.units, pooled.as_claimed, pooled.opposite) == ("McNemar", 36, 5, 1)
    assert pooled.family == "C2 McNemar" and stratified.family == "C2 CMH"
    assert stratified.p == pytest.approx(cmh["p"]) and "odds ratio" in stratified.comparison


def test_bootstrap_interval_matches_the_normal_approximation():
    rng = np.random.default_rng(3)
    x = rng.choice([-1.0, 0.0, 0.0, 1.0, 1.0], size=2000)
    low, high = bootstrap_interval(x, n_boot=4000)
    half = 1.96 * x.std(ddof=1) / math.sqrt(len(x))
    assert low == pytest.approx(x.mean() - half, abs=0.01)
    assert high == pytest.approx(x.mean() + half, abs=0.01)


def test_bootstrap_interval_of_a_dozen_units_is_the_t_interval_not_the_normal_one():
    x = norm.ppf((np.arange(12) + 0.5) / 12)  # a dozen normal differences, mean 0
    low, high = bootstrap_interval(x)
    half = student_t.ppf(0.975, 11) * x.std(ddof=1) / math.sqrt(12)
    assert high == pytest.approx(half, rel=0.05) and low == pytest.approx(-half, rel=0.05)
    assert high > 1.1 * 1.96 * x.std(ddof=0) / math.sqrt(12)  # wider than the plain percentile
    assert bootstrap_interval(x[::-1]) == (low, high)  # the order of the units does not matter


def test_bootstrap_interval_covers_the_mean_of_a_dozen_normal_units_95_percent_of_the_time():
    """1000 samples of 12 N(0, 1) differences: the interval holds 0 in about 94 % (a plain
    percentile interval: about 91 %, the verdicts' old rule)."""
    rng = np.random.default_rng(7)
    covered = [
        low <= 0 <= high
        for low, high in (
            bootstrap_interval(rng.normal(0, 1, 12), n_boot=1000, seed=i) for i in range(1000)
        )
    ]
    assert 0.93 <= np.mean(covered) <= 0.97


def test_protocol_paragraph_compares_the_cells_both_protocols_have():
    from calibration.analysis.readme import protocol_paragraph

    def cells(prefix, values):
        return pd.DataFrame(
            [
                {
                    "dataset": d,
                    "architecture": "vlstm",
                    "loss": "nll",
                    "metric": prefix + m,
                    "mean": v,
                }
                for d, row in values.items()
                for m, v in zip(("SR", "CR", "TR"), row, strict=True)
            ]
        )

    paper = cells("", {"eth": (0.8, 0.1, 0.1), "hotel": (0.6, 0.2, 0.2), "univ": (0.1, 0, 0.9)})
    strict = cells("strict_", {"eth": (0.6, 0.3, 0.1), "hotel": (0.4, 0.4, 0.2)})
    text = protocol_paragraph(paper, strict)
    assert text.startswith("Over the 2 Table III cells planned under both protocols: SR 0.70")
    assert "CR 0.15 (paper) vs 0.35 (strict)" in text
    assert "No Table III cell" in protocol_paragraph(paper, strict.iloc[:0])
