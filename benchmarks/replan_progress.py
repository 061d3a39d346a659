"""The re-plan so far: each staged record (``results/replanned/fidelity/``, docs/fidelity.md)
beside the record it replaces, its training run's episodes under both protocols. Prints per
dataset and protocol SR / CR / TR before (the former freeze rule) and after (the default),
mean and range over the staged cells, and how many cells that is.

    python benchmarks/replan_progress.py [--record results/fidelity]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import pandas as pd

OUTCOMES = {"SR": "success", "CR": "collision", "TR": "timeout"}


def rates(folder: Path) -> dict[str, dict[str, float]]:
    """Per planning folder of the record's training run (``plan``, ``plan_strict``): its
    outcome rates."""
    record = json.loads((folder / "record.json").read_text())
    out = {}
    for protocol in ("plan", "plan_strict"):
        path = folder / record["files_dir"] / protocol / "episodes.csv"
        if path.is_file():
            outcome = pd.read_csv(path, keep_default_na=False)["outcome"]
            out[protocol] = {k: float((outcome == v).mean()) for k, v in OUTCOMES.items()}
    return out


def progress(record: Path, staged: Path) -> pd.DataFrame:
    """One row per staged cell, protocol and rule (``before`` / ``after``) with its rates."""
    rows = []
    for folder in sorted(p.parent for p in staged.glob("*/record.json")):
        dataset = folder.name.split("-")[2]
        for rule, root in (("before", record), ("after", staged)):
            for protocol, values in rates(root / folder.name).items():
                rows.append(
                    {"dataset": dataset, "protocol": protocol, "rule": rule, "cell": folder.name}
                    | values
                )
    return pd.DataFrame(rows)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--record", type=Path, default=Path("results/fidelity"))
    args = parser.parse_args()
    staged = args.record.parent / "replanned" / args.record.name
    frame = progress(args.record, staged)
    if frame.empty:
        print(f"no staged record under {staged}")
        return
    table = frame.groupby(["dataset", "protocol", "rule"], sort=True).agg(
        cells=("cell", "nunique"),
        **{f"{m} {s}": (m, s) for m in OUTCOMES for s in ("mean", "min", "max")},
    )
    print(table.round(3).to_string())


if __name__ == "__main__":
    main()
