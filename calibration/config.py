"""Compose the project's Hydra configs (``configs/``) outside ``@hydra.main`` (tests, drivers)."""

from __future__ import annotations

from pathlib import Path

from omegaconf import DictConfig

CONFIG_DIR = Path(__file__).resolve().parent.parent / "configs"


def compose_config(name: str, overrides: list[str] = ()) -> DictConfig:
    """The composed config ``name`` (train | evaluate | ...) with Hydra command-line overrides."""
    from hydra import compose, initialize_config_dir
    from hydra.core.global_hydra import GlobalHydra

    GlobalHydra.instance().clear()
    with initialize_config_dir(config_dir=str(CONFIG_DIR), version_base="1.3"):
        return compose(name, overrides=list(overrides))
