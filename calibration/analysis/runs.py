"""The study's MLflow runs → one tidy row per usable run, plus the left-out runs by name.

A run counts when it is not a side evaluation (tag ``side_of``), its status is FINISHED, its
tag ``cell_complete`` is ``"true"``, it has the cell tags, its ``cell_key`` is the key of the
cell's default configuration (the report's profile and ``cell_overrides`` applied; see
:class:`DefaultCells`), and none of the report's metrics is NaN (except the planning
statistics that are undefined by construction: navigation time and path length without a
success, minimum intrusion distance without an intrusion; those print as gaps). Of several
such runs of one cell and seed the newest counts. A post-hoc recalibrated row (loss
``<loss>+<method>``, e.g. ``nll+scale``) is a side run whose only change is
``recalibration=<method>``, of the run that counts for its cell, complete and finished like
it. Every other run the query matched is returned in ``excluded`` with why: a run with other
hyperparameters as "not part of this table" with the keys that differ, a failed run with its
``failure`` tag (e.g. divergence).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from datetime import UTC, datetime
from functools import cache
from pathlib import Path

import pandas as pd

from calibration.analysis.provenance import Provenance
from calibration.core import registry
from calibration.core.tracking import RUN_TAGS, git_commit
from calibration.planning.config import LEGACY_FREEZE, PROTOCOLS, metric_prefix

#: planning metrics per protocol: ``plan/`` (paper, Table III) and ``plan_strict/``
PLAN_PREFIXES = tuple(metric_prefix(protocol) for protocol in PROTOCOLS)
#: the report's metrics: every ``test/`` key and the reported planning keys of each protocol
METRIC_KEYS = registry.keys("test") + tuple(
    f"{prefix}/{name}"
    for prefix in PLAN_PREFIXES
    for name in registry.names("plan", reported_only=True)
)
CELL_TAGS = ("arch", "loss", "dataset", "split", "seed")
TAGS = (
    *RUN_TAGS,
    "cell_complete",
    "predictions",
    *(f"{prefix}_dir" for prefix in PLAN_PREFIXES),
    "cell_key",
    "side_of",
    "differs",
    "recalibration",
    "failure",
    "eval_step",
    "best_step",
    "ckpt_best",
    "record_of",
    "cell_wall_s",
    "torch_threads",
)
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


def run_filter(profile: str) -> str:
    """The ``search_runs`` filter of a report (status and cell are checked afterwards)."""
    return f"tags.profile = '{profile}'"


def source_run(row) -> str:
    """The id of the run that made a row's numbers: the original run of one imported from a
    results record (tag ``record_of``), so a report reads the same from any store."""
    return _text(row.get("record_of")) or row["run_id"]


def cell_name(row) -> str:
    """``arch/loss/dataset/split seed s`` of a run row (``?`` for a missing tag)."""
    tag = {t: row.get(t) if isinstance(row.get(t), str) else "?" for t in CELL_TAGS}
    return f"{tag['arch']}/{tag['loss']}/{tag['dataset']}/{tag['split']} seed {tag['seed']}"


#: The parts of a study config that make its cell (see
#: :func:`~calibration.forecasting.fitting.cell_key`).
CELL_GROUPS = ("model", "loss", "data", "split", "windows", "profile", "seed", "space", "train")


@cache
def _study_config(arch: str, loss: str, split: str, overrides: tuple[str, ...]):
    """``configs/study.yaml`` for one architecture, loss and split (None if none composes)."""
    from omegaconf import OmegaConf

    from calibration.core.config import compose_config

    try:
        cfg = compose_config(
            "study", [f"model={arch}", f"loss={loss}", f"split={split}", *overrides]
        )
    except Exception:  # noqa: BLE001 - no such option: not a study cell
        return None
    return OmegaConf.create({k: cfg[k] for k in CELL_GROUPS})  # small: cheap to copy


class DefaultCells:
    """Cell tags → the cell key of that cell's default configuration and its identity options.

    The configuration is ``configs/study.yaml`` with the cell's model, loss, dataset, split and
    seed, the report's ``profile`` (as given, overrides included) and the Hydra ``overrides``
    the report applies to every cell; its training space is the loss's default (or an
    override's), so a run trained in another space is not a default cell. A cell that
    composes to no configuration (an unknown architecture or loss) has no default.
    """

    def __init__(self, profile: Mapping, overrides: Sequence[str] = ()) -> None:
        self.profile = dict(profile)
        self.overrides = tuple(overrides)
        self._keys: dict[tuple, str | None] = {}

    def _base(self, arch: str, loss: str, split: str):
        return _study_config(arch, loss, split, self.overrides)

    def config(self, row: Mapping):
        """The composed default configuration of the row's cell, or None."""
        tags = [row.get(t) for t in CELL_TAGS]
        if not all(isinstance(t, str) for t in tags) or not tags[4].lstrip("-").isdigit():
            return None
        arch, loss, dataset, split, seed = tags
        base = self._base(arch, loss, split)
        if base is None:
            return None
        cfg = base.copy()
        cfg.data.name, cfg.seed, cfg.profile = dataset, int(seed), self.profile
        return cfg

    def key(self, row: Mapping) -> str | None:
        from calibration.forecasting.fitting import cell_key

        tags = tuple(row.get(t) for t in CELL_TAGS)
        if tags not in self._keys:
            cfg = self.config(row)
            self._keys[tags] = cell_key(cfg) if cfg is not None else None
        return self._keys[tags]

    def differing(self, row: Mapping, params: Mapping[str, str]) -> list[str]:
        """``option=run value (default d)`` for each cell option whose logged value differs."""
        from calibration.core.config import flat

        cfg = self.config(row)
        if cfg is None or not params:
            return []
        from omegaconf import OmegaConf

        regime = cfg.loss.regime
        tree = OmegaConf.to_container(cfg, resolve=True)
        expected = flat(tree)
        out = []
        for key, value in expected.items():
            if key.startswith("model.train.") and not key.startswith(f"model.train.{regime}."):
                continue
            logged = params.get(key.replace(".", "/"))
            if logged is not None and logged != str(value)[:250]:
                out.append(f"{key}={logged} (default {value})")
        return out


