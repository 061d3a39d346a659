"""Why episodes timed out: the timeout rate split by cause, per cell and protocol.

Each planned run's ``episodes.csv`` names the cause of every timeout (``timeout_cause``:
``frozen``, ``window_end``, ``recording_end``, ``time_limit``, ``error``). Tables written
before that column are read by the rules that planned them: ``frozen`` flags a freeze, an
``error`` an exception, and otherwise the step count tells the time limit from the end of the
window (``strict``) or of the recording (``paper``). The freeze rule each run was planned
under comes from its ``planning.json`` (``sim.freeze``; before the option: ``motion``).
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pandas as pd

from calibration import FRAME_STEP_S
from calibration.planning.config import PROTOCOLS, metric_prefix
from calibration.planning.simulator import TIMEOUT_CAUSES

CELL = ["dataset", "arch", "loss", "protocol"]


def timeout_causes(episodes: pd.DataFrame, protocol: str, max_time_s: float) -> pd.Series:
    """Each episode's timeout cause (empty for the other outcomes): its ``timeout_cause``
    column, else inferred as the module says."""
    if "timeout_cause" in episodes:
        return episodes["timeout_cause"].fillna("").astype(str)
    timeout = episodes["outcome"] == "timeout"
    limit = math.floor(max_time_s / FRAME_STEP_S + 1e-9)
    ran_out = "recording_end" if PROTOCOLS[protocol][1] else "window_end"
    cause = np.where(episodes["steps"] >= limit, "time_limit", ran_out)
    cause = np.where(episodes["error"].fillna("") != "", "error", cause)
    cause = np.where(episodes["frozen"].astype(bool), "frozen", cause)
    return pd.Series(np.where(timeout, cause, ""), index=episodes.index)


def _planned(folder: Path) -> tuple[str, float]:
    """(freeze rule, ``max_time_s``) of a planning folder's ``planning.json``."""
    sim = json.loads((folder / "planning.json").read_text())["sim"]
    return sim.get("freeze", "motion"), float(sim["max_time_s"])


def cause_rates(runs: pd.DataFrame) -> pd.DataFrame:
    """Per run and protocol with episodes on disk: ``CELL`` + seed, freeze rule, episodes,
    ``TR`` and one rate per cause (they add up to ``TR``)."""
    rows = []
    for protocol in PROTOCOLS:
        column = f"{metric_prefix(protocol)}_dir"
        if column not in runs:
            continue
        for _, run in runs[runs[column].notna()].iterrows():
            folder = Path(run[column])
            if not (folder / "episodes.csv").is_file():
                continue
            episodes = pd.read_csv(folder / "episodes.csv", keep_default_na=False)
            rule, max_time_s = _planned(folder)
            causes = timeout_causes(episodes, protocol, max_time_s)
            row = {k: run[k] for k in CELL if k != "protocol"} | {"protocol": protocol}
            row |= {"seed": run["seed"], "freeze": rule, "episodes": len(episodes)}
            row["TR"] = float((episodes["outcome"] == "timeout").mean())
            row |= {cause: float((causes == cause).mean()) for cause in TIMEOUT_CAUSES}
            rows.append(row)
    columns = [*CELL, "seed", "freeze", "episodes", "TR", *TIMEOUT_CAUSES]
    return pd.DataFrame(rows, columns=columns)


def cause_table(runs: pd.DataFrame) -> pd.DataFrame:
    """:func:`cause_rates` averaged over the seeds of each cell (``seeds``: how many)."""
    rates = cause_rates(runs)
    if rates.empty:
        return rates.drop(columns="seed")
    grouped = rates.groupby([*CELL, "freeze"], sort=True)
    table = grouped[["TR", *TIMEOUT_CAUSES]].mean().round(4)
    table.insert(0, "seeds", grouped["seed"].nunique())
    table.insert(1, "episodes", grouped["episodes"].sum())
    return table.reset_index()


def causes_markdown(table: pd.DataFrame, losses=("nll", "cdf")) -> list[str]:
    """The report's lines: per dataset and protocol, the Table III rows' TR split by cause
    (mean over their cells and seeds; per cell in ``tables/timeout_causes.csv``)."""
    shown = table[table["loss"].isin(losses)]
    if shown.empty:
        return []
    rules = ", ".join(f"`{r}`" for r in sorted(shown["freeze"].unique()))
    parts = []
    for (dataset, protocol), g in shown.groupby(["dataset", "protocol"], sort=True):
        causes = ", ".join(
            f"{cause.replace('_', ' ')} {g[cause].mean():.3f}"
            for cause in TIMEOUT_CAUSES
            if g[cause].mean() > 0
        )
        parts.append(f"{dataset.upper()} `{protocol}` TR {g['TR'].mean():.3f} ({causes or 'none'})")
    return [
        "",
        "### Why episodes timed out",
        "",
        f"TR of the NLL and CDF rows split by cause, mean over their cells and seeds (freeze "
        f"rule {rules}; per cell: `tables/timeout_causes.csv`): " + "; ".join(parts) + ".",
    ]
