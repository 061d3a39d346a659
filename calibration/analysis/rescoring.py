"""The counted cells rescored from their committed predictions, without training (issue 29).

- **Scoring readings** (:mod:`calibration.metrics.scoring_reading`): every test run's
  ``eval/predictions.npz`` (the per-step displacement Gaussians, the observed and the true
  positions) scored under each ``score.space × score.correlation × score.pooling``;
  :func:`scoring_summary` per reading and dataset over the ETH / HOTEL cells the paper prints
  a mean |ΔESV| for: the mean over cells of the seeds' mean, the paper's beside, how many
  cells are above the paper's and the one-sided sign test of ours-above-paper.
- **Baselines and chosen epochs**: the stand-still (last observed position) and
  constant-velocity ADE / FDE of every dataset's test windows; per run the epoch of its
  ``best.ckpt`` and whether it *barely trained*: its ADE no more than ``BARELY_TRAINED``
  below stand-still's on the same windows (or above it).
"""

from __future__ import annotations

import itertools
from collections.abc import Mapping
from pathlib import Path

import numpy as np
import pandas as pd
import torch

from calibration.analysis.tables import ARCH_LABEL, DATASET_LABEL, IN_DIST
from calibration.core.gaussian import Gaussian2D
from calibration.metrics.esv import POOLINGS
from calibration.metrics.scoring_reading import (
    CORRELATIONS,
    SPACES,
    ScoringReading,
    reading_esv,
)

#: every scoring reading, the study's first
READINGS = tuple(
    ScoringReading(space=s, correlation=c, pooling=p)
    for s, c, p in itertools.product(SPACES, CORRELATIONS, POOLINGS)
)
READING_KEYS = ("space", "correlation", "pooling")
CELL_KEYS = ["setting", "dataset", "architecture", "loss"]
DESV = ("desv_1", "desv_2", "desv_3", "mean_abs_desv")
#: a run whose ADE is above ``(1 − BARELY_TRAINED)`` × stand-still's barely trained
BARELY_TRAINED = 0.10
READINGS_DATASETS = ("eth", "hotel")
#: the space each architecture's original code scores ΔESV in (``space=as_original`` rows):
#: Golchoubian's VLSTM / SLSTM test code reverts only the means to positions; Social-STGCNN
#: and DSTIGCN sample per step and cumulative-sum
ORIGINAL_SPACE = {
    "vlstm": "position_step",
    "slstm": "position_step",
    "social_stgcnn": "sampled",
    "dstigcn": "sampled",
}


#: The order of a table's runs: by cell, seed and cell key, never the store's (a store
#: lists runs by start time, which differs between launchers).
RUN_ORDER = ("split", "dataset", "arch", "loss", "seed", "cell_key")


def test_runs(runs: pd.DataFrame) -> pd.DataFrame:
    """The counted training runs (not the post-hoc rows) with their predictions file (none
    when no run has the tags), in ``RUN_ORDER``."""
    extra = ["side_of", "predictions", *RUN_ORDER]
    runs = runs.reindex(columns=list(dict.fromkeys([*runs.columns, *extra])))
    own = runs.loc[~runs["side_of"].map(lambda v: isinstance(v, str)).astype(bool)]
    on_disk = own["predictions"].map(lambda v: isinstance(v, str) and Path(v).is_file())
    own = own.loc[on_disk.astype(bool)]
    order = own[list(RUN_ORDER)].astype(str).assign(seed=pd.to_numeric(own["seed"]))
    return own.iloc[order.reset_index(drop=True).sort_values(list(RUN_ORDER), kind="stable").index]


def _load(path: str) -> dict[str, np.ndarray]:
    with np.load(path) as z:
        return {k: z[k] for k in ("obs", "gt", "disp_mean", "disp_cov")}


def baseline_errors(obs: np.ndarray, gt: np.ndarray) -> dict[str, float]:
    """ADE / FDE of stand-still and constant velocity: ``obs [P, 8, 2]``, ``gt [P, 12, 2]``."""
    from calibration.planning.predictors import ConstantVelocityPredictor

    out = {}
    guesses = {
        "standstill": np.repeat(obs[:, -1:], gt.shape[1], axis=1),
        "constant_velocity": ConstantVelocityPredictor(horizon=gt.shape[1]).predict(obs)[0],
    }
    for name, guess in guesses.items():
        err = np.linalg.norm(guess - gt, axis=-1)  # [P, 12]
        out[f"{name}_ade"], out[f"{name}_fde"] = float(err.mean()), float(err[:, -1].mean())
    return out


