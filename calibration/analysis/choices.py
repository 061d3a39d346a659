"""The readings of the paper, measured: each counted cell beside the same cell read another way.

A *reading* is a choice the paper leaves open. Its variant of a cell is either

- a side evaluation of the cell's run (tag ``side_of``; ``differs`` says what changed): the
  last epoch instead of the best by validation, dropout active at scoring; or
- another training of the cell: the cell's default configuration with ``overrides`` (e.g. the
  CDF loss pooled per scene, the NLL baselines fitted as cumulated position Gaussians instead
  of the originals' per-step displacement ones, the original code bases' training loop, a
  smaller weight of SLSTM + MHD's Mahalanobis term, the 70 % cut counted in windows, no
  validation part: its windows train and the last epoch is scored), or the profile without its
  epoch budgets (the budget checks of ``reproduce.budget_checks``).

Every variant is scored like the cell itself, in position space and on the same test windows,
except the split's: a cut that counts windows has test windows of its own.
:func:`reading_rows` pairs them (one row per cell and variant, the paper's number beside);
:func:`reading_summary` says per reading and variant how close the cells come to the paper;
:func:`gaps` lists the cells outside the tolerance the claims are read with.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
import pandas as pd
from omegaconf import DictConfig

from calibration.analysis.runs import DefaultCells, _record, _search, source_run
from calibration.analysis.stats import exact_sign_p
from calibration.analysis.tables import ARCH_LABEL, DATASET_LABEL, IN_DIST, LOO
from calibration.core import registry
from calibration.core.tracking import describe

#: Metrics compared per cell (``test/<key>``) and their names in the paper's tables.
METRICS = {
    name: registry.BY_KEY[f"test/{name}"].paper
    for name in ("ade", "fde", "desv_1", "desv_2", "desv_3", "mean_abs_desv")
}
#: A cell "matches" the paper within these (issue 8): ADE ±15 %, mean |ΔESV| ±0.03.
ADE_TOLERANCE, DESV_TOLERANCE = 0.15, 0.03


@dataclass(frozen=True)
class Reading:
    """One open choice: the cell's own value (``default``) against ``variant``."""

    name: str
    question: str
    default: str
    variant: str
    losses: tuple[str, ...] = ("nll", "mhd", "cdf", "cdf_level")
    splits: tuple[str, ...] = (IN_DIST, LOO)
    side: Mapping[str, str] | None = None  # the side evaluation's ``differs``
    overrides: tuple[str, ...] = ()  # Hydra overrides of the variant's training
    profile: Mapping | None = None  # profile keys the variant changes

    def variant_cells(self, profile: Mapping) -> DefaultCells:
        """The default-cell keys of the variant's trainings."""
        return DefaultCells({**profile, **(self.profile or {})}, self.overrides)


READINGS = (
    Reading(
        "epoch",
        "which epoch is scored",
        "best",
        "last",
        side={"ckpt": "last.ckpt"},
    ),
    Reading(
        "dropout",
        "dropout at scoring",
        "off",
        "on",
        side={"eval_dropout": "true"},
    ),
    Reading(
        "space",
        "the NLL baselines' training space",
        "displacement",
        "position",
        losses=("nll",),
        splits=(IN_DIST,),
        overrides=("space=position",),
    ),
    Reading(
        "pooling",
        "the CDF loss's pooling",
        "batch",
        "scene",
        losses=("cdf",),
        splits=(IN_DIST,),
        overrides=("loss.pooling=scene",),
    ),
    Reading(
        "loop",
        "the training loop",
        "ours",
        "original",
        losses=("nll",),
        splits=(IN_DIST,),
        overrides=("train.loop=original",),
    ),
    Reading(
        "mhd_weight",
        "the weight of SLSTM + MHD's Mahalanobis term",
        "10",
        "1",
        losses=("mhd",),
        splits=(IN_DIST,),
        overrides=("loss.weight=1.0",),
    ),
    Reading(
        "split",
        "what the in-distribution cut's 70 % counts",
        "frames",
        "windows",
        splits=(IN_DIST,),
        overrides=("split.unit=windows",),
    ),
    Reading(
        "validation",
        "whether a validation part chooses the epoch",
        "best",
        "none",
        splits=(IN_DIST,),
        overrides=("train.validation=none",),
    ),
    Reading(
        "budget",
        "an epoch budget against the full epochs",
        "budget",
        "full",
        profile={"epoch_scale": []},
    ),
)
ROW_COLUMNS = [
    "reading",
    "variant",
    "architecture",
    "loss",
    "dataset",
    "setting",
    "seed",
    "run_id",
    "budget",
    *METRICS,
    *(f"paper_{m}" for m in METRICS),
]


