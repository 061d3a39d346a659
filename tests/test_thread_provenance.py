"""Every record states torch's thread count as its training ran, `profile=fidelity` pins it to
one, a report states a record without it as unknown, and a committed cell retrained at HEAD at
the profile's thread count gives its record's test metrics back."""

from __future__ import annotations

import gzip
import json
import os
from pathlib import Path
from types import SimpleNamespace

import mlflow
import pandas as pd
import pytest
from synthetic import run_module

from calibration.analysis.noise import wall_times
from calibration.core.config import compose_config
from calibration.core.tracking import machine_tags
from calibration.experiments.record import RECORD, provenance, read_record

ROOT = Path(__file__).resolve().parent.parent
FIDELITY = ROOT / "results" / "fidelity"
#: the cheapest committed fidelity cell to retrain (about 20 s of training at one thread)
CHEAPEST = "social_stgcnn-nll-hotel-in_distribution-s2-d480da5366297710"


@pytest.mark.parametrize("command", ["train", "study"])
def test_the_fidelity_profile_pins_one_thread_and_an_override_still_wins(command):
    assert compose_config(command, ["profile=fidelity"]).trainer.threads == 1
    assert compose_config(command, ["profile=fidelity", "trainer=gpu"]).trainer.threads == 1
    assert compose_config(command, ["profile=fidelity", "trainer.threads=4"]).trainer.threads == 4


def test_a_training_run_tags_the_thread_count_torch_runs_with_and_the_record_states_it():
    import torch

    was = torch.get_num_threads()
    try:
        torch.set_num_threads(2)
        tags = machine_tags("cpu")
    finally:
        torch.set_num_threads(was)
    assert tags["torch_threads"] == "2"
    info = SimpleNamespace(start_time=0, end_time=1000)
    run = SimpleNamespace(data=SimpleNamespace(tags=tags), info=info)
    assert provenance(run)["threads"] == 2
    del tags["torch_threads"]  # a run trained before the tag
    assert provenance(run)["threads"] is None


@pytest.mark.skipif(not FIDELITY.is_dir(), reason="no committed fidelity record")
def test_every_committed_fidelity_record_states_the_threads_it_trained_with():
    folders = sorted(p.parent for p in FIDELITY.glob(f"*/{RECORD}"))
    assert len(folders) >= 252  # the first six stages' records, then the readings' as they land
    for folder in folders:
        record = json.loads((folder / RECORD).read_text())
        training = record["runs"][0]
        threads = record["provenance"]["threads"]
        assert threads == 1, folder.name  # as profile=fidelity pins it
        assert training["tags"]["torch_threads"] == str(threads), folder.name
        assert training["params"]["trainer/threads"] == str(threads), folder.name


def test_the_wall_table_states_an_unknown_thread_count_apart_from_the_known_ones():
    cell = {"arch": "vlstm", "loss": "nll", "dataset": "eth", "split": "in_distribution"}
    runs = pd.DataFrame(
        [
            cell | {"seed": "0", "cell_wall_s": "60.0", "torch_threads": "1"},
            cell | {"seed": "1", "cell_wall_s": "90.0", "torch_threads": None},
        ]
    )
    assert wall_times(runs)["torch_threads"].tolist() == ["1", "unknown"]
    older = wall_times(runs.drop(columns="torch_threads"))  # a store from before the tag
    assert older["torch_threads"].tolist() == ["unknown", "unknown"]


def _test_metrics(history: dict) -> dict[str, float]:
    return {key: points[-1][2] for key, points in history.items() if key.startswith("test/")}


@pytest.mark.slow  # trains one full-epoch cell: about a minute on a shared core
@pytest.mark.skipif(not (FIDELITY / CHEAPEST).is_dir(), reason="no committed fidelity record")
def test_a_committed_cell_retrained_at_head_at_the_profiles_threads_gives_its_record(
    tmp_path, tracking_uri, real_data
):
    record = read_record(FIDELITY / CHEAPEST)
    history = gzip.decompress(
        (FIDELITY / CHEAPEST / record["files_dir"] / "history.json.gz").read_bytes()
    )
    recorded = _test_metrics(json.loads(history)[record["runs"][0]["run_id"]])
    threads = compose_config("study", record["overrides"]).trainer.threads
    assert threads == record["provenance"]["threads"] == 1

    env = os.environ | {"CALIBRATION_DATA": str(real_data)}  # torch's threads: the profile's
    args = [*record["overrides"], f"paths.runs_dir={tmp_path}/runs"]
    proc = run_module("calibration.study", args, env, ROOT)
    assert proc.returncode == 0, proc.stderr[-2000:]
    client = mlflow.MlflowClient(tracking_uri)
    (run,) = client.search_runs(["1"], "tags.cell_complete = 'true'")
    assert run.data.tags["cell_key"] == record["cell_key"]
    assert run.data.tags["torch_threads"] == str(threads)
    assert abs(run.data.metrics["test/ade"] - recorded["test/ade"]) <= 1e-5
    assert abs(run.data.metrics["test/mean_abs_desv"] - recorded["test/mean_abs_desv"]) <= 1e-4
