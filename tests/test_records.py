"""The results record: a study cell exported, imported into an empty store, gives the same
report; bad records are refused by name, stale ones listed and not counted; writers at once
lose nothing; a record written while a SIGTERM arrives is whole or absent."""

from __future__ import annotations

import json
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import mlflow
import pytest
from test_study import study_cfg

from calibration.analysis.build import write_report
from calibration.core.config import compose_config
from calibration.experiments.cells import run_cell
from calibration.experiments.record import (
    RECORD,
    export_cell,
    import_records,
    load_records,
    overrides_of,
    read_record,
)
from calibration.forecasting.fitting import cell_key

PLANNED = ["study.plan=true", "study.recalibrations=[scale]", "study.readings=true"]


@pytest.fixture
def studied(tmp_path, tracking_uri, data_dir, _results_record, monkeypatch):
    """Two planned cells (NLL with its scaling row and side readings, CDF) and their records;
    their checkpoints under the relative ``runs/``, as the study's default keeps them."""
    monkeypatch.chdir(tmp_path)
    ids = []
    for loss in ("nll", "cdf"):
        cfg = study_cfg(tmp_path, tracking_uri, data_dir, f"loss={loss}", *PLANNED)
        cfg.paths.runs_dir = "runs"
        ids.append(run_cell(cfg))
    return ids, _results_record / "quick"


def fresh_store(tmp_path, _migrated_store, name: str) -> str:
    path = tmp_path / f"{name}.db"
    shutil.copyfile(_migrated_store, path)
    return f"sqlite:///{path}"


def report_tables(tmp_path, uri: str, name: str) -> dict[str, str]:
    """Every table of the report on ``uri``, its provenance comments left out."""
    out = tmp_path / name
    overrides = [f"paths.tracking_uri={uri}", f"out_dir={out}", "allow_missing=true"]
    write_report(compose_config("report", overrides))
    return {p.name: without_provenance(p) for p in sorted((out / "tables").glob("*"))}


def without_provenance(path: Path) -> str:
    """A report file's body: its ``#`` / ``%`` comment lines or ``<!-- -->`` header left out."""
    text = path.read_text()
    if text.startswith("<!--"):
        return text.split("-->\n", 1)[1]
    return "".join(line for line in text.splitlines(True) if not line.startswith(("#", "%")))


def test_export_import_gives_the_same_report(
    tmp_path, tracking_uri, data_dir, studied, _migrated_store
):
    ids, folder = studied
    records = sorted(folder.glob(f"*/{RECORD}"))
    assert len(records) == 2
    record = json.loads(records[1].read_text())  # vlstm-nll: training run + 3 side runs
    assert record["runs"][0]["run_id"] == ids[0] and len(record["runs"]) == 4
    assert {"git_commit", "host", "torch", "device", "threads", "wall_s"} <= set(
        record["provenance"]
    )
    assert record["provenance"]["threads"] == 1  # configs/study.yaml: one torch thread a job
    files = set(record["files"])
    assert {"best.ckpt", "eval/predictions.npz", "plan/episodes.csv"} <= files
    assert not any(f.endswith((".png", ".pdf")) or f == "last.ckpt" for f in files)
    assert record["runs"][0]["tags"]["predictions"] == "@ckpt_dir/eval/predictions.npz"

    other = fresh_store(tmp_path, _migrated_store, "other")
    result = import_records(other, "calibration", folder, tmp_path / "other_ckpt")
    assert (result.imported, result.present) == (2, 0)
    assert report_tables(tmp_path, other, "b") == report_tables(tmp_path, tracking_uri, "a")

    # histories and timestamps come back as they were, run by run
    source, target = mlflow.MlflowClient(tracking_uri), mlflow.MlflowClient(other)
    copy = target.search_runs(["1"], f"tags.record_of = '{ids[0]}'")[0]
    for key in ("val/mean_abs_desv", "train/loss", "test/ade"):
        was = [(m.step, m.timestamp, m.value) for m in source.get_metric_history(ids[0], key)]
        now = [
            (m.step, m.timestamp, m.value) for m in target.get_metric_history(copy.info.run_id, key)
        ]
        assert now == was and was
    assert copy.info.start_time == source.get_run(ids[0]).info.start_time
    # imported again: nothing new; the study sees the cell done (no training)
    assert import_records(other, "calibration", folder, tmp_path / "other_ckpt").imported == 0
    cfg = study_cfg(tmp_path, other, data_dir, "loss=nll", *PLANNED)
    cfg.paths.checkpoints_dir = str(tmp_path / "other_ckpt")
    assert run_cell(cfg) == copy.info.run_id
    # exported again from the other store (as a re-plan does): the checkpoint keeps its bytes,
    # though the store's copy names another run
    again = json.loads((export_cell(other, copy.info.run_id, folder) / RECORD).read_text())
    assert again["runs"][0]["run_id"] == copy.info.run_id
    assert again["files"]["best.ckpt"] == record["files"]["best.ckpt"]


