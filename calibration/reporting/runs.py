"""The study's MLflow runs → one tidy row per usable run, plus the left-out runs by name.

A run counts when its status is FINISHED, its tag ``cell_complete`` is ``"true"``, it has the
cell tags and none of the report's metrics is NaN (except the planning statistics that are
undefined by construction: navigation time and path length without a success, minimum
intrusion distance without an intrusion; those print as gaps). Of several such runs of one
cell and seed the newest counts. Every other run the query matched is returned in
``excluded`` with why.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path

import pandas as pd

from calibration import registry
from calibration.reporting.provenance import Provenance
from calibration.tracking import RUN_TAGS, git_commit

TEST_METRICS = registry.names("test")
PLAN_METRICS = registry.names("plan", reported_only=True)
#: planning metrics per protocol: ``plan/`` (paper, Table III) and ``plan_strict/``
PLAN_PREFIXES = ("plan", "plan_strict")
METRIC_KEYS = tuple(f"test/{m}" for m in TEST_METRICS) + tuple(
    f"{prefix}/{m}" for prefix in PLAN_PREFIXES for m in PLAN_METRICS
)
CELL_TAGS = ("arch", "loss", "dataset", "split", "seed")
TAGS = (*RUN_TAGS, "cell_complete", "predictions", *(f"{prefix}_dir" for prefix in PLAN_PREFIXES))
EXCLUDED_COLUMNS = ["run_id", "run_name", "cell", "status", "reason"]


class NoRunsError(ValueError):
    """The query matched no run at all."""


@dataclass(frozen=True)
class RunSet:
    """``runs``: one row per usable run (run_id, run_name, status, start_time, the tags in
    ``TAGS``, one column per key of ``METRIC_KEYS``); ``excluded``: ``EXCLUDED_COLUMNS``."""

    runs: pd.DataFrame
    excluded: pd.DataFrame
    provenance: Provenance


def run_filter(profile: str, space: str) -> str:
    """The ``search_runs`` filter of a report (status is checked afterwards, by name)."""
    return f"tags.profile = '{profile}' AND tags.space = '{space}'"


def cell_name(row) -> str:
    """``arch/loss/dataset/split seed s`` of a run row (``?`` for a missing tag)."""
    tag = {t: row.get(t) if isinstance(row.get(t), str) else "?" for t in CELL_TAGS}
    return f"{tag['arch']}/{tag['loss']}/{tag['dataset']}/{tag['split']} seed {tag['seed']}"


#: Planning statistics that are NaN by definition when no episode qualifies.
MAY_BE_UNDEFINED = frozenset(
    f"{prefix}/{m.name}"
    for prefix in PLAN_PREFIXES
    for m in registry.METRICS
    if m.group == "plan" and m.may_be_undefined
)


def _record(run) -> dict:
    """One MLflow run as a flat row; ``nan_metrics`` lists report metrics logged as NaN."""
    metrics, tags = run.data.metrics, run.data.tags
    return {
        "run_id": run.info.run_id,
        "run_name": run.info.run_name,
        "status": run.info.status,
        "start_time": run.info.start_time,
        **{t: tags.get(t) for t in TAGS},
        **{k: metrics.get(k, math.nan) for k in METRIC_KEYS},
        "nan_metrics": tuple(
            k
            for k in METRIC_KEYS
            if k in metrics and math.isnan(metrics[k]) and k not in MAY_BE_UNDEFINED
        ),
    }


def _reasons(row) -> list[str]:
    reasons = [f"status {row['status']}"] * (row["status"] != "FINISHED")
    missing = [t for t in CELL_TAGS if not isinstance(row.get(t), str)]
    reasons += [f"missing tag(s) {', '.join(missing)}"] * bool(missing)
    if row.get("cell_complete") != "true":
        reasons.append("cell not complete (tag cell_complete is not 'true')")
    if row["nan_metrics"]:
        reasons.append(f"NaN metric(s) {', '.join(row['nan_metrics'])}")
    return reasons


def select_runs(records: pd.DataFrame) -> tuple[pd.DataFrame, pd.DataFrame]:
    """Split run rows (as :func:`_record` makes them) into (usable, excluded)."""
    records = records.sort_values("start_time", ascending=False, kind="stable")
    reasons = {i: _reasons(row) for i, row in records.iterrows()}
    newest: dict[tuple, str] = {}
    for i, row in records.iterrows():
        if reasons[i]:
            continue
        key = tuple(row[t] for t in CELL_TAGS)
        if key in newest:
            reasons[i] = [f"superseded by newer run {newest[key]} of the same cell and seed"]
        else:
            newest[key] = row["run_id"]
    bad = [i for i in records.index if reasons[i]]
    excluded = pd.DataFrame(
        [
            {
                "run_id": records.at[i, "run_id"],
                "run_name": records.at[i, "run_name"],
                "cell": cell_name(records.loc[i]),
                "status": records.at[i, "status"],
                "reason": "; ".join(reasons[i]),
            }
            for i in bad
        ],
        columns=EXCLUDED_COLUMNS,
    )
    usable = records.drop(index=bad).drop(columns="nan_metrics").reset_index(drop=True)
    return usable, excluded


def _search(client, experiment_id: str, query: str) -> list:
    runs, token = [], None
    while True:
        page = client.search_runs([experiment_id], query, max_results=1000, page_token=token)
        runs += list(page)
        token = page.token
        if not token:
            return runs


def load_runs(tracking_uri: str, experiment: str, profile: str, space: str) -> RunSet:
    """Every run of ``experiment`` with tags ``profile`` and ``space``, checked (see module)."""
    query = run_filter(profile, space)
    make = "make them with `make reproduce`"
    store = tracking_uri.removeprefix("sqlite:///")
    if tracking_uri.startswith("sqlite:///") and not Path(store).expanduser().is_file():
        raise NoRunsError(
            f"no MLflow store at {store}; {make} (or point paths.tracking_uri / "
            "MLFLOW_TRACKING_URI at the study's store)."
        )
    from mlflow.tracking import MlflowClient

    client = MlflowClient(tracking_uri=tracking_uri)
    found = client.get_experiment_by_name(experiment)
    records = [_record(run) for run in _search(client, found.experiment_id, query)] if found else []
    if not records:
        raise NoRunsError(
            f"no runs in MLflow experiment '{experiment}' at {tracking_uri} match "
            f'"{query}"; {make} (or choose profile=, space=, paths.mlflow_experiment=).'
        )
    runs, excluded = select_runs(pd.DataFrame(records))
    commits = tuple(sorted({c for c in runs["git_commit"] if isinstance(c, str)}))
    provenance = Provenance(
        tracking_uri=tracking_uri,
        experiment=experiment,
        query=query,
        matched=len(records),
        used=len(runs),
        git_commit=git_commit(),
        run_commits=commits,
        created=datetime.now(UTC).isoformat(timespec="seconds"),
    )
    return RunSet(runs, excluded, provenance)
