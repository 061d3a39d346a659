"""Tiny train → checkpoint → resume → evaluate on the synthetic tree, published weights on the
real data, and CLI errors for bad input."""

from __future__ import annotations

import json
import subprocess
import sys

import mlflow
import numpy as np
import pytest
import torch

from calibration.core import registry
from calibration.core.config import compose_config
from calibration.data.splits import build_split
from calibration.forecasting.fitting import train
from calibration.forecasting.forecaster import CheckpointError, load_forecaster, load_predictor
from calibration.forecasting.scorecard import evaluate


def overrides(tmp_path, tracking_uri, data_dir, *extra):
    return [
        f"paths.runs_dir={tmp_path}/runs",
        f"paths.tracking_uri={tracking_uri}",
        f"paths.data_dir={data_dir}",
        "data=eth",
        "profile.max_epochs=1",
        "divergence.max_ade_ratio=50",  # a few batches leave a model far from trained
        "model.net.hidden_size=16",
        "model.net.embedding_size=8",
        *extra,
    ]


@pytest.mark.parametrize("loss", ["nll", "mhd", "cdf"])
@pytest.mark.parametrize("space", ["position", "displacement"])
def test_train_resume_evaluate(tmp_path, tracking_uri, data_dir, loss, space):
    base = overrides(tmp_path, tracking_uri, data_dir, f"loss={loss}", f"space={space}")
    first = train(compose_config("train", base))
    first_steps = torch.load(first["ckpt_last"], weights_only=True)["global_step"]
    resumed = train(
        compose_config("train", base + ["profile.max_epochs=2", f"ckpt_path={first['ckpt_last']}"])
    )
    assert resumed["run_id"] == first["run_id"]
    steps = torch.load(resumed["ckpt_last"], weights_only=True)["global_step"]
    assert steps == 2 * first_steps > 0  # the second epoch continued the first

    out = tmp_path / "eval"
    metrics = evaluate(
        compose_config(
            "evaluate",
            [
                f"ckpt={resumed['ckpt_best']}",
                f"out_dir={out}",
                f"paths.data_dir={data_dir}",
                f"paths.tracking_uri={tracking_uri}",
            ],
        )
    )
    assert set(metrics) == set(registry.keys("test")) and all(np.isfinite(list(metrics.values())))
    assert json.loads((out / "metrics.json").read_text()) == metrics
    pred = np.load(out / "predictions.npz")
    n_test = build_split(data_dir, "eth", "in_distribution")["test"].num_sequences
    # a cell is scored in position space, whichever space it trained in
    assert pred["pos_cov"].shape == (n_test, 12, 2, 2) and str(pred["space"]) == "position"
    np.testing.assert_allclose(
        pred["pos_mean"][:, 0], pred["obs"][:, -1] + pred["disp_mean"][:, 0], atol=1e-5
    )

    run = mlflow.MlflowClient(tracking_uri).get_run(first["run_id"])
    assert run.info.status == "FINISHED"
    tags = run.data.tags
    assert {tags[k] for k in ("arch", "loss", "dataset", "split", "space", "profile")} == {
        "vlstm",
        loss,
        "eth",
        "in_distribution",
        space,
        "quick",
    }
    assert tags["ckpt_last"] == resumed["ckpt_last"] and "git_commit" in tags
    assert set(run.data.metrics) >= {*registry.keys("test"), "val/mean_abs_desv"}

    predictor = load_predictor(resumed["ckpt_best"])
    mean, cov = predictor.predict(pred["obs"][:5])
    np.testing.assert_allclose(mean, pred["pos_mean"][:5], atol=1e-4)
    assert cov.shape == (5, 12, 2, 2)


def test_same_seed_same_numbers(tmp_path, tracking_uri, data_dir):
    runs = [
        train(compose_config("train", overrides(tmp_path / str(i), tracking_uri, data_dir)))
        for i in range(2)
    ]
    a, b = (load_forecaster(r["ckpt_last"]).state_dict() for r in runs)
    assert all(torch.equal(a[k], b[k]) for k in a)


def test_published_social_stgcnn_eth_weights_score_like_the_original(
    tmp_path, tracking_uri, real_data, reference
):
    """The original code gives best-of-20 0.725–0.737 / 1.205–1.231 with these weights."""
    metrics = evaluate(
        compose_config(
            "evaluate",
            [
                "model=social_stgcnn",
                f"weights={reference / 'social_stgcnn' / 'eth.pth'}",
                "data=eth",
                "split=leave_one_out",
                f"out_dir={tmp_path}",
                f"paths.data_dir={real_data}",
                f"paths.tracking_uri={tracking_uri}",
            ],
        )
    )
    assert 0.70 < metrics["test/bon_ade"] < 0.76 and 1.16 < metrics["test/bon_fde"] < 1.27
    assert np.load(tmp_path / "predictions.npz")["obs"].shape == (181, 8, 2)
    run = mlflow.MlflowClient(tracking_uri).search_runs(
        [mlflow.MlflowClient(tracking_uri).get_experiment_by_name("calibration").experiment_id]
    )
    assert run[0].data.tags["arch"] == "social_stgcnn" and "test/bon_ade" in run[0].data.metrics


def test_foreign_checkpoints_are_refused(tmp_path):
    with pytest.raises(CheckpointError, match="does not exist"):
        load_forecaster(tmp_path / "missing.ckpt")
    foreign = tmp_path / "foreign.ckpt"
    torch.save({"state_dict": {}, "hyper_parameters": {"lr": 1}}, foreign)
    with pytest.raises(CheckpointError, match="not written by calibration"):
        load_forecaster(foreign)
    garbage = tmp_path / "garbage.ckpt"
    garbage.write_bytes(b"not a checkpoint")
    with pytest.raises(CheckpointError, match="not a readable checkpoint"):
        load_forecaster(garbage)


