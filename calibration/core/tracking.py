"""Small MLflow helpers shared by the entry points (imports of mlflow stay inside).

Every entry point opens the store through :func:`prepare_experiment` (schema migration and
experiment creation under a file lock, so jobs starting at once on a new sqlite store do not
race) and creates its runs through :func:`new_run` or :func:`side_run`, which never leave a
run RUNNING. A sqlite store keeps its artifacts beside it (``runs/mlflow.db`` →
``runs/artifacts/``), not in the working directory's ``./mlruns``.
"""

from __future__ import annotations

import platform
import subprocess
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from pathlib import Path

RUN_TAGS = (
    "arch",
    "loss",
    "dataset",
    "split",
    "space",
    "seed",
    "profile",
    "epoch_budget",
    "git_commit",
)


class Interrupted(BaseException):
    """SIGTERM or SIGINT arrived (a BaseException, so no ``except Exception`` swallows it)."""

    def __init__(self, signum: int) -> None:
        import signal

        super().__init__(signal.Signals(signum).name)
        self.signum = signum


def end_status(error: BaseException | None) -> str:
    """The MLflow status of a run its command left with ``error`` (None: it succeeded)."""
    if error is None:
        return "FINISHED"
    return "KILLED" if isinstance(error, Interrupted | KeyboardInterrupt) else "FAILED"


def git_commit() -> str:
    """The current commit (with ``-dirty`` when the tree has changes), or ``unknown``."""
    try:
        root = Path(__file__).resolve().parents[2]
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


def _sqlite_path(uri: str) -> Path | None:
    if not uri.startswith("sqlite:///"):
        return None
    return Path(uri.removeprefix("sqlite:///")).expanduser()


def artifact_root(uri: str) -> str | None:
    """Where a new experiment of ``uri`` keeps its artifacts: ``artifacts/`` beside a sqlite
    store (as a file URI); None (the server's choice) for any other store."""
    db = _sqlite_path(uri)
    return (db.parent / "artifacts").resolve().as_uri() if db else None


@contextmanager
def _store_lock(uri: str) -> Iterator[None]:
    """An exclusive lock on ``<db>.lock`` beside a sqlite store (nothing for other stores)."""
    db = _sqlite_path(uri)
    if db is None:
        yield
        return
    import fcntl

    db.parent.mkdir(parents=True, exist_ok=True)
    with open(db.with_name(db.name + ".lock"), "w") as handle:
        fcntl.flock(handle, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(handle, fcntl.LOCK_UN)


_PREPARED: dict[tuple[str, str | None], str | None] = {}


def prepare_tracking_uri(uri: str) -> str:
    """Create and migrate a sqlite store once per process, under the store's file lock."""
    prepare_experiment(uri, None)
    return uri


def prepare_experiment(uri: str, experiment: str | None) -> str | None:
    """Migrate the store and get or create ``experiment`` (its artifacts under
    :func:`artifact_root`), all under the store's lock; returns the experiment id."""
    if (uri, experiment) in _PREPARED:
        return _PREPARED[uri, experiment]
    from mlflow.tracking import MlflowClient

    with _store_lock(uri):
        client = MlflowClient(tracking_uri=uri)  # the first use creates / migrates the schema
        client.search_experiments(max_results=1)
        exp_id = None
        if experiment is not None:
            found = client.get_experiment_by_name(experiment)
            exp_id = (
                found.experiment_id
                if found
                else client.create_experiment(experiment, artifact_location=artifact_root(uri))
            )
    _PREPARED[uri, experiment] = exp_id
    return exp_id


@contextmanager
def new_run(
    uri: str,
    experiment: str,
    tags: Mapping[str, str],
    run_name: str,
    parent_run_id: str | None = None,
) -> Iterator[str]:
    """Open a run (tags plus ``git_commit``; a child of ``parent_run_id`` if given), yield its
    id, and end it FINISHED, or FAILED / KILLED when the body raises."""
    from mlflow.tracking import MlflowClient

    exp_id = prepare_experiment(uri, experiment)
    client = MlflowClient(tracking_uri=uri)
    tags = {"git_commit": git_commit(), **{k: str(v) for k, v in tags.items()}}
    if parent_run_id:
        tags["mlflow.parentRunId"] = parent_run_id
    run_id = client.create_run(exp_id, tags=tags, run_name=run_name).info.run_id
    error = None
    try:
        yield run_id
    except BaseException as err:
        error = err
        raise
    finally:
        client.set_terminated(run_id, end_status(error))


def describe(differs: Mapping[str, object]) -> str:
    """``key=value, ...`` of what a side run changes (sorted, so one change reads one way)."""
    return ", ".join(f"{k}={v}" for k, v in sorted(differs.items()))


@contextmanager
def side_run(uri: str, parent_run_id: str, differs: Mapping[str, object]) -> Iterator[str]:
    """A child run of ``parent_run_id`` for a side evaluation (another space, N, dataset,
    recalibration, ...): the parent's tags with ``differs`` applied, plus ``side_of`` and
    ``differs``. The parent's own metrics are never touched."""
    from mlflow.tracking import MlflowClient

    parent = MlflowClient(tracking_uri=uri).get_run(parent_run_id)
    experiment = MlflowClient(tracking_uri=uri).get_experiment(parent.info.experiment_id).name
    tags = {t: parent.data.tags[t] for t in RUN_TAGS if t in parent.data.tags}
    tags |= {k: str(v) for k, v in differs.items() if k in RUN_TAGS}
    tags |= {"side_of": parent_run_id, "differs": describe(differs)}
    name = f"{parent.info.run_name}+{describe(differs)}"
    with new_run(uri, experiment, tags, name, parent_run_id) as run_id:
        yield run_id


def find_side_run(uri: str, parent_run_id: str, differs: Mapping[str, object]) -> str | None:
    """The newest side run of ``parent_run_id`` that changes exactly ``differs``, or None."""
    from mlflow.tracking import MlflowClient

    client = MlflowClient(tracking_uri=uri)
    parent = client.get_run(parent_run_id)
    query = f"tags.side_of = '{parent_run_id}' AND tags.differs = '{describe(differs)}'"
    found = client.search_runs(
        [parent.info.experiment_id], query, order_by=["attributes.start_time DESC"], max_results=1
    )
    return found[0].info.run_id if found else None


@contextmanager
def joined_side_run(uri: str, parent_run_id: str, differs: Mapping[str, object]) -> Iterator[str]:
    """The newest side run of ``parent_run_id`` that changes exactly ``differs`` (e.g. the
    evaluation a planning of the same change joins), or a new :func:`side_run`."""
    found = find_side_run(uri, parent_run_id, differs)
    if found:
        yield found
        return
    with side_run(uri, parent_run_id, differs) as run_id:
        yield run_id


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


def machine_tags(accelerator: str) -> dict[str, str]:
    """The training run's provenance tags: host, torch version, device and torch's CPU thread
    count (``torch.get_num_threads()``: read as training starts, after ``trainer.threads``)."""
    import torch

    device = "cpu"
    if accelerator in ("gpu", "cuda", "auto") and torch.cuda.is_available():
        device = f"cuda ({torch.cuda.get_device_name(0)})"
    return {
        "host": platform.node(),
        "torch_version": torch.__version__,
        "device": device,
        "torch_threads": str(torch.get_num_threads()),
    }
