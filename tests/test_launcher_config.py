"""What a SLURM job asks for follows the job: GPUs only under trainer=gpu, CPUs = the torch
threads, time and memory from the profile, every value overridable."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys

import mlflow
import pytest
from hydra import compose, initialize_config_dir

import calibration.planning.config  # noqa: F401 - registers the config group planning
from calibration.core.config import CONFIG_DIR


def launcher(*overrides: str):
    with initialize_config_dir(config_dir=str(CONFIG_DIR), version_base="1.3"):
        cfg = compose("study", ["hydra/launcher=slurm", *overrides], return_hydra_config=True)
    return cfg.hydra.launcher


@pytest.mark.parametrize(
    ("overrides", "gpus", "cpus", "minutes", "mem"),
    [
        ((), 0, 1, 30, 4),
        (("trainer=gpu",), 1, 1, 30, 4),
        (("profile=fidelity", "trainer.threads=4"), 0, 4, 120, 8),
        (
            ("profile=paper", "hydra.launcher.timeout_min=60", "hydra.launcher.gpus_per_node=2"),
            2,
            1,
            60,
            8,
        ),
    ],
)
def test_slurm_job_resources_follow_the_job(overrides, gpus, cpus, minutes, mem):
    got = launcher(*overrides)
    assert (got.gpus_per_node, got.cpus_per_task, got.timeout_min, got.mem_gb) == (
        gpus,
        cpus,
        minutes,
        mem,
    )


@pytest.mark.parametrize(
    ("extra", "env", "message"),
    [
        (["hydra/launcher=slurm"], {}, "sbatch, which is not on the PATH"),
        ([], {"MLFLOW_TRACKING_URI": "http://127.0.0.1:9"}, "http://127.0.0.1:9 does not answer"),
    ],
)
def test_a_sweep_that_cannot_run_says_so_in_one_line_before_any_run(
    tmp_path, tracking_uri, extra, env, message
):
    if "hydra/launcher=slurm" in extra and shutil.which("sbatch"):
        pytest.skip("sbatch is installed here: the cluster tier tests the launcher")
    args = ["model=vlstm", "loss=nll", f"paths.runs_dir={tmp_path}/runs", *extra]
    environ = os.environ | {"MLFLOW_TRACKING_URI": tracking_uri} | env
    proc = subprocess.run(
        [sys.executable, "-m", "calibration.study", "-m", *args],
        capture_output=True,
        text=True,
        env=environ,
    )
    errors = [line for line in proc.stderr.splitlines() if line.startswith("error:")]
    assert proc.returncode == 1 and len(errors) == 1 and message in errors[0], proc.stderr[-800:]

    assert (
        mlflow.MlflowClient(tracking_uri).search_experiments(filter_string="name = 'calibration'")
        == []
    )
