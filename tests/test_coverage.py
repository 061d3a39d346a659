"""The coverage of the planner's region (a known ellipse; the exact binomial interval against
scipy's), the paired verdicts of calibration under shift and of the training space, and the
report's reading of the temporal cut's shift."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest
from scipy.stats import binomtest
from synthetic import run_row

from calibration.analysis.coverage import clopper_pearson, coverage_gaps, region_coverage
from calibration.analysis.noise import gap_values, paired_tests
from calibration.analysis.shift import shift_findings, space_markdown

P_COL = 0.2  # the region is d² ≤ −2 ln 0.2 = 3.22


def _predictions(path, radii: list[float]) -> str:
    """One pedestrian per radius, at that distance from its mean under Σ = I, at every step."""
    n = len(radii)
    gt = np.zeros((n, 12, 2))
    gt[:, :, 0] = np.asarray(radii)[:, None]
    cov = np.broadcast_to(np.eye(2), (n, 12, 2, 2))
    np.savez(path, gt=gt, pos_mean=np.zeros_like(gt), pos_cov=cov)
    return str(path)


def test_the_coverage_of_a_known_ellipse(tmp_path):
    assert 1.0**2 < -2 * math.log(P_COL) < 2.0**2
    a = _predictions(tmp_path / "a.npz", [1.0, 1.0, 1.0, 2.0])  # 3 of 4 inside
    b = _predictions(tmp_path / "b.npz", [0.5, 2.5])  # 1 of 2
    missing = str(tmp_path / "missing.npz")  # not on disk: left out
    runs = pd.DataFrame(
        [run_row("nll", seed, predictions=f) for seed, f in (("0", a), ("1", b), ("2", missing))]
    )
    table = region_coverage(runs, P_COL)
    assert list(table["step"]) == list(range(1, 13))
    assert (table["runs"] == 2).all() and (table["points"] == 6).all()
    assert table["coverage"].to_numpy() == pytest.approx(np.full(12, 4 / 6))
    gaps = coverage_gaps(runs, P_COL).set_index("seed")["value"]
    assert gaps.to_dict() == pytest.approx({"0": 0.05, "1": 0.3})


@pytest.mark.parametrize(("k", "n"), [(0, 10), (3, 10), (10, 10), (57, 200)])
def test_clopper_pearson_is_the_exact_binomial_interval(k, n):
    reference = binomtest(k, n).proportion_ci(confidence_level=0.95, method="exact")
    assert clopper_pearson(k, n) == pytest.approx((reference.low, reference.high), abs=1e-9)


NO_READINGS = pd.DataFrame(
    columns=["reading", "architecture", "loss", "setting", "variant", "dataset"]
)


def _loop_coverage(loss: str, coverages: list[float]) -> pd.DataFrame:
    return pd.DataFrame(
        {
            "setting": "in_distribution",
            "dataset": np.repeat(["eth", "hotel"], len(coverages) // 2),
            "architecture": "vlstm",
            "loss": loss,
            "seed": [str(i % (len(coverages) // 2)) for i in range(len(coverages))],
            "run_id": "r",
            "epoch_budget": "full",
            "metric": "coverage",
            "value": coverages,
        }
    )


def test_adaptive_conformal_is_judged_on_its_loops_distance_from_the_level():
    rng = np.random.default_rng(0)
    nll = _loop_coverage("nll", list(0.3 + 0.05 * rng.random(12)))  # far below 0.8
    aci = _loop_coverage("nll+aci", list(0.75 + 0.1 * rng.random(12)))  # within 0.05 of 0.8
    values = pd.concat([nll, aci], ignore_index=True)
    empty = pd.DataFrame(columns=list(run_row("nll", "0", predictions="")))  # no predictions
    gaps = gap_values(values, empty, P_COL)
    assert set(gaps["metric"]) == {"loop_coverage_gap"}
    assert gaps["value"].to_numpy() == pytest.approx(np.abs(values["value"] - 0.8))
    tests = paired_tests(pd.concat([values, gaps], ignore_index=True), NO_READINGS)
    row = tests[tests["comparison"] == "vlstm: loop coverage gap: VLSTM + ACI − VLSTM"].iloc[0]
    assert row["claim"] == "shift" and row["units"] == 12 and row["seeds"] == 6
    assert row["mean_difference"] < -0.4 and row["outcome"] == "supports"


def _space_rows() -> pd.DataFrame:
    rows = []
    for dataset in ("eth", "hotel"):
        for seed in range(6):
            for variant, mad, step in (("displacement", 0.40, 0.01), ("position", 0.15, 0.02)):
                rows.append(
                    {
                        "reading": "space",
                        "variant": variant,
                        "architecture": "vlstm",
                        "loss": "nll",
                        "dataset": dataset,
                        "setting": "in_distribution",
                        "seed": str(seed),
                        "ade": 1.0,
                        "desv_2": -mad,
                        "mean_abs_desv": mad + step * seed,
                    }
                )
    return pd.DataFrame(rows)


def test_the_space_reading_is_paired_over_each_datasets_seeds():
    rows = _space_rows()
    no_values = pd.DataFrame(columns=["setting", "architecture", "metric", "dataset", "loss"])
    no_values = no_values.assign(seed=[], value=[])
    tests = paired_tests(no_values, rows)
    space = tests[(tests["claim"] == "space") & tests["comparison"].str.startswith("mean")]
    assert list(space["comparison"]) == [
        "mean |ΔESV|: VLSTM space position − displacement on ETH",
        "mean |ΔESV|: VLSTM space position − displacement on HOTEL",
    ]  # per dataset: the seeds of one dataset are the units
    assert (space["units"] == 6).all() and space["mean_difference"].to_numpy() == pytest.approx(
        [-0.225, -0.225]
    )
    assert (space["outcome"] == "supports").all() and (space["as_claimed"] == 6).all()
    lines = space_markdown(rows)
    eth = [line for line in lines if line.startswith("| ETH | VLSTM |")]
    assert eth == [  # displacement → position
        "| ETH | VLSTM | 6, 6 | 1.000 → 1.000 | -0.400 ± 0.000 → -0.150 ± 0.000 | "
        "0.425 ± 0.019 → 0.200 ± 0.037 |"
    ]


def test_the_shift_finding_needs_a_slow_training_part_and_over_confidence_on_both_sides():
    speeds = pd.DataFrame(
        {
            "dataset": ["eth", "eth", "hotel", "hotel", "zara", "zara"],
            "part": ["train", "test"] * 3,
            "slow": [0.71, 0.05, 0.49, 0.70, 0.60, 0.10],
        }
    )
    calibration = pd.DataFrame(
        {
            "dataset": ["eth", "eth", "eth", "zara", "zara"],
            "loss": ["nll", "nll", "cdf", "nll", "nll"],
            "group": ["seen", "faster", "seen", "seen", "faster"],
            "dESV2": [-0.46, -0.61, 0.5, 0.10, -0.30],
        }
    )
    lines = shift_findings(speeds, calibration)
    assert [line[:12] for line in lines[1:]] == ["- **ETH**: 7", "- **ZARA**: "]  # not HOTEL
    eth, zara = lines[1:]
    assert "71% of the training part's tracks are slow, against 5%" in eth
    assert "-0.460 on the test pedestrians within" in eth and "-0.610 beyond" in eth
    assert "Over-confident on both sides" in eth and "both sides" not in zara
