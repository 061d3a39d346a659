"""Verdicts over seeds: agreement by the prediction interval for one more seed, saturated cells,
paired tests with their interval and adjusted p, claim C2 over units, the moment-matched
ensemble (analytic mixture moments; an ensemble of one model is that model)."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
import torch
from scipy.stats import binomtest, false_discovery_control, ttest_1samp
from scipy.stats import t as t_dist

from calibration.analysis.ensemble import ensemble_metrics
from calibration.analysis.noise import (
    above_paper,
    cell_spread,
    decide,
    paired_test,
    saturation,
    tolerance,
)
from calibration.analysis.verdicts import noise_markdown
from calibration.metrics.esv import delta_esv
from calibration.planning.predictors import moment_match


def values(metric: str, seeds: list[float], loss: str = "nll") -> pd.DataFrame:
    return pd.DataFrame(
        {
            "setting": "in_distribution",
            "dataset": "hotel",
            "architecture": "vlstm",
            "loss": loss,
            "seed": [str(i) for i in range(len(seeds))],
            "run_id": "r",
            "epoch_budget": "full",
            "metric": metric,
            "value": seeds,
        }
    )


def paper(metric: str, number: float) -> pd.DataFrame:
    return pd.DataFrame(
        [["appendix_vlstm", "in_distribution", "hotel", "vlstm", "nll", metric, number]],
        columns=["table", "setting", "dataset", "architecture", "loss", "metric", "paper"],
    )


def test_agreement_by_the_prediction_interval_and_the_tolerance():
    seeds = [0.110, 0.195, 0.054]  # VLSTM CDF HOTEL's old seeds, paper 0.072
    row = cell_spread(values("mean_abs_dESV", seeds), paper("mean_abs_dESV", 0.072)).iloc[0]
    mean, std = np.mean(seeds), np.std(seeds, ddof=1)
    assert (row["n_seeds"], row["mean"], row["std"]) == (3, pytest.approx(mean), pytest.approx(std))
    assert (row["min"], row["max"], row["seeds"]) == (0.054, 0.195, "0,1,2")
    half = t_dist.ppf(0.975, 2) * std * np.sqrt(1 + 1 / 3)  # 0.353: wider than ±0.03
    assert (row["pi_low"], row["pi_high"]) == pytest.approx((mean - half, mean + half))
    assert row["agreement"] == "too noisy to tell"  # inside, but the interval says little
    assert not row["within_tolerance"]  # |0.072 − 0.120| = 0.048 > 0.03
    tight = cell_spread(values("mean_abs_dESV", [0.100, 0.101, 0.099]), paper("x", 0)).iloc[0]
    assert pd.isna(tight["agreement"])  # no paper number for this metric
    near = cell_spread(values("mean_abs_dESV", [0.100, 0.101, 0.099]), paper("mean_abs_dESV", 0.1))
    assert near.iloc[0]["agreement"] == "agrees"  # half-width 0.005 ≤ 0.03, paper inside
    far = cell_spread(values("ADE", [0.30, 0.31, 0.29]), paper("ADE", 0.37)).iloc[0]
    assert tolerance("ADE", 0.37) == pytest.approx(0.0555)
    assert far["agreement"] == "disagrees" and not far["within_tolerance"]
    one = cell_spread(values("ADE", [0.3]), paper("ADE", 0.3)).iloc[0]
    assert pd.isna(one["agreement"]) and one["within_tolerance"]
    ours = cell_spread(values("mean_abs_dESV", seeds, loss="cdf_level"), paper("ADE", 0.3))
    assert ours.iloc[0][["agreement", "tolerance", "within_tolerance"]].isna().all()


def _levels(desv: list[list[float]], loss: str = "mhd") -> pd.DataFrame:
    """ΔESV₁..₃ of one seed per row of ``desv``."""
    return pd.concat(
        [values(f"dESV{k}", [d[k - 1] for d in desv], loss) for k in (1, 2, 3)], ignore_index=True
    )


def test_a_cell_at_the_bound_of_delta_esv_is_saturated():
    bound = [np.exp(-k * k / 2) for k in (1, 2, 3)]  # coverage 1: ΔESVₖ = exp(−k²/2)
    rows = _levels([[0.595, bound[1], bound[2]], [0.1, 0.05, 0.005], [0.2, 0.1, 0.011]])
    sat = saturation(rows).iloc[0]
    # seed 0: levels 2 and 3 at coverage 1; seed 2: level 3 at 0.9889 + 0.011 = 0.9999
    assert (sat["n_seeds"], sat["saturated"]) == (3, 2)
    low = saturation(_levels([[-0.3935, -0.5, -0.5]])).iloc[0]  # coverage 0 at level 1
    assert low["saturated"] == 1
    spread = cell_spread(pd.concat([rows, values("ADE", [1, 2, 3], "mhd")]), paper("ADE", 1))
    assert (spread["saturated"] == 2).all()
    lines = noise_markdown(spread, pd.DataFrame(columns=["family", "claim"]), *[pd.DataFrame()] * 2)
    assert not any("SLSTM" in line for line in lines)  # the cell needs ADE and |ΔESV| rows


def test_the_verdict_table_shows_the_spread_and_the_agreement_beside_the_paper():
    cells = pd.concat(
        [values("ADE", [0.30, 0.31, 0.29]), values("mean_abs_dESV", [0.11, 0.195, 0.054])]
    )
    papers = pd.concat([paper("ADE", 0.36), paper("mean_abs_dESV", 0.106)])
    empty = pd.DataFrame(columns=["family", "claim"])
    lines = noise_markdown(cell_spread(cells, papers), empty, pd.DataFrame(), pd.DataFrame())
    row = next(line for line in lines if line.startswith("| HOTEL | VLSTM |"))
    assert (
        "| 3 | 0.300 ± 0.010 [0.290, 0.310] | 0.36 | 0.120 ± 0.071 [0.054, 0.195] | 0.106 |" in row
    )
    assert row.endswith("| disagrees, too noisy |")
    assert any("0 agrees, 1 too noisy to tell, 1 disagree of 2" in line for line in lines)


def test_ours_above_the_paper_is_a_one_sided_sign_test():
    spread = pd.DataFrame(
        {"metric": "mean_abs_dESV", "mean": [0.2, 0.3, 0.1, 0.4], "paper": [0.1, 0.1, 0.2, np.nan]}
    )
    out = above_paper(spread)
    assert (out["cells"], out["above"]) == (3, 2)
    assert out["p"] == pytest.approx(binomtest(2, 3, 0.5, alternative="greater").pvalue)


INDEX = pd.MultiIndex.from_product([["eth", "hotel"], list("012345")], names=["d", "seed"])


def _decided(*rows: dict) -> pd.DataFrame:
    return decide(pd.DataFrame(list(rows)))


def test_the_outcome_needs_the_interval_and_the_adjusted_p():
    clear = pd.Series(-0.05 + 0.01 * np.sin(np.arange(12)), index=INDEX)
    row = paired_test("C1", "x", -1, clear)
    assert row["ci_high"] < 0 and row["as_claimed"] == 12 and row["test"] == "t"
    assert row["p_sign"] == pytest.approx(2 * 0.5**12)
    assert row["p"] == pytest.approx(ttest_1samp(clear.to_numpy(), 0).pvalue)
    assert row["units"] == 12 and row["seeds"] == 6
    (out,) = _decided(row).itertuples()
    assert out.outcome == "supports" and out.p_bh == pytest.approx(out.p)  # a family of one
    assert _decided(paired_test("C1", "x", 1, clear)).iloc[0]["outcome"] == "contradicts"
    noise = pd.Series(np.resize([1.0, -1.0], 12), index=INDEX)
    assert _decided(paired_test("C1", "x", -1, noise)).iloc[0]["outcome"] == "inconclusive"
    few = clear.iloc[:4]  # two seeds of two datasets: too few units to decide anything
    assert _decided(paired_test("C1", "x", -1, few)).iloc[0]["outcome"] == "inconclusive"
    one = _decided(paired_test("C1", "x", -1, clear.iloc[:1])).iloc[0]
    assert one["outcome"] == "too few units (1)" and np.isnan(one["p"])
    # six rows of one family: each adjusted as scipy's Benjamini–Hochberg does
    weak = pd.Series(np.r_[np.full(9, -1.0), np.full(3, 0.2)] + 0.01 * np.arange(12), INDEX)
    family = [paired_test("C1", f"x{i}", -1, weak) for i in range(5)]
    family += [paired_test("C1", "y", -1, noise)]
    decided = _decided(*family)
    raw = decided["p"].to_numpy()
    assert (raw[:5] < 0.05).all() and (decided["ci_high"].iloc[:5] < 0).all()
    assert decided["p_bh"].to_numpy() == pytest.approx(false_discovery_control(raw))
    assert (decided["p_bh"] >= decided["p"]).all()


def test_a_difference_without_spread_is_read_by_the_sign_test():
    same = pd.Series(np.full(12, 0.011), index=INDEX)  # SLSTM+MHD's ΔESV₃ at its bound
    row = paired_test("C3", "x", 1, same, "HOTEL SLSTM+MHD 6/6")
    assert row["test"] == "sign" and row["p"] == row["p_sign"] == pytest.approx(2 * 0.5**12)
    out = _decided(row).iloc[0]
    assert out["outcome"] == "supports" and out["saturated"] == "HOTEL SLSTM+MHD 6/6"


def test_an_inconclusive_row_says_the_units_80_percent_power_needs():
    rng = np.random.default_rng(4)
    diff = pd.Series(rng.normal(0, 1, 12), index=INDEX)
    diff = diff - diff.mean() + 0.5 * diff.std()  # effect d = 0.5
    row = paired_test("C1", "x", 1, diff)
    assert row["units_for_power"] == 34  # the t-test's table at d = 0.5


def test_paired_test_does_not_depend_on_the_order_of_its_units():
    diff = pd.Series(np.random.default_rng(1).normal(-0.02, 0.03, 12), index=INDEX)
    shuffled = diff.iloc[np.random.default_rng(2).permutation(12)]
    assert paired_test("C1", "x", -1, shuffled) == paired_test("C1", "x", -1, diff)


def test_moment_match_is_the_mixture_moments():
    means = np.array([[0.0, 0.0], [2.0, 0.0]])
    covs = np.array([np.eye(2), 3 * np.eye(2)])
    mean, cov = moment_match(means, covs)
    # mixture of N(0, I) and N((2,0), 3I): mean (1, 0); cov = mean of covs + spread of means
    assert np.allclose(mean, [1.0, 0.0])
    assert np.allclose(cov, [[2.0 + 1.0, 0.0], [0.0, 2.0]])


def _predictions(rng, scale: float) -> dict[str, np.ndarray]:
    n = 200
    gt = rng.normal(size=(n, 12, 2)).astype(np.float32)
    mean = (gt + rng.normal(scale=0.5, size=gt.shape)).astype(np.float32)
    cov = np.broadcast_to(scale * np.eye(2, dtype=np.float32), (n, 12, 2, 2)).copy()
    return {"gt": gt, "pos_mean": mean, "pos_cov": cov, "ped_id": np.arange(n)}


def test_an_ensemble_of_one_model_is_that_model():
    p = _predictions(np.random.default_rng(0), 0.3)
    got = ensemble_metrics([p, p, p])
    t = {k: torch.as_tensor(p[k], dtype=torch.float64) for k in ("pos_mean", "pos_cov", "gt")}
    esv = delta_esv(t["pos_mean"], t["pos_cov"], t["gt"])
    assert got["mean_abs_dESV"] == pytest.approx(float(esv["mean_abs_desv"]), abs=1e-9)
    errors = np.linalg.norm(p["pos_mean"] - p["gt"], axis=-1)
    assert got["ADE"] == pytest.approx(errors.mean(), rel=1e-6)
    assert got["FDE"] == pytest.approx(errors[:, -1].mean(), rel=1e-6)


def test_an_ensemble_refuses_members_of_other_windows():
    a = _predictions(np.random.default_rng(0), 0.3)
    b = _predictions(np.random.default_rng(1), 0.3)
    with pytest.raises(ValueError, match="same windows"):
        ensemble_metrics([a, b])


def test_the_ensemble_is_set_against_each_seed_of_the_other_row():
    from calibration.analysis.claim_stats import Comparison, differences

    nll = values("SR", [0.70, 0.80, 0.75])
    ensemble = values("SR", [0.82], loss="nll+ensemble")  # one row, on the lowest seed
    c = Comparison("ensemble", "vlstm", "SR", "nll+ensemble", "nll", 1, across_seeds=True)
    diff = differences(pd.concat([nll, ensemble]), c)
    assert list(diff.index.get_level_values("seed")) == ["0", "1", "2"]
    assert np.allclose(diff.to_numpy(), [0.12, 0.02, 0.07])
    paired = Comparison("ensemble", "vlstm", "SR", "nll+ensemble", "nll", 1)
    assert len(differences(pd.concat([nll, ensemble]), paired)) == 1  # seed by seed: one unit


def test_a_method_comparison_is_read_on_each_dataset_apart_then_pooled():
    """Claim 11 (CDF against NLL + scaling): a row per dataset (its own BH family) before the
    pooled row, each the paired test of that dataset's units alone; the pooled row's adjusted p
    is what it is without them."""
    from calibration.analysis.noise import paired_tests
    from calibration.analysis.verdicts import with_datasets

    rng = np.random.default_rng(0)
    frames = []
    for dataset, shift in (("eth", -0.10), ("hotel", 0.02)):
        for loss, offset in (("cdf", shift), ("nll+scale", 0.0)):
            v = values("mean_abs_dESV", list(0.3 + offset + 0.01 * rng.standard_normal(6)), loss)
            frames.append(v.assign(dataset=dataset))
    rows = pd.DataFrame(columns=["reading", "architecture", "loss", "setting", "dataset"])
    tests = paired_tests(pd.concat(frames, ignore_index=True), rows)
    mine = tests[tests["comparison"].str.startswith("vlstm: mean |ΔESV|")]
    assert list(mine["dataset"]) == ["eth", "hotel", ""]
    assert list(mine["family"]) == ["C11 by dataset", "C11 by dataset", "C11"]
    assert list(mine["units"]) == [6, 6, 12]
    eth = pd.concat(frames[:2]).pivot_table(index="seed", columns="loss", values="value")
    alone = ttest_1samp((eth["cdf"] - eth["nll+scale"]).to_numpy(), 0.0).pvalue
    assert mine.iloc[0]["p"] == pytest.approx(alone)
    assert mine.iloc[0]["outcome"] == "supports" and mine.iloc[1]["outcome"] != "supports"
    pooled_only = decide(tests[tests["dataset"] == ""].drop(columns=["p_bh", "p_sign_bh"]))
    assert pooled_only["p_bh"].tolist() == tests[tests["dataset"] == ""]["p_bh"].tolist()
    shown = with_datasets(tests, tests[tests["dataset"] == ""].iloc[:1])
    assert list(shown["dataset"]) == ["eth", "hotel", ""]


def test_a_verdict_that_a_new_dataset_changes_is_listed_beside_the_base_datasets_one():
    """Claim 11 for VLSTM: no difference on ETH + HOTEL (inconclusive over their 12 units), a
    clear one on ZARA; over all 18 units it is decided, and the table says the verdict changed,
    each side the paired test of its own units."""
    from calibration.analysis.noise import paired_tests, verdicts_beyond
    from calibration.analysis.verdicts import beyond_markdown

    rng = np.random.default_rng(1)
    frames = []
    for dataset, shift in (("eth", 0.0), ("hotel", 0.0), ("zara", -0.2)):
        for loss, offset in (("cdf", shift), ("nll+scale", 0.0)):
            v = values("mean_abs_dESV", list(0.3 + offset + 0.02 * rng.standard_normal(6)), loss)
            frames.append(v.assign(dataset=dataset))
    measured = pd.concat(frames, ignore_index=True)
    rows = pd.DataFrame(columns=["reading", "architecture", "loss", "setting", "dataset"])
    tests = paired_tests(measured, rows)
    table = verdicts_beyond(tests, measured, rows, {}, ("eth", "hotel"))
    mine = table.set_index("comparison").loc["vlstm: mean |ΔESV|: VLSTM* − VLSTM + scaling"]
    assert (mine["units_base"], mine["units"]) == (12, 18)
    assert mine["outcome_base"] == "inconclusive" and mine["outcome"] == "supports"
    assert mine["changed"] and table["changed"].sum() == 1
    base = paired_tests(measured[measured["dataset"] != "zara"], rows)
    alone = base[(base["comparison"] == mine.name) & (base["dataset"] == "")]
    assert alone["outcome"].item() == mine["outcome_base"]
    lines = beyond_markdown(table, ("eth", "hotel"), ["zara"])
    assert "With ZARA beside ETH + HOTEL" in lines[1] and "1 of" in lines[1]
    assert lines[2].endswith("inconclusive (12 units) → supports (18 units)")
