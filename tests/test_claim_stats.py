"""Claims C1 and C3 by dataset and seed: hand-computed differences, and which verdicts rest on
one seed (the tests over units: tests/test_noise.py, tests/test_stats.py)."""

from __future__ import annotations

import math

import pandas as pd
import pytest
from test_report import paper_runs

from calibration.analysis.claim_stats import COMPARISONS, Comparison, claim_statistics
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
    cells = claim_statistics(run_values(_runs()), comparisons)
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

    # SLSTM has no CDF run: its C1 comparison has no unit and is left out
    c1 = claim_statistics(run_values(_runs())).query("claim == 'C1'")
    assert set(c1["architecture"]) == {"vlstm"}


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
    assert len(COMPARISONS) == 4 + 9
