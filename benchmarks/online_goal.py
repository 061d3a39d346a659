"""Online calibration's goal (docs/conformal.md), read from a record's planned rows.

Every record folder under ``--record`` (default: the re-plan's staged records,
``results/replanned/fidelity``) is read for the plannings of its training run (row ``none``),
its recalibration rows and its online rows (``study.online``), under the freeze rule ``--rule``
only. Per dataset, architecture, loss, row and protocol, over the seeds that have it: the
loop coverage of the planned (1 − p_col) regions (mean, std and range over seeds; each seed
pooled over its checked positions), SR / CR / TR and collided episodes per executed control
step. Then the goal: per row and protocol, the cells whose mean coverage lies within
0.80 ± 0.05, and the per-step collision rate beside ECP-MPC's published one.

    python benchmarks/online_goal.py [--record results/replanned/fidelity] [--out <csv>]
    python benchmarks/online_goal.py --markdown docs/tables/online_learned.csv  # the docs table
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import pandas as pd
from online_study import outcome_rates

from calibration.planning.config import PlannerConfig

#: the freeze rule in force (``plan_freeze`` of a planning's run)
RULE = "standstill/5s"
TOLERANCE = 0.05
#: published per-step collision rates (ACP-MPC, ECP-MPC at α = 0.2) per dataset
PUBLISHED = {"eth": (0.079, 0.047), "hotel": (0.041, 0.020), "zara": (0.188, 0.094)}
PROTOCOLS = {"plan": "paper", "plan_strict": "strict"}
CELL = ["dataset", "architecture", "loss", "row", "protocol"]


def _row_name(tags: dict) -> str | None:
    """The planned row a run is: ``none`` (the training run), a recalibration or an online
    method; None for a side run that plans nothing of this table."""
    differs = tags.get("differs", "")
    if not differs:
        return "none"
    key, _, value = differs.partition("=")
    return value if key in ("online", "recalibration") else None


def planned_rows(record: Path, rule: str = RULE) -> pd.DataFrame:
    """One row per record folder, planned row and protocol under ``rule``: the cell, the
    seed, loop coverage (pooled over checks), outcome rates and collisions per step."""
    out = []
    for path in sorted(record.glob("*/record.json")):
        meta = json.loads(path.read_text())
        files = path.parent / meta["files_dir"]
        for run in meta["runs"]:
            tags, row = run["tags"], _row_name(run["tags"])
            if row is None:
                continue
            for prefix, protocol in PROTOCOLS.items():
                folder = tags.get(f"{prefix}_dir")
                if not folder or tags.get(f"{prefix}_freeze") != rule:
                    continue
                e = pd.read_csv(
                    Path(folder.replace("@ckpt_dir", str(files))) / "episodes.csv",
                    keep_default_na=False,
                    na_values=[""],
                )
                checks = e["region_checks"].sum()
                out.append(
                    {
                        "dataset": tags["dataset"],
                        "architecture": tags["arch"],
                        "loss": tags["loss"],
                        "row": row,
                        "protocol": protocol,
                        "seed": int(tags["seed"]),
                        "coverage": (e["region_coverage"] * e["region_checks"]).sum() / checks,
                    }
                    | outcome_rates(e)
                )
    return pd.DataFrame(out)


def over_seeds(rows: pd.DataFrame) -> pd.DataFrame:
    """Per cell of ``CELL``: seeds, coverage mean / std / min / max, the rates' means (with
    ``SR_none``, the training run's SR on the same seeds), and whether the mean coverage is
    within ``TOLERANCE`` of 1 − p_col."""
    target = 1 - PlannerConfig.p_col
    unit = ["dataset", "architecture", "loss", "protocol", "seed"]
    none = rows[rows["row"] == "none"].set_index(unit)["SR"].rename("SR_none")
    rows = rows.join(none, on=unit)
    table = rows.groupby(CELL, sort=True).agg(
        seeds=("seed", "nunique"),
        coverage=("coverage", "mean"),
        coverage_std=("coverage", "std"),
        coverage_min=("coverage", "min"),
        coverage_max=("coverage", "max"),
        SR=("SR", "mean"),
        SR_none=("SR_none", "mean"),
        CR=("CR", "mean"),
        TR=("TR", "mean"),
        collision_per_step=("collision_per_step", "mean"),
    )
    table["on_target"] = (table["coverage"] - target).abs() <= TOLERANCE
    return table.reset_index()


def goal(table: pd.DataFrame) -> pd.DataFrame:
    """Per row and protocol (each loss apart): the architecture × dataset cells it has, how
    many are on target, the worst coverage's distance from it, the mean SR change against the
    training run on the same seeds, and per dataset the mean collisions per step beside
    ECP-MPC's."""
    target = 1 - PlannerConfig.p_col
    out = []
    for (row, loss, protocol), g in table.groupby(["row", "loss", "protocol"], sort=True):
        entry = {
            "row": row,
            "loss": loss,
            "protocol": protocol,
            "cells": len(g),
            "min_seeds": int(g["seeds"].min()),
            "on_target": int(g["on_target"].sum()),
            "worst_gap": float((g["coverage"] - target).abs().max()),
            "SR_change": float((g["SR"] - g["SR_none"]).mean()),
        }
        for dataset, d in g.groupby("dataset"):
            entry[f"{dataset}_collision_per_step"] = d["collision_per_step"].mean()
            entry[f"{dataset}_ecp_mpc"] = PUBLISHED.get(dataset, (None, None))[1]
        out.append(entry)
    return pd.DataFrame(out)