def chosen_epoch(ckpt: object) -> float:
    """The epoch of a ``best.ckpt`` (NaN without one)."""
    from calibration.forecasting.forecaster import read_checkpoint

    if not isinstance(ckpt, str) or not Path(ckpt).is_file():
        return np.nan
    return float(read_checkpoint(ckpt)["epoch"])


def _cell(run) -> dict:
    return {
        "setting": run["split"],
        "dataset": run["dataset"],
        "architecture": run["arch"],
        "loss": run["loss"],
        "seed": int(run["seed"]),
    }


def trained_runs(runs: pd.DataFrame) -> pd.DataFrame:
    """Per counted run: its chosen epoch, its ADE / FDE, the baselines' on its test windows and
    whether it barely trained."""
    out = []
    for _, run in test_runs(runs).iterrows():
        pred = _load(run["predictions"])
        base = baseline_errors(pred["obs"], pred["gt"])
        out.append(
            _cell(run)
            | {
                "run_id": run.get("record_of")
                if isinstance(run.get("record_of"), str)
                else run["run_id"],
                "best_epoch": chosen_epoch(run.get("ckpt_best")),
                "ade": run["test/ade"],
                "fde": run["test/fde"],
                **base,
                "ade_to_standstill": run["test/ade"] / base["standstill_ade"],
            }
        )
    frame = pd.DataFrame(out)
    if len(frame):
        frame["best_epoch"] = frame["best_epoch"].astype("Int64")
        frame["barely_trained"] = frame["ade_to_standstill"] > 1 - BARELY_TRAINED
        frame = frame.sort_values([*CELL_KEYS, "seed"], ignore_index=True)
    return frame


def baselines(trained: pd.DataFrame) -> pd.DataFrame:
    """Per setting and dataset: stand-still and constant-velocity ADE / FDE of its test
    windows (every run of a dataset and setting is scored on the same windows)."""
    if trained.empty:
        return pd.DataFrame()
    rows = []
    for (setting, dataset), g in trained.groupby(["setting", "dataset"], sort=True):
        for name in ("standstill", "constant_velocity"):
            ade = g[f"{name}_ade"]
            rows.append(
                {
                    "setting": setting,
                    "dataset": dataset,
                    "predictor": name,
                    "ade": ade.iloc[0],
                    "fde": g[f"{name}_fde"].iloc[0],
                    "same_windows_for_all_runs": bool(np.ptp(ade.to_numpy()) < 1e-6),
                    "runs": len(g),
                    "runs_barely_trained": int(g["barely_trained"].sum()),
                }
            )
    return pd.DataFrame(rows)


def flag_cells(frame: pd.DataFrame, trained: pd.DataFrame) -> pd.DataFrame:
    """``frame`` (a table with one or more rows per cell, ``CELL_KEYS``) with each cell's
    chosen epochs (``best_epochs``, in seed order) and its barely trained seeds."""
    if frame.empty or trained.empty:
        return frame
    per_cell = trained.groupby(CELL_KEYS, sort=False).apply(
        lambda g: pd.Series(
            {
                "best_epochs": ",".join(str(e) for e in g["best_epoch"]),
                "barely_trained_seeds": ",".join(
                    str(s) for s in g.loc[g["barely_trained"], "seed"]
                ),
            }
        ),
        include_groups=False,
    )
    return frame.merge(per_cell.reset_index(), on=CELL_KEYS, how="left")