def _record(run, rule: str | None = None) -> dict:
    """One MLflow run as a flat row; ``nan_metrics`` lists report metrics logged as NaN;
    ``other_rule`` the protocols it was planned under a freeze rule other than ``rule`` (the
    one in force; None: any), whose planning metrics and folder the row leaves out."""
    metrics, tags = run.data.metrics, run.data.tags
    row = {
        "params": dict(run.data.params),
        "run_id": run.info.run_id,
        "run_name": run.info.run_name,
        "status": run.info.status,
        "start_time": run.info.start_time,
        **{t: tags.get(t) for t in TAGS},
        **{k: metrics.get(k, math.nan) for k in METRIC_KEYS},
        "nan_metrics": tuple(
            k
            for k in METRIC_KEYS
            if k in metrics and math.isnan(metrics[k]) and not registry.metric(k).may_be_undefined
        ),
    }
    row["other_rule"] = _other_rule(row, tags, rule)
    return row


def _other_rule(row: dict, tags: Mapping[str, str], rule: str | None) -> tuple[str, ...]:
    """``<protocol> (<its rule>)`` of each protocol ``row`` was planned under a freeze rule
    other than ``rule``; that protocol's metrics and folder are blanked in ``row``, so the run
    reads as not planned there (a record planned again under ``rule`` fills them)."""
    other = []
    for protocol, prefix in zip(PROTOCOLS, PLAN_PREFIXES, strict=True):
        planned = tags.get(f"{prefix}_protocol") == protocol or tags.get(f"{prefix}_dir")
        used = tags.get(f"{prefix}_freeze", LEGACY_FREEZE)
        if rule is None or not planned or used == rule:
            continue
        other.append(f"{protocol} ({used})")
        row[f"{prefix}_dir"] = None
        row.update({k: math.nan for k in METRIC_KEYS if k.startswith(f"{prefix}/")})
    return tuple(other)