def test_an_import_cut_off_midway_is_imported_again_whole(
    tmp_path, studied, _migrated_store, monkeypatch
):
    """An import killed after a record's training run and checkpoint, before its side runs:
    the next import discards that copy and imports the record again, so no cell reads as
    present with its runs or files missing (the study would train it again)."""
    from calibration.experiments import record as rec

    _, folder = studied
    other, ckpts = fresh_store(tmp_path, _migrated_store, "cut"), tmp_path / "cut_ckpt"
    restore, calls = rec._restore, []

    def dies(source, target, run_id, client):
        calls.append(target)
        if len(calls) == 3:  # the first record's training run is in, its files half
            raise KeyboardInterrupt
        restore(source, target, run_id, client)

    monkeypatch.setattr(rec, "_restore", dies)
    with pytest.raises(KeyboardInterrupt):
        import_records(other, "calibration", folder, ckpts)
    monkeypatch.setattr(rec, "_restore", restore)
    result = import_records(other, "calibration", folder, ckpts)
    assert (result.imported, result.present) == (2, 0)
    client = mlflow.MlflowClient(other)
    runs = client.search_runs(["1"], "")
    records = [json.loads(p.read_text()) for p in sorted(folder.glob(f"*/{RECORD}"))]
    assert len(runs) == sum(len(r["runs"]) for r in records)  # the cut-off copy is gone
    assert all(r.info.status != "RUNNING" for r in runs)
    for run in runs:
        best = run.data.tags.get("ckpt_best")
        assert best is None or Path(best).is_file()
    assert import_records(other, "calibration", folder, ckpts).imported == 0


def _broken(folder: Path, how: str) -> Path:
    """Break the vlstm-nll record of ``folder`` in one way; returns the file named."""
    cell = sorted(folder.glob("vlstm-nll-*"))[0]
    record = cell / RECORD
    data = json.loads(record.read_text())
    if how == "truncated":
        record.write_text(record.read_text()[:500])
        return record
    if how == "corrupted":
        target = cell / data["files_dir"] / "eval" / "predictions.npz"
        blob = bytearray(target.read_bytes())
        blob[len(blob) // 2] ^= 0xFF
        target.write_bytes(bytes(blob))
        return target
    if how == "unknown key":
        data["runs"][0]["colour"] = "red"
    elif how == "foreign commit":
        data["provenance"]["git_commit"] = "0123456789abcdef0123456789abcdef01234567"
    record.write_text(json.dumps(data))
    return record


@pytest.mark.parametrize("how", ["truncated", "corrupted", "unknown key", "foreign commit"])
def test_a_bad_record_is_refused_by_name_and_the_others_load(studied, how):
    _, folder = studied
    named = _broken(folder, how)
    loaded = load_records(folder)
    assert [cell.name.split("-")[1] for cell, _ in loaded.records] == ["cdf"]
    assert len(loaded.refused) == 1 and str(named) in loaded.refused[0]
    assert "\n" not in loaded.refused[0]
    with pytest.raises(ValueError, match="calibration|SHA-256|truncated|history"):
        read_record(named.parent if named.name == RECORD else sorted(folder.glob("vlstm-nll-*"))[0])


def test_a_stale_record_is_listed_and_not_counted(tmp_path, studied, _migrated_store, data_dir):
    _, folder = studied
    cell = sorted(folder.glob("vlstm-nll-*"))[0]
    data = json.loads((cell / RECORD).read_text())
    # the configuration moved on: these overrides now compose to another cell
    data["overrides"] = [o for o in data["overrides"] if not o.startswith("model.net.hidden_size")]
    (cell / RECORD).write_text(json.dumps(data))
    other = fresh_store(tmp_path, _migrated_store, "other")
    result = import_records(other, "calibration", folder, tmp_path / "ckpt")
    assert result.imported == 1 and [c for c, _ in result.loaded.stale] == [cell]
    losses = {r.data.tags["loss"] for r in mlflow.MlflowClient(other).search_runs(["1"])}
    assert losses == {"cdf"}


def test_recorded_overrides_compose_to_the_cell():
    cfg = compose_config("study", ["model=slstm", "loss=cdf", "loss.pooling=scene", "data=hotel"])
    from calibration.experiments.record import _expected_key

    overrides = overrides_of(cfg)
    assert "loss.pooling=scene" in overrides
    assert _expected_key(tuple(overrides)) == cell_key(cfg)


def test_writers_at_once_lose_nothing(studied, tracking_uri, tmp_path):
    """Four processes export the two cells at once, twice each: both records whole."""
    ids, folder = studied
    shutil.rmtree(folder)
    script = (
        "import sys; from pathlib import Path\n"
        "from calibration.experiments.record import export_cell\n"
        "for _ in range(2):\n"
        "    for run in sys.argv[3:]: export_cell(sys.argv[1], run, Path(sys.argv[2]))\n"
    )
    orders = (ids, ids[::-1])
    procs = [
        subprocess.Popen([sys.executable, "-c", script, tracking_uri, str(folder), *orders[i % 2]])
        for i in range(4)
    ]
    assert all(p.wait() == 0 for p in procs)
    loaded = load_records(folder)
    assert len(loaded.records) == 2 and not loaded.refused and not loaded.stale
    assert not [p for p in folder.glob(".*") if p.name != ".locks"]  # no staging left behind
    assert all(len(list(c.glob("files-*"))) == 1 for c, _ in loaded.records)


def test_sigterm_while_writing_leaves_the_old_record_or_the_new(studied, tracking_uri):
    ids, folder = studied
    before = {c.parent.name: json.loads(c.read_text()) for c in folder.glob(f"*/{RECORD}")}
    script = (
        "import sys; from pathlib import Path\n"
        "from calibration.experiments.record import export_cell\n"
        "while True: export_cell(sys.argv[1], sys.argv[2], Path(sys.argv[3]))\n"
    )
    for delay in (0.5, 0.9, 1.3):
        proc = subprocess.Popen([sys.executable, "-c", script, tracking_uri, ids[0], str(folder)])
        time.sleep(delay + 2)  # the imports take about 2 s
        proc.send_signal(signal.SIGTERM)
        proc.wait()
        loaded = load_records(folder)
        assert len(loaded.records) == 2 and not loaded.refused
        for cell, record in loaded.records:
            assert record["cell_key"] == before[cell.name]["cell_key"]