def profile_records(tracking_uri: str, experiment: str, profile: str) -> pd.DataFrame:
    """Every run of ``experiment`` tagged ``profile`` (any space), one row each (see
    :func:`calibration.analysis.runs.load_runs` for the columns)."""
    from mlflow.tracking import MlflowClient

    client = MlflowClient(tracking_uri=tracking_uri)
    found = client.get_experiment_by_name(experiment)
    runs = _search(client, found.experiment_id, f"tags.profile = '{profile}'") if found else []
    return pd.DataFrame([_record(run) for run in runs])


def _usable(records: pd.DataFrame) -> pd.DataFrame:
    """Finished, complete runs with every test metric, newest first."""
    ok = (records["status"] == "FINISHED") & records[[f"test/{m}" for m in METRICS]].notna().all(
        axis=1
    )
    return records[ok].sort_values("start_time", ascending=False, kind="stable")


def per_cell_tables(frame: pd.DataFrame) -> pd.Series:
    """Rows of the tables that print ADE and mean |ΔESV| per cell: the appendix tables,
    Table II and Table IV."""
    return frame["table"].str.startswith("appendix") | frame["table"].isin(["tp_mhd", "tp_ood"])


def paper_cells(paper: pd.DataFrame) -> dict[tuple, float]:
    """(setting, dataset, arch, loss, paper metric) → the paper's number (appendix tables,
    Table II and Table IV: the tables with ΔESV per cell)."""
    rows = paper[per_cell_tables(paper)]  # Table IV last: its number wins where the paper
    rows = rows.sort_values("table", key=lambda t: t.eq("tp_ood"), kind="stable")  # prints two
    keys = zip(
        rows["setting"],
        rows["dataset"],
        rows["architecture"],
        rows["loss"],
        rows["metric"],
        strict=True,
    )
    return dict(zip(keys, rows["paper"], strict=True))


def _row(reading: Reading, variant: str, run, paper: Mapping) -> dict:
    setting = run["split"]
    cell = (setting, run["dataset"], run["arch"], run["loss"])
    return {
        "reading": reading.name,
        "variant": variant,
        "architecture": run["arch"],
        "loss": run["loss"],
        "dataset": run["dataset"],
        "setting": setting,
        "seed": run["seed"],
        "run_id": source_run(run),
        "budget": run.get("epoch_budget") or "full",
        **{m: run[f"test/{m}"] for m in METRICS},
        **{f"paper_{m}": paper.get((*cell, p), np.nan) for m, p in METRICS.items()},
    }


def reading_rows(
    counted: pd.DataFrame, records: pd.DataFrame, profile: Mapping, paper: pd.DataFrame
) -> pd.DataFrame:
    """``ROW_COLUMNS``: each counted cell (a run of the report's ``counted`` runs, not a
    post-hoc row) that has a reading's variant, once as itself and once as the variant."""
    usable = _usable(records) if len(records) else records
    paper_of = paper_cells(paper)
    out = []
    for reading in READINGS:
        variant_cells = reading.variant_cells(profile)
        trained = usable[usable["side_of"].isna()] if len(usable) else usable
        for _, cell in counted.iterrows():
            if isinstance(cell.get("side_of"), str) or cell["loss"] not in reading.losses:
                continue
            if cell["split"] not in reading.splits:
                continue
            if reading.side is not None:
                found = usable[
                    (usable["side_of"] == cell["run_id"])
                    & (usable["differs"] == describe(reading.side))
                ]
            else:
                key = variant_cells.key(cell)
                if key is None or key == cell.get("cell_key"):  # the profile has no budgets
                    continue
                found = trained[
                    (trained["cell_key"] == key)
                    & (trained["cell_complete"] == "true")
                    & (trained["run_id"] != cell["run_id"])
                ]
            if found.empty:
                continue
            out.append(_row(reading, reading.default, cell, paper_of))
            variant = found.iloc[0].to_dict() | {
                k: cell[k] for k in ("arch", "loss", "dataset", "split")
            }
            out.append(_row(reading, reading.variant, variant, paper_of))
    return pd.DataFrame(out, columns=ROW_COLUMNS)


