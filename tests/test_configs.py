"""Every config option composes, and the composed training config builds its objects."""

from __future__ import annotations

from pathlib import Path

import pytest

from calibration.config import CONFIG_DIR, compose_config
from calibration.data.datasets import DATASETS
from calibration.forecaster import Forecaster
from calibration.train import module_options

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
    from calibration.train import training_settings

    cfg = compose_config("train", [f"model={model}", "loss=cdf"])
    cdf, nll = training_settings(cfg), cfg.model.train.nll
    assert {k: cdf[k] for k in ("optimizer", "lr", "epochs", "scheduler")} == {
        "optimizer": "adam",
        "lr": 1e-3,
        "epochs": 600,
        "scheduler": None,
    }
    assert cdf["batch_size"] == nll.batch_size and cdf.get("accumulate") == nll.get("accumulate")
