"""What the training loop's overhead cuts must leave unchanged: the optimiser's updates under
each ``trainer.optimizer_impl``, and ``train/loss`` (now one scene-weighted mean per epoch)."""

from __future__ import annotations

import mlflow
import pytest
import torch

from calibration.core.config import compose_config
from calibration.data.datamodule import scene_loader
from calibration.data.splits import build_split
from calibration.forecasting.fitting import module_options, train
from calibration.forecasting.forecaster import Forecaster

SMALL = ["model.net.hidden_size=16", "model.net.embedding_size=8"]
OPTIMIZERS = {
    "adam": ["model.train.nll.optimizer=adam", "model.train.nll.weight_decay=1e-4"],
    "sgd": ["model.train.nll.optimizer=sgd", "model.train.nll.momentum=0.9"],
    "rmsprop": ["model.train.nll.momentum=0.5"],
}


def trained_parameters(data_dir, optimizer: str, impl: str, steps: int = 6) -> list[torch.Tensor]:
    """VLSTM's parameters after ``steps`` optimiser steps from the same start and batches."""
    cfg = compose_config("train", [*SMALL, *OPTIMIZERS[optimizer]])
    torch.manual_seed(0)
    module = Forecaster(**module_options(cfg), optimizer_impl=impl)
    module.eval()  # no dropout draws to align
    opt = module.configure_optimizers()
    opt = opt["optimizer"] if isinstance(opt, dict) else opt
    scenes = build_split(data_dir, "eth", "in_distribution")["train"]
    for _, batch in zip(range(steps), scene_loader(scenes, 4, shuffle=True), strict=False):
        disp, pos, _ = module.distributions(batch)
        module.criterion(pos.mean, pos.cov, batch.fut, batch.step_mask).backward()
        opt.step()
        opt.zero_grad()
    return [p.detach().clone() for p in module.parameters()]


@pytest.mark.parametrize("optimizer", sorted(OPTIMIZERS))
def test_foreach_updates_bit_for_bit_as_the_loop_and_fused_within_1e6(data_dir, optimizer):
    loop = trained_parameters(data_dir, optimizer, "loop")
    start = trained_parameters(data_dir, optimizer, "loop", steps=0)
    assert any(not torch.equal(a, b) for a, b in zip(loop, start, strict=True))  # it trained
    foreach = trained_parameters(data_dir, optimizer, "foreach")
    assert all(torch.equal(a, b) for a, b in zip(loop, foreach, strict=True))
    if optimizer == "rmsprop":
        with pytest.raises(ValueError, match="optimizer_impl=fused does not apply to rmsprop"):
            trained_parameters(data_dir, optimizer, "fused")
        return
    fused = trained_parameters(data_dir, optimizer, "fused")
    assert max((a - b).abs().max().item() for a, b in zip(loop, fused, strict=True)) < 1e-6


def test_unknown_optimizer_impl_is_one_clear_error():
    options = module_options(compose_config("train"))
    with pytest.raises(ValueError, match="trainer.optimizer_impl=turbo .* choose one of"):
        Forecaster(**options, optimizer_impl="turbo").configure_optimizers()


def test_optimizer_impl_is_not_part_of_the_cell():
    """Completed study cells keep their keys: the update's implementation is not the cell."""
    from calibration.forecasting.fitting import cell_key

    cells = [compose_config("train", [f"trainer.optimizer_impl={i}"]) for i in ("loop", "fused")]
    assert cell_key(cells[0]) == cell_key(cells[1])


def test_train_loss_is_the_scene_weighted_epoch_mean_logged_once(monkeypatch):
    module = Forecaster(**module_options(compose_config("train", SMALL)))
    logged = []
    monkeypatch.setattr(module, "log", lambda name, value, **kw: logged.append((name, value)))
    module.on_train_epoch_start()
    for loss, scenes in ((1.0, 10), (4.0, 2), (-2.0, 4)):
        module.log_loss("train", torch.tensor(loss), scenes)
    module.log_loss("val", torch.tensor(7.0), 3)
    module.on_train_epoch_end()
    assert [name for name, _ in logged] == ["val/loss", "train/loss"]
    assert logged[1][1].item() == pytest.approx((10 * 1.0 + 2 * 4.0 - 4 * 2.0) / 16)


def test_train_loss_once_per_epoch_and_every_metric_flushed(tmp_path, tracking_uri, data_dir):
    run = train(
        compose_config(
            "train",
            [
                *SMALL,
                f"paths.runs_dir={tmp_path}/runs",
                f"paths.tracking_uri={tracking_uri}",
                f"paths.data_dir={data_dir}",
                "data=eth",
                "profile.max_epochs=2",
                "divergence.max_ade_ratio=50",
            ],
        )
    )
    client = mlflow.MlflowClient(tracking_uri)
    history = client.get_metric_history(run["run_id"], "train/loss")
    assert len(history) == 2
    assert all(torch.isfinite(torch.tensor(m.value)) for m in history)
    # the logger's buffer reached the store, every epoch's entry at its own step
    for key in ("val/ade", "time/epoch_s"):
        steps = [m.step for m in client.get_metric_history(run["run_id"], key)]
        assert len(steps) == 2 and steps[0] < steps[1]
    epochs = client.get_metric_history(run["run_id"], "epoch")  # one per write Lightning made
    assert {(m.step, m.value) for m in epochs} == {(steps[0], 0), (steps[1], 1)}


def test_scene_batches_are_the_padded_scenes(data_dir):
    """Each batch the loader gathers in one pass holds its scenes' rows, slot by slot, and
    zeros / False / −1 in the padding; the epoch covers every scene once."""
    scenes = build_split(data_dir, "eth", "in_distribution")["train"]
    seen = []
    for batch in scene_loader(scenes, 5, shuffle=True, seed=3):
        for b, s in enumerate(batch.scene_index.tolist()):
            positions, ids = scenes.scene(s)
            n = len(ids)
            assert torch.equal(batch.obs[b, :n], torch.from_numpy(positions[:, :8]))
            assert torch.equal(batch.fut[b, :n], torch.from_numpy(positions[:, 8:]))
            assert batch.mask[b, :n].all() and not batch.mask[b, n:].any()
            assert batch.ped_ids[b, :n].tolist() == ids.tolist()
            assert (batch.ped_ids[b, n:] == -1).all() and (batch.obs[b, n:] == 0).all()
            seen.append(s)
    assert sorted(seen) == list(range(len(scenes)))