def _text(value) -> str | None:
    return value if isinstance(value, str) else None


#: What a post-hoc row's side run may change, in the order its loss label names them.
POSTHOC_KEYS = ("ensemble", "recalibration", "online")


def posthoc_suffix(row) -> str | None:
    """``<recalibration>[+<online>]`` of a post-hoc side run (its changes: a recalibration, an
    online calibration in the planner's loop, or both), ``ensemble`` for a cell's seeds as one
    ensemble (``ensemble=<seeds>``), else None."""
    differs = _text(row.get("differs"))
    if not _text(row.get("side_of")) or not differs:
        return None
    changes = dict(part.split("=", 1) for part in differs.split(", ") if "=" in part)
    if not changes or not set(changes) <= set(POSTHOC_KEYS):
        return None
    names = {**changes, "ensemble": "ensemble"}  # the label names the row, not its seeds
    return "+".join(names[k] for k in POSTHOC_KEYS if k in changes)


def _posthoc(row) -> bool:
    """Whether the row is a post-hoc side run (:func:`posthoc_suffix`)."""
    return posthoc_suffix(row) is not None


def _reasons(row, cells: DefaultCells, counted: frozenset[str] = frozenset()) -> list[str]:
    """Why the row does not count (empty: it does); ``counted``: the runs that count for
    their cells, whose recalibration side runs may."""
    if _text(row.get("side_of")) and not (_posthoc(row) and row["side_of"] in counted):
        return [f"side evaluation of run {row['side_of']} ({row.get('differs')})"]
    status = f"status {row['status']}"
    if row["status"] != "FINISHED" and _text(row.get("failure")):
        status += f" ({row['failure']})"
    reasons = [status] * (row["status"] != "FINISHED")
    missing = [t for t in CELL_TAGS if not isinstance(row.get(t), str)]
    reasons += [f"missing tag(s) {', '.join(missing)}"] * bool(missing)
    if not missing and not _text(row.get("side_of")):
        expected = cells.key(row)
        if expected is None:
            reasons.append("not part of this table: not a cell of the study's configs")
        elif row.get("cell_key") != expected:
            differing = cells.differing(row, row.get("params") or {})
            what = "; ".join(differing) or (
                f"cell_key {_text(row.get('cell_key')) or 'missing'}, default {expected}"
            )
            reasons.append(f"not part of this table: {what}")
    steps = (_text(row.get("eval_step")), _text(row.get("best_step")))
    if all(steps) and steps[0] != steps[1]:
        reasons.append(
            f"test/* scored the checkpoint of step {steps[0]}, but best.ckpt is now step "
            f"{steps[1]} (training resumed after evaluation); re-run the cell"
        )
    if row.get("cell_complete") != "true":
        reasons.append("cell not complete (tag cell_complete is not 'true')")
    if row["nan_metrics"]:
        reasons.append(f"NaN metric(s) {', '.join(row['nan_metrics'])}")
    return reasons


