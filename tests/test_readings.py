"""The readings: each counted cell beside its side evaluations and its variant trainings,
through a real MLflow store; the summary's counts and the gaps list on known numbers."""

from __future__ import annotations

import pandas as pd

from calibration.analysis.choices import (
    gaps,
    reading_rows,
    reading_summary,
    readings_headline,
    readings_markdown,
)
from calibration.analysis.runs import DefaultCells, load_runs
from calibration.analysis.tables import compare, paper_values
from calibration.core.config import compose_config

PROFILE = dict(compose_config("report").profile)
CELLS = DefaultCells(PROFILE)
#: The paper's VLSTM HOTEL cells (appendix): ADE, mean |ΔESV|, ΔESV₂.
PAPER = {"nll": (0.36, 0.106, -0.182), "cdf": (0.37, 0.072, None)}


def _metrics(ade: float, desv: float, desv_2: float) -> dict[str, float]:
    return {
        "test/ade": ade,
        "test/fde": 2 * ade,
        "test/desv_1": desv,
        "test/desv_2": desv_2,
        "test/desv_3": 0.0,
        "test/mean_abs_desv": desv,
    }


def _run(client, exp, loss, metrics, key=None, start=0, **tags) -> str:
    from mlflow.entities import Metric, RunTag

    cell = {"arch": "vlstm", "loss": loss, "dataset": "hotel", "split": "in_distribution"}
    cell |= {"seed": "0", "profile": PROFILE["name"]}
    cell["cell_key"] = key or CELLS.key(cell)
    run = client.create_run(exp, start_time=start, tags=cell | tags)
    client.log_batch(
        run.info.run_id,
        metrics=[Metric(k, v, 0, 0) for k, v in metrics.items()],
        tags=[RunTag("cell_complete", "true")],
    )
    client.set_terminated(run.info.run_id, "FINISHED")
    return run.info.run_id


def _store(client, exp) -> dict[str, str]:
    nll = _run(client, exp, "nll", _metrics(0.19, 0.247, 0.479), ckpt_best="b", ckpt_dir="d")
    cdf = _run(
        client, exp, "cdf", _metrics(0.25, 0.085, 0.01), start=1, ckpt_best="c", ckpt_dir="e"
    )
    last = _run(
        client, exp, "nll", _metrics(0.20, 0.30, 0.5), side_of=nll, differs="ckpt=last.ckpt"
    )
    cell = {"arch": "vlstm", "dataset": "hotel", "split": "in_distribution", "seed": "0"}
    pooled = DefaultCells(PROFILE, ("loss.pooling=scene",)).key(cell | {"loss": "cdf"})
    scene = _run(client, exp, "cdf", _metrics(0.28, 0.083, 0.02), key=pooled, start=2)
    position = DefaultCells(PROFILE, ("space=position",)).key(cell | {"loss": "nll"})
    pos = _run(client, exp, "nll", _metrics(0.34, 0.09, -0.15), key=position, start=3)
    windows = DefaultCells(PROFILE, ("split.unit=windows",)).key(cell | {"loss": "nll"})
    win = _run(client, exp, "nll", _metrics(0.30, 0.12, -0.1), key=windows, start=4)
    unvalidated = DefaultCells(PROFILE, ("train.validation=none",)).key(cell | {"loss": "cdf"})
    noval = _run(client, exp, "cdf", _metrics(0.30, 0.09, 0.03), key=unvalidated, start=5)
    return {
        "nll": nll,
        "cdf": cdf,
        "last": last,
        "scene": scene,
        "pos": pos,
        "win": win,
        "noval": noval,
    }


