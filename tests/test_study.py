"""The study driver: cells run once, are skipped when finished, resumed when interrupted;
a two-job sweep end to end on tiny settings; planning a trained checkpoint; the report."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import mlflow
import numpy as np
import pandas as pd
import pytest
from omegaconf import OmegaConf

from calibration.analysis.build import write_report
from calibration.core.config import compose_config
from calibration.experiments.cells import cell_state, run_cell
from calibration.experiments.stages import run_pool, stage_progress, unsettled
from calibration.forecasting.fitting import cell_key

TINY = [
    "data=eth",
    "profile.max_epochs=1",
    "divergence.max_ade_ratio=50",  # a few batches leave a model far from trained
    "model.net.hidden_size=16",
    "model.net.embedding_size=8",
    "profile.plan_max_scenarios=1",
    "planning.sim.max_time_s=2",  # 5 steps per episode: the plumbing, not the planner
    "planning.figures.pairs=[bottom_top]",
]


def study_cfg(tmp_path, tracking_uri, data_dir, *extra):
    return compose_config(
        "study",
        [
            f"paths.runs_dir={tmp_path}/runs",
            f"paths.tracking_uri={tracking_uri}",
            f"paths.data_dir={data_dir}",
            "model=vlstm",
            *TINY,
            *extra,
        ],
    )


def test_cell_runs_once_then_is_skipped_and_planned_on_demand(
    tmp_path, tracking_uri, data_dir, capsys
):
    cfg = study_cfg(tmp_path, tracking_uri, data_dir, "loss=nll")
    run_id = run_cell(cfg)
    client = mlflow.MlflowClient(tracking_uri)
    run = client.get_run(run_id)
    assert run.data.tags["cell_complete"] == "true" and run.data.tags["cell_key"] == cell_key(cfg)
    assert "test/mean_abs_desv" in run.data.metrics and "plan/success_rate" not in run.data.metrics

    assert run_cell(cfg) == run_id and "skip" in capsys.readouterr().out
    planned = study_cfg(tmp_path, tracking_uri, data_dir, "loss=nll", "study.plan=true")
    assert cell_key(planned) == cell_key(cfg)  # planning does not change the trained cell
    scaled = study_cfg(tmp_path, tracking_uri, data_dir, "loss=nll", "study.recalibrations=[scale]")
    assert [cell_state(c) for c in (cfg, planned, scaled)] == ["done", "open", "open"]
    assert run_cell(planned) == run_id
    assert cell_state(planned) == "done"
    run = client.get_run(run_id)
    for prefix, protocol in (("plan", "paper"), ("plan_strict", "strict")):  # both protocols
        assert {f"{prefix}/success_rate", f"{prefix}/nav_time_s_mean"} <= set(run.data.metrics)
        assert run.data.tags[f"{prefix}_protocol"] == protocol
        episodes = pd.read_csv(f"{run.data.tags[f'{prefix}_dir']}/episodes.csv")
        assert len(episodes) == 4 and (episodes["protocol"] == protocol).all()
        assert set(episodes["outcome"]) <= {"success", "collision", "timeout"}
    assert len(client.search_runs([run.info.experiment_id])) == 1


def test_an_online_row_with_memory_is_planned_once_under_its_own_name(
    tmp_path, tracking_uri, data_dir
):
    """``study.online=[aci_horizon-dataset]``: a side run ``online=aci_horizon-dataset``
    planned with memory across episodes under both protocols, and then the cell is done."""
    cfg = study_cfg(
        tmp_path,
        tracking_uri,
        data_dir,
        "loss=nll",
        "study.plan=true",
        "study.online=[aci_horizon-dataset]",
    )
    run_id = run_cell(cfg)
    assert cell_state(cfg) == "done"
    client = mlflow.MlflowClient(tracking_uri)
    exp = client.get_run(run_id).info.experiment_id
    (side,) = client.search_runs([exp], f"tags.side_of = '{run_id}'")
    assert side.data.tags["differs"] == "online=aci_horizon-dataset"
    for prefix in ("plan", "plan_strict"):
        sim = json.loads((Path(side.data.tags[f"{prefix}_dir"]) / "planning.json").read_text())
        assert (sim["sim"]["calibration"], sim["sim"]["aci_memory"]) == ("aci_horizon", "dataset")
    bad = study_cfg(tmp_path, tracking_uri, data_dir, "loss=nll", "study.online=[aci-week]")
    with pytest.raises(ValueError, match="study.online entry 'aci-week'"):
        run_cell(bad)


def test_interrupted_training_resumes_in_the_same_run(tmp_path, tracking_uri, data_dir):
    cfg = study_cfg(tmp_path, tracking_uri, data_dir, "loss=cdf")
    run_id = run_cell(cfg)
    client = mlflow.MlflowClient(tracking_uri)
    # simulate a crash after the last checkpoint: the run is FAILED, ckpt_best not yet recorded
    client.delete_tag(run_id, "ckpt_best")
    client.delete_tag(run_id, "cell_complete")
    client.update_run(run_id, status="FAILED")
    assert run_cell(cfg) == run_id
    run = client.get_run(run_id)
    assert run.info.status == "FINISHED" and run.data.tags["cell_complete"] == "true"


def test_two_job_sweep_then_report(tmp_path, tracking_uri, data_dir, capfd, _results_record):
    common = [
        "model=vlstm",
        f"paths.runs_dir={tmp_path}/runs",
        f"paths.tracking_uri={tracking_uri}",
        f"paths.data_dir={data_dir}",
        *TINY,
    ]
    args = [sys.executable, "-m", "calibration.study", "-m", "loss=nll,cdf", *common]
    proc = subprocess.run(args, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr[-2000:]
    # the console: per cell a start line and an end line with metrics and progress
    ends = [line for line in proc.stdout.splitlines() if " done vlstm/" in line]
    assert sorted(line[:5] for line in ends) == ["[1/2,", "[2/2,"]
    assert all(" left] " in line and " ADE " in line for line in ends)
    assert proc.stdout.count("train vlstm/") == 2
    for noise in ("Total params", "litlogger", "GPU available"):  # in the cells' logs only
        assert noise not in proc.stdout + proc.stderr
    logs = list((tmp_path / "runs" / "hydra" / "study").rglob("study.log"))
    assert len(logs) == 2 and all("Total params" in log.read_text() for log in logs)
    client = mlflow.MlflowClient(tracking_uri)
    exp = client.get_experiment_by_name("calibration")
    runs = client.search_runs([exp.experiment_id], "tags.cell_complete = 'true'")
    assert sorted(r.data.tags["loss"] for r in runs) == ["cdf", "nll"]

    # reproduce starts no job for a finished cell, one for a cell without a run
    assert unsettled([["loss=nll"], ["loss=cdf"], ["loss=mhd"]], common) == [["loss=mhd"]]
    # and the report says so, stage by stage
    stages = [[["loss=nll,cdf,mhd", *common[:1], *TINY]]]
    folders = {"runs_dir": f"{tmp_path}/runs", "data_dir": str(data_dir)}
    report_cfg = {
        "reproduce": {"stages": stages, "seeds": "0"},
        "profile": {"name": "quick"},
        "paths": {"tracking_uri": tracking_uri, **folders, "results_dir": str(_results_record)},
    }
    progress = stage_progress(report_cfg)
    assert "| 1 | loss=nll,cdf,mhd model=vlstm data=eth" in progress[-2]
    assert progress[-2].endswith("| 3 | 2 | 0 | 1 |")
    # a diverged cell is counted apart and no job starts for it
    mhd = client.create_run(
        exp.experiment_id,
        tags={
            "cell_key": cell_key(compose_config("study", ["loss=mhd", *common])),
            "failure": "diverged: training loss nan at epoch 0",
        },
    )
    client.set_terminated(mhd.info.run_id, "FAILED")
    assert unsettled([["loss=nll"], ["loss=mhd"]], common) == []
    assert stage_progress(report_cfg)[-2].endswith("| 3 | 2 | 1 | 0 |")
    # again through reproduce's pool (one-job sweeps, a folder per slot): both cells skipped
    capfd.readouterr()
    run_pool([["loss=nll"], ["loss=cdf"]], common, jobs=2)
    assert capfd.readouterr().out.count("skip vlstm/") == 2
    logs = (tmp_path / "runs" / "hydra" / "study").rglob("study.log")
    assert {part for log in logs for part in log.parts if part.startswith("slot-")} == {
        "slot-0",
        "slot-1",
    }

    written = write_report(
        compose_config(
            "report",
            [
                f"paths.tracking_uri={tracking_uri}",
                f"out_dir={tmp_path}/reports",
                "allow_missing=true",
            ],
        )
    )
    assert (tmp_path / "reports" / "README.md") in written
    appendix = (tmp_path / "reports" / "tables" / "appendix_vlstm.tex").read_text()
    assert "mlflow" in appendix.lower() and "--" in appendix


def test_corrupted_checkpoint_is_reported_and_the_cell_retrained(
    tmp_path, tracking_uri, data_dir, capsys
):
    cfg = study_cfg(tmp_path, tracking_uri, data_dir, "loss=nll")
    first = run_cell(cfg)
    client = mlflow.MlflowClient(tracking_uri)
    best = client.get_run(first).data.tags["ckpt_best"]
    with open(best, "wb") as handle:
        handle.write(b"truncated")
    planned = study_cfg(tmp_path, tracking_uri, data_dir, "loss=nll", "study.plan=true")
    second = run_cell(planned)
    assert second != first and "missing or corrupted" in capsys.readouterr().out
    old = client.get_run(first)  # FINISHED stays FINISHED; the run no longer counts
    assert old.info.status == "FINISHED" and old.data.tags["cell_complete"] == "false"
    assert client.get_run(second).data.tags["cell_complete"] == "true"


def test_a_cells_seeds_are_planned_as_one_ensemble_once_all_trained(
    tmp_path, tracking_uri, data_dir, _results_record
):
    from calibration.analysis.ensemble import ensemble_metrics
    from calibration.analysis.runs import load_runs
    from calibration.core.tracking import find_side_run
    from calibration.experiments.cells import ensemble_members
    from calibration.planning.predictors import moment_match

    ensemble = ["loss=nll", "study.plan=true", "study.ensemble=[0,1]"]
    first, second = (
        study_cfg(tmp_path, tracking_uri, data_dir, *ensemble, f"seed={s}") for s in (0, 1)
    )
    run0 = run_cell(first)
    assert cell_state(first) == "done"  # seed 1 not trained yet: no ensemble row is due
    run1 = run_cell(second)  # the second seed's cell holds no ensemble row
    assert cell_state(second) == "done" and cell_state(first) == "open"
    client = mlflow.MlflowClient(tracking_uri)
    wall = float(client.get_run(run0).data.tags["cell_wall_s"])
    assert run_cell(first) == run0 and cell_state(first) == "done"
    assert float(client.get_run(run0).data.tags["cell_wall_s"]) > wall  # the row's time counts

    assert find_side_run(tracking_uri, run1, {"ensemble": "0,1"}) is None
    side = client.get_run(find_side_run(tracking_uri, run0, {"ensemble": "0,1"}))
    assert side.data.tags["cell_complete"] == "true"
    assert side.data.tags["ensemble_runs"] == f"{run0},{run1}"
    members = [dict(np.load(client.get_run(r).data.tags["predictions"])) for r in (run0, run1)]
    expected = ensemble_metrics(members)
    assert side.data.metrics["test/mean_abs_desv"] == pytest.approx(expected["mean_abs_dESV"])
    assert side.data.metrics["test/ade"] == pytest.approx(expected["ADE"])
    mixed = np.load(side.data.tags["predictions"])
    stacked = (np.stack([m[k] for m in members]).astype(float) for k in ("pos_mean", "pos_cov"))
    mean, cov = moment_match(*stacked)
    assert np.allclose(mixed["pos_mean"], mean) and np.allclose(mixed["pos_cov"], cov)
    for prefix in ("plan", "plan_strict"):  # both protocols, as the NLL row beside it
        assert f"{prefix}/success_rate" in side.data.metrics
        assert len(pd.read_csv(f"{side.data.tags[f'{prefix}_dir']}/episodes.csv")) == 4
    record = next(_results_record.glob("*/*-" + cell_key(first) + "/record.json")).read_text()
    assert "eval/ensemble-0,1/predictions.npz" in record  # the coverage table reads it
    profile = OmegaConf.to_container(first.profile, resolve=True)  # TINY's profile.* in it
    cell = [o for o in TINY if not o.startswith("profile.")]
    runset = load_runs(tracking_uri, "calibration", profile, cell)
    assert sorted(runset.runs["loss"]) == ["nll", "nll", "nll+ensemble"], runset.excluded

    # a row cut short after one protocol plans only the other when resumed
    paper_plan = Path(side.data.tags["plan_dir"]) / "episodes.csv"
    stamp = paper_plan.stat().st_mtime_ns
    client.delete_tag(side.info.run_id, "plan_strict_protocol")
    client.set_tag(side.info.run_id, "cell_complete", "false")
    assert cell_state(first) == "open"
    run_cell(first)
    resumed = client.get_run(side.info.run_id)
    assert resumed.data.tags["plan_strict_protocol"] == "strict"
    assert paper_plan.stat().st_mtime_ns == stamp and cell_state(first) == "done"

    # a seed that diverged is left out; fewer than two members make no ensemble
    client.set_tag(run1, "failure", "diverged: training loss nan at epoch 0")
    assert ensemble_members(first) == []
