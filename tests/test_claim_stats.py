"""Claims C1 and C3 by dataset and seed: hand-computed differences, the exact sign test, and
which verdicts rest on one seed."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest
from test_report import paper_runs

from calibration.analysis.claim_stats import (
    COMPARISONS,
    Comparison,
    claim_markdown,
    claim_statistics,
    sign_test,
)
from calibration.analysis.readme import check_claims, render_readme
from calibration.analysis.tables import TABLES, paper_values, run_values, table_cells

C1_VLSTM = Comparison("C1", "vlstm", "mean_abs_dESV", "cdf", "nll", -1)
MHD_DESV1 = Comparison("C3", "slstm", "dESV1", "mhd", None, 1)
MHD_VS_NLL = Comparison("C3", "slstm", "dESV1", "mhd", "nll", 1)


def _run(arch, loss, dataset, seed, split="in_distribution", **metrics):
    return {
        "run_id": f"{arch}-{loss}-{dataset}-{split}-{seed}",
        "arch": arch,
        "loss": loss,
        "dataset": dataset,
        "split": split,
        "seed": seed,
        **metrics,
    }


def _runs() -> pd.DataFrame:
    """VLSTM NLL / CDF: ETH with seeds 0, 1, HOTEL with seed 0 (and a CDF seed 1 without its
    NLL twin), a leave-one-out pair to ignore; SLSTM NLL / MHD on ETH, seeds 0 and 1."""
    esv = "test/mean_abs_desv"
    return pd.DataFrame(
        [
            _run("vlstm", "nll", "eth", "0", **{esv: 0.30}),
            _run("vlstm", "cdf", "eth", "0", **{esv: 0.10}),
            _run("vlstm", "nll", "eth", "1", **{esv: 0.20}),
            _run("vlstm", "cdf", "eth", "1", **{esv: 0.25}),
            _run("vlstm", "nll", "hotel", "0", **{esv: 0.40}),
            _run("vlstm", "cdf", "hotel", "0", **{esv: 0.15}),
            _run("vlstm", "cdf", "hotel", "1", **{esv: 0.01}),
            _run("vlstm", "nll", "zara", "0", "leave_one_out", **{esv: 0.9}),
            _run("vlstm", "cdf", "zara", "0", "leave_one_out", **{esv: 0.1}),
            _run("slstm", "nll", "eth", "0", **{"test/desv_1": -0.10}),
            _run("slstm", "mhd", "eth", "0", **{"test/desv_1": 0.20}),
            _run("slstm", "nll", "eth", "1", **{"test/desv_1": 0.05}),
            _run("slstm", "mhd", "eth", "1", **{"test/desv_1": -0.02}),
        ]
    )


def test_per_dataset_differences_equal_hand_computed_ones():
    comparisons = (C1_VLSTM, MHD_DESV1, MHD_VS_NLL)
    cells, tests = claim_statistics(run_values(_runs()), comparisons)
    cell = cells.set_index(["claim", "architecture", "metric", "against", "dataset"])
    eth = cell.loc[("C1", "vlstm", "mean_abs_dESV", "nll", "eth")]
    # seed 0: 0.10 − 0.30 = −0.20; seed 1: 0.25 − 0.20 = +0.05
    assert eth["mean"] == pytest.approx(-0.075) and eth["n_seeds"] == 2
    assert eth["std"] == pytest.approx(math.sqrt(2 * 0.125**2))
    hotel = cell.loc[("C1", "vlstm", "mean_abs_dESV", "nll", "hotel")]
    assert hotel["mean"] == pytest.approx(-0.25) and hotel["n_seeds"] == 1  # seed 1: no twin
    assert math.isnan(hotel["std"])
    assert set(cells["dataset"]) == {"eth", "hotel"}  # leave-one-out runs are not units
    mhd = cell.loc[("C3", "slstm", "dESV1", "0", "eth")]
    assert (mhd["mean"], mhd["n_seeds"]) == (pytest.approx(0.09), 2)
    vs_nll = cell.loc[("C3", "slstm", "dESV1", "nll", "eth")]
    assert vs_nll["mean"] == pytest.approx((0.30 - 0.07) / 2)

    test = tests.set_index(["claim", "against"])
    c1 = test.loc[("C1", "nll")]
    assert (c1["units"], c1["seeds"], c1["as_claimed"], c1["opposite"]) == (3, 2, 2, 1)
    assert c1["p_sign"] == pytest.approx(1.0) and c1["outcome"] == "inconclusive"
    assert c1["comparison"] == "mean |ΔESV|: VLSTM* − VLSTM"
    assert test.loc[("C3", "0"), "comparison"] == "ΔESV1 of SLSTM+MHD"
    # SLSTM has no CDF run: its C1 comparison has no unit and is left out
    assert len(claim_statistics(run_values(_runs()))[1].query("claim == 'C1'")) == 1


def test_sign_test_exact_p_value():
    # 12 units, 10 in the claimed direction, 2 against, one tie dropped:
    # two-sided exact binomial p = 2 · (C(12,0) + C(12,1) + C(12,2)) / 2¹² = 158 / 4096
    diff = np.array([-0.1] * 10 + [0.2, 0.05, 0.0])
    result = sign_test(diff, expect=-1)
    assert (result["as_claimed"], result["opposite"], result["ties"]) == (10, 2, 1)
    assert result["p_sign"] == pytest.approx(158 / 4096) and result["outcome"] == "supports"
    assert sign_test(diff, expect=1)["outcome"] == "contradicts"
    assert sign_test(diff, expect=-1, alpha=0.01)["outcome"] == "inconclusive"
    # one seed on four datasets: even 4 / 0 cannot go below 2 / 2⁴
    four = sign_test(np.full(4, -1.0), expect=-1)
    assert four["p_sign"] == pytest.approx(0.125) and four["outcome"] == "inconclusive"


def test_markdown_marks_one_seed_comparisons():
    cells, tests = claim_statistics(run_values(_runs()), (C1_VLSTM, MHD_DESV1))
    lines = claim_markdown(cells, tests)
    row = next(line for line in lines if "VLSTM* − VLSTM" in line)
    assert row.startswith("| C1 | mean \\|ΔESV\\|: VLSTM* − VLSTM (< 0) | -0.075 ± 0.177 (2)")
    assert "| -0.250 (1) | -- | -- | 2 / 1 | 1 | inconclusive |" in row
    assert lines[-1].endswith("Every comparison has several seeds.")
    one = _runs().query("seed == '0'")
    lines = claim_markdown(*claim_statistics(run_values(one), (C1_VLSTM, MHD_DESV1)))
    assert lines[-1].endswith(
        "Every comparison rests on one seed (at most 4 units, so p ≥ "
        "0.125: no outcome can be significant)."
    )
    two = pd.concat([one, _runs().query("seed == '1' and arch == 'slstm'")])
    lines = claim_markdown(*claim_statistics(run_values(two), (C1_VLSTM, MHD_DESV1)))
    assert lines[-1].endswith("significant): C1 mean \\|ΔESV\\|: VLSTM* − VLSTM.")
    assert claim_markdown(*claim_statistics(run_values(one).iloc[:0])) == [
        "No in-distribution runs of the NLL / CDF or SLSTM+MHD cells to compare."
    ]


def test_verdicts_say_how_many_seeds_they_rest_on(tmp_path):
    one = paper_runs()
    two = pd.concat([one, one.assign(seed="1", run_id=one["run_id"] + "-1")])
    two.loc[(two["seed"] == "1") & (two["arch"] == "vlstm"), "seed"] = "0"  # VLSTM: one seed
    two = two.drop_duplicates(["arch", "loss", "dataset", "split", "seed"])
    opts = {"ade_tolerance": 0.1}
    verdicts = {}
    for name, runs in (("one", one), ("two", two)):
        values = run_values(runs)
        cells = pd.concat([table_cells(values, spec) for spec in TABLES.values()])
        claims = check_claims(cells, paper_values(), opts)
        verdicts[name] = [ours.seeds for _, ours, _ in claims]
        readme = render_readme(
            {n: cells[cells["table"] == n] for n in TABLES},
            pd.DataFrame(),
            pd.DataFrame(columns=["dataset", "setting", "architecture", "loss", "metric"]),
            claims,
            [],
            {},
            tmp_path,
            "",
            per_dataset=claim_statistics(values),
        )
        verdicts[name + "_readme"] = readme
    # the paper's claims (1-10) read one seed each; claim 11 (NLL + scaling) reads cells the
    # paper's tables have not
    assert verdicts["one"] == [1] * 10 + [None]
    assert "Our verdicts resting on one seed: 1, 2, 3, 4, 5, 6" in verdicts["one_readme"]
    # claims 1, 5–8 read VLSTM cells (one seed); claims 2–4 (SLSTM) and 9–10 (DSTIGCN) two
    assert verdicts["two"][:10] == [1, 2, 2, 2, 1, 1, 1, 1, 2, 2]
    assert "Our verdicts resting on one seed: 1, 5, 6, 7, 8." in verdicts["two_readme"]
    assert "ours: **holds** (2 seeds)" in verdicts["two_readme"]
    assert "## Claims C1 and C3 dataset by dataset" in verdicts["two_readme"]
    assert len(COMPARISONS) == 4 + 9
