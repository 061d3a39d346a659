"""Verdicts over seeds: agreement within mean ± 2 std, paired tests with their interval, the
moment-matched ensemble (analytic mixture moments; an ensemble of one model is that model)."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
import torch

from calibration.analysis.noise import (
    cell_spread,
    ensemble_metrics,
    noise_markdown,
    paired_test,
    tolerance,
)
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


def test_agreement_tolerance_and_spread_flags():
    seeds = [0.110, 0.195, 0.054]  # the VLSTM CDF HOTEL seeds, paper 0.072
    row = cell_spread(values("mean_abs_dESV", seeds), paper("mean_abs_dESV", 0.072)).iloc[0]
    mean, std = np.mean(seeds), np.std(seeds, ddof=1)
    assert (row["n_seeds"], row["mean"], row["std"]) == (3, pytest.approx(mean), pytest.approx(std))
    assert (row["min"], row["max"], row["seeds"]) == (0.054, 0.195, "0,1,2")
    assert row["agrees"]  # |0.072 - 0.120| = 0.048 <= 2 * 0.071
    assert not row["within_tolerance"]  # 0.048 > 0.03
    assert row["spread_exceeds_tolerance"]  # std 0.071 > 0.03
    tight = cell_spread(values("ADE", [0.30, 0.31, 0.29]), paper("ADE", 0.37)).iloc[0]
    assert tolerance("ADE", 0.37) == pytest.approx(0.0555)
    assert not tight["agrees"] and not tight["within_tolerance"]
    assert not tight["spread_exceeds_tolerance"]
    one = cell_spread(values("ADE", [0.3]), paper("ADE", 0.3)).iloc[0]
    assert pd.isna(one["agrees"]) and one["within_tolerance"]
    ours = cell_spread(values("mean_abs_dESV", seeds, loss="cdf_level"), paper("ADE", 0.3))
    flags = ours.iloc[0][["agrees", "tolerance", "within_tolerance", "spread_exceeds_tolerance"]]
    assert flags.isna().all()  # no paper number (our variant): no band to count it against


def test_the_verdict_table_shows_mean_std_and_the_seed_range_beside_the_paper():
    cells = pd.concat(
        [values("ADE", [0.30, 0.31, 0.29]), values("mean_abs_dESV", [0.11, 0.195, 0.054])]
    )
    papers = pd.concat([paper("ADE", 0.36), paper("mean_abs_dESV", 0.106)])
    empty = pd.DataFrame()
    lines = noise_markdown(cell_spread(cells, papers), empty, empty, empty)
    row = next(line for line in lines if line.startswith("| HOTEL | VLSTM |"))
    assert (
        "| 3 | 0.300 ± 0.010 [0.290, 0.310] | 0.36 | 0.120 ± 0.071 [0.054, 0.195] | 0.106 |" in row
    )
    assert row.endswith("| no, yes | no, yes |")  # ADE outside 2 std; |ΔESV|'s spread > 0.03


def test_paired_test_interval_decides_the_outcome():
    index = pd.MultiIndex.from_product([["eth", "hotel"], list("012345")], names=["d", "seed"])
    clear = pd.Series(-0.05 + 0.01 * np.sin(np.arange(12)), index=index)
    out = paired_test("C1", "x", -1, clear)
    assert out["outcome"] == "supports" and out["ci_high"] < 0 and out["as_claimed"] == 12
    assert out["p_sign"] == pytest.approx(2 * 0.5**12) and out["p_t"] < 1e-6
    assert out["units"] == 12 and out["seeds"] == 6
    assert paired_test("C1", "x", 1, clear)["outcome"] == "contradicts"
    noise = pd.Series(np.resize([1.0, -1.0], 12), index=index)
    assert paired_test("C1", "x", -1, noise)["outcome"] == "inconclusive"
    few = clear.iloc[:4]  # two seeds of two datasets: too few units to decide anything
    assert paired_test("C1", "x", -1, few)["outcome"] == "inconclusive"


def test_paired_test_does_not_depend_on_the_order_of_its_units():
    index = pd.MultiIndex.from_product([["eth", "hotel"], list("012345")], names=["d", "seed"])
    diff = pd.Series(np.random.default_rng(1).normal(-0.02, 0.03, 12), index=index)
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