def scoring_rows(runs: pd.DataFrame, paper: Mapping[tuple, float]) -> pd.DataFrame:
    """Per ETH / HOTEL in-distribution run with a paper mean |ΔESV| and per scoring reading:
    ΔESV₁₋₃ and mean |ΔESV| rescored from its predictions (``paper``: as
    :func:`calibration.analysis.choices.paper_cells`)."""
    out = []
    own = test_runs(runs)
    for _, run in own.iterrows():
        cell = _cell(run)
        key = (cell["setting"], cell["dataset"], cell["architecture"], cell["loss"])
        if cell["setting"] != IN_DIST or cell["dataset"] not in READINGS_DATASETS:
            continue
        if not np.isfinite(paper.get((*key, "mean_abs_dESV"), np.nan)):
            continue
        pred = {k: torch.from_numpy(v) for k, v in _load(run["predictions"]).items()}
        disp = Gaussian2D(pred["disp_mean"], pred["disp_cov"])
        for reading in READINGS:
            draws = torch.Generator().manual_seed(cell["seed"])
            esv = reading_esv(reading, disp, pred["obs"][:, -1], pred["gt"], None, draws)
            out.append(
                {k: getattr(reading, k) for k in READING_KEYS}
                | cell
                | esv
                | {
                    "ade": run["test/ade"],
                    "paper_mean_abs_desv": paper[(*key, "mean_abs_dESV")],
                    "paper_ade": paper.get((*key, "ADE"), np.nan),
                }
            )
    return pd.DataFrame(out)


def scoring_cells(rows: pd.DataFrame) -> pd.DataFrame:
    """Per reading and cell: the seeds' means, the paper's, and whether ours is above."""
    if rows.empty:
        return rows
    keys = [*READING_KEYS, *CELL_KEYS]
    cells = rows.groupby(keys, sort=False).agg(
        seeds=("seed", "nunique"),
        **{m: (m, "mean") for m in (*DESV, "ade")},
        paper_mean_abs_desv=("paper_mean_abs_desv", "first"),
        paper_ade=("paper_ade", "first"),
    )
    cells["above_paper"] = cells["mean_abs_desv"] > cells["paper_mean_abs_desv"]
    return cells.reset_index()


def scoring_summary(cells: pd.DataFrame) -> pd.DataFrame:
    """Per reading and dataset (and both together): over its cells the mean of mean |ΔESV|
    and ADE, the paper's, how many cells are above the paper's, and the one-sided sign test's
    p of ours-above-paper (``scipy.stats.binomtest``, p = 1/2). ``space=as_original``: each
    architecture in its original code's space (``ORIGINAL_SPACE``)."""
    from scipy.stats import binomtest

    if cells.empty:
        return cells
    original = cells[cells["space"] == cells["architecture"].map(ORIGINAL_SPACE)]
    cells = pd.concat([cells, original.assign(space="as_original")], ignore_index=True)
    both = cells.assign(dataset="+".join(READINGS_DATASETS))
    rows = []
    for key, g in pd.concat([cells, both]).groupby([*READING_KEYS, "dataset"], sort=False):
        above = int(g["above_paper"].sum())
        rows.append(
            dict(zip([*READING_KEYS, "dataset"], key, strict=True))
            | {
                "cells": len(g),
                "mean_abs_desv": g["mean_abs_desv"].mean(),
                "paper_mean_abs_desv": g["paper_mean_abs_desv"].mean(),
                "ade": g["ade"].mean(),
                "paper_ade": g["paper_ade"].mean(),
                "above_paper": above,
                "sign_test_p": binomtest(above, len(g), 0.5, alternative="greater").pvalue,
            }
        )
    return pd.DataFrame(rows)


def scoring_headline(summary: pd.DataFrame) -> str | None:
    """The report's opening line on the scoring readings: over every reading (``as_original``
    included), the range of ETH + HOTEL cells above the paper's mean |ΔESV| and the reading
    with the fewest; None without rescored cells."""
    both = summary[summary["dataset"] == "+".join(READINGS_DATASETS)] if len(summary) else summary
    if both.empty:
        return None
    fewest = both.loc[both["above_paper"].idxmin()]
    name = " ".join(f"{k}={fewest[k]}" for k in READING_KEYS)
    return (
        f"- **Rescored {len(both)} ways** (the committed predictions under each ΔESV scoring "
        f"reading, no training): {both['above_paper'].min()}–{both['above_paper'].max()} of "
        f"{both['cells'].max()} ETH / HOTEL cells stay above the paper's; the fewest: {name} "
        f"({fewest['above_paper']}, sign test p = {fewest['sign_test_p']:.2g}; "
        "`tables/scoring_readings.csv`)."
    )