def _near(rows: pd.DataFrame) -> pd.DataFrame:
    """Per row: within the ADE and the mean |ΔESV| tolerance of the paper (NaN: no paper)."""
    ade = (rows["ade"] / rows["paper_ade"] - 1).abs()
    desv = (rows["mean_abs_desv"] - rows["paper_mean_abs_desv"]).abs()
    return pd.DataFrame(
        {
            "ade_near": (ade <= ADE_TOLERANCE).where(ade.notna()),
            "desv_near": (desv <= DESV_TOLERANCE).where(desv.notna()),
            "desv_gap": desv,
            "sign_as_paper": (np.sign(rows["desv_2"]) == np.sign(rows["paper_desv_2"])).where(
                rows["paper_desv_2"].notna()
            ),
        }
    )


#: the summary's rows over every dataset of a reading together
ALL_DATASETS = "all"
SUMMARY_COLUMNS = [
    "reading",
    "variant",
    "dataset",
    "cells",
    "runs",
    "mean_abs_desv",
    "paper_mean_abs_desv",
    "ade",
    "paper_ade",
    "desv_gap_to_paper",
    "with_paper",
    "ade_near_paper",
    "desv_near_paper",
    "desv2_sign_as_paper",
    "above_paper",
    "sign_test_p",
]
CELL = ["setting", "dataset", "architecture", "loss"]


def _cell_means(rows: pd.DataFrame) -> pd.DataFrame:
    """One row per cell: the mean over its seeds of ``METRICS`` (and the paper's numbers)."""
    numbers = [*METRICS, *(f"paper_{m}" for m in METRICS)]
    cells = rows.groupby(CELL, sort=False)[numbers].mean()
    return cells.assign(runs=rows.groupby(CELL, sort=False).size()).reset_index()


def reading_summary(rows: pd.DataFrame) -> pd.DataFrame:
    """``SUMMARY_COLUMNS``: per reading, variant and dataset (and ``ALL_DATASETS``), over the
    cells it has (each the mean over its seeds, the default's over the same seeds as the
    variant's): the mean of mean |ΔESV| and ADE and the paper's, the mean |ours − paper| of
    mean |ΔESV|, how many cells are within the paper's ADE ±15 % / mean |ΔESV| ±0.03 and have
    ΔESV₂ of the paper's sign (over- or under-confident alike), and how many lie above the
    paper's mean |ΔESV| with the one-sided sign test's p of ours-above-paper (ties dropped)."""
    if rows.empty:
        return pd.DataFrame(columns=SUMMARY_COLUMNS)
    out = []
    for (reading, variant), g in rows.groupby(["reading", "variant"], sort=False):
        cells = _cell_means(g)
        cells = pd.concat([cells, _near(cells)], axis=1)
        parts = [(d, cells[cells["dataset"] == d]) for d in dict.fromkeys(cells["dataset"])]
        for dataset, c in [*parts, (ALL_DATASETS, cells)]:
            paper = c[c["paper_mean_abs_desv"].notna()]
            above = int((paper["mean_abs_desv"] > paper["paper_mean_abs_desv"]).sum())
            ties = int((paper["mean_abs_desv"] == paper["paper_mean_abs_desv"]).sum())
            out.append(
                {
                    "reading": reading,
                    "variant": variant,
                    "dataset": dataset,
                    "cells": len(c),
                    "runs": int(c["runs"].sum()),
                    "mean_abs_desv": c["mean_abs_desv"].mean(),
                    "paper_mean_abs_desv": paper["paper_mean_abs_desv"].mean(),
                    "ade": c["ade"].mean(),
                    "paper_ade": c["paper_ade"].mean(),
                    "desv_gap_to_paper": c["desv_gap"].mean(),
                    "with_paper": len(paper),
                    "ade_near_paper": int(c["ade_near"].fillna(False).astype(bool).sum()),
                    "desv_near_paper": int(c["desv_near"].fillna(False).astype(bool).sum()),
                    "desv2_sign_as_paper": int(c["sign_as_paper"].fillna(False).astype(bool).sum()),
                    "above_paper": above,
                    "sign_test_p": exact_sign_p(above, len(paper) - ties, "greater"),
                }
            )
    return pd.DataFrame(out, columns=SUMMARY_COLUMNS)


