"""Every config option composes, and the composed training config builds its objects."""

from __future__ import annotations

from pathlib import Path

import pytest

from calibration.core.config import CONFIG_DIR, compose_config
from calibration.data.datasets import DATASETS
from calibration.forecasting.fitting import module_options
from calibration.forecasting.forecaster import Forecaster

GROUPS = ["data", "split", "model", "loss", "profile", "trainer"]


def options(group: str) -> list[str]:
    return sorted(p.stem for p in (CONFIG_DIR / group).glob("*.yaml"))


@pytest.mark.parametrize(("group", "option"), [(g, o) for g in GROUPS for o in options(g)])
def test_every_train_option_composes_and_builds(group, option):
    cfg = compose_config("train", [f"{group}={option}"])
    if "name" in cfg[group]:  # a config option's file name is its tag value
        assert cfg[group].name == option
    assert cfg.data.name in DATASETS
    Forecaster(**module_options(cfg))  # model, loss and optimiser settings are valid


@pytest.mark.parametrize("experiment", options("experiment"))
def test_every_experiment_composes(experiment):
    cfg = compose_config("study", [f"experiment={experiment}"])
    assert "study" in cfg and cfg.planning.workers == 1


@pytest.mark.parametrize("name", sorted(p.stem for p in Path(CONFIG_DIR).glob("*.yaml")))
def test_every_entry_config_composes(name):
    assert "paths" in compose_config(name)


@pytest.mark.parametrize("model", options("model"))
def test_every_model_trains_the_cdf_loss_with_the_papers_shared_settings(model):
    from calibration.forecasting.fitting import training_settings

    cfg = compose_config("train", [f"model={model}", "loss=cdf"])
    cdf, nll = training_settings(cfg), cfg.model.train.nll
    assert {k: cdf[k] for k in ("optimizer", "lr", "epochs", "scheduler")} == {
        "optimizer": "adam",
        "lr": 1e-3,
        "epochs": 600,
        "scheduler": None,
    }
    assert cdf["batch_size"] == nll.batch_size and cdf.get("accumulate") == nll.get("accumulate")


@pytest.mark.parametrize(
    ("loss", "space"),
    [("nll", "displacement"), ("mhd", "position"), ("cdf", "position"), ("cdf_level", "position")],
)
def test_each_loss_trains_in_its_own_space_unless_overridden(loss, space):
    """NLL baselines train as the originals (per-step displacement Gaussians); ``space=``
    overrides, and the space is the module's, never an option of the loss itself."""
    cfg = compose_config("train", [f"loss={loss}"])
    options = module_options(cfg)
    assert cfg.space == space and options["space"] == space and "space" not in options["loss"]
    other = {"position": "displacement", "displacement": "position"}[space]
    assert (
        module_options(compose_config("train", [f"loss={loss}", f"space={other}"]))["space"]
        == other
    )


def test_validation_metrics_are_in_position_space_whichever_space_trains():
    """Same weights, either training space: every validation metric but the loss agrees."""
    import torch

    from calibration.data.datamodule import SceneBatch

    torch.manual_seed(0)
    obs = torch.randn(2, 3, 8, 2).cumsum(2)
    fut = obs[:, :, -1:] + torch.randn(2, 3, 12, 2).cumsum(2) * 0.3
    mask = torch.tensor([[True, True, False], [True, True, True]])
    batch = SceneBatch(obs, fut, mask, torch.zeros(2, 3, dtype=torch.long), torch.arange(2))
    logged = []
    for space in ("position", "displacement"):
        cfg = compose_config("train", ["model=vlstm", "loss=nll", f"space={space}"])
        module = Forecaster(**module_options(cfg)).eval()
        torch.manual_seed(1)
        for p in module.parameters():
            p.data.normal_(0, 0.1)
        module.log = lambda *a, **k: None
        with torch.no_grad():
            loss = module._shared_step(batch, "val")
        metrics = {"nll": module.val_nll.compute(), "ade": module.val_ade.compute()}
        metrics |= {k: v for k, v in module.val_esv.compute().items()}
        logged.append((loss, metrics))
    (loss_pos, pos), (loss_disp, disp) = logged
    assert not torch.isclose(loss_pos, loss_disp)  # the loss is each space's own
    assert pos.keys() == disp.keys() and len(pos) > 3
    for key in pos:
        torch.testing.assert_close(pos[key], disp[key], msg=key)
