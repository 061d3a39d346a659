"""Run integrity: a report never shows a number that the cell's own run did not produce.

One tiny study cell is trained once per module; side evaluations, wrong resumes, divergence,
bad values and signals are tried against it as a user would, and the store is checked after.
"""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import mlflow
import pandas as pd
import pytest
import torch
from synthetic import run_row

from calibration.analysis import write_report
from calibration.analysis.runs import load_runs
from calibration.core.config import compose_config
from calibration.experiments.cells import run_cell
from calibration.forecasting.fitting import cell_key, train
from calibration.forecasting.forecaster import load_forecaster, read_checkpoint
from calibration.forecasting.scorecard import evaluate

TINY = [
    "data=eth",
    "model=vlstm",
    "loss=nll",
    "profile.max_epochs=1",
    "profile.limit_train_batches=3",
    "profile.limit_val_batches=2",
    "divergence.max_ade_ratio=50",  # a few batches leave a model far from trained
    "model.net.hidden_size=16",
    "model.net.embedding_size=8",
]
#: what the report needs to take the tiny cells as its default configuration
CELL_OVERRIDES = [o for o in TINY if o.startswith("model.net")]
PROFILE = [o for o in TINY if o.startswith("profile.")]


def paths(root: Path, uri: str, data_dir) -> list[str]:
    return [
        f"paths.runs_dir={root}/runs",
        f"paths.tracking_uri={uri}",
        f"paths.data_dir={data_dir}",
    ]


def runs(uri: str) -> list:
    client = mlflow.MlflowClient(uri)
    exp = client.get_experiment_by_name("calibration")
    return client.search_runs([exp.experiment_id]) if exp else []


def report_tables(root: Path, uri: str) -> dict[str, list[str]]:
    """The report's CSV tables without their provenance header."""
    out = root / "reports"
    cfg = compose_config(
        "report",
        [
            f"paths.tracking_uri={uri}",
            f"out_dir={out}",
            "allow_missing=true",
            "cell_overrides=[" + ",".join(f"'{o}'" for o in CELL_OVERRIDES) + "]",
            *PROFILE,
        ],
    )
    write_report(cfg)
    return {
        p.name: [line for line in p.read_text().splitlines() if not line.startswith("#")]
        for p in sorted((out / "tables").glob("*.csv"))
    }


@pytest.fixture(scope="module")
def cell(_migrated_store, tmp_path_factory, data_dir):
    """One finished, evaluated study cell: (root, uri, config, run id, best, last)."""
    root = tmp_path_factory.mktemp("cell")
    shutil.copyfile(_migrated_store, root / "mlflow.db")
    uri = f"sqlite:///{root / 'mlflow.db'}"
    cfg = compose_config("study", [*paths(root, uri, data_dir), *TINY])
    run_id = run_cell(cfg)
    tags = mlflow.MlflowClient(uri).get_run(run_id).data.tags
    return root, uri, cfg, run_id, tags["ckpt_best"], tags["ckpt_last"]


def test_side_evaluations_never_touch_the_cell_and_leave_the_tables_unchanged(cell, data_dir):
    root, uri, _, run_id, best, last = cell
    client = mlflow.MlflowClient(uri)
    own = client.get_run(run_id).data.metrics
    before = report_tables(root, uri)
    assert "vlstm" in "".join(before["appendix_vlstm.csv"])  # the cell is in the table
    sides = {
        "score.space=displacement": [f"ckpt={best}", "score.space=displacement"],
        "samples=5": [f"ckpt={best}", "samples=5"],
        "dataset=hotel": [f"ckpt={best}", "data=hotel"],
        "eval_seed=3": [f"ckpt={best}", "seed=3"],
        "ckpt=last.ckpt": [f"ckpt={last}"],
    }
    for extra in sides.values():
        base = [f"paths.tracking_uri={uri}", f"paths.data_dir={data_dir}"]
        metrics = evaluate(compose_config("evaluate", base + extra))
        assert metrics["test/ade"] > 0
    assert client.get_run(run_id).data.metrics == own  # not one test/* value changed
    children = [r for r in runs(uri) if r.data.tags.get("side_of") == run_id]
    assert sorted(r.data.tags["differs"] for r in children) == sorted(sides)
    hotel = next(r for r in children if r.data.tags["differs"] == "dataset=hotel")
    assert hotel.data.tags["dataset"] == "hotel" and hotel.info.status == "FINISHED"
    assert hotel.data.tags["mlflow.parentRunId"] == run_id
    assert Path(hotel.data.tags["predictions"]).parent.name == "dataset-hotel"
    after = report_tables(root, uri)
    # the readings read side runs; runs_left_out lists them
    readings = ("readings.csv", "readings_summary.csv", "gaps.csv", "runs_left_out.csv")
    assert {k: v for k, v in after.items() if k not in readings} == {
        k: v for k, v in before.items() if k not in readings
    }
    assert len(after["readings.csv"]) == len(before["readings.csv"]) + 2  # best beside last
    assert any(",epoch,last," in f",{line}" for line in after["readings.csv"])
    found = load_runs(uri, "calibration", "quick", CELL_OVERRIDES)
    reasons = set(found.excluded["reason"])
    assert f"side evaluation of run {run_id} (dataset=hotel)" in reasons


