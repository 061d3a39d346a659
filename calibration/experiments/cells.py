"""One study cell (``python -m calibration.study``): train, evaluate, plan and the post-hoc rows
of one architecture × loss × dataset × split × space × seed × profile, resumed where a previous
attempt stopped, then written to the results record.

A cell is identified by :func:`calibration.forecasting.fitting.cell_key`; its MLflow run carries
the key as tag ``cell_key``. Re-running a sweep

- skips a cell whose run is FINISHED and tagged ``cell_complete`` (and planned under each of
  ``study.protocols``, if asked);
- resumes an interrupted training from its ``last.ckpt`` in the same run;
- evaluates / plans a trained cell that lacks test / planning metrics (per protocol);
- never reuses a run that failed before writing any checkpoint (a new run is started);
- refuses a cell whose run diverged (the same settings would diverge again).
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

from hydra.experimental.callback import Callback
from omegaconf import DictConfig, OmegaConf, open_dict

from calibration.core.config import compose_config, refuse, training_errors
from calibration.core.console import say
from calibration.core.tracking import prepare_experiment, prepare_tracking_uri
from calibration.forecasting.fitting import cell_key
from calibration.planning.config import metric_prefix, online_row


class PrepareTrackingStore(Callback):
    """Hydra callback: before any job starts, check the launcher and the tracking store
    (one line and exit code 1 when SLURM's ``sbatch`` is missing or a tracking server does not
    answer), then create / migrate the MLflow store and the experiment once (each job would
    also do it under the store's lock)."""

    def on_multirun_start(self, config: DictConfig, **kwargs) -> None:
        launcher = str(OmegaConf.select(config, "hydra.launcher._target_", default=""))
        partition = OmegaConf.select(config, "hydra.launcher.partition", default=None)
        problem = launcher_problem(launcher, partition) or tracking_problem(
            str(config.paths.tracking_uri)
        )
        if problem:
            print(f"error: {problem}", file=sys.stderr)
            sys.exit(1)
        prepare_experiment(config.paths.tracking_uri, config.paths.mlflow_experiment)

    def on_run_start(self, config: DictConfig, **kwargs) -> None:
        self.on_multirun_start(config)


def launcher_problem(target: str, partition: str | None = None) -> str | None:
    """Why the sweep's launcher cannot submit (None: it can): SLURM without ``sbatch``, or a
    partition SLURM does not know."""
    import shutil
    import subprocess

    if not target.endswith("SlurmLauncher"):
        return None
    if shutil.which("sbatch") is None:
        return (
            "hydra/launcher=slurm submits with sbatch, which is not on the PATH; run on a SLURM "
            "login node, or drop hydra/launcher=slurm to run on this machine's cores."
        )
    if partition:
        known = subprocess.run(["sinfo", "-h", "-o", "%R"], capture_output=True, text=True)
        names = set(known.stdout.split())
        if known.returncode == 0 and partition not in names:
            return (
                f"hydra.launcher.partition={partition}: SLURM has no such partition (it has "
                f"{', '.join(sorted(names)) or 'none'})."
            )
    return None


def tracking_problem(uri: str, timeout_s: float = 5.0) -> str | None:
    """Why the tracking server ``uri`` cannot be used (None: it answers, or is no server)."""
    import urllib.error
    import urllib.request

    if not uri.startswith(("http://", "https://")):
        return None
    try:
        with urllib.request.urlopen(f"{uri.rstrip('/')}/health", timeout=timeout_s):
            return None
    except (urllib.error.URLError, OSError) as err:
        reason = getattr(err, "reason", err)
        return (
            f"the MLflow tracking server {uri} does not answer ({reason}); start it "
            "(`mlflow server --host ... --port ...`) or point MLFLOW_TRACKING_URI elsewhere."
        )


def latest_cell_run(client, experiment: str, key: str):
    """The most recent MLflow run of the cell ``key``, or None."""
    exp = client.get_experiment_by_name(experiment)
    if exp is None:
        return None
    runs = client.search_runs(
        [exp.experiment_id],
        filter_string=f"tags.cell_key = '{key}'",
        order_by=["attributes.start_time DESC"],
        max_results=1,
    )
    return runs[0] if runs else None


def readable(path: str | Path) -> bool:
    """Whether ``path`` is a checkpoint torch can read (not missing, truncated or corrupted)."""
    import torch

    try:
        torch.load(path, map_location="cpu", weights_only=True)
    except Exception:  # noqa: BLE001 - any unreadable file counts the same
        return False
    return True


def resumable_checkpoint(run) -> str | None:
    """``last.ckpt`` of an unfinished run, when it exists and is readable."""
    last = Path(run.data.tags.get("ckpt_dir", "")) / "last.ckpt"
    return str(last) if run.data.tags.get("ckpt_dir") and readable(last) else None


def evaluation_config(cfg: DictConfig, ckpt: str, overrides: list[str] = ()) -> DictConfig:
    """The composed ``evaluate`` config of ``ckpt`` (its own evaluation, or a side evaluation's
    ``overrides``) with this job's paths and batch size."""
    evaluation = compose_config("evaluate", [f"batch_size={cfg.study.eval_batch_size}", *overrides])
    evaluation.ckpt = ckpt
    evaluation.paths = OmegaConf.to_container(cfg.paths, resolve=True)
    return evaluation


def stale(run) -> bool:
    """Whether the run's ``test/*`` scored another checkpoint than its current best (its
    training was resumed after the evaluation)."""
    tags = run.data.tags
    return "eval_step" in tags and "best_step" in tags and tags["eval_step"] != tags["best_step"]


def diverged(run) -> bool:
    """Whether ``run``'s training diverged (tag ``failure``): the same settings would again."""
    return run.data.tags.get("failure", "").startswith("diverged")


def planned(run, protocol: str, cfg: DictConfig) -> bool:
    """Whether ``run`` was planned under ``protocol`` (the tag is written last) and under the
    freeze rule of ``cfg.planning`` (a run planned under another is planned again, never
    trained again; one from before the tag was planned under ``LEGACY_FREEZE``)."""
    from calibration.planning.config import LEGACY_FREEZE, rule_in_force

    tags, prefix = run.data.tags, metric_prefix(protocol)
    rule = rule_in_force(cfg.planning)
    return tags.get(f"{prefix}_protocol") == protocol and (
        tags.get(f"{prefix}_freeze", LEGACY_FREEZE) == rule
    )


def cell_protocols(cfg: DictConfig) -> list[str]:
    """The protocols the cell's own row is planned under (none with ``study.plan=false``)."""
    return row_protocols(cfg, cfg.loss.name) if cfg.study.plan else []


def finished(cfg: DictConfig, run) -> bool:
    """Whether ``run`` completed the cell itself: FINISHED, tagged ``cell_complete``, scored on
    its current best checkpoint and planned under each of :func:`cell_protocols`."""
    return (
        run.info.status == "FINISHED"
        and run.data.tags.get("cell_complete") == "true"
        and not stale(run)
        and all(planned(run, p, cfg) for p in cell_protocols(cfg))
    )


def cell_state(cfg: DictConfig) -> str:
    """``"done"`` when the cell has nothing left to do (its latest run :func:`finished`, every
    post-hoc row complete, its results record written), ``"diverged"`` when its latest run
    diverged (never trained again), else ``"open"``: a study starts a job only for an open
    cell."""
    import mlflow

    from calibration.experiments.record import RECORD, record_name, results_dir

    uri = prepare_tracking_uri(cfg.paths.tracking_uri)
    client = mlflow.MlflowClient(tracking_uri=uri)
    run = latest_cell_run(client, cfg.paths.mlflow_experiment, cell_key(cfg))
    if run is None:
        return "open"
    if diverged(run):
        return "diverged"
    done = (
        finished(cfg, run)
        and not pending_rows(cfg, run.data.tags["ckpt_best"])
        and (results_dir(cfg, cfg.profile.name) / record_name(run) / RECORD).is_file()
    )
    return "done" if done else "open"


def run_cell(cfg: DictConfig) -> str:
    """Bring one cell to completion; returns its MLflow run id."""
    import mlflow

    from calibration.experiments.record import overrides_of
    from calibration.forecasting.fitting import train
    from calibration.forecasting.scorecard import evaluate

    refuse(training_errors(cfg))
    started = time.monotonic()
    key = cell_key(cfg)
    uri = prepare_tracking_uri(cfg.paths.tracking_uri)
    client = mlflow.MlflowClient(tracking_uri=uri)
    run = latest_cell_run(client, cfg.paths.mlflow_experiment, key)
    cell = f"{cfg.model.name}/{cfg.loss.name}/{cfg.data.name}/{cfg.split.name}/seed {cfg.seed}"

    if run is not None and finished(cfg, run):
        say(f"skip {cell}: finished in run {run.info.run_id}")
        added = posthoc_rows(cfg, run.data.tags["ckpt_best"])
        if added:  # rows added to a finished cell count in its wall time too
            add_cell_usage(client, run.info.run_id, started)
        write_record(cfg, uri, client.get_run(run.info.run_id), only_if_missing=not added)
        return run.info.run_id
    if run is not None and diverged(run):
        raise ValueError(
            f"run {run.info.run_id} {run.data.tags['failure']}; the same settings would "
            "diverge again: change them (a new cell) or delete that run."
        )
    best = run.data.tags.get("ckpt_best") if run is not None else None
    if best and not readable(best):
        say(
            f"cell {cell}: checkpoint {best} of run {run.info.run_id} is missing or corrupted; "
            "that run is marked incomplete and the cell is trained again in a new run"
        )
        client.set_tag(run.info.run_id, "cell_error", f"unreadable checkpoint {best}")
        client.set_tag(run.info.run_id, "cell_complete", "false")
        run = None
    if run is None or "ckpt_best" not in run.data.tags:
        resume = resumable_checkpoint(run) if run is not None else None
        train_cfg = cfg.copy()
        OmegaConf.update(train_cfg, "ckpt_path", resume)
        say(f"{'resume' if resume else 'train'} {cell}")
        identity = {"cell_key": key, "cell_overrides": json.dumps(overrides_of(cfg))}
        trained = train(train_cfg, extra_tags=identity)
        run_id = trained["run_id"]
        if uri.startswith(("http://", "https://")):  # the nodes' disks are not the client's
            client.log_artifact(run_id, trained["ckpt_best"], "checkpoints")
        run = client.get_run(run_id)
    else:
        say(f"finish {cell}: evaluate / plan run {run.info.run_id}")
    run_id, tags = run.info.run_id, run.data.tags
    rescore = stale(run)  # trained on after its evaluation: score and plan best.ckpt again
    if "test/mean_abs_desv" not in run.data.metrics or rescore:
        evaluate(evaluation_config(cfg, tags["ckpt_best"]))
    current = client.get_run(run_id)
    for protocol in cell_protocols(cfg):
        if rescore or not planned(current, protocol, cfg):
            from calibration.planning.closed_loop import plan_checkpoint

            plan_checkpoint(cfg, tags["ckpt_best"], cfg.data.name, protocol)
    client.set_tag(run_id, "cell_complete", "true")
    client.update_run(run_id, status="FINISHED")
    posthoc_rows(cfg, tags["ckpt_best"])
    if cfg.study.readings:
        side_readings(cfg, uri, run_id)
    add_cell_usage(client, run_id, started)
    write_record(cfg, uri, client.get_run(run_id))
    return run_id


def add_cell_usage(client, run_id: str, started: float) -> None:
    """Add the seconds since ``started`` (``time.monotonic``) to the run's tag ``cell_wall_s``
    (its earlier tries and rows summed), and keep in its tag ``peak_rss_mib`` the largest of
    its earlier tries' and this job's :func:`peak_rss_mib`."""
    tags = client.get_run(run_id).data.tags
    spent = float(tags.get("cell_wall_s", 0))
    client.set_tag(run_id, "cell_wall_s", f"{spent + time.monotonic() - started:.1f}")
    peak = max(float(tags.get("peak_rss_mib", 0)), peak_rss_mib())
    client.set_tag(run_id, "peak_rss_mib", f"{peak:.0f}")


def peak_rss_mib() -> float:
    """This job's peak resident memory so far [MiB]: this process's, or its largest finished
    child process's (planning workers), whichever is larger; the process's peak since it
    started, so a process that ran several cells states the largest."""
    import resource

    children = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    return max(own_peak_mib(), children / (1024**2 if sys.platform == "darwin" else 1024))


def own_peak_mib() -> float:
    """This process's peak resident memory [MiB]: ``VmHWM`` of ``/proc/self/status`` where
    there is one. ``ru_maxrss`` (the fallback: bytes on macOS, else KiB) also counts the
    resident memory of the process it was forked from before its ``exec``, e.g. the launcher's
    of a study job."""
    import resource

    status = Path("/proc/self/status")
    if status.is_file():
        for line in status.read_text().splitlines():
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return peak / (1024**2 if sys.platform == "darwin" else 1024)


def side_readings(cfg: DictConfig, uri: str, run_id: str) -> None:
    """The readings' side evaluations of the cell (its ``last.ckpt``, dropout at scoring), as
    ``python -m calibration.readings`` runs them after a study: here, while ``last.ckpt`` is
    still on this machine (the results record does not carry it)."""
    from calibration.analysis.choices import pending_side_evaluations
    from calibration.forecasting.scorecard import evaluate

    for _, overrides in pending_side_evaluations(uri, run_id, cfg.loss.name, cfg.split.name):
        say(f"side evaluation {' '.join(overrides)}")
        ckpt = overrides[0].removeprefix("ckpt=")  # the side evaluation's checkpoint comes first
        evaluate(evaluation_config(cfg, ckpt, overrides[1:]))


def write_record(cfg: DictConfig, uri: str, run, only_if_missing: bool = False) -> None:
    """Write the cell's results record (``calibration.experiments.record``) under
    ``paths.results_dir/<profile>``; ``only_if_missing``: only when it has none yet."""
    from calibration.experiments.record import RECORD, export_cell, record_name, results_dir

    out = results_dir(cfg, cfg.profile.name)
    if "cell_key" not in run.data.tags or "side_of" in run.data.tags:
        return
    if only_if_missing and (out / record_name(run) / RECORD).is_file():
        return
    folder = export_cell(uri, run.info.run_id, out)
    say(f"record {folder}")


def row_protocols(cfg: DictConfig, row: str) -> list[str]:
    """The protocols a table row (a loss, or ``<loss>+<recalibration or online>``) is planned
    under: ``study.protocols`` for the rows of the tables with both (Table III, ``tp_online``),
    ``study.beyond_protocols`` for the rest (only the paper-protocol ``tp_recal`` reads them)."""
    from calibration.analysis.tables import BOTH_PROTOCOL_ROWS

    return list(cfg.study.protocols if row in BOTH_PROTOCOL_ROWS else cfg.study.beyond_protocols)


def configured_rows(cfg: DictConfig) -> list[tuple[str, str]]:
    """The cell's post-hoc rows as ``(kind, method)``: each of ``study.recalibrations`` (cells
    whose loss is in ``study.recalibrate_losses``), each of ``study.online`` (planned cells of
    ``study.online_losses``) and the ensemble of ``study.ensemble``'s seeds (planned cells, the
    lowest finished seed's: :func:`ensemble_members`; method: its seeds)."""
    loss = cfg.loss.name
    rows = [("recalibration", m) for m in cfg.study.recalibrations] * (
        loss in cfg.study.recalibrate_losses
    )
    rows += [("online", m) for m in cfg.study.online] * (
        cfg.study.plan and loss in cfg.study.online_losses
    )
    members = ensemble_members(cfg) if cfg.study.plan else []
    if members and members[0][0] == int(cfg.seed):
        rows.append(("ensemble", ",".join(str(seed) for seed, _ in members)))
    return rows


def row_name(cfg: DictConfig, kind: str, method: str) -> str:
    """The table row of a post-hoc row: ``<loss>+<method>``, ``<loss>+ensemble``."""
    return f"{cfg.loss.name}+{method if kind != 'ensemble' else kind}"


def remaining_work(cfg: DictConfig) -> list[str]:
    """What the cell still does, as items: ``train`` (no trained run yet) and one
    ``<row>/<protocol>`` per planning left (its own row's protocols not yet planned under the
    freeze rule, and every protocol of each post-hoc row not complete: :func:`pending_rows`;
    every configured row for a cell not trained yet)."""
    import mlflow

    client = mlflow.MlflowClient(tracking_uri=prepare_tracking_uri(cfg.paths.tracking_uri))
    run = latest_cell_run(client, cfg.paths.mlflow_experiment, cell_key(cfg))
    ckpt = run.data.tags.get("ckpt_best") if run is not None else None
    items = [] if ckpt else ["train"]
    own = [p for p in cell_protocols(cfg) if not (ckpt and planned(run, p, cfg))]
    items += [f"{cfg.loss.name}/{p}" for p in own]
    rows = [row[:2] for row in pending_rows(cfg, ckpt)] if ckpt else configured_rows(cfg)
    for kind, method in rows if cfg.study.plan else ():
        row = row_name(cfg, kind, method)
        items += [f"{row}/{p}" for p in row_protocols(cfg, row)]
    return items


def pending_rows(cfg: DictConfig, ckpt: str) -> list[tuple[str, str, dict, str | None]]:
    """The cell's post-hoc rows (:func:`configured_rows`) not yet complete, as ``(kind, method,
    differs, side)``: those whose side run of ``ckpt``'s run (``tracking.side_run``, which
    planning joins; ``side``, its id or None) is not tagged ``cell_complete``, or was planned
    under another freeze rule (:func:`planned`)."""
    import mlflow

    from calibration.core.tracking import find_side_run
    from calibration.forecasting.forecaster import read_tracking
    from calibration.forecasting.posthoc import recalibration_differs

    rows = configured_rows(cfg)
    if not rows:
        return []
    tracking = read_tracking(ckpt)
    uri = prepare_tracking_uri(tracking.get("tracking_uri") or cfg.paths.tracking_uri)
    client = mlflow.MlflowClient(tracking_uri=uri)
    pending = []
    for kind, method in rows:
        if kind == "recalibration":
            scoring = evaluation_config(cfg, ckpt)
            scoring.recalibration = method
            differs = recalibration_differs(scoring)
        else:
            differs = {kind: method}
        side = find_side_run(uri, tracking["run_id"], differs)
        protocols = row_protocols(cfg, row_name(cfg, kind, method)) if cfg.study.plan else []
        done = side is not None and client.get_run(side).data.tags.get("cell_complete") == "true"
        if not (done and all(planned(client.get_run(side), p, cfg) for p in protocols)):
            pending.append((kind, method, differs, side))
    return pending


def posthoc_rows(cfg: DictConfig, ckpt: str) -> bool:
    """Complete the cell's :func:`pending_rows`, each in one side run of the cell's run, tagged
    ``cell_complete``: a recalibration scored and planned (``study.plan``), an online method
    (``planning.sim.calibration``) planned, the ensemble scored and planned
    (:func:`ensemble_row`), under its protocols (:func:`row_protocols`). Returns whether it
    added a row."""
    import mlflow

    from calibration.core.tracking import find_side_run
    from calibration.forecasting.forecaster import read_tracking
    from calibration.forecasting.scorecard import evaluate
    from calibration.planning.closed_loop import plan_checkpoint

    pending = pending_rows(cfg, ckpt)
    if not pending:
        return False
    tracking = read_tracking(ckpt)
    uri = prepare_tracking_uri(tracking.get("tracking_uri") or cfg.paths.tracking_uri)
    client = mlflow.MlflowClient(tracking_uri=uri)
    for kind, method, differs, side in pending:
        if kind == "ensemble":
            say(f"ensemble of seeds {method} of {ckpt}")
            side = ensemble_row(cfg, uri, tracking["run_id"], differs)
            client.set_tag(side, "cell_complete", "true")
            continue
        plan_cfg, eval_cfg = cfg.copy(), evaluation_config(cfg, ckpt)
        if kind == "recalibration":
            eval_cfg.recalibration = method
            with open_dict(plan_cfg):
                plan_cfg.recalibration = method
        else:
            for key, value in online_row(method).items():
                OmegaConf.update(plan_cfg, f"planning.sim.{key}", value)
        say(f"{kind} {method} of {ckpt}")
        scored = side is not None and "test/mean_abs_desv" in client.get_run(side).data.metrics
        if kind == "recalibration" and not scored:
            evaluate(eval_cfg)
        for protocol in row_protocols(cfg, row_name(cfg, kind, method)) if cfg.study.plan else ():
            plan_checkpoint(plan_cfg, ckpt, cfg.data.name, protocol)
        side = side or find_side_run(uri, tracking["run_id"], differs)  # made by the row itself
        client.set_tag(side, "cell_complete", "true")
    return True


def ensemble_members(cfg: DictConfig) -> list[tuple[int, object]]:
    """``[(seed, finished run)]`` of this cell at each seed of ``study.ensemble``, lowest
    first, diverged seeds left out (a deep ensemble of the seeds that trained); empty while a
    seed is still open (not trained, or not finished), or when fewer than two remain."""
    import mlflow

    seeds = sorted({int(seed) for seed in cfg.study.ensemble or ()})
    if int(cfg.seed) not in seeds:
        return []
    client = mlflow.MlflowClient(tracking_uri=prepare_tracking_uri(cfg.paths.tracking_uri))
    members = []
    for seed in seeds:
        member = cfg.copy()
        OmegaConf.update(member, "seed", seed)
        run = latest_cell_run(client, cfg.paths.mlflow_experiment, cell_key(member))
        if run is not None and diverged(run):
            continue
        if run is None or not finished(member, run):
            return []
        members.append((seed, run))
    return members if len(members) >= 2 else []


def ensemble_row(cfg: DictConfig, uri: str, run_id: str, differs: dict) -> str:
    """The ensemble row of the cell's run ``run_id`` (the lowest seed of
    :func:`ensemble_members`) in its side run ``differs``: the members' test predictions
    moment-matched (:func:`calibration.analysis.ensemble.ensemble_predictions`, written as the side
    run's ``predictions.npz``) and scored (``test/*``), the members' cell keys and run ids kept
    (tags ``ensemble_cells``, ``ensemble_runs``), then the ensemble planned under each of its
    protocols not yet planned; returns the side run."""
    import mlflow
    import numpy as np

    from calibration.analysis.ensemble import ensemble_predictions, prediction_metrics
    from calibration.core import registry
    from calibration.core.tracking import joined_side_run, log_to_run
    from calibration.forecasting.scorecard import side_folder
    from calibration.planning.closed_loop import plan_ensemble

    runs = [run for _, run in ensemble_members(cfg)]
    if not runs or runs[0].info.run_id != run_id:
        raise ValueError(f"run {run_id} is not the first of its cell's ensemble members")
    ckpts = [r.data.tags["ckpt_best"] for r in runs]
    client = mlflow.MlflowClient(tracking_uri=uri)
    with joined_side_run(uri, run_id, differs) as side:
        if "test/mean_abs_desv" not in client.get_run(side).data.metrics:
            ensemble = ensemble_predictions(
                [dict(np.load(r.data.tags["predictions"])) for r in runs]
            )
            path = Path(ckpts[0]).parent / "eval" / side_folder(differs) / "predictions.npz"
            path.parent.mkdir(parents=True, exist_ok=True)
            with open(path.with_suffix(".tmp"), "wb") as out:
                np.savez_compressed(out, **ensemble)
            path.with_suffix(".tmp").replace(path)
            keys = {name: metric.key for name, metric in registry.BY_PAPER.items()}
            scored = prediction_metrics(ensemble).items()
            tags = {
                "predictions": str(path.resolve()),
                "ensemble_cells": ",".join(r.data.tags["cell_key"] for r in runs),
                "ensemble_runs": ",".join(r.info.run_id for r in runs),
            }
            metrics = {keys.get(name, f"test/{name}"): value for name, value in scored}
            log_to_run(uri, side, metrics, tags=tags)
    for protocol in row_protocols(cfg, f"{cfg.loss.name}+ensemble"):
        if not planned(client.get_run(side), protocol, cfg):  # an interrupted row resumes
            plan_ensemble(cfg, ckpts, differs, cfg.data.name, protocol)
    return side
