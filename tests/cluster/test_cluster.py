"""A study through SLURM (submitit) against an MLflow tracking server, and its faults.

The cells are the fast tier's tiny ones (synthetic data, one epoch, small LSTMs, one planned
scenario). Training is deterministic and the same code runs on the node as on this machine,
so every number of the report's tables, a cell's predictions and its episodes are
bit-identical between the SLURM launcher and the local one; what differs is only what names a
run or a time: run ids, timestamps (also inside an ``.npz``'s zip entries), the solver's wall
time per step, the checkpoint's tracking entry.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import mlflow
import numpy as np
import pandas as pd
import torch
from mlflow.artifacts import download_artifacts

from calibration.analysis.build import write_report
from calibration.core.config import compose_config

#: The tiny cells' options (the report is told them: its cells are these)
CELL_OPTIONS = [
    "profile.max_epochs=1",
    "model.net.hidden_size=16",
    "model.net.embedding_size=8",
    "profile.plan_max_scenarios=1",
]
TINY = [
    "data=eth",
    *CELL_OPTIONS,
    "divergence.max_ade_ratio=50",
    "planning.sim.max_time_s=2",
    "planning.figures.pairs=[bottom_top]",
    "study.plan=true",
]
SLURM = ["hydra/launcher=slurm", "hydra.launcher.partition=debug"]
CELLS = ["model=vlstm,slstm", "loss=nll,cdf"]


def sweep(overrides, tmp_path, name, uri, slurm_env, data_dir, wait=True, extra_env=None):
    """``python -m calibration.study -m`` with ``overrides``; its runs and records under
    ``tmp_path/<name>``. Returns the finished process (or the running one)."""
    env = os.environ | slurm_env | {"MLFLOW_TRACKING_URI": uri} | (extra_env or {})
    env["CALIBRATION_RESULTS"] = str(tmp_path / name / "results")
    keys = {o.split("=")[0] for o in overrides}
    tiny = [o for o in TINY if o.split("=")[0] not in keys]
    args = [*overrides, f"paths.runs_dir={tmp_path / name}", f"paths.data_dir={data_dir}", *tiny]
    cmd = [sys.executable, "-m", "calibration.study", "-m", *args]
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    if wait:
        proc.out, proc.err = proc.communicate(timeout=900)
    return proc


def runs_of(uri: str) -> list:
    client = mlflow.MlflowClient(uri)
    exp = client.get_experiment_by_name("calibration")
    return client.search_runs([exp.experiment_id], "", max_results=1000) if exp else []


def tables(uri: str, out: Path) -> dict[str, str]:
    overrides = [f"paths.tracking_uri={uri}", f"out_dir={out}", "allow_missing=true"]
    profile = [o for o in CELL_OPTIONS if o.startswith("profile.")]
    cfg = compose_config("report", [*overrides, *profile])
    cfg.cell_overrides = [o for o in CELL_OPTIONS if not o.startswith("profile.")]
    write_report(cfg)
    return {
        p.name: "".join(line for line in p.open() if not line.startswith(("#", "%")))
        for p in sorted((out / "tables").glob("*.csv"))
    }


def record_contents(folder: Path) -> dict[str, dict]:
    """Per record folder name: its predictions' arrays and its episodes' rows (without the
    solver's wall times; an ``.npz`` also stamps its zip entries with the time)."""
    out = {}
    for record in sorted(folder.glob("quick/*/record.json")):
        data = json.loads(record.read_text())
        files = record.parent / data["files_dir"]
        cell = {}
        for rel in data["files"]:
            if rel.endswith(".npz"):
                cell[rel] = dict(np.load(files / rel))
            elif rel.endswith("episodes.csv"):
                rows = pd.read_csv(files / rel)
                cell[rel] = rows.drop(columns=[c for c in rows if c.endswith("_ms")])
        out[record.parent.name] = cell
    return out


def test_a_study_on_slurm_against_the_server_matches_the_local_launcher(
    slurm, server, tmp_path, data_dir, tracking_uri
):
    proc = sweep([*CELLS, *SLURM], tmp_path, "cluster", server.uri, slurm, data_dir)
    assert proc.returncode == 0, proc.err[-3000:]
    ends = [line for line in proc.out.splitlines() if " done " in line]
    assert len(ends) == 4, proc.out  # the cells' end lines reach the launcher's console
    assert "Bypassing sacct" not in proc.out + proc.err

    runs = runs_of(server.uri)
    assert runs and all(r.info.status == "FINISHED" for r in runs)
    cells = [r for r in runs if "side_of" not in r.data.tags]
    assert len(cells) == 4 and all(r.data.tags["cell_complete"] == "true" for r in cells)
    for run in cells:  # artifacts through the server, not the nodes' disks
        names = {a.path for a in mlflow.MlflowClient(server.uri).list_artifacts(run.info.run_id)}
        assert {"predictions.npz", "plan", "plan_strict", "checkpoints"} <= names
        fetch = {"run_id": run.info.run_id, "tracking_uri": server.uri}
        episodes = download_artifacts(artifact_path="plan/episodes.csv", **fetch)
        assert "outcome" in Path(episodes).read_text().splitlines()[0]
        ckpt = download_artifacts(artifact_path="checkpoints/best.ckpt", **fetch)
        assert "state_dict" in torch.load(ckpt, map_location="cpu", weights_only=False)

    local = sweep(
        [*CELLS, "hydra.launcher.n_jobs=1"], tmp_path, "local", tracking_uri, {}, data_dir
    )
    assert local.returncode == 0, local.err[-3000:]
    # bit-identical: every table's numbers (test metrics, planning metrics, their spreads)
    a, b = (
        tables(server.uri, tmp_path / "rep_cluster"),
        tables(tracking_uri, tmp_path / "rep_local"),
    )
    assert a.keys() == b.keys()
    assert "0.0" in a["tp_result.csv"] or "1.0" in a["tp_result.csv"]  # cells, not holes
    for name in a:
        assert _numbers(a[name]) == _numbers(b[name]), name
    # the same results record: same cells, the same predictions and episodes
    cluster, local = (record_contents(tmp_path / n / "results") for n in ("cluster", "local"))
    assert cluster.keys() == local.keys() and len(cluster) == 4
    for name, files in cluster.items():
        assert files.keys() == local[name].keys()
        for rel, ours in files.items():
            theirs = local[name][rel]
            if isinstance(ours, pd.DataFrame):
                pd.testing.assert_frame_equal(ours, theirs)
            else:
                assert ours.keys() == theirs.keys()
                for key in ours:
                    np.testing.assert_array_equal(ours[key], theirs[key], err_msg=f"{rel} {key}")


def _numbers(text: str) -> list[list[str]]:
    """A table's rows without the ``run_ids`` column (the run ids differ by store)."""
    rows = [row.split(",") for row in text.splitlines() if row]
    if not rows:
        return rows
    keep = [i for i, name in enumerate(rows[0]) if name not in ("run_ids", "run_id")]
    return [[row[i] for i in keep if i < len(row)] for row in rows]


def _wait_for(predicate, timeout_s: float = 300, poll_s: float = 1.0):
    start = time.monotonic()
    while time.monotonic() - start < timeout_s:
        found = predicate()
        if found:
            return found
        time.sleep(poll_s)
    raise AssertionError("timed out")


LONG = ["model=vlstm", "loss=nll", "profile.max_epochs=60", "study.plan=false"]


def test_scancel_leaves_the_run_killed_and_the_sweep_resumes_it(slurm, server, tmp_path, data_dir):
    proc = sweep([*LONG, *SLURM], tmp_path, "cancel", server.uri, slurm, data_dir, wait=False)

    def training():
        for run in runs_of(server.uri):
            last = Path(run.data.tags.get("ckpt_dir", "/nonexistent")) / "last.ckpt"
            tags = run.data.tags
            if tags.get("seed") == "0" and run.info.status == "RUNNING" and last.is_file():
                return run
        return None

    run = _wait_for(training)
    env = os.environ | slurm
    jobs = subprocess.run(["squeue", "-h", "-o", "%i"], env=env, capture_output=True, text=True)
    subprocess.run(["scancel", *jobs.stdout.split()], env=env, check=True)
    killed = _wait_for(
        lambda: (
            (r := mlflow.MlflowClient(server.uri).get_run(run.info.run_id)).info.status
            in ("KILLED", "FAILED")
            and r
        ),
        timeout_s=60,
    )
    assert killed.info.status == "KILLED"
    # without SLURM accounting (this cluster) submitit cannot tell a cancelled job from a slow
    # one and would wait for it: stop the sweep as its user would, then run it again
    proc.terminate()
    proc.communicate(timeout=120)
    again = sweep([*LONG, *SLURM], tmp_path, "cancel", server.uri, slurm, data_dir)
    assert again.returncode == 0, again.err[-3000:]
    final = mlflow.MlflowClient(server.uri).get_run(run.info.run_id)
    assert final.info.status == "FINISHED" and final.data.tags["cell_complete"] == "true"


def test_a_server_restart_mid_sweep_loses_no_finished_cell(slurm, server, tmp_path, data_dir):
    cells = ["model=vlstm", "loss=nll,cdf", "seed=7"]
    proc = sweep([*cells, *SLURM], tmp_path, "restart", server.uri, slurm, data_dir, wait=False)
    _wait_for(lambda: any(r.data.tags.get("seed") == "7" for r in runs_of(server.uri)))
    server.stop()
    time.sleep(8)
    server.start()
    proc.communicate(timeout=900)
    if proc.returncode != 0:  # a cell that failed says so in one line, and the sweep retries it
        again = sweep([*cells, *SLURM], tmp_path, "restart", server.uri, slurm, data_dir)
        assert again.returncode == 0, again.err[-3000:]
    mine = [r for r in runs_of(server.uri) if r.data.tags.get("seed") == "7"]
    done = [r for r in mine if "side_of" not in r.data.tags and r.data.tags.get("cell_complete")]
    assert sorted(r.data.tags["loss"] for r in done) == ["cdf", "nll"]


def test_two_sweeps_at_once_count_each_cell_once(slurm, server, tmp_path, data_dir):
    cells = ["model=vlstm", "loss=nll,cdf", "seed=9"]
    first = sweep([*cells, *SLURM], tmp_path, "twice", server.uri, slurm, data_dir, wait=False)
    second = sweep([*cells, *SLURM], tmp_path, "twice", server.uri, slurm, data_dir, wait=False)
    for proc in (first, second):
        proc.communicate(timeout=900)
        assert proc.returncode == 0
    from calibration.analysis.runs import load_runs

    options = [o for o in CELL_OPTIONS if o.startswith("profile.")]
    profile = dict(compose_config("report", options).profile)
    nets = [o for o in CELL_OPTIONS if not o.startswith("profile.")]
    counted = load_runs(server.uri, "calibration", profile, nets).runs
    mine = counted[(counted["seed"] == "9") & counted["side_of"].isna()]
    assert sorted(mine["loss"]) == ["cdf", "nll"]  # each cell once, whichever sweep trained it
    assert np.isfinite(mine["test/ade"]).all()