#: the rows of the docs table, in its column order, with their labels
SHOWN = {
    "none": "none",
    "aci": "ACI (episode)",
    "aci_horizon-dataset": "per-horizon ACI (dataset)",
    "quantile-dataset": "quantile (dataset)",
}


def _entry(r: pd.Series) -> str:
    spread = f" ± {r['coverage_std']:.3f}" if r["seeds"] > 1 else ""
    return f"{r['coverage']:.3f}{spread} ({int(r['seeds'])}) / {r['SR']:.3f}"


def learned_markdown(table: pd.DataFrame, protocol: str = "paper") -> str:
    """The docs table of ``table`` (:func:`over_seeds`) under ``protocol``: per dataset,
    architecture and loss, each shown row's loop coverage (mean ± std over its seeds) and SR,
    then per shown row the cells on target (coverage within ±``TOLERANCE`` of 1 − p_col)."""
    mine = table[(table["protocol"] == protocol) & table["row"].isin(SHOWN)]
    cols = [r for r in SHOWN if r in set(mine["row"])]
    head = " | ".join(f"{SHOWN[r]}: coverage (seeds) / SR" for r in cols)
    lines = [f"| dataset | architecture | loss | {head} |", "|---|---|---|" + "---:|" * len(cols)]
    for (dataset, arch, loss), g in mine.groupby(["dataset", "architecture", "loss"]):
        g = g.set_index("row")
        cells = [_entry(g.loc[r]) if r in g.index else "–" for r in cols]
        lines.append(f"| {dataset.upper()} | {arch} | {loss} | {' | '.join(cells)} |")
    lines.append("")
    summary = goal(mine).set_index(["row", "loss"])
    for row, loss in sorted(summary.index, key=lambda k: (list(SHOWN).index(k[0]), k[1])):
        r = summary.loc[(row, loss)]
        change = f"{r['SR_change']:+.3f}".replace("-", "−")
        sr = f"; SR {change} against none on the same seeds" if row != "none" else ""
        lines.append(
            f"- {SHOWN[row]}, {loss.upper()}: {r['on_target']} of {r['cells']} cells within "
            f"0.80 ± {TOLERANCE} (the farthest {r['worst_gap']:.3f} off){sr}"
        )
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--record", type=Path, default=Path("results/replanned/fidelity"))
    parser.add_argument("--rule", default=RULE, help="the freeze rule of the plannings read")
    parser.add_argument("--out", type=Path, help="write the per-cell table here (CSV)")
    parser.add_argument("--markdown", type=Path, help="print the docs table of this CSV")
    args = parser.parse_args()
    if args.markdown:
        print(learned_markdown(pd.read_csv(args.markdown)))
        return
    rows = planned_rows(args.record, args.rule)
    if rows.empty:
        print(f"no planning under {args.rule} in {args.record}")
        return
    table = over_seeds(rows)
    if args.out:
        table.to_csv(args.out, index=False)
    with pd.option_context("display.width", 200, "display.max_rows", 500):
        print(table.round(3).to_string(index=False))
        print()
        print(goal(table).round(3).to_string(index=False))


if __name__ == "__main__":
    main()