def test_model_with_ckpt_is_refused(cell):
    _, uri, _, _, best, _ = cell
    with pytest.raises(ValueError, match="model= does not apply with ckpt="):
        evaluate(compose_config("evaluate", [f"ckpt={best}", "model=slstm"]))


@pytest.mark.parametrize(
    ("change", "named"),
    [
        ("loss=cdf", "loss.name"),
        ("model=slstm", "model.name"),
        ("data=hotel", "meta.dataset"),
        ("seed=1", "meta.seed"),
        ("model.net.hidden_size=32", "model.hidden_size"),
    ],
)
def test_mismatching_resume_is_refused_before_any_run_is_touched(cell, data_dir, change, named):
    root, uri, _, run_id, _, last = cell
    client = mlflow.MlflowClient(uri)
    before = client.get_run(run_id)
    count = len(runs(uri))
    cfg = compose_config("train", [*paths(root, uri, data_dir), *TINY, change, f"ckpt_path={last}"])
    with pytest.raises(ValueError, match=f"trained with another config.*{named}") as err:
        train(cfg)
    assert "\n" not in str(err.value)
    after = client.get_run(run_id)
    assert after.info.status == before.info.status == "FINISHED"
    assert after.data.tags == before.data.tags and len(runs(uri)) == count


def test_a_failing_resume_leaves_a_finished_run_finished(cell, data_dir, monkeypatch):
    from calibration.forecasting.forecaster import Forecaster

    root, uri, _, run_id, _, last = cell

    def crash(self, batch, batch_idx):
        raise RuntimeError("disk full")

    monkeypatch.setattr(Forecaster, "training_step", crash)
    extra = ["profile.max_epochs=2", f"ckpt_path={last}"]
    with pytest.raises(RuntimeError, match="disk full"):
        train(compose_config("train", [*paths(root, uri, data_dir), *TINY, *extra]))
    run = mlflow.MlflowClient(uri).get_run(run_id)
    assert run.info.status == "FINISHED" and "disk full" in run.data.tags["resume_error"]


def test_a_cell_trained_on_after_its_evaluation_is_scored_again(tmp_path, tracking_uri, data_dir):
    cfg = compose_config("study", [*paths(tmp_path, tracking_uri, data_dir), *TINY])
    run_id = run_cell(cfg)
    client = mlflow.MlflowClient(tracking_uri)
    tags = client.get_run(run_id).data.tags
    assert tags["eval_step"] == tags["best_step"]
    assert tags["best_epoch"] == str(read_checkpoint(tags["ckpt_best"])["epoch"])  # the record says
    more = ["profile.max_epochs=2", f"ckpt_path={tags['ckpt_last']}"]
    train(compose_config("train", [*paths(tmp_path, tracking_uri, data_dir), *TINY, *more]))
    tags = client.get_run(run_id).data.tags
    assert tags["eval_step"] != tags["best_step"]  # test/* describe the older best.ckpt
    found = load_runs(tracking_uri, "calibration", "quick", CELL_OVERRIDES)
    assert (
        "training resumed after evaluation"
        in found.excluded.set_index("run_id").at[run_id, "reason"]
    )
    # the study's cell config keeps one epoch, so its key differs: score it through evaluate
    evaluate(
        compose_config("evaluate", [f"ckpt={tags['ckpt_best']}", f"paths.data_dir={data_dir}"])
    )
    tags = client.get_run(run_id).data.tags
    assert tags["eval_step"] == tags["best_step"]


