"""Shared fixtures: a synthetic ETH/UCY tree (always), the real data and published weights
(when present: their checks are skipped otherwise, and the summary says how to enable them),
and one migrated MLflow sqlite store per session."""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import pytest
from synthetic import write_tree

REAL_DATA_HINT = (
    "set CALIBRATION_DATA=<ETH/UCY folder> (or run `make data`) and "
    "CALIBRATION_REFERENCE=<published weights folder>"
)


@pytest.fixture(scope="session")
def data_dir(tmp_path_factory) -> Path:
    """A small deterministic ETH/UCY tree (``tests/synthetic.py``), written once per session."""
    return write_tree(tmp_path_factory.mktemp("eth_ucy"))


@pytest.fixture(scope="session")
def real_data() -> Path:
    """The real ETH/UCY root from CALIBRATION_DATA (or data/eth_ucy); skip when absent."""
    root = Path(os.environ.get("CALIBRATION_DATA", "data/eth_ucy"))
    if not (root / "all_data").is_dir():
        pytest.skip(f"real-data check: ETH/UCY data not found at {root}")
    return root


@pytest.fixture(scope="session")
def reference() -> Path:
    """The published-weights root (social_stgcnn/, dstigcn/, …) from CALIBRATION_REFERENCE
    (or reference/); skip when absent."""
    root = Path(os.environ.get("CALIBRATION_REFERENCE", "reference"))
    if not (root / "social_stgcnn").is_dir():
        pytest.skip(f"real-data check: published weights not found at {root}")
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


def pytest_terminal_summary(terminalreporter) -> None:
    """One line saying how to run the real-data checks, when any were skipped."""
    skipped = [
        r for r in terminalreporter.stats.get("skipped", []) if "real-data check" in str(r.longrepr)
    ]
    if skipped:
        terminalreporter.write_line(
            f"{len(skipped)} real-data checks skipped; to run them, {REAL_DATA_HINT}."
        )


@pytest.fixture(autouse=True)
def _results_record(tmp_path, monkeypatch) -> Path:
    """Studies write their results record under the test's folder, never the repository's."""
    folder = tmp_path / "results"
    monkeypatch.setenv("CALIBRATION_RESULTS", str(folder))
    return folder