def test_readings_pair_each_cell_with_its_variants(tracking_uri):
    import mlflow

    from calibration.analysis.choices import profile_records

    client = mlflow.MlflowClient(tracking_uri)
    exp = client.create_experiment("calibration")
    ids = _store(client, exp)
    counted = load_runs(tracking_uri, "calibration", PROFILE).runs
    assert sorted(counted["run_id"]) == sorted([ids["nll"], ids["cdf"]])
    records = profile_records(tracking_uri, "calibration", PROFILE["name"])
    rows = reading_rows(counted, records, PROFILE, paper_values())
    pairs = {(r.reading, r.variant): r for r in rows.itertuples()}
    assert set(pairs) == {
        ("epoch", "best"),
        ("epoch", "last"),
        ("space", "position"),
        ("space", "displacement"),
        ("pooling", "batch"),
        ("pooling", "scene"),
        ("split", "frames"),
        ("split", "windows"),
        ("validation", "best"),
        ("validation", "none"),
    }  # no dropout side run, no original loop for VLSTM, and the quick profile has no budgets
    assert pairs["split", "windows"].run_id == ids["win"]
    assert pairs["validation", "none"].run_id == ids["noval"]
    assert pairs["validation", "best"].run_id == ids["cdf"]  # the CDF cell only: NLL has none
    assert pairs["epoch", "last"].run_id == ids["last"] and pairs["epoch", "last"].ade == 0.20
    assert pairs["space", "position"].run_id == ids["pos"]
    assert pairs["pooling", "scene"].mean_abs_desv == 0.083
    assert pairs["space", "displacement"].paper_ade == PAPER["nll"][0]
    assert pairs["pooling", "batch"].paper_mean_abs_desv == PAPER["cdf"][1]

    summary = reading_summary(rows)
    assert set(summary["dataset"]) == {"hotel", "all"}  # one dataset: its rows twice
    summary = summary[summary["dataset"] == "all"].set_index(["reading", "variant"])
    # the variant: ADE 0.34 within 15 % of 0.36, |ΔESV| 0.09 within 0.03 of 0.106, ΔESV₂ < 0
    near = ["ade_near_paper", "desv_near_paper"]
    assert summary.loc[("space", "position"), near].tolist() == [1, 1]
    assert summary.loc[("space", "position"), "desv2_sign_as_paper"] == 1
    assert summary.loc[("space", "displacement"), near].tolist() == [0, 0]
    # CDF HOTEL without validation: |ΔESV| 0.09 within 0.03 of 0.072, ADE 0.30 not within 15 %
    assert summary.loc[("validation", "none"), near].tolist() == [0, 1]
    gap = summary.loc[("space", "displacement"), "desv_gap_to_paper"]
    assert abs(gap - (0.247 - 0.106)) < 1e-9

    cells = pd.DataFrame(
        [
            {"table": "appendix_vlstm", "setting": "in_distribution", "dataset": "hotel"}
            | {"architecture": "vlstm", "loss": loss, "metric": m, "mean": v}
            for loss, run in (("nll", ids["nll"]), ("cdf", ids["cdf"]))
            for m, v in (
                ("ADE", counted.set_index("run_id").at[run, "test/ade"]),
                ("mean_abs_dESV", counted.set_index("run_id").at[run, "test/mean_abs_desv"]),
            )
        ]
    )
    gap = gaps(compare(cells, paper_values()), {}, rows)
    # NLL HOTEL is 47 % off in ADE and 0.14 off in |ΔESV|: the variant training closes it;
    # CDF HOTEL (ADE 0.25 against 0.37) is off in ADE, and no variant brings it within both
    assert gap.set_index("loss")["within_by"].to_dict() == {"nll": "space=position", "cdf": ""}
    lines = "\n".join(readings_markdown(rows, reading_summary(rows), gap))
    assert "**dropout** (dropout at scoring): not measured" in lines
    assert (
        "2 cells lie outside ADE ±15% or mean |ΔESV| ±0.03 of the paper's; 1 of them come within "
        "when read another way: VLSTM NLL HOTEL (space=position)." in lines
    )