def _tiny_train(tmp_path, uri, data_dir, *extra):
    return compose_config("train", [*paths(tmp_path, uri, data_dir), *TINY, *extra])


def test_last_ckpt_is_the_last_epoch_even_when_best_is_earlier(tmp_path, tracking_uri, data_dir):
    """lr ≈ 0: the validation loss never improves, so best.ckpt stays at epoch 0; last.ckpt
    must still be the third epoch (resume and the epoch reading read it)."""
    out = train(
        _tiny_train(
            tmp_path, tracking_uri, data_dir, "profile.max_epochs=3", "model.train.nll.lr=1e-30"
        )
    )
    best, last = (read_checkpoint(out[k]) for k in ("ckpt_best", "ckpt_last"))
    assert (best["epoch"], last["epoch"]) == (0, 2)
    assert last["global_step"] == 3 * best["global_step"]


def test_resume_is_exact(tmp_path, tracking_uri, data_dir):
    """1 epoch + a resume to 2 equals 2 uninterrupted epochs (dropout draws included)."""
    two = ["profile.max_epochs=2"]
    whole = train(_tiny_train(tmp_path / "a", tracking_uri, data_dir, *two))
    first = train(_tiny_train(tmp_path / "b", tracking_uri, data_dir))
    resumed = train(
        _tiny_train(tmp_path / "b", tracking_uri, data_dir, *two, f"ckpt_path={first['ckpt_last']}")
    )
    a, b = (load_forecaster(r["ckpt_last"]).state_dict() for r in (whole, resumed))
    assert all(torch.equal(a[k], b[k]) for k in a)
    client = mlflow.MlflowClient(tracking_uri)
    history = [
        [m.value for m in client.get_metric_history(r["run_id"], "val/loss")]
        for r in (whole, resumed)
    ]
    assert history[0] == history[1] and len(history[0]) == 2


def test_divergence_fails_the_run_and_the_report_says_why(tmp_path, tracking_uri, data_dir):
    from calibration.forecasting.forecaster import Diverged

    extra = [*paths(tmp_path, tracking_uri, data_dir), *TINY, "divergence.max_ade_ratio=0.5"]
    cfg = compose_config("study", extra)
    with pytest.raises(Diverged, match=r"diverged: val ADE .* constant-velocity.*learning rate"):
        run_cell(cfg)
    (run,) = runs(tracking_uri)
    assert run.info.status == "FAILED" and run.data.tags["failure"].startswith("diverged: val")
    with pytest.raises(ValueError, match="would diverge again"):
        run_cell(cfg)  # the study does not resume it into a FINISHED run
    last = Path(run.data.tags["ckpt_dir"]) / "last.ckpt"
    with pytest.raises(Diverged, match="resuming would only repeat it"):
        train(compose_config("train", [*extra, f"ckpt_path={last}"]))
    found = load_runs(tracking_uri, "calibration", "quick")
    (reason,) = found.excluded["reason"]
    assert reason.startswith("status FAILED (diverged: val ADE")
    assert runs(tracking_uri)[0].info.status == "FAILED"


def test_the_divergence_check_judges_the_best_epoch_not_the_last():
    """A run whose last epoch wanders off is judged by its best checkpoint (by val/loss), the
    model the cell scores; the judgement survives a resume (the callback's state)."""
    from types import SimpleNamespace

    from calibration.forecasting.forecaster import Diverged, DivergenceCheck

    def validate(check, trainer, epoch, loss, ade):
        trainer.current_epoch, trainer.callback_metrics = epoch, {"val/loss": loss, "val/ade": ade}
        check.on_validation_end(trainer, None)

    trainer = SimpleNamespace()
    check = DivergenceCheck(reference_ade=1.0, max_ratio=10.0)
    validate(check, trainer, 0, 2.0, 3.0)
    validate(check, trainer, 1, 1.0, 4.0)  # the best epoch: ADE 4 m < 10 m
    validate(check, trainer, 2, 9.0, 50.0)  # the last epoch far off
    trainer.current_epoch = 3
    check.on_train_end(trainer, None)  # passes: the best checkpoint is sound

    resumed = DivergenceCheck(reference_ade=1.0, max_ratio=3.0)
    resumed.load_state_dict(check.state_dict())
    with pytest.raises(Diverged, match=r"val ADE 4 m > 3 × .* best epoch by val/loss \(2 of 3\)"):
        resumed.on_train_end(trainer, None)