def readings_headline(summary: pd.DataFrame) -> str | None:
    """The report's opening line on the readings: per variant measured (every dataset
    together), its cells above the paper's mean |ΔESV| beside its default's on the same cells
    and seeds; None when no reading was measured."""
    both = summary[summary["dataset"] == ALL_DATASETS] if len(summary) else summary
    defaults = {r.name: r.default for r in READINGS}
    parts = []
    for r in both.itertuples():
        if r.variant == defaults.get(r.reading) or not r.with_paper:
            continue
        base = both[(both["reading"] == r.reading) & (both["variant"] == defaults[r.reading])]
        own = f"{r.above_paper}/{r.with_paper} (p = {r.sign_test_p:.2g})"
        beside = f" against {base['above_paper'].iloc[0]}/{r.with_paper}" if len(base) else ""
        parts.append(f"{r.reading}={r.variant} {own}{beside}")
    if not parts:
        return None
    return (
        "- **Read another way** (the cells each reading has, mean over the same seeds each "
        "way; cells above the paper's mean |ΔESV|, one-sided sign test, against the default "
        f"reading): {'; '.join(parts)} (`tables/readings_summary.csv`)."
    )


def gaps(
    comparison: pd.DataFrame, budgets: Mapping[tuple, str], rows: pd.DataFrame
) -> pd.DataFrame:
    """The cells (appendix tables, Table II, Table IV; no AVE) outside ADE ±15 % or mean
    |ΔESV| ±0.03 of the paper, with the cell's epoch budget and every reading variant that
    brings it within both (``budgets``: (setting, dataset, arch, loss) → the budget tag)."""
    cols = ["setting", "dataset", "architecture", "loss"]
    cells = comparison[per_cell_tables(comparison) & (comparison["dataset"] != "ave")]
    wide = cells.pivot_table(
        index=cols, columns="metric", values=["ours", "paper"], aggfunc="first"
    )
    out = []
    near = pd.concat([rows, _near(rows)], axis=1) if len(rows) else rows
    for key, r in wide.iterrows():
        ade, p_ade = r.get(("ours", "ADE")), r.get(("paper", "ADE"))
        desv, p_desv = r.get(("ours", "mean_abs_dESV")), r.get(("paper", "mean_abs_dESV"))
        if any(v is None or not np.isfinite(v) for v in (ade, p_ade, desv, p_desv)):
            continue
        ade_off, desv_off = ade / p_ade - 1, desv - p_desv
        if abs(ade_off) <= ADE_TOLERANCE and abs(desv_off) <= DESV_TOLERANCE:
            continue
        closer = []
        if len(near):
            mine = near[
                (near["setting"] == key[0])
                & (near["dataset"] == key[1])
                & (near["architecture"] == key[2])
                & (near["loss"] == key[3])
            ]
            for v in mine.itertuples():
                if v.variant not in {x.default for x in READINGS} and v.ade_near and v.desv_near:
                    closer.append(f"{v.reading}={v.variant}")
        out.append(
            {
                "setting": key[0],
                "dataset": key[1],
                "architecture": key[2],
                "loss": key[3],
                "ade": ade,
                "paper_ade": p_ade,
                "ade_off_pct": 100 * ade_off,
                "mean_abs_desv": desv,
                "paper_mean_abs_desv": p_desv,
                "desv_off": desv_off,
                "budget": budgets.get(key, "full"),
                "within_by": ", ".join(sorted(set(closer))),
            }
        )
    return pd.DataFrame(out)


def _label(arch: str, loss: str, dataset: str, setting: str) -> str:
    loo = " (leave-one-out)" if setting == LOO else ""
    return f"{ARCH_LABEL.get(arch, arch)} {loss.upper()} {DATASET_LABEL.get(dataset, dataset)}{loo}"


