"""``benchmarks/online_goal.py``: a record's planned rows read under one freeze rule, pooled over
their checks, and the committed table of the learned predictors' online rows regenerated from
the staged re-plan."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "benchmarks"))
from online_goal import RULE, goal, learned_markdown, over_seeds, planned_rows  # noqa: E402

STAGED = ROOT / "results" / "replanned" / "fidelity"
TABLE = ROOT / "docs" / "tables" / "online_learned.csv"


def _episodes(folder: Path, coverage: list[float], checks: list[int], outcomes: list[str]) -> None:
    folder.mkdir(parents=True)
    pd.DataFrame(
        {
            "outcome": outcomes,
            "steps": [10] * len(outcomes),
            "region_coverage": coverage,
            "region_checks": checks,
        }
    ).to_csv(folder / "episodes.csv", index=False)


def _record(root: Path, seed: int, runs: list[dict]) -> None:
    cell = root / f"vlstm-nll-eth-in_distribution-s{seed}-k"
    meta = {"files_dir": "files-x", "runs": [{"tags": t} for t in runs]}
    cell.mkdir(parents=True, exist_ok=True)
    (cell / "record.json").write_text(json.dumps(meta))


def test_rows_pool_their_checks_and_read_one_freeze_rule(tmp_path):
    tags = {"arch": "vlstm", "loss": "nll", "dataset": "eth"}
    for seed, cov in ((0, [1.0, 0.5]), (1, [0.9, 0.6])):
        files = tmp_path / f"vlstm-nll-eth-in_distribution-s{seed}-k" / "files-x"
        _episodes(files / "plan", cov, [10, 30], ["success", "collision"])
        _episodes(files / "eval" / "online-aci" / "plan", [0.8, 0.8], [5, 5], ["success"] * 2)
        _episodes(files / "eval" / "online-aci" / "plan_strict", [0.1], [1], ["timeout"])
        _record(
            tmp_path,
            seed,
            [
                tags | {"seed": str(seed), "plan_dir": "@ckpt_dir/plan", "plan_freeze": RULE},
                tags  # its strict planning has no freeze rule (the former one): not read
                | {
                    "seed": str(seed),
                    "differs": "online=aci",
                    "side_of": "r",
                    "plan_dir": "@ckpt_dir/eval/online-aci/plan",
                    "plan_freeze": RULE,
                    "plan_strict_dir": "@ckpt_dir/eval/online-aci/plan_strict",
                },
                tags | {"seed": str(seed), "differs": "ckpt=last.ckpt", "side_of": "r"},
            ],
        )
    rows = planned_rows(tmp_path)
    assert (
        sorted(zip(rows["row"], rows["protocol"], strict=True))
        == [("aci", "paper")] * 2 + [("none", "paper")] * 2
    )
    none = rows[rows["row"] == "none"].set_index("seed")
    # pooled over checks: (10·1.0 + 30·0.5) / 40 and (10·0.9 + 30·0.6) / 40
    assert none["coverage"].tolist() == pytest.approx([0.625, 0.675])
    assert none["collision_per_step"].tolist() == [1 / 20] * 2
    table = over_seeds(rows).set_index("row")
    assert table.loc["none", "coverage"] == pytest.approx(0.65)
    assert table.loc["aci", ["seeds", "on_target"]].tolist() == [2, True]
    assert not table.loc["none", "on_target"]
    # SR: none 0.5 on each seed, ACI 1.0 on the same seeds
    assert table.loc["aci", ["SR", "SR_none"]].tolist() == [1.0, 0.5]
    g = goal(over_seeds(rows)).set_index("row")
    assert g.loc["aci", "on_target"] == 1 and g.loc["none", "worst_gap"] == pytest.approx(0.15)
    assert g.loc["aci", "SR_change"] == pytest.approx(0.5)


@pytest.mark.skipif(not STAGED.is_dir(), reason="no staged re-plan")
def test_the_committed_table_is_the_staged_records():
    """``docs/tables/online_learned.csv`` is ``online_goal.py --out`` of the committed staged
    records."""
    fresh = over_seeds(planned_rows(STAGED))
    committed = pd.read_csv(TABLE)
    assert list(fresh.columns) == list(committed.columns)
    keys = ["dataset", "architecture", "loss", "row", "protocol"]
    assert fresh[keys].astype(str).values.tolist() == committed[keys].astype(str).values.tolist()
    numbers = [c for c in committed.columns if c not in keys]
    assert np.allclose(
        fresh[numbers].astype(float), committed[numbers].astype(float), equal_nan=True
    )


def test_the_docs_table_is_rendered_from_the_committed_csv():
    """The learned predictors' table in docs/conformal.md is ``online_goal.py --markdown`` of
    the committed CSV."""
    rendered = learned_markdown(pd.read_csv(TABLE))
    assert rendered in (ROOT / "docs" / "conformal.md").read_text(encoding="utf-8")


@pytest.mark.skipif(not STAGED.is_dir(), reason="no staged re-plan")
@pytest.mark.parametrize(("levels", "row"), [("step", "aci_horizon-dataset")])
def test_the_scale_cap_study_at_the_default_cap_is_the_staged_seed_0_rows(levels, row):
    """``docs/tables/online_cap.csv`` (``online_study.py --caps``, outside the study) plans
    exactly what the study planned for the same seed-0 NLL checkpoint at the default cap:
    stage 7's per-horizon ACI. (Not so the rows without online calibration: planned after other
    checkpoints in one process, whose episodes share Clarabel's solver, one HOTEL VLSTM episode
    ends otherwise than in the study's planning.)"""
    cap = pd.read_csv(ROOT / "docs" / "tables" / "online_cap.csv")
    rows = planned_rows(STAGED)
    staged = rows[
        (rows["row"] == row)
        & (rows["protocol"] == "paper")
        & (rows["loss"] == "nll")
        & (rows["seed"] == 0)
    ].set_index(["dataset", "architecture"])
    ours = cap[(cap["levels"] == levels) & (cap["scale_max"].isna() | (cap["scale_max"] == 25.0))]
    ours = ours.set_index(["dataset", "predictor"])
    assert len(ours) == 8
    for key, r in ours.iterrows():
        for column in ("coverage", "SR", "CR", "TR"):
            assert staged.at[key, column] == pytest.approx(r[column], abs=1e-9), (key, column)
