"""Small MLflow helpers shared by the entry points (imports of mlflow stay inside)."""

from __future__ import annotations

import subprocess
from pathlib import Path

RUN_TAGS = ("arch", "loss", "dataset", "split", "space", "seed", "profile", "git_commit")


def git_commit() -> str:
    """The current commit (with ``-dirty`` when the tree has changes), or ``unknown``."""
    try:
        root = Path(__file__).resolve().parent.parent
        sha = subprocess.run(
            ["git", "rev-parse", "HEAD"], cwd=root, capture_output=True, text=True, check=True
        ).stdout.strip()
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no"],
            cwd=root,
            capture_output=True,
            text=True,
        ).stdout.strip()
        return sha + ("-dirty" if dirty else "")
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def prepare_tracking_uri(uri: str) -> str:
    """Create the folder of an sqlite store so a fresh clone needs no setup."""
    if uri.startswith("sqlite:///"):
        Path(uri.removeprefix("sqlite:///")).expanduser().parent.mkdir(parents=True, exist_ok=True)
    return uri


def log_to_run(
    tracking_uri: str,
    run_id: str,
    metrics: dict[str, float],
    artifacts: list[Path] = (),
    tags: dict[str, str] | None = None,
) -> None:
    """Add metrics, tags and artifact files to an existing run (e.g. the training run)."""
    from mlflow.tracking import MlflowClient

    client = MlflowClient(tracking_uri=prepare_tracking_uri(tracking_uri))
    for key, value in metrics.items():
        client.log_metric(run_id, key, float(value))
    for key, value in (tags or {}).items():
        client.set_tag(run_id, key, str(value))
    for path in artifacts:
        client.log_artifact(run_id, str(path))
