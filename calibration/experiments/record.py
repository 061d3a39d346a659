"""The results record: every finished study cell as a folder that can be committed.

``results/<profile>/<run name>-<cell key>/`` holds

- ``record.json``: the cell's key and overrides, its provenance (commit, machine, torch,
  device, torch's thread count, wall time), the hash of every file, and its MLflow runs (the
  training run first, then its side runs: recalibrations, side evaluations) with tags, params
  and status;
- ``files-<digest>/``: ``history.json.gz`` (every metric's history: step, timestamp, value)
  and the cell's files as they lie under its checkpoint folder (``best.ckpt`` without the
  optimiser state and the store's run id, its bytes kept when the cell is exported again;
  ``eval/predictions.npz``, ``plan/episodes.csv``, the recalibration fits, ...); no rollout
  figures, no ``last.ckpt`` and no predictions of side evaluations other than recalibrations
  (too large to commit; ``calibration.plan`` redraws the figures).
  ``<digest>`` hashes the files, so a record whose files do not change keeps its folder.

Writes are atomic under a per-cell lock: the files go into a new ``files-<digest>`` folder
(each file renamed into place), ``record.json`` is renamed onto the old one last, and only
then is the previous files folder removed. A crash or SIGTERM at any point leaves the old
record or the new one, never half of one, and two studies writing at once lose nothing.

Import (:func:`import_records`) recreates the runs in any MLflow store with MLflow's client
(``create_run`` with the original start time, ``log_batch`` with each metric's history and
timestamps, ``set_terminated`` with the end time, the training run's last), restores the files
under ``paths.checkpoints_dir/<new run id>/`` and points the path tags there. An import cut
off midway leaves the training run's copy RUNNING; the next import deletes that copy, its side
runs and files, and imports the record again. A record is refused
with one line naming its file when it is truncated, corrupted, has unknown keys or names a
commit this history lacks; a record whose cell key is not the key its overrides compose to
today is *stale*: listed, never imported. The other records still load.
"""

from __future__ import annotations

import gzip
import hashlib
import json
import os
import shutil
import subprocess
import tempfile
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from dataclasses import dataclass, field
from functools import cache
from pathlib import Path

FORMAT = 1
RECORD = "record.json"
HISTORY = "history.json.gz"
#: Keys of record.json and of each of its runs.
RECORD_KEYS = {"format", "cell_key", "profile", "overrides", "provenance", "files_dir", "files"}
RECORD_KEYS |= {"runs"}
RUN_KEYS = {"run_id", "run_name", "status", "start_time", "end_time", "tags", "params"}
RUN_KEYS |= {"artifacts"}
#: Tags that hold paths under the training run's checkpoint folder.
PATH_TAGS = (
    "ckpt_dir",
    "ckpt_best",
    "ckpt_last",
    "predictions",
    "plan_dir",
    "plan_strict_dir",
    "recalibration_file",
)
#: Path tags whose folder's files are the run's artifacts (``""``: at the artifact root).
ARTIFACT_DIRS = {"predictions": "", "plan_dir": "plan", "plan_strict_dir": "plan_strict"}
LEFT_OUT = (".png", ".pdf")  # rollout figures
ROOT = "@ckpt_dir"  # the training run's checkpoint folder, in a record's path tags
#: Groups of a Hydra override that can change a cell (``calibration.forecasting.fitting.cell_key``).
CELL_GROUPS = ("model", "loss", "data", "split", "windows", "profile", "seed", "space", "train")
PROVENANCE_TAGS = {"host": "host", "torch": "torch_version", "device": "device"}


class RecordError(ValueError):
    """A record that cannot be read: the message names its file and what is wrong."""


def _override_value(value) -> str:
    """A config leaf as Hydra override syntax."""
    if value is None:
        return "null"
    if isinstance(value, bool):
        return str(value).lower()
    if isinstance(value, int | float):
        return repr(value)
    if isinstance(value, str):
        return value if value.replace("_", "").replace("-", "").isalnum() else json.dumps(value)
    return json.dumps(value).replace('"', "'")


def _cell_leaves(cfg) -> dict:
    from omegaconf import OmegaConf

    from calibration.core.config import flat

    return flat(
        {
            g: OmegaConf.to_container(cfg[g], resolve=True)
            if OmegaConf.is_config(cfg[g])
            else cfg[g]
            for g in CELL_GROUPS
        }
    )