@pytest.mark.parametrize(
    ("args", "phrase"),
    [
        (["calibration.train", "model=nope"], "model/nope"),
        (["calibration.train", "loss=nope"], "loss/nope"),
        (["calibration.train", "data=nope"], "data/nope"),
        (
            ["calibration.train", "paths.data_dir=/nonexistent", "paths.runs_dir=/tmp/x"],
            "does not exist",
        ),
        (["calibration.evaluate", "ckpt=/nonexistent.ckpt"], "does not exist"),
    ],
)
def test_cli_bad_input_is_one_clear_error(tmp_path, args, phrase, monkeypatch):
    monkeypatch.delenv("CALIBRATION_DATA", raising=False)
    proc = subprocess.run(
        [sys.executable, "-m", *args, f"hydra.run.dir={tmp_path}"], capture_output=True, text=True
    )
    assert proc.returncode != 0
    assert phrase in proc.stderr + proc.stdout
    assert "Traceback" not in proc.stderr


@pytest.mark.parametrize("arch", ["vlstm", "slstm", "social_stgcnn", "dstigcn"])
@pytest.mark.parametrize("loss", ["nll", "mhd", "cdf"])
def test_every_architecture_and_loss_takes_an_optimiser_step(data_dir, arch, loss):
    from calibration.data.datamodule import SceneDataset, collate_scenes
    from calibration.data.splits import build_split
    from calibration.forecasting.fitting import module_options
    from calibration.forecasting.forecaster import Forecaster

    cfg = compose_config("train", [f"model={arch}", f"loss={loss}", "data=zara"])
    torch.manual_seed(0)
    module = Forecaster(**module_options(cfg))
    scenes = build_split(data_dir, "zara", "in_distribution")["train"]
    batch = collate_scenes([SceneDataset(scenes)[i] for i in range(6)])
    optimizer = module.configure_optimizers()
    optimizer = optimizer["optimizer"] if isinstance(optimizer, dict) else optimizer
    before = [p.detach().clone() for p in module.parameters()]
    module.train()
    loss_value = module.training_step(batch, 0)
    optimizer.zero_grad()
    loss_value.backward()
    assert torch.isfinite(loss_value)
    assert all(torch.isfinite(p.grad).all() for p in module.parameters() if p.grad is not None)
    optimizer.step()
    changed = sum(not torch.equal(a, p) for a, p in zip(before, module.parameters(), strict=True))
    assert changed > 0


def test_non_finite_validation_predictions_are_a_divergence(data_dir):
    """A model that blew up mid-training (NaN weights) is named diverged in validation, so
    the study refuses to repeat it, instead of failing inside the ΔESV metric."""
    from calibration.data.datamodule import SceneDataset, collate_scenes
    from calibration.data.splits import build_split
    from calibration.forecasting.fitting import module_options
    from calibration.forecasting.forecaster import Diverged, Forecaster

    module = Forecaster(**module_options(compose_config("train", ["model=vlstm", "data=zara"])))
    scenes = build_split(data_dir, "zara", "in_distribution")["val"]
    batch = collate_scenes([SceneDataset(scenes)[i] for i in range(2)])
    module.eval().validation_step(batch, 0)  # finite: no error
    with torch.no_grad():
        next(module.parameters()).fill_(float("nan"))
    with pytest.raises(Diverged, match="diverged: non-finite predictions in validation"):
        module.validation_step(batch, 0)


@pytest.mark.parametrize("arch", ["vlstm", "slstm"])
def test_lstms_can_also_score_the_observed_transitions(data_dir, arch):
    from calibration.data.datamodule import SceneDataset, collate_scenes
    from calibration.data.splits import build_split
    from calibration.forecasting.fitting import module_options
    from calibration.forecasting.forecaster import Forecaster

    scenes = build_split(data_dir, "zara", "in_distribution")["train"]
    batch = collate_scenes([SceneDataset(scenes)[i] for i in range(4)])
    losses, horizons = [], []
    for flag in (False, True):
        cfg = compose_config("train", [f"model={arch}", f"model.net.score_observed={flag}"])
        torch.manual_seed(0)
        module = Forecaster(**module_options(cfg)).eval()  # eval: dropout off, same weights
        disp, _, observed = module.distributions(batch)
        assert observed.shape[2] == (6 if flag else 0)
        horizons.append(disp.mean)
        losses.append(module.training_step(batch, 0))
    torch.testing.assert_close(horizons[0], horizons[1])  # the horizon is unchanged
    assert not torch.isclose(losses[0], losses[1])  # the observed steps enter the loss


def test_val_nll_and_test_nll_average_the_same_entries(data_dir):
    """Both are means over (pedestrian, step): batching the scenes differently changes neither."""
    import lightning as L

    from calibration.data.datamodule import scene_loader
    from calibration.forecasting.fitting import module_options
    from calibration.forecasting.forecaster import Forecaster
    from calibration.forecasting.scoring import score

    cfg = compose_config("train", ["model.net.hidden_size=16", "model.net.embedding_size=8"])
    torch.manual_seed(0)
    module = Forecaster(**module_options(cfg)).eval()
    scenes = build_split(data_dir, "eth", "in_distribution")["test"]
    trainer = L.Trainer(
        logger=False, enable_progress_bar=False, enable_model_summary=False, accelerator="cpu"
    )
    (val,) = trainer.validate(module, scene_loader(scenes, 7, shuffle=False), verbose=False)
    metrics, _ = score(module, scenes, "position", batch_size=64)
    assert val["val/nll"] == pytest.approx(metrics["test/nll"], rel=1e-5)
