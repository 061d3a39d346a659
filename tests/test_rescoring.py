"""Rescoring the committed predictions (:mod:`calibration.analysis.rescoring`): the study's
reading reproduces every committed cell's ΔESV; baselines and the barely-trained flag."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import torch
from scipy.stats import binomtest

from calibration.analysis.rescoring import (
    baseline_errors,
    flag_cells,
    scoring_headline,
    scoring_rows,
    scoring_summary,
    trained_runs,
)
from calibration.core.gaussian import Gaussian2D
from calibration.metrics.scoring_reading import ScoringReading, reading_esv

RECORD = Path(__file__).resolve().parent.parent / "results" / "fidelity"


def committed_cells(dataset: str) -> list[tuple[Path, dict]]:
    """(predictions.npz, eval/metrics.json) of every committed in-distribution cell."""
    out = []
    for record in sorted(RECORD.glob(f"*-{dataset}-in_distribution-s*/record.json")):
        files = record.parent / json.loads(record.read_text())["files_dir"] / "eval"
        if (files / "predictions.npz").is_file():
            out.append(
                (files / "predictions.npz", json.loads((files / "metrics.json").read_text()))
            )
    return out


@pytest.mark.skipif(not RECORD.is_dir(), reason="no committed fidelity record")
@pytest.mark.parametrize("dataset", ["eth", "hotel"])
def test_the_studys_reading_of_the_committed_predictions_is_the_committed_score(dataset):
    cells = committed_cells(dataset)
    assert len(cells) >= 40
    for path, metrics in cells:
        with np.load(path) as z:
            disp = Gaussian2D(torch.from_numpy(z["disp_mean"]), torch.from_numpy(z["disp_cov"]))
            obs, gt = torch.from_numpy(z["obs"]), torch.from_numpy(z["gt"])
        ours = reading_esv(ScoringReading(), disp, obs[:, -1], gt)
        for key, value in ours.items():
            assert value == pytest.approx(metrics[f"test/{key}"], abs=2e-6), (path, key)


def test_baselines_of_straight_walkers_are_analytic():
    """Walkers at 0.4 m per frame: stand-still errs 0.4·k at step k, constant velocity 0."""
    t = np.arange(20, dtype=np.float64)
    walk = np.stack([0.4 * t, np.zeros_like(t)], -1)[None].repeat(3, 0)
    out = baseline_errors(walk[:, :8], walk[:, 8:])
    assert out["standstill_ade"] == pytest.approx(0.4 * 6.5)
    assert out["standstill_fde"] == pytest.approx(0.4 * 12)
    assert out["constant_velocity_ade"] == pytest.approx(0.0, abs=1e-12)


def run_row(tmp_path: Path, seed: int, ade: float, epoch: int) -> dict:
    """A counted run whose predictions walk 0.4 m per frame (stand-still ADE 2.6)."""
    t = np.arange(20, dtype=np.float32)
    walk = np.stack([0.4 * t, np.zeros_like(t)], -1)[None].repeat(2, 0)
    npz, ckpt = tmp_path / f"p{seed}.npz", tmp_path / f"best{seed}.ckpt"
    np.savez(npz, obs=walk[:, :8], gt=walk[:, 8:], disp_mean=walk[:, 8:], disp_cov=walk[:, 8:])
    torch.save({"epoch": epoch, "global_step": 10 * epoch}, ckpt)
    return {
        "run_id": f"r{seed}",
        "arch": "vlstm",
        "loss": "nll",
        "dataset": "eth",
        "split": "in_distribution",
        "seed": str(seed),
        "side_of": np.nan,
        "predictions": str(npz),
        "ckpt_best": str(ckpt),
        "test/ade": ade,
        "test/fde": 2 * ade,
    }


def test_a_run_within_ten_percent_of_stand_still_is_barely_trained(tmp_path):
    runs = pd.DataFrame([run_row(tmp_path, 0, 2.4, 0), run_row(tmp_path, 1, 2.3, 7)])
    trained = trained_runs(runs)
    assert trained["best_epoch"].tolist() == [0, 7]
    assert trained["standstill_ade"].tolist() == pytest.approx([2.6, 2.6])
    assert trained["barely_trained"].tolist() == [True, False]  # 2.4 / 2.6 > 0.9 > 2.3 / 2.6
    cells = pd.DataFrame(
        {"setting": ["in_distribution"], "dataset": ["eth"], "architecture": ["vlstm"]}
    ).assign(loss="nll", metric="ADE")
    flagged = flag_cells(cells, trained).iloc[0]
    assert (flagged["best_epochs"], flagged["barely_trained_seeds"]) == ("0,7", "0")


def test_the_summary_counts_cells_above_the_paper_with_the_one_sided_sign_test():
    cells = pd.DataFrame(
        {
            "space": "sampled",
            "architecture": ["social_stgcnn"] * 8 + ["vlstm"],  # VLSTM's own: position_step
            "correlation": "keep",
            "pooling": "pooled",
            "dataset": ["eth"] * 5 + ["hotel"] * 4,
            "mean_abs_desv": [0.3, 0.2, 0.3, 0.2, 0.1, 0.1, 0.1, 0.1, 0.05],
            "paper_mean_abs_desv": 0.12,
            "ade": 1.0,
            "paper_ade": 1.0,
        }
    )
    cells["above_paper"] = cells["mean_abs_desv"] > cells["paper_mean_abs_desv"]
    summary = scoring_summary(cells)
    original = summary[summary["space"] == "as_original"].set_index("dataset")
    assert original["cells"].to_dict() == {"eth": 5, "hotel": 3, "eth+hotel": 8}
    summary = summary[summary["space"] == "sampled"].set_index("dataset")
    assert summary["above_paper"].to_dict() == {"eth": 4, "hotel": 0, "eth+hotel": 4}
    assert summary.loc["eth", "sign_test_p"] == pytest.approx(6 / 32)  # P(X ≥ 4), X ~ B(5, ½)
    assert summary.loc["eth+hotel", "sign_test_p"] == pytest.approx(
        binomtest(4, 9, 0.5, alternative="greater").pvalue
    )
    # the opening line: sampled 4 of 9 (as_original 4 of 8) above, the fewest first found
    line = scoring_headline(scoring_summary(cells))
    assert "Rescored 2 ways" in line and "4–4 of 9 ETH / HOTEL cells" in line
    assert "the fewest: space=sampled correlation=keep pooling=pooled (4, " in line
    assert scoring_headline(scoring_summary(cells.iloc[:0])) is None


def test_the_rescored_tables_do_not_depend_on_the_order_the_store_lists_runs_in(tmp_path):
    """A store lists runs by start time (a SLURM study starts its cells in another order than
    the local pool): the tables read the same rows in the same order either way."""
    rows = [run_row(tmp_path, seed, 2.0 + seed / 10, seed) for seed in range(3)]
    rows += [run_row(tmp_path, 3, 2.0, 1) | {"arch": "slstm", "run_id": "s"}]
    for row in rows:  # unit covariances, scorable
        with np.load(row["predictions"]) as z:
            arrays = dict(z)
        np.savez(
            row["predictions"],
            **arrays | {"disp_cov": np.broadcast_to(np.eye(2, dtype=np.float32), (2, 12, 2, 2))},
        )
    runs = pd.DataFrame(rows)
    listed = runs.iloc[[3, 1, 0, 2]].reset_index(drop=True)
    paper = {
        ("in_distribution", "eth", arch, "nll", "mean_abs_dESV"): 0.1 for arch in ("vlstm", "slstm")
    }
    for table in (trained_runs, lambda r: scoring_rows(r, paper)):
        a, b = table(runs), table(listed)
        assert len(a) >= 4
        pd.testing.assert_frame_equal(a.reset_index(drop=True), b.reset_index(drop=True))
    assert trained_runs(listed)["architecture"].tolist() == ["slstm", "vlstm", "vlstm", "vlstm"]
