"""Shared fixtures: the real data root, and one migrated MLflow sqlite store per session."""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import pytest


@pytest.fixture(scope="session")
def data_dir() -> Path:
    """The ETH/UCY root from CALIBRATION_DATA (or data/eth_ucy); skip when absent."""
    root = Path(os.environ.get("CALIBRATION_DATA", "data/eth_ucy"))
    if not (root / "all_data").is_dir():
        pytest.skip(f"ETH/UCY data not found at {root}; set CALIBRATION_DATA or run `make data`.")
    return root


@pytest.fixture(scope="session")
def reference() -> Path:
    """The published-weights root (social_stgcnn/, dstigcn/, …) from CALIBRATION_REFERENCE
    (or reference/); skip when absent."""
    root = Path(os.environ.get("CALIBRATION_REFERENCE", "reference"))
    if not (root / "social_stgcnn").is_dir():
        pytest.skip(f"published weights not found at {root}; set CALIBRATION_REFERENCE.")
    return root


@pytest.fixture(scope="session")
def _migrated_store(tmp_path_factory) -> Path:
    """An MLflow sqlite database with its schema created once (about 5 s)."""
    import mlflow

    path = tmp_path_factory.mktemp("mlflow") / "template.db"
    mlflow.MlflowClient(tracking_uri=f"sqlite:///{path}").search_experiments()
    return path


@pytest.fixture
def tracking_uri(_migrated_store, tmp_path, monkeypatch) -> str:
    """A fresh copy of the migrated store, also exported as MLFLOW_TRACKING_URI."""
    path = tmp_path / "mlflow.db"
    shutil.copyfile(_migrated_store, path)
    uri = f"sqlite:///{path}"
    monkeypatch.setenv("MLFLOW_TRACKING_URI", uri)
    return uri
