"""The project's Hydra configs (``configs/``): composing them outside ``@hydra.main`` (tests,
drivers) and the entry points' handling of user errors."""

from __future__ import annotations

import sys
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from omegaconf import DictConfig

CONFIG_DIR = Path(__file__).resolve().parent.parent / "configs"


def compose_config(name: str, overrides: list[str] = ()) -> DictConfig:
    """The composed config ``name`` (train | evaluate | ...) with Hydra command-line overrides."""
    from hydra import compose, initialize_config_dir
    from hydra.core.global_hydra import GlobalHydra

    import calibration.planning.config  # noqa: F401 - registers the config group ``planning``

    GlobalHydra.instance().clear()
    with initialize_config_dir(config_dir=str(CONFIG_DIR), version_base="1.3"):
        return compose(name, overrides=list(overrides))


@contextmanager
def user_errors_exit() -> Iterator[None]:
    """A user error (bad option, file, checkpoint) ends the command as one line, exit code 1."""
    try:
        yield
    except (ValueError, FileNotFoundError) as err:
        print(f"error: {err}", file=sys.stderr)
        sys.exit(1)