def select_runs(records: pd.DataFrame, cells: DefaultCells) -> tuple[pd.DataFrame, pd.DataFrame]:
    """Split run rows (as :func:`_record` makes them) into (usable, excluded): only runs of
    each cell's default configuration (``cells``) are usable."""
    # newest first; runs started in the same millisecond (a sweep's post-hoc runs) by name, so
    # the rows, and every statistic over them, come out in one order whatever MLflow returns
    records = records.sort_values(["start_time", "run_name"], ascending=[False, True])
    reasons = {i: _reasons(row, cells) for i, row in records.iterrows()}
    counted = _newest(records, reasons, [i for i in records.index if not _posthoc(records.loc[i])])
    posthoc = [i for i in records.index if _posthoc(records.loc[i])]
    for i in posthoc:
        reasons[i] = _reasons(records.loc[i], cells, frozenset(counted))
        records.at[i, "loss"] = f"{records.at[i, 'loss']}+{posthoc_suffix(records.loc[i])}"
    _newest(records, reasons, posthoc)
    bad = [i for i in records.index if reasons[i]]
    # reasons name runs by their original ids (those of a results record's runs), as tables do
    origin = {
        row["run_id"]: row["record_of"]
        for _, row in records.iterrows()
        if isinstance(row.get("record_of"), str)
    }
    for i in bad:
        reasons[i] = [_original_ids(reason, origin) for reason in reasons[i]]
    excluded = pd.DataFrame(
        [
            {
                "run_id": source_run(records.loc[i]),
                "run_name": records.at[i, "run_name"],
                "cell": cell_name(records.loc[i]),
                "status": records.at[i, "status"],
                "reason": "; ".join(reasons[i]),
            }
            for i in bad
        ],
        columns=EXCLUDED_COLUMNS,
    )
    usable = records.drop(index=bad).drop(columns=["nan_metrics", "params"])
    usable = usable.reset_index(drop=True)
    return usable, excluded


def _original_ids(text: str, origin: Mapping[str, str]) -> str:
    """``text`` with every run id of ``origin`` replaced by the original it names."""
    for new, old in origin.items():
        text = text.replace(new, old)
    return text


def _newest(records: pd.DataFrame, reasons: dict, rows: list) -> list[str]:
    """The run ids of ``rows`` that count: of several usable ones of one cell and seed the
    first (newest); the others get a ``superseded`` reason."""
    newest: dict[tuple, str] = {}
    for i in rows:
        if reasons[i]:
            continue
        key = tuple(records.at[i, t] for t in CELL_TAGS)
        if key in newest:
            reasons[i] = [f"superseded by newer run {newest[key]} of the same cell and seed"]
        else:
            newest[key] = records.at[i, "run_id"]
    return list(newest.values())


def _search(client, experiment_id: str, query: str) -> list:
    runs, token = [], None
    while True:
        page = client.search_runs([experiment_id], query, max_results=1000, page_token=token)
        runs += list(page)
        token = page.token
        if not token:
            return runs


def load_runs(
    tracking_uri: str,
    experiment: str,
    profile: str | Mapping,
    cell_overrides: Sequence[str] = (),
    rule: str | None = None,
) -> RunSet:
    """Every run of ``experiment`` tagged ``profile``, checked (see module).

    ``profile``: the profile config (its ``name`` is the tag; the whole of it enters the
    default cell keys), or the name of one in ``configs/profile/``. ``rule``: the freeze rule
    in force (``planning.config.freeze_label``); a run planned under another reads as not
    planned under that protocol (None: planning read whatever its rule)."""
    if not isinstance(profile, Mapping):
        from calibration.core.config import CONFIG_DIR, compose_config

        known = (CONFIG_DIR / "profile" / f"{profile}.yaml").is_file()
        profile = (
            dict(compose_config("report", [f"profile={profile}"]).profile)
            if known
            else {"name": profile}
        )
    cells = DefaultCells(profile, cell_overrides)
    profile = profile["name"]
    query = run_filter(profile)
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
    found_runs = _search(client, found.experiment_id, query) if found else []
    records = [_record(run, rule) for run in found_runs]
    if not records:
        raise NoRunsError(
            f"no runs in MLflow experiment '{experiment}' at {tracking_uri} match "
            f'"{query}"; {make} (or choose profile=, paths.mlflow_experiment=).'
        )
    runs, excluded = select_runs(pd.DataFrame(records), cells)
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
        planning_rule=rule or "",
        other_rule=int(runs["other_rule"].map(len).sum()),
    )
    return RunSet(runs, excluded, provenance)