def overrides_of(cfg) -> list[str]:
    """Overrides of ``configs/study.yaml`` that compose to ``cfg``'s cell: its model, loss,
    data, split, space, seed and profile, then every cell leaf (``CELL_GROUPS``) that differs
    from what those give. Recorded with the run, so a results record can be checked against
    today's configuration (:func:`load_records`)."""
    from calibration.core.config import compose_config

    base = [
        f"model={cfg.model.name}",
        f"loss={cfg.loss.name}",
        f"data={cfg.data.name}",
        f"split={cfg.split.name}",
        f"space={cfg.space}",
        f"seed={cfg.seed}",
        f"profile={cfg.profile.name}",
    ]
    default = _cell_leaves(compose_config("study", base))
    ours = _cell_leaves(cfg)
    return base + [
        f"{key}={_override_value(value)}"
        for key, value in ours.items()
        if key not in default or default[key] != value
    ]


def sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def results_dir(cfg: Mapping, profile: str) -> Path:
    """``<paths.results_dir>/<profile>``."""
    return Path(str(cfg["paths"]["results_dir"])) / profile


# --------------------------------------------------------------------------- export


def _history(client, run) -> dict[str, list[list]]:
    return {
        key: [
            [m.step, m.timestamp, m.value] for m in client.get_metric_history(run.info.run_id, key)
        ]
        for key in sorted(run.data.metrics)
    }


def _run_files(run, root: Path, primary: bool) -> dict[str, str]:
    """``{path relative to root: artifact folder}`` of a run's files under ``root``."""
    tags, files = run.data.tags, {}

    def add(path: Path, artifact_dir: str) -> None:
        path = path.resolve()
        if path.is_file() and path.suffix not in LEFT_OUT and path.is_relative_to(root):
            files[path.relative_to(root).as_posix()] = artifact_dir

    # the figures read the cell's own predictions, the coverage table a recalibration's and an
    # ensemble's
    scored = primary or tags.get("recalibration") or tags.get("ensemble_runs")
    for tag, artifact_dir in ARTIFACT_DIRS.items():
        if not tags.get(tag):
            continue
        folder = Path(tags[tag]).parent if tag == "predictions" else Path(tags[tag])
        for path in sorted(folder.glob("*")) if folder.is_dir() else ():
            if path.name != "predictions.npz" or scored:
                add(path, artifact_dir)
    if tags.get("recalibration_file"):
        add(Path(tags["recalibration_file"]), "")
    if primary and tags.get("ckpt_best"):
        add(Path(tags["ckpt_best"]), "")
    return files


def checkpoint_bytes(path: Path) -> bytes:
    """A checkpoint as the record keeps it: without its optimiser and scheduler state, and
    without the store's run it names (``tracking``: import names the run it makes)."""
    import io

    import torch

    ckpt = torch.load(path, map_location="cpu", weights_only=False)
    for key in ("optimizer_states", "lr_schedulers", "tracking"):
        ckpt.pop(key, None)
    out = io.BytesIO()
    torch.save(ckpt, out)
    return out.getvalue()


def _copy(source: Path, target: Path, kept: Path | None = None) -> None:
    """Copy ``source`` to ``target``; a checkpoint as :func:`checkpoint_bytes` keeps it, or,
    when ``kept`` (the record's file before) holds the same, ``kept`` byte for byte, so that a
    cell exported again (e.g. planned again) keeps its checkpoint's bytes."""
    target.parent.mkdir(parents=True, exist_ok=True)
    if source.suffix != ".ckpt":
        shutil.copyfile(source, target)
        return
    data = checkpoint_bytes(source)
    if kept is not None and kept.is_file() and checkpoint_bytes(kept) == data:
        shutil.copyfile(kept, target)
    else:
        target.write_bytes(data)


def _atomic_json(path: Path, data, compress: bool = False) -> None:
    text = json.dumps(data, indent=None if compress else 1, sort_keys=True, allow_nan=True)
    handle, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.")
    try:
        with os.fdopen(handle, "wb") as out:
            out.write(gzip.compress(text.encode(), mtime=0) if compress else text.encode())
            out.flush()
            os.fsync(out.fileno())
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    finally:
        Path(tmp).unlink(missing_ok=True)