def test_side_evaluations_listed_once(tracking_uri):
    import mlflow

    from calibration.analysis.choices import side_evaluations

    client = mlflow.MlflowClient(tracking_uri)
    exp = client.create_experiment("calibration")
    ids = _store(client, exp)
    cfg = compose_config("report", [f"paths.tracking_uri={tracking_uri}"])
    todo = sorted((run, tuple(o)) for run, o in side_evaluations(cfg))
    # the NLL cell's last.ckpt is logged already; the rest is not
    assert todo == sorted(
        [
            (ids["nll"], ("ckpt=b", "eval_dropout=true")),
            (ids["cdf"], ("ckpt=e/last.ckpt",)),
            (ids["cdf"], ("ckpt=c", "eval_dropout=true")),
        ]
    )


def _reading_row(variant: str, dataset: str, arch: str, seed: int, desv: float) -> dict:
    paper = {"eth": 0.10, "hotel": 0.20}[dataset]
    return {
        "reading": "loop",
        "variant": variant,
        "architecture": arch,
        "loss": "nll",
        "dataset": dataset,
        "setting": "in_distribution",
        "seed": seed,
        "run_id": f"{variant}{dataset}{arch}{seed}",
        "budget": "full",
        "ade": 1.0,
        "fde": 2.0,
        "desv_1": desv,
        "desv_2": -desv,
        "desv_3": 0.0,
        "mean_abs_desv": desv,
        "paper_ade": 1.0,
        "paper_fde": 2.0,
        "paper_desv_1": 0.0,
        "paper_desv_2": -paper,
        "paper_desv_3": 0.0,
        "paper_mean_abs_desv": paper,
    }


def test_the_summary_counts_cells_above_the_paper_over_their_seeds_per_dataset():
    # ours: ETH cells at 0.3 / 0.3 / 0.05 (mean of seeds 0.0 and 0.1 for the last), HOTEL at
    # 0.4 and 0.1; the variant: ETH 0.1 / 0.1 / 0.0, HOTEL 0.2 / 0.0 (paper: 0.1 and 0.2)
    runs = [
        ("eth", "vlstm", 0, 0.3, 0.1),
        ("eth", "slstm", 0, 0.3, 0.1),
        ("eth", "dstigcn", 0, 0.0, 0.0),
        ("eth", "dstigcn", 1, 0.1, 0.0),
        ("hotel", "vlstm", 0, 0.4, 0.2),
        ("hotel", "slstm", 0, 0.1, 0.0),
    ]
    rows = pd.DataFrame(
        [_reading_row("ours", d, a, s, v) for d, a, s, v, _ in runs]
        + [_reading_row("original", d, a, s, v) for d, a, s, _, v in runs]
    )
    summary = reading_summary(rows).set_index(["variant", "dataset"])
    ours, original = summary.loc["ours"], summary.loc["original"]
    assert ours.loc["eth", ["cells", "runs", "above_paper"]].tolist() == [3, 4, 2]
    assert ours.loc["hotel", "above_paper"] == 1 and ours.loc["all", "above_paper"] == 3
    # the sign test over the 5 cells: P(X ≥ 3 | 5, ½) = 16/32
    assert abs(ours.loc["all", "sign_test_p"] - 0.5) < 1e-12
    assert abs(ours.loc["eth", "mean_abs_desv"] - (0.3 + 0.3 + 0.05) / 3) < 1e-12
    assert abs(ours.loc["all", "paper_mean_abs_desv"] - (3 * 0.1 + 2 * 0.2) / 5) < 1e-12
    # the variant: three ties with the paper (dropped), none above
    assert original.loc["all", "above_paper"] == 0
    assert original.loc["all", "sign_test_p"] == 1.0
    assert original.loc["eth", "desv_near_paper"] == 2
    line = readings_headline(reading_summary(rows))
    assert "loop=original 0/5 (p = 1) against 3/5" in line
    assert readings_headline(reading_summary(rows[rows["variant"] == "ours"])) is None