def readings_markdown(rows: pd.DataFrame, summary: pd.DataFrame, gap: pd.DataFrame) -> list[str]:
    """The README section's lines: per reading its summary table, then the gaps."""
    out = [
        "Each cell beside the same cell read another way (scored alike, in position space), "
        "a cell's numbers the mean over its seeds (the default's over the variant's seeds). "
        f"'near' = within ADE ±{ADE_TOLERANCE:.0%} / mean |ΔESV| ±{DESV_TOLERANCE} of the "
        "paper's cell; 'ΔESV₂ sign' = over- or under-confident as the paper's cell. "
        "Numbers per cell: `tables/readings.csv`; this summary: `tables/readings_summary.csv`.",
        "",
    ]
    if summary.empty:
        return [*out, "No reading was measured in these runs."]
    table, unmeasured = [], []
    for reading in READINGS:
        mine = summary[summary["reading"] == reading.name]
        if mine.empty:
            unmeasured.append(
                f"**{reading.name}** ({reading.question}): not measured in these runs."
            )
            continue
        for variant, g in mine.groupby("variant", sort=False):
            r = g[g["dataset"] == ALL_DATASETS].iloc[0]
            apart = ", ".join(
                f"{DATASET_LABEL.get(d.dataset, d.dataset)} {d.mean_abs_desv:.3f} "
                f"({d.above_paper}/{d.with_paper})"
                for d in g[g["dataset"] != ALL_DATASETS].itertuples()
            )
            default = " (default)" if variant == reading.default else ""
            table.append(
                f"| {reading.name}: {reading.question} | {variant}{default} | "
                f"{r.cells} ({r.runs}) | {r.mean_abs_desv:.3f} | {apart} | {r.ade:.3f} | "
                f"{r.desv_gap_to_paper:.3f} | {r.ade_near_paper}/{r.with_paper} | "
                f"{r.desv_near_paper}/{r.with_paper} | {r.desv2_sign_as_paper}/{r.with_paper} | "
                f"{r.above_paper}/{r.with_paper} ({r.sign_test_p:.2g}) |"
            )
    if table:
        out += [
            "| reading | variant | cells (runs) | mean \\|ΔESV\\| | per dataset (cells above "
            "the paper's) | ADE | \\|ours − paper\\| of mean \\|ΔESV\\| | ADE near | "
            "\\|ΔESV\\| near | ΔESV₂ sign | above the paper (sign test p) |",
            "|---|---|---:|---:|---|---:|---:|---:|---:|---:|---:|",
            *table,
            "",
        ]
    out += [*unmeasured, ""] if unmeasured else []
    out += ["### Cells outside the paper's tolerance", ""]
    if gap.empty:
        return [*out, "None."]
    rescued = [
        f"{_label(g.architecture, g.loss, g.dataset, g.setting)} ({g.within_by})"
        for g in gap.itertuples()
        if g.within_by
    ]
    out.append(
        f"{len(gap)} cells lie outside ADE ±{ADE_TOLERANCE:.0%} or mean |ΔESV| "
        f"±{DESV_TOLERANCE} of the paper's; {len(rescued)} of them come within when read "
        f"another way{': ' + ', '.join(rescued) if rescued else ''}. Each cell with its "
        "numbers, epochs and readings: `tables/gaps.csv`."
    )
    return out


def pending_side_evaluations(uri: str, run_id: str, loss: str, split: str) -> list:
    """(run id, ``evaluate`` overrides) of each reading's side evaluation of the training run
    ``run_id`` (a cell of ``loss`` and ``split``) not yet logged."""
    from pathlib import Path

    from mlflow.tracking import MlflowClient

    from calibration.core.tracking import find_side_run

    client = MlflowClient(tracking_uri=uri)
    tags = client.get_run(run_id).data.tags
    todo = []
    for reading in (r for r in READINGS if r.side is not None):
        if loss not in reading.losses or split not in reading.splits:
            continue
        side = find_side_run(uri, run_id, reading.side)
        if side is not None and "test/mean_abs_desv" in client.get_run(side).data.metrics:
            continue
        ckpt = Path(tags["ckpt_best"])
        if "ckpt" in reading.side:
            ckpt = Path(tags["ckpt_dir"]) / reading.side["ckpt"]
        flags = [f"{k}={v}" for k, v in reading.side.items() if k != "ckpt"]
        todo.append((run_id, [f"ckpt={ckpt}", *flags]))
    return todo


def side_evaluations(cfg: DictConfig) -> list[tuple[str, list[str]]]:
    """(run id, ``evaluate`` overrides) of each reading's side evaluation not yet logged, for
    the cells the report ``cfg`` (``configs/report.yaml``) counts."""
    from calibration.analysis.runs import load_runs

    uri = str(cfg.paths.tracking_uri)
    counted = load_runs(
        uri,
        cfg.paths.mlflow_experiment,
        dict(cfg.profile),
        list(cfg.get("cell_overrides") or ()),
    ).runs
    todo = []
    for cell in counted.itertuples():
        if isinstance(cell.side_of, str):  # a post-hoc row
            continue
        todo += pending_side_evaluations(uri, cell.run_id, cell.loss, cell.split)
    return todo


def run_side_evaluations(cfg: DictConfig) -> None:
    """Each pending side evaluation of :func:`side_evaluations`, one after the other."""
    from calibration.core.config import compose_config
    from calibration.core.console import say
    from calibration.forecasting.scorecard import evaluate

    todo = side_evaluations(cfg)
    say(f"{len(todo)} side evaluation(s) for the readings of profile {cfg.profile.name}")
    for i, (run_id, overrides) in enumerate(todo, 1):
        say(f"[{i}/{len(todo)}] run {run_id}: {' '.join(overrides)}")
        eval_cfg = compose_config("evaluate", overrides)
        eval_cfg.paths = cfg.paths
        evaluate(eval_cfg)
