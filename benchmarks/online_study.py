"""The online calibrations in the loop, with the constant-velocity predictor (model-free).

Per dataset and method: the planner's loop coverage of its (1 − p_col) regions (target
0.80), SR / CR / TR, and the per-step collision rate (collided episodes' share of executed
control steps). Needs CALIBRATION_DATA.

    python benchmarks/online_study.py eth hotel --protocol paper strict \\
        --out docs/tables/online_cv.csv      # the docs table: --markdown <that CSV>

``--split`` instead records every check of the planned regions (``planning.record_checks``)
and splits the loop coverage by the pedestrian's observed history (all ``obs_len`` frames
seen, or padded), by the predicted step τ, by the distance to the robot when the prediction
was made, and picks out the checks the offline test windows would count (full history and
all ``horizon`` future frames observed): without online calibration (also with the
pedestrians whose history is short left out of the predictor's input, ``short_history=skip``,
as the test windows leave them out of the scene) and with per-horizon ACI and memory across
episodes, for constant velocity and, with ``--checkpoints``, the record's
seed-0 NLL checkpoints (``--archs``), beside their coverage on the test windows offline (split
``offline``: raw, and split conformal). Writes ``--out`` (CSV).

    python benchmarks/online_study.py --split eth hotel --checkpoints results/fidelity \\
        --archs social_stgcnn --out docs/tables/loop_coverage_split.csv

``--caps`` plans per-horizon ACI with dataset memory on the record's seed-0 NLL checkpoints
under each largest covariance scale (``planning.sim.online_scale_max``) and each ``--levels``
(``step``: one level per predicted step; ``history``: one per step and history, full or
padded, ``planning.sim.online_by_history``; ``none``: the checkpoint planned without online
calibration, once), its loop coverage split by history:

    python benchmarks/online_study.py eth hotel --caps 25 400 --levels none step history \\
        --checkpoints results/fidelity --archs dstigcn social_stgcnn vlstm slstm \\
        --out docs/tables/online_cap.csv
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path

import numpy as np
import pandas as pd
import torch

from calibration.forecasting.posthoc import inside_region
from calibration.planning.closed_loop import check_table, predictor_spec
from calibration.planning.config import PlannerConfig, SimConfig
from calibration.planning.memory import prepare_memory
from calibration.planning.metrics import coverage_split
from calibration.planning.predictors import PredictorSpec
from calibration.planning.runner import configured_scenarios, run_scenarios

#: (label, SimConfig options)
METHODS = [
    ("none", {}),
    ("aci (episode)", {"calibration": "aci"}),
    ("aci (dataset)", {"calibration": "aci", "aci_memory": "dataset"}),
    ("aci_horizon (dataset)", {"calibration": "aci_horizon", "aci_memory": "dataset"}),
    ("quantile (episode)", {"calibration": "quantile"}),
    ("quantile (dataset)", {"calibration": "quantile", "aci_memory": "dataset"}),
]
SPLIT_METHODS = [
    METHODS[0],
    ("none, short histories skipped", {"short_history": "skip"}),
    METHODS[3],
]
#: the per-horizon ACI with dataset memory of :data:`METHODS` (``--caps``)
ACI_MEMORY = METHODS[3][0]
#: ``--levels``: what each names in the docs table
LEVELS = {"none": "no online calibration", "step": "per step", "history": "per step and history"}
#: (method label, folder under the checkpoint's eval/) of the offline test-window predictions
OFFLINE = [("none", "."), ("split conformal", "recalibration-conformal")]


def plan_all(data_dir, dataset, spec, cut, planner, sim, workers, max_scenarios=None, checks=False):
    """Every scenario and pair of ``dataset`` (the first ``max_scenarios``) planned with ``spec``
    under ``sim``, with its memory across episodes where ``sim`` carries one: the episodes."""
    scenarios = configured_scenarios(dataset, data_dir, cut, planner, sim)[:max_scenarios]
    memory = prepare_memory(dataset, data_dir, cut, spec, planner, sim, scenarios)
    return run_scenarios(
        scenarios, spec, planner, sim, workers, memory=memory, record_checks=checks
    )


def outcome_rates(e: pd.DataFrame) -> dict:
    """SR / CR / TR of episodes ``e`` and their collisions per executed control step."""
    return {
        "SR": (e["outcome"] == "success").mean(),
        "CR": (e["outcome"] == "collision").mean(),
        "TR": (e["outcome"] == "timeout").mean(),
        "collision_per_step": (e["outcome"] == "collision").sum() / e["steps"].sum(),
    }


def study(data_dir: str, datasets, protocols, workers: int) -> pd.DataFrame:
    """Per protocol, dataset and :data:`METHODS` entry: constant velocity's loop coverage,
    SR / CR / TR and collisions per executed control step, on every scenario."""
    planner, spec, rows = PlannerConfig(), PredictorSpec(kind="constant_velocity"), []
    for protocol, dataset in ((p, d) for p in protocols for d in datasets):
        for label, options in METHODS:
            sim = SimConfig(protocol=protocol, **options)
            e = plan_all(data_dir, dataset, spec, 0.7, planner, sim, workers)
            checks = e["region_checks"].sum()
            rows.append(
                {
                    "protocol": protocol,
                    "dataset": dataset,
                    "method": label,
                    "loop_coverage": float((e["region_coverage"] * e["region_checks"]).sum())
                    / checks,
                }
                | outcome_rates(e)
            )
            print(pd.DataFrame(rows[-1:]).round(3).to_string(index=False, header=False))
    return pd.DataFrame(rows)


def offline_coverage(predictions: Path, p_col: float) -> pd.DataFrame:
    """The coverage of the (1 − p_col) region on the test windows of a run's
    ``predictions.npz``, over every step and per step, as :func:`coverage_split` rows."""
    p = np.load(predictions)
    inside = inside_region(p["gt"], p["pos_mean"], p["pos_cov"], p_col)  # [windows, T]
    rows = [("all", inside.size, inside.mean())]
    rows += [(f"{t + 1:02d}", len(inside), inside[:, t].mean()) for t in range(inside.shape[1])]
    table = pd.DataFrame(rows, columns=["group", "checks", "coverage"]).assign(split="offline")
    return table.assign(share=table["checks"] / inside.size)[
        ["split", "group", "checks", "share", "coverage"]
    ]


def split_study(
    data_dir: str,
    datasets,
    protocol: str,
    workers: int,
    record: Path | None,
    archs,
    max_scenarios: int | None,
) -> pd.DataFrame:
    from freeze_study import seed0_checkpoints

    planner, tables = PlannerConfig(), []
    for dataset in datasets:
        predictors = {"constant_velocity": (PredictorSpec(kind="constant_velocity"), 0.7)}
        if record is not None:
            found = seed0_checkpoints(record, dataset)
            predictors |= {a: predictor_spec("checkpoint", found[a], {}, None) for a in archs}
        for name, (spec, cut) in predictors.items():
            for label, options in SPLIT_METHODS:
                sim = SimConfig(protocol=protocol, **options)
                episodes = plan_all(
                    data_dir, dataset, spec, cut, planner, sim, workers, max_scenarios, True
                )
                split = coverage_split(check_table(episodes, dataset), sim.obs_len, planner.horizon)
                split.insert(0, "method", label)
                split.insert(0, "predictor", name)
                split.insert(0, "dataset", dataset)
                split.insert(3, "episodes", len(episodes))
                tables.append(split)
                print(split.round(3).to_string(index=False))
            if spec.kind == "checkpoint":  # the same checkpoint on the test windows, offline
                evaluated = Path(spec.checkpoint).parent / "eval"
                for label, folder in OFFLINE:
                    offline = offline_coverage(
                        evaluated / folder / "predictions.npz", planner.p_col
                    )
                    tables.append(
                        offline.assign(dataset=dataset, predictor=name, method=label, episodes=0)
                    )
    columns = ["dataset", "predictor", "method", "episodes", "split", "group", "checks"]
    return pd.concat(tables, ignore_index=True)[[*columns, "share", "coverage"]]


def cap_study(
    data_dir: str, datasets, protocol: str, workers: int, record: Path, archs, caps, levels
):
    """Per dataset, seed-0 NLL checkpoint of ``archs``, largest covariance scale of ``caps``
    (``planning.sim.online_scale_max``) and ``levels`` (``step`` or ``history``): per-horizon
    ACI with dataset memory, its loop coverage over all checks, full and padded histories (the
    padded share), SR / CR / TR and collisions per step; ``none`` in ``levels``: the same of
    the checkpoint without online calibration (no largest scale: NaN)."""
    from freeze_study import seed0_checkpoints

    planner, rows = PlannerConfig(), []
    runs = [(k, c) for k in levels for c in (caps if k != "none" else [np.nan])]
    for dataset in datasets:
        found = seed0_checkpoints(record, dataset)
        for arch, (level, cap) in ((a, run) for a in archs for run in runs):
            spec, cut = predictor_spec("checkpoint", found[arch], {}, None)
            options = dict(METHODS)[ACI_MEMORY] | {
                "online_by_history": level == "history",
                "online_scale_max": cap,
            }
            sim = SimConfig(protocol=protocol, **(options if level != "none" else {}))
            e = plan_all(data_dir, dataset, spec, cut, planner, sim, workers, checks=True)
            split = coverage_split(check_table(e, dataset), sim.obs_len, planner.horizon)
            cov = split.set_index(["split", "group"])
            rows.append(
                {"dataset": dataset, "predictor": arch, "levels": level, "scale_max": cap}
                | {
                    "coverage": cov.at[("all", "all"), "coverage"],
                    "full_history": cov.at[("history", "full"), "coverage"],
                    "padded": cov.at[("history", "padded"), "coverage"],
                    "padded_share": cov.at[("history", "padded"), "share"],
                }
                | outcome_rates(e)
            )
            print(pd.DataFrame(rows[-1:]).round(3).to_string(index=False, header=False))
    return pd.DataFrame(rows)


def cap_markdown(table: pd.DataFrame) -> str:
    """The docs table of :func:`cap_study`'s CSV."""
    head = (
        "| dataset | predictor | levels | largest scale | loop coverage | full history "
        "| padded (share) | SR | CR | TR |"
    )
    lines = [head, "|---|---|---|---:|---:|---:|---:|---:|---:|---:|"]
    for r in table.itertuples():
        lines.append(
            f"| {r.dataset.upper()} | {r.predictor} | {LEVELS[r.levels]} | "
            f"{'–' if np.isnan(r.scale_max) else f'{r.scale_max:g}'} | "
            f"{r.coverage:.3f} | "
            f"{r.full_history:.3f} | {r.padded:.3f} ({r.padded_share:.2f}) | {r.SR:.3f} | "
            f"{r.CR:.3f} | {r.TR:.3f} |"
        )
    return "\n".join(lines)