def test_non_finite_training_fails_at_once(tmp_path, tracking_uri, data_dir):
    from calibration.forecasting.forecaster import Diverged

    cfg = _tiny_train(tmp_path, tracking_uri, data_dir, "model.train.nll.lr=1e30")
    with pytest.raises(Diverged, match="diverged: (training loss nan|non-finite)"):
        train(cfg)
    (run,) = runs(tracking_uri)
    assert run.info.status == "FAILED" and "diverged" in run.data.tags["failure"]


@pytest.mark.parametrize(
    ("override", "phrase"),
    [
        ("profile.max_epochs=-1", "profile.max_epochs=-1 must be an integer >= 1 (or null)"),
        ("profile.max_epochs=0", "profile.max_epochs=0 must be an integer >= 1"),
        ("model.train.nll.batch_size=0", "model.train.nll.batch_size=0 must be an integer"),
        ("model.train.nll.lr=-1", "model.train.nll.lr=-1 must be a finite number > 0"),
        ("model.train.nll.lr=nan", "model.train.nll.lr=nan must be a finite number > 0"),
        ("loss=cdf model.beta=-2", "loss.beta=-2 must be a finite number >= 0"),
        ("loss=cdf loss.bin_step=0", "loss.bin_step=0 must be a finite number > 0"),
        ("loss=cdf loss.temperature=0", "loss.temperature=0 must be a finite number > 0"),
        ("loss=cdf_level loss.level_width=0", "loss.level_width=0 must be a finite number > 0"),
        ("loss=cdf_level loss.levels=0", "loss.levels=0 must be an integer >= 1"),
        ("loss=cdf loss.grid=even", "loss.grid=even must be one of paper | level"),
        (
            "loss=cdf loss.pooling=pedestrian",
            "loss.pooling=pedestrian must be one of batch | scene",
        ),
        ("profile.limit_train_batches=0", "profile.limit_train_batches=0 must be a share"),
        ("+loss.nope=1", "unknown option(s) ['nope']"),
    ],
)
def test_bad_values_are_refused_before_any_run_opens(
    tmp_path, tracking_uri, data_dir, override, phrase
):
    cfg = _tiny_train(tmp_path, tracking_uri, data_dir, *override.split())
    with pytest.raises(ValueError) as err:
        train(cfg)
    assert phrase in str(err.value)
    assert runs(tracking_uri) == []


def test_evaluate_values_are_checked():
    with pytest.raises(ValueError, match="batch_size=0 must be an integer >= 1"):
        evaluate(compose_config("evaluate", ["ckpt=x.ckpt", "batch_size=0"]))


def test_published_weights_on_missing_data_open_no_run(tmp_path, tracking_uri):
    from calibration.models import build_model

    weights = tmp_path / "w.pth"
    torch.save(build_model("social_stgcnn").state_dict(), weights)
    cfg = compose_config(
        "evaluate",
        [
            "model=social_stgcnn",
            f"weights={weights}",
            "data=eth",
            f"paths.data_dir={tmp_path}/nowhere",
            f"paths.tracking_uri={tracking_uri}",
        ],
    )
    with pytest.raises(ValueError, match="nowhere does not exist"):
        evaluate(cfg)
    assert runs(tracking_uri) == []


@pytest.mark.slow  # two fresh schema migrations, one after the other (about 20 s)
def test_two_processes_start_on_one_new_store(tmp_path):
    uri = f"sqlite:///{tmp_path}/new/mlflow.db"
    code = (
        "import sys; from calibration.core.tracking import new_run\n"
        "with new_run(sys.argv[1], 'calibration', {'arch': 'x'}, 'r'): pass\n"
    )
    procs = [
        subprocess.Popen([sys.executable, "-c", code, uri], stderr=subprocess.PIPE, text=True)
        for _ in range(2)
    ]
    errors = [p.communicate(timeout=180)[1] for p in procs]
    assert [p.returncode for p in procs] == [0, 0], errors
    found = runs(uri)
    assert len(found) == 2 and {r.info.status for r in found} == {"FINISHED"}
    artifacts = mlflow.MlflowClient(uri).get_experiment_by_name("calibration").artifact_location
    assert artifacts == (tmp_path / "new" / "artifacts").as_uri()  # beside the store