@contextmanager
def _cell_lock(folder: Path) -> Iterator[None]:
    import fcntl

    locks = folder.parent / ".locks"
    locks.mkdir(parents=True, exist_ok=True)
    with open(locks / folder.name, "w") as handle:
        fcntl.flock(handle, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(handle, fcntl.LOCK_UN)


def record_name(run) -> str:
    return f"{run.info.run_name}-{run.data.tags['cell_key']}"


def export_cell(tracking_uri: str, run_id: str, out: Path) -> Path:
    """Write the record of the training run ``run_id`` (and its side runs) under ``out``
    (``results/<profile>``); returns the record's folder."""
    from mlflow.tracking import MlflowClient

    client = MlflowClient(tracking_uri=tracking_uri)
    run = client.get_run(run_id)
    tags = run.data.tags
    root = Path(tags["ckpt_dir"]).resolve()
    sides = client.search_runs(
        [run.info.experiment_id],
        f"tags.side_of = '{run_id}'",
        order_by=["attributes.start_time ASC"],
        max_results=10000,
    )
    runs = [(run, True), *((side, False) for side in sides)]
    artifacts = {r.info.run_id: _run_files(r, root, primary) for r, primary in runs}
    folder = out / record_name(run)
    out.mkdir(parents=True, exist_ok=True)
    with _cell_lock(folder):
        staging = Path(tempfile.mkdtemp(dir=out, prefix=f".{folder.name}."))
        before = (
            folder / json.loads((folder / RECORD).read_text())["files_dir"]
            if (folder / RECORD).is_file()
            else None
        )
        try:
            for rel in sorted({rel for files in artifacts.values() for rel in files}):
                _copy(root / rel, staging / rel, before / rel if before else None)
            history = {r.info.run_id: _history(client, r) for r, _ in runs}
            _atomic_json(staging / HISTORY, history, compress=True)
            files = {
                p.relative_to(staging).as_posix(): sha256(p)
                for p in sorted(staging.rglob("*"))
                if p.is_file()
            }
            digest = hashlib.sha256(json.dumps(files, sort_keys=True).encode()).hexdigest()[:12]
            files_dir = f"files-{digest}"
            record = {
                "format": FORMAT,
                "cell_key": tags["cell_key"],
                "profile": tags.get("profile"),
                "overrides": json.loads(tags.get("cell_overrides", "null")) or _tag_overrides(tags),
                "provenance": provenance(run),
                "files_dir": files_dir,
                "files": files,
                "runs": [_run_entry(r, artifacts[r.info.run_id], root) for r, _ in runs],
            }
            folder.mkdir(exist_ok=True)
            if not (folder / files_dir).is_dir():
                os.replace(staging, folder / files_dir)
            _atomic_json(folder / RECORD, record)
        finally:
            shutil.rmtree(staging, ignore_errors=True)
        for old in folder.glob("files-*"):
            if old.name != files_dir:
                shutil.rmtree(old, ignore_errors=True)
    return folder


def _tag_overrides(tags: Mapping[str, str]) -> list[str]:
    """A run's cell as overrides, from its tags (runs made before the tag ``cell_overrides``)."""
    return [
        f"model={tags['arch']}",
        f"loss={tags['loss']}",
        f"data={tags['dataset']}",
        f"split={tags['split']}",
        f"space={tags['space']}",
        f"seed={tags['seed']}",
        f"profile={tags['profile']}",
    ]


def _portable(tags: Mapping[str, str], root: Path) -> dict[str, str]:
    """Tags with each path under the checkpoint folder ``root`` written ``@ckpt_dir/<rel>``
    (where it lies on the importing machine is not known yet); other path tags dropped."""
    out = {}
    for key, value in sorted(tags.items()):
        if key in PATH_TAGS:
            path = Path(value).resolve()
            if not path.is_relative_to(root):
                continue
            rel = path.relative_to(root).as_posix()
            value = ROOT if rel == "." else f"{ROOT}/{rel}"
        out[key] = value
    return out


def _run_entry(run, files: Mapping[str, str], root: Path) -> dict:
    info = run.info
    return {
        "run_id": info.run_id,
        "run_name": info.run_name,
        "status": info.status,
        "start_time": info.start_time,
        "end_time": info.end_time,
        "tags": _portable(run.data.tags, root),
        "params": dict(sorted(run.data.params.items())),
        "artifacts": dict(sorted(files.items())),
    }


def provenance(run) -> dict:
    """Commit, machine, torch version, device, torch's CPU thread count as training ran
    (``threads``; null for a run that did not tag it), wall time of a training run and, where
    the run has the tag, the peak resident memory of its cell's job (``peak_rss_mib``)."""
    tags = run.data.tags
    out = {name: tags.get(tag, "unknown") for name, tag in PROVENANCE_TAGS.items()}
    out["git_commit"] = tags.get("git_commit", "unknown")
    out["threads"] = int(tags["torch_threads"]) if tags.get("torch_threads") else None
    wall = tags.get("cell_wall_s")
    if wall is None and run.info.end_time and run.info.start_time:
        wall = (run.info.end_time - run.info.start_time) / 1000
    out["wall_s"] = round(float(wall), 1) if wall is not None else None
    if tags.get("peak_rss_mib"):  # since 2026-12-22: the job's peak resident memory
        out["peak_rss_mib"] = int(tags["peak_rss_mib"])
    return out


def export_profile(tracking_uri: str, experiment: str, profile: str, out: Path) -> list[Path]:
    """Records of every complete, finished training run of ``profile`` (a study cell), and of
    every cell whose training diverged (FAILED, tag ``failure``: a seed that diverges is a
    result too; the report lists it, and the study does not train it again)."""
    from mlflow.tracking import MlflowClient

    client = MlflowClient(tracking_uri=tracking_uri)
    exp = client.get_experiment_by_name(experiment)
    if exp is None:
        return []
    runs = client.search_runs([exp.experiment_id], f"tags.profile = '{profile}'", max_results=50000)

    def recorded(run) -> bool:
        tags = run.data.tags
        if "cell_key" not in tags or "side_of" in tags or "record_of" in tags:
            return False
        finished = run.info.status == "FINISHED" and tags.get("cell_complete") == "true"
        diverged = run.info.status == "FAILED" and tags.get("failure", "").startswith("diverged")
        return finished or diverged

    return [export_cell(tracking_uri, run.info.run_id, out) for run in runs if recorded(run)]


# --------------------------------------------------------------------------- reading


@dataclass
class Loaded:
    """Records read from a folder: usable, stale (``(folder, why)``) and refused (messages)."""

    records: list[tuple[Path, dict]] = field(default_factory=list)
    stale: list[tuple[Path, str]] = field(default_factory=list)
    refused: list[str] = field(default_factory=list)


def _commit_known(commit: str) -> bool:
    """Whether ``commit`` (``-dirty`` stripped) is in this checkout's history (True outside a
    git checkout: nothing to check against)."""
    root = Path(__file__).resolve().parents[2]
    if not (root / ".git").exists():
        return True
    sha = commit.removesuffix("-dirty")
    found = subprocess.run(
        ["git", "cat-file", "-e", f"{sha}^{{commit}}"], cwd=root, capture_output=True
    )
    return found.returncode == 0


def read_record(folder: Path) -> dict:
    """``record.json`` of ``folder``, checked: keys, format, files and their hashes, commit."""
    path = folder / RECORD
    try:
        record = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise RecordError(
            f"{path}: unreadable or truncated ({err}); export the cell again"
        ) from None
    if not isinstance(record, dict):
        raise RecordError(f"{path}: not a record (a JSON object is expected)")
    unknown = sorted(set(record) - RECORD_KEYS) + [
        f"runs[{i}].{k}"
        for i, run in enumerate(record.get("runs") or [])
        for k in sorted(set(run) - RUN_KEYS)
    ]
    missing = sorted(RECORD_KEYS - set(record))
    if unknown or missing:
        what = "; ".join(
            part
            for part in (
                f"unknown key(s) {', '.join(unknown)}" if unknown else "",
                f"missing key(s) {', '.join(missing)}" if missing else "",
            )
            if part
        )
        raise RecordError(f"{path}: {what}; it was not written by calibration.experiments.record")
    if record["format"] != FORMAT:
        raise RecordError(f"{path}: format {record['format']!r}, this code reads {FORMAT}")
    for rel, digest in record["files"].items():
        file = folder / record["files_dir"] / rel
        if not file.is_file():
            raise RecordError(f"{path}: its file {file} is missing")
        if sha256(file) != digest:
            raise RecordError(f"{file}: corrupted (its SHA-256 is not the one {path} lists)")
    commit = record["provenance"].get("git_commit", "unknown")
    if commit != "unknown" and not _commit_known(commit):
        raise RecordError(
            f"{path}: commit {commit} is not in this history; fetch it, export the cell from a "
            "checkout of this repository, or, if that commit was lost, re-point the record "
            "(docs/records.md, Lost commits)"
        )
    return record


@cache
def _expected_key(overrides: tuple[str, ...]) -> str:
    from calibration.core.config import compose_config
    from calibration.forecasting.fitting import cell_key

    return cell_key(compose_config("study", list(overrides)))


def load_records(folder: Path) -> Loaded:
    """Every record under ``folder`` (``results/<profile>``), checked (see module)."""
    loaded = Loaded()
    for cell in sorted(p for p in folder.glob("*") if p.is_dir() and not p.name.startswith(".")):
        try:
            record = read_record(cell)
        except RecordError as err:
            loaded.refused.append(str(err))
            continue
        try:
            expected = _expected_key(tuple(record["overrides"]))
        except Exception as err:  # noqa: BLE001 - overrides that no longer compose
            loaded.stale.append((cell, f"its overrides no longer compose ({err})"))
            continue
        if expected != record["cell_key"]:
            loaded.stale.append(
                (cell, f"cell key {record['cell_key']}, today's configuration gives {expected}")
            )
            continue
        loaded.records.append((cell, record))
    return loaded


# --------------------------------------------------------------------------- import


def _present(client, experiment_id: str) -> tuple[set[str], dict[str, str]]:
    """Run ids in the store and the original ids of the runs imported into it; and, per
    original id of a record whose import was cut off (its training run's copy still RUNNING:
    :func:`import_record` ends it last), that copy's id."""
    found, partial, token = set(), {}, None
    while True:
        page = client.search_runs([experiment_id], "", max_results=5000, page_token=token)
        for run in page:
            found.add(run.info.run_id)
            original = run.data.tags.get("record_of")
            if original is None:
                continue
            found.add(original)
            if run.info.status == "RUNNING" and "side_of" not in run.data.tags:
                partial[original] = run.info.run_id
        token = page.token
        if not token:
            return found, partial


def _discard(client, experiment_id: str, run_id: str, ckpt_root: Path) -> None:
    """Delete a cut-off import: the training run's copy ``run_id``, its side runs and files."""
    for side in client.search_runs([experiment_id], f"tags.side_of = '{run_id}'"):
        client.delete_run(side.info.run_id)
    client.delete_run(run_id)
    shutil.rmtree(ckpt_root / run_id, ignore_errors=True)


def _rewrite_paths(tags: dict, new_root: Path, files: set[str]) -> dict:
    """``@ckpt_dir`` paths placed under ``new_root``; a file the record does not carry
    (``last.ckpt``, a side run's predictions) loses its tag."""
    out = dict(tags)
    for tag in PATH_TAGS:
        value = out.get(tag)
        if value is None:
            continue
        rel = value.removeprefix(ROOT).lstrip("/")
        folder = tag in ("ckpt_dir", "plan_dir", "plan_strict_dir")
        if not value.startswith(ROOT) or not (folder or rel in files):
            del out[tag]
        else:
            out[tag] = str(new_root / rel) if rel else str(new_root)
    return out


def import_record(client, experiment_id: str, folder: Path, record: dict, ckpt_root: Path) -> str:
    """Recreate the record's runs in the store; returns the new training run's id."""
    from mlflow.entities import Metric, Param, RunTag

    files_dir = folder / record["files_dir"]
    history = json.loads(gzip.decompress((files_dir / HISTORY).read_bytes()))
    primary, *sides = record["runs"]
    carried = set(record["files"])
    new_ids: dict[str, str] = {}
    for entry in (primary, *sides):
        tags = {k: v for k, v in entry["tags"].items() if k != "mlflow.runName"}
        tags["record_of"] = entry["run_id"]
        tags["record"] = folder.as_posix()
        for link in ("side_of", "mlflow.parentRunId"):
            if link in tags:
                tags[link] = new_ids[primary["run_id"]]
        run = client.create_run(
            experiment_id, start_time=entry["start_time"], tags={}, run_name=entry["run_name"]
        )
        run_id = run.info.run_id
        new_ids[entry["run_id"]] = run_id
        new_root = ckpt_root / new_ids[primary["run_id"]]
        tags = _rewrite_paths(tags, new_root, carried)
        params = [Param(k, v) for k, v in entry["params"].items()]
        metrics = [
            Metric(key, value, timestamp, step)
            for key, points in history[entry["run_id"]].items()
            for step, timestamp, value in points
        ]
        tag_list = [RunTag(k, v) for k, v in tags.items()]
        for i in range(0, max(len(params), len(tag_list)), 100):  # MLflow's batch limits
            client.log_batch(run_id, params=params[i : i + 100], tags=tag_list[i : i + 100])
        for i in range(0, len(metrics), 1000):
            client.log_batch(run_id, metrics=metrics[i : i + 1000])
        for rel, artifact_dir in entry["artifacts"].items():
            target = new_root / rel
            _restore(files_dir / rel, target, run_id if rel.endswith(".ckpt") else None, client)
            client.log_artifact(run_id, str(target), artifact_dir or None)
        if entry is not primary:
            client.set_terminated(run_id, entry["status"], end_time=entry["end_time"])
    # the training run ends last: until then the record reads as cut off (:func:`_present`)
    client.set_terminated(
        new_ids[primary["run_id"]], primary["status"], end_time=primary["end_time"]
    )
    return new_ids[primary["run_id"]]


def _restore(source: Path, target: Path, run_id: str | None, client) -> None:
    """Copy a record file into place; a checkpoint names its new run and store."""
    target.parent.mkdir(parents=True, exist_ok=True)
    if run_id is None:
        shutil.copyfile(source, target)
        return
    import torch

    ckpt = torch.load(source, map_location="cpu", weights_only=False)
    ckpt["tracking"] = {"run_id": run_id, "tracking_uri": client.tracking_uri}
    torch.save(ckpt, target)


@dataclass
class Imported:
    """What :func:`import_records` did: ``imported`` and ``present`` count records."""

    imported: int
    present: int
    loaded: Loaded


def import_records(
    tracking_uri: str, experiment: str, folder: Path, checkpoints_dir: Path
) -> Imported:
    """Import every usable record under ``folder`` that the store lacks (see module)."""
    from mlflow.tracking import MlflowClient

    from calibration.core.tracking import prepare_experiment

    loaded = load_records(folder)
    if not loaded.records:
        return Imported(0, 0, loaded)
    exp_id = prepare_experiment(tracking_uri, experiment)
    client = MlflowClient(tracking_uri=tracking_uri)
    present, partial = _present(client, exp_id)
    ckpt_root = Path(checkpoints_dir).resolve()
    imported = skipped = 0
    for cell, record in loaded.records:
        original = record["runs"][0]["run_id"]
        if original in partial:  # cut off last time: imported again, whole
            _discard(client, exp_id, partial[original], ckpt_root)
        elif original in present:
            skipped += 1
            continue
        import_record(client, exp_id, cell, record, ckpt_root)
        imported += 1
    return Imported(imported, skipped, loaded)


def summary(result: Imported, folder: Path) -> list[str]:
    """One line for the import, one per stale and per refused record."""
    lines = [
        f"results record {folder}: {result.imported} cell(s) imported, {result.present} "
        f"already in the store, {len(result.loaded.stale)} stale, "
        f"{len(result.loaded.refused)} refused"
    ]
    lines += [f"stale record {cell} (not counted): {why}" for cell, why in result.loaded.stale]
    lines += [f"error: {message}" for message in result.loaded.refused]
    return lines


def load_into_store(cfg: Mapping) -> list[str]:
    """Import the record of ``cfg``'s profile (``paths.results_dir/<profile>``) into its store
    (``paths.tracking_uri``); returns the lines to print (none when there is no record)."""
    paths = cfg["paths"]
    folder = results_dir(cfg, cfg["profile"]["name"])
    if not folder.is_dir():
        return []
    result = import_records(
        str(paths["tracking_uri"]),
        paths["mlflow_experiment"],
        folder,
        Path(paths["checkpoints_dir"]),
    )
    return summary(result, folder)


def run_action(action: str, cfg) -> int:
    """``python -m calibration.results <action>`` on the record of ``cfg.profile``: the exit
    code (1 when a record is refused)."""
    folder = results_dir(cfg, cfg.profile.name)
    refused = 0
    if action == "export":
        paths = cfg.paths
        written = export_profile(
            str(paths.tracking_uri), paths.mlflow_experiment, cfg.profile.name, folder
        )
        print(f"results record {folder}: {len(written)} cell(s) written")
    elif action == "import":
        for line in load_into_store(cfg) or [f"no results record at {folder}"]:
            refused += line.startswith("error:")
            print(line)
    else:
        loaded = load_records(folder)
        print(
            f"results record {folder}: {len(loaded.records)} usable, {len(loaded.stale)} stale, "
            f"{len(loaded.refused)} refused"
        )
        for cell, why in loaded.stale:
            print(f"stale record {cell} (not counted): {why}")
        for message in loaded.refused:
            print(f"error: {message}")
        refused = len(loaded.refused)
    return 1 if refused else 0
