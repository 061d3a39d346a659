"""``train.validation=none``: no validation part — its windows train, no validation loop runs,
``best.ckpt`` is the last epoch; its own cell key, today's kept; recalibrations that fit on
validation windows refused in one line before any run."""

from __future__ import annotations

import mlflow
import numpy as np
import pytest
import torch
from lightning.pytorch.callbacks import Callback
from omegaconf import open_dict

from calibration.core.config import compose_config, training_errors
from calibration.data.datamodule import TrajectoryDataModule
from calibration.data.splits import build_split
from calibration.forecasting.fitting import cell_key, data_options, module_options, train
from calibration.forecasting.forecaster import read_checkpoint

CELL = ["model=vlstm", "loss=nll", "data=eth", "model.net.hidden_size=16"]


def windows(scenes) -> list[tuple]:
    """Each window as (source, first frame, its pedestrians' ids), sorted."""
    ids = np.split(scenes.ped_ids, scenes.ptr[1:-1])
    keys = zip(scenes.sources, scenes.start_frames, ids, strict=True)
    return sorted((str(s), float(f), tuple(p)) for s, f, p in keys)


@pytest.mark.parametrize("unit", ["frames", "windows"])
def test_none_trains_on_exactly_train_and_val_of_the_default_split(data_dir, unit):
    default = build_split(data_dir, "eth", unit=unit)
    none = build_split(data_dir, "eth", unit=unit, validation="none")
    assert len(default["val"]) > 0 and len(none["val"]) == 0
    assert len(none["train"]) == len(default["train"]) + len(default["val"])
    assert windows(none["train"]) == sorted(windows(default["train"]) + windows(default["val"]))
    merged = np.concatenate([default["train"].positions, default["val"].positions])
    np.testing.assert_array_equal(none["train"].positions, merged)
    np.testing.assert_array_equal(none["test"].positions, default["test"].positions)
    cfg = compose_config("train", [*CELL, "train.validation=none", f"split.unit={unit}"])
    module = TrajectoryDataModule(data_dir=str(data_dir), **data_options(cfg))
    module.setup()
    assert len(module.parts["train"]) == len(none["train"]) and len(module.parts["val"]) == 0


def test_the_validation_floor_does_not_apply_without_validation(data_dir):
    """ETH's synthetic windows reading at val_share 0.02 holds too few validation windows: refused
    under ``best``, trained under ``none`` (they join training)."""
    options = dict(unit="windows", val_share=0.02)
    with pytest.raises(ValueError, match="validation windows"):
        build_split(data_dir, "eth", **options)
    parts = build_split(data_dir, "eth", **options, validation="none")
    assert len(parts["train"]) >= 10 and len(parts["val"]) == 0


def test_none_is_its_own_cell_and_best_keeps_todays_key():
    base = compose_config("study", CELL)
    today = base.copy()
    with open_dict(today):
        del today.train["validation"]  # the cell as composed before the option existed
    assert cell_key(compose_config("study", [*CELL, "train.validation=best"])) == cell_key(today)
    assert "validation" not in module_options(base)["meta"]["data"]
    none = compose_config("study", [*CELL, "train.validation=none"])
    assert module_options(none)["meta"]["data"]["validation"] == "none"
    assert cell_key(none) != cell_key(base)
    from calibration.experiments.record import _expected_key, overrides_of

    assert "train.validation=none" in overrides_of(none)
    assert _expected_key(tuple(overrides_of(none))) == cell_key(none)


def test_an_unknown_value_is_one_line_listing_the_choices(data_dir):
    (error,) = training_errors(compose_config("study", [*CELL, "train.validation=last"]))
    assert error == "train.validation=last must be one of best | none."
    with pytest.raises(ValueError) as err:
        build_split(data_dir, "eth", validation="last")
    assert str(err.value) == "unknown train.validation 'last'; choose one of ['best', 'none']."
    recal = [*CELL, "train.validation=none", "study.recalibrations=[scale]"]
    (error,) = training_errors(compose_config("study", recal))
    assert "train.validation=none" in error and "\n" not in error


class Epochs(Callback):
    """Counts the validation loops and keeps the weights at each training epoch's end."""

    def __init__(self) -> None:
        self.validations, self.weights = 0, []

    def on_validation_epoch_start(self, trainer, pl_module) -> None:
        self.validations += 1

    def on_train_epoch_end(self, trainer, pl_module) -> None:
        self.weights.append({k: v.clone() for k, v in pl_module.state_dict().items()})


def test_none_runs_no_validation_and_keeps_the_last_epoch(tmp_path, tracking_uri, data_dir):
    from calibration.forecasting.scorecard import evaluate

    paths = [f"paths.data_dir={data_dir}", f"paths.tracking_uri={tracking_uri}"]
    cfg = compose_config(
        "train",
        [*CELL, *paths, f"paths.runs_dir={tmp_path}/runs", "profile.max_epochs=3"]
        + ["train.validation=none"],
    )
    seen = Epochs()
    trained = train(cfg, callbacks=[seen])
    assert seen.validations == 0 and len(seen.weights) == 3
    best, last = read_checkpoint(trained["ckpt_best"]), read_checkpoint(trained["ckpt_last"])
    assert best["epoch"] == last["epoch"] == 2
    for key, value in seen.weights[-1].items():
        assert torch.equal(best["state_dict"][key], value), key
    assert any(not torch.equal(v, seen.weights[0][k]) for k, v in seen.weights[-1].items())
    run = mlflow.MlflowClient(tracking_uri).get_run(trained["run_id"])
    assert run.info.status == "FINISHED" and run.data.tags["best_epoch"] == "2"
    assert not [k for k in run.data.metrics if k.startswith("val/")]
    ckpt = f"ckpt={trained['ckpt_best']}"
    assert "test/ade" in evaluate(compose_config("evaluate", [*paths, ckpt]))

    recal = compose_config("recalibrate", [*paths, ckpt, "method=scale"])
    runs = len(mlflow.MlflowClient(tracking_uri).search_runs([run.info.experiment_id]))
    with pytest.raises(ValueError) as err:
        evaluate(recal)
    assert str(err.value) == (
        "recalibration=scale fits on the validation windows, which this checkpoint trained on "
        "(train.validation=none); pass fit_split=train or a train.validation=best checkpoint."
    )
    assert len(mlflow.MlflowClient(tracking_uri).search_runs([run.info.experiment_id])) == runs
    from calibration.forecasting.posthoc import planning_spec
    from calibration.planning.predictors import PredictorSpec

    spec = PredictorSpec(kind="checkpoint", checkpoint=trained["ckpt_best"])
    with pytest.raises(ValueError, match=r"^recalibration=scale fits .*validation=none\)"):
        planning_spec(recal, spec)  # plan recalibration=scale: refused alike
    with open_dict(recal):
        recal.fit_split = "train"
    assert "test/ade" in evaluate(recal)