#: (column heading, split, group) of the docs table (:func:`split_markdown`)
SPLIT_COLUMNS = [
    ("all", "all", "all"),
    ("full history", "history", "full"),
    ("padded", "history", "padded"),
    ("τ = 1", "tau", "01"),
    ("τ = 12", "tau", "12"),
    ("< 2 m", "distance", "<2 m"),
    ("2–5 m", "distance", "2-5 m"),
    ("≥ 5 m", "distance", ">=5 m"),
    ("as test windows", "window", "test-window"),
    ("offline", "offline", "all"),
]


def split_markdown(table: pd.DataFrame) -> str:
    """The docs table of a :func:`split_study` table: per dataset, predictor and method the
    coverage of each :data:`SPLIT_COLUMNS` group (the padded share of checks in brackets;
    offline rows: the test windows)."""
    table = table.assign(
        group=table["group"].astype(str).str.zfill(2).where(table["split"] == "tau", table["group"])
    )
    head = ["dataset", "predictor", "method", *(name for name, _, _ in SPLIT_COLUMNS)]
    lines = ["| " + " | ".join(head) + " |", "|---|---|---|" + "---:|" * len(SPLIT_COLUMNS)]
    keys = ["dataset", "predictor", "method"]
    for (dataset, predictor, method), rows in table.groupby(keys, sort=False):
        cells = rows.set_index(["split", "group"])
        values = []
        for _, split, group in SPLIT_COLUMNS:
            if (split, group) not in cells.index:
                values.append("")
                continue
            value = f"{cells.loc[(split, group), 'coverage']:.3f}"
            if group == "padded":
                value += f" ({cells.loc[(split, group), 'share']:.2f})"
            values.append(value)
        lines.append("| " + " | ".join([dataset.upper(), predictor, method, *values]) + " |")
    return "\n".join(lines)