@pytest.mark.parametrize(
    "sig",
    [
        signal.SIGTERM,
        signal.SIGUSR2,  # submitit's warning before a SLURM job's time limit
        pytest.param(signal.SIGINT, marks=pytest.mark.slow),
    ],
)
def test_a_signal_ends_training_non_zero_and_marks_the_run_killed(
    tmp_path, tracking_uri, data_dir, sig
):
    # verbose: Lightning's notices on the console; 200 epochs: far longer than the wait below
    args = [
        *paths(tmp_path, tracking_uri, data_dir),
        *TINY,
        "profile.max_epochs=200",
        "verbose=true",
    ]
    proc = subprocess.Popen(
        [sys.executable, "-m", "calibration.train", *args, f"hydra.run.dir={tmp_path}/h"],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        # unbuffered: through a pipe the notice below could arrive only as training ends
        env={**os.environ, "OMP_NUM_THREADS": "1", "PYTHONUNBUFFERED": "1"},
    )
    for line in proc.stdout:  # Lightning's first notice: the run is open, the Trainer built
        if "GPU available" in line:
            break
    time.sleep(1.0)
    assert proc.poll() is None, "training ended before the signal: make it longer"
    proc.send_signal(sig)
    out, _ = proc.communicate(timeout=120)
    assert proc.returncode == 128 + sig, out[-2000:]
    last = out.strip().splitlines()[-1]
    assert last.startswith(f"error: stopped by {signal.Signals(sig).name}; run ")
    assert "marked KILLED; resume with ckpt_path=" in last
    (run,) = runs(tracking_uri)
    assert run.info.status == "KILLED"


def test_report_counts_only_the_default_configuration(tracking_uri):
    """An exploratory lr=1 run, newer than the default one, is listed, not used."""
    from mlflow.entities import Metric, Param, RunTag

    from calibration.analysis.runs import DefaultCells

    client = mlflow.MlflowClient(tracking_uri)
    exp = client.create_experiment("calibration")
    tags = {
        "arch": "vlstm",
        "loss": "cdf",
        "dataset": "eth",
        "split": "in_distribution",
        "seed": "0",
        "space": "position",
        "profile": "quick",
        "cell_complete": "true",
    }
    cells = DefaultCells(dict(compose_config("report").profile))
    default = cells.key(tags)
    explore = cell_key(
        compose_config("study", ["model=vlstm", "loss=cdf", "data=eth", "model.train.cdf.lr=1"])
    )
    ids = {}
    for start, (name, key, lr) in enumerate([("default", default, "0.001"), ("lr1", explore, "1")]):
        run = client.create_run(exp, start_time=start, tags=tags | {"cell_key": key}, run_name=name)
        client.log_batch(
            run.info.run_id,
            metrics=[Metric("test/ade", 227.0 if lr == "1" else 0.5, 0, 0)],
            params=[Param("model/train/cdf/lr", lr)],
            tags=[RunTag("x", "y")],
        )
        client.set_terminated(run.info.run_id)
        ids[name] = run.info.run_id
    found = load_runs(tracking_uri, "calibration", "quick")
    assert found.runs["run_id"].tolist() == [ids["default"]]
    (reason,) = found.excluded["reason"]
    assert reason == "not part of this table: model.train.cdf.lr=1 (default 0.001)"