def _reading_line(summary: pd.DataFrame, key: tuple) -> str:
    """One README row: a reading's mean |ΔESV| (cells above the paper's) per dataset, then the
    count and the sign test over both."""
    mine = summary.set_index([*READING_KEYS, "dataset"])
    parts = []
    for dataset in (*READINGS_DATASETS, "+".join(READINGS_DATASETS)):
        if (*key, dataset) not in mine.index:
            parts.append("–")
            continue
        r = mine.loc[(*key, dataset)]
        above = f"{int(r['above_paper'])}/{int(r['cells'])}"
        parts.append(f"{r['mean_abs_desv']:.3f} ({above})")
        if dataset == "+".join(READINGS_DATASETS):
            parts[-1] = f"{above} | {r['sign_test_p']:.2g}"
    return f"| {' | '.join(key)} | {' | '.join(parts)} |"


def scoring_markdown(summary: pd.DataFrame, base: pd.DataFrame, trained: pd.DataFrame) -> list[str]:
    """The README's lines: the scoring readings per dataset, then the baselines."""
    out = ["", "### Scoring readings (rescored, no training)", ""]
    if summary.empty:
        out.append("No ETH / HOTEL cell with predictions to rescore.")
    else:
        paper = summary.groupby("dataset")["paper_mean_abs_desv"].first()
        out += [
            "Every ETH / HOTEL cell's test predictions rescored under each scoring reading "
            "(`evaluate score.space= score.correlation= score.pooling=`; the first row is the "
            "study's; `as_original`: VLSTM / SLSTM in `position_step`, Social-STGCNN / DSTIGCN "
            "in `sampled`, as their original code scores): mean |ΔESV| over the cells (cells "
            f"above the paper's; the paper's mean: ETH {paper.get('eth', np.nan):.3f}, HOTEL "
            f"{paper.get('hotel', np.nan):.3f}), and the one-sided sign test of ours-above-paper "
            "over both. Pooled over the points here; per step, and per dataset and cell: "
            "`tables/scoring_readings.csv`, `tables/scoring_readings_cells.csv`.",
            "",
            "| space | correlation | pooling | ETH | HOTEL | above paper | sign test p |",
            "|---|---|---|---:|---:|---:|---:|",
        ]
        keys = dict.fromkeys(zip(*(summary[k] for k in READING_KEYS), strict=True))
        out += [_reading_line(summary, key) for key in keys if "per_step" not in key]
    if base.empty:
        return out
    out += [
        "",
        "### Baselines and chosen epochs",
        "",
        "Stand-still (last observed position) and constant velocity on each dataset's test "
        f"windows. A run whose ADE is above {1 - BARELY_TRAINED:.0%} of stand-still's is "
        "*barely trained*; every run's chosen epoch: `tables/trained_runs.csv` (and the "
        "`best_epochs` / `barely_trained_seeds` columns of `noise_cells.csv` and `gaps.csv`).",
        "",
        "| setting | dataset | stand-still ADE / FDE | constant velocity ADE / FDE | "
        "runs barely trained |",
        "|---|---|---:|---:|---:|",
    ]
    for (setting, dataset), g in base.groupby(["setting", "dataset"], sort=False):
        ss, cv = (g[g["predictor"] == p].iloc[0] for p in ("standstill", "constant_velocity"))
        out.append(
            f"| {setting} | {DATASET_LABEL.get(dataset, dataset)} | {ss.ade:.2f} / {ss.fde:.2f} | "
            f"{cv.ade:.2f} / {cv.fde:.2f} | {ss.runs_barely_trained}/{ss.runs} |"
        )
    barely = trained[trained["barely_trained"]]
    if len(barely):
        names = barely.groupby(CELL_KEYS, sort=False)["seed"].apply(lambda s: ",".join(map(str, s)))
        listed = [
            f"{ARCH_LABEL.get(a, a)} {loss.upper()} {DATASET_LABEL.get(d, d)}"
            f"{' (' + s + ')' if s != IN_DIST else ''} seeds {seeds}"
            for (s, d, a, loss), seeds in names.items()
        ]
        out += ["", f"Barely trained: {'; '.join(listed)}."]
    return out