def online_markdown(table: pd.DataFrame) -> str:
    """The docs table of a :func:`study` table, one row per protocol, dataset and method."""
    head = "| protocol | dataset | method | loop coverage | SR | CR | TR | collisions per step |"
    lines = [head, "|---|---|---|---:|---:|---:|---:|---:|"]
    for r in table.itertuples():
        values = (r.loop_coverage, r.SR, r.CR, r.TR, r.collision_per_step)
        lines.append(
            f"| {r.protocol} | {r.dataset.upper()} | {r.method} | "
            + " | ".join(f"{v:.3f}" for v in values)
            + " |"
        )
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("datasets", nargs="*", default=["eth", "hotel"])
    parser.add_argument("--protocol", nargs="+", default=["paper"], help="one or both")
    parser.add_argument("--workers", type=int, default=os.cpu_count())
    parser.add_argument("--split", action="store_true", help="loop coverage split (docstring)")
    parser.add_argument("--checkpoints", type=Path, help="a results record, e.g. results/fidelity")
    parser.add_argument("--archs", nargs="+", default=["social_stgcnn"])
    parser.add_argument("--max-scenarios", type=int, help="the first few scenarios per dataset")
    parser.add_argument(
        "--caps", nargs="+", type=float, help="per-horizon ACI under these largest scales"
    )
    parser.add_argument("--levels", nargs="+", choices=list(LEVELS), default=["step"])
    parser.add_argument("--out", type=Path, help="write the table as CSV")
    parser.add_argument("--markdown", type=Path, help="print the docs table of this CSV")
    args = parser.parse_args()
    torch.set_num_threads(1)  # as the study plans: a checkpoint's answers depend on the count
    if args.markdown:
        table = pd.read_csv(args.markdown)
        if "scale_max" in table:
            print(cap_markdown(table))
        else:
            print(split_markdown(table) if "split" in table else online_markdown(table))
        return
    data_dir = os.environ.get("CALIBRATION_DATA")
    if not data_dir:
        raise SystemExit("set CALIBRATION_DATA to the ETH/UCY folder.")
    if args.caps or args.split:  # the checkpoints' studies: by largest scale, or split
        run, render, last = (
            (cap_study, cap_markdown, (args.caps, args.levels))
            if args.caps
            else (split_study, split_markdown, (args.max_scenarios,))
        )
        table = run(
            data_dir,
            args.datasets,
            args.protocol[0],
            args.workers,
            args.checkpoints,
            args.archs,
            *last,
        )
        print(render(table))
    else:
        table = study(data_dir, args.datasets, args.protocol, args.workers)
        print(online_markdown(table))
    if args.out:
        table.to_csv(args.out, index=False)
        print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