def test_runs_started_in_one_millisecond_come_out_in_one_order():
    """Two post-hoc runs of a sweep can share a start time; MLflow then returns them in the
    order of their random run ids. The rows, and so every bootstrap over them, must not."""
    from calibration.analysis.runs import DefaultCells, select_runs

    cells = DefaultCells(dict(compose_config("report").profile))
    rows = []
    for dataset in ["eth", "hotel", "univ", "zara1"]:
        tags = run_row("nll", "0", dataset, space="position", profile="quick", cell_complete="true")
        row = {"run_name": dataset, "status": "FINISHED", "nan_metrics": (), "params": {}}
        rows.append(tags | row | {"cell_key": cells.key(tags)})
    rows[0]["start_time"], rows[1]["start_time"] = 2, 2
    rows[2]["start_time"], rows[3]["start_time"] = 1, 1
    orders = [
        select_runs(pd.DataFrame(r), cells)[0]["run_name"].tolist() for r in (rows, rows[::-1])
    ]
    assert orders == [["eth", "hotel", "univ", "zara1"]] * 2  # newest first, then by name


def test_a_byte_order_mark_is_accepted(tmp_path):
    from calibration.data.tracks import read_tracks

    path = tmp_path / "bom.txt"
    path.write_bytes("\ufeff0\t1\t0.5\t1.5\n10\t1\t0.6\t1.6\n".encode())
    assert read_tracks(path).tolist() == [[0, 1, 0.5, 1.5], [10, 1, 0.6, 1.6]]


def test_a_window_across_a_gap_in_the_frames_is_said(caplog):
    import numpy as np

    from calibration.data.windows import build_windows

    frames = np.r_[np.arange(0, 200, 10), np.arange(300, 400, 10)]  # a 100-frame hole
    tracks = np.array([[f, p, f / 10, p] for f in frames for p in (1, 2)], float)
    with caplog.at_level("INFO", logger="calibration.data.windows"):
        windows = build_windows(tracks, "holey")
    assert len(windows) == len(frames) - 19
    assert "holey: 10 of 11 windows bridge a gap in the frame numbers" in caplog.text


def test_checkpoint_errors_do_not_pass_on_torch_advice(tmp_path):
    from calibration.forecasting.forecaster import CheckpointError

    pickled = tmp_path / "pickled.ckpt"
    torch.save({"state_dict": {}, "hyper_parameters": {"x": Path("/")}}, pickled)
    garbage = tmp_path / "garbage.ckpt"
    garbage.write_bytes(b"not a checkpoint")
    for path, what in ((pickled, "holds objects other than"), (garbage, "truncated, corrupted")):
        with pytest.raises(CheckpointError) as err:
            load_forecaster(path)
        assert what in str(err.value) and "weights_only" not in str(err.value)


def test_no_window_hint_names_the_real_option(tmp_path, data_dir):
    from calibration.data.datamodule import TrajectoryDataModule

    module = TrajectoryDataModule(str(data_dir), "eth", min_peds=500)
    with pytest.raises(ValueError, match=r"lower windows\.min_peds"):
        module.setup()


@pytest.mark.parametrize("value", ["abc", "[1.0]", "[1.0,nan]", "[a,b]"])
def test_a_bad_start_is_one_clear_line(tmp_path, value):
    from calibration.planning.closed_loop import plan

    path = tmp_path / "mine.txt"
    path.write_text("0\t1\t0.0\t0.0\n10\t1\t0.4\t0.0\n")
    cfg = compose_config("plan", [f"scene_file={path}", f"start={value}", "goal=[5.0,5.0]"])
    with pytest.raises(ValueError, match=r"start=.* must be two numbers in metres"):
        plan(cfg)


def test_episode_json_is_strict_json(tmp_path):
    import json

    import numpy as np

    from calibration.planning.closed_loop import plan

    t = np.arange(10.0)
    lines = [f"{10 * f}\t{p}\t{2 + 0.3 * t[f]}\t{4.0 * p}" for f in range(10) for p in (1, 2)]
    path = tmp_path / "mine.txt"
    path.write_text("\n".join(lines) + "\n")
    cfg = compose_config(
        "plan",
        [
            f"scene_file={path}",
            "start=[0.0,0.0]",
            "goal=[0.5,8.0]",
            f"out_dir={tmp_path / 'out'}",
            f"paths.runs_dir={tmp_path}",
            "planning.sim.max_time_s=0.8",
        ],
    )
    plan(cfg)

    def refuse(constant):
        raise ValueError(f"{constant} is not JSON")

    row = json.loads((tmp_path / "out" / "episode.json").read_text(), parse_constant=refuse)
    assert row["intrusion_ratio"] == 0 and row["min_intrusion_m"] is None  # undefined: null
