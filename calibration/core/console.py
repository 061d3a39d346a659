"""What the entry points print, and where everything else goes.

- Library log lines (Lightning's notices and tips, MLflow's) pass once through the root
  logger, whose handlers Hydra sets up: the job's log file under ``runs/hydra/`` gets them all,
  the console only warnings and errors.
- A study cell prints two lines to the console: what it does as it starts (``say``) and, as it
  ends, its seconds, key metrics and the sweep's cells-done / cells-total with the time left.
  All else it prints (Lightning's model summary and progress bar, evaluation tables, warnings)
  goes to its log file.

``verbose=true`` (``-v`` for ``calibration.reproduce``) leaves every line on the console.
"""

from __future__ import annotations

import json
import logging
import os
import sys
import threading
import time
import traceback
from collections.abc import Iterator
from contextlib import contextmanager, redirect_stderr, redirect_stdout
from pathlib import Path
from typing import TextIO

from hydra.experimental.callback import Callback
from omegaconf import DictConfig, OmegaConf

from calibration.core.registry import label
from calibration.core.sweep import SWEEP_PID, mark_launcher

LIBRARY_LOGGERS = ("lightning", "lightning.pytorch", "lightning.fabric", "mlflow")
#: Metrics shown in a cell's end line, with their digits.
KEY_METRICS = {
    "test/ade": ".3f",
    "test/mean_abs_desv": ".3f",
    "test/nll": ".2f",
    "plan/success_rate": ".2f",
    "plan/collision_rate": ".2f",
}


def progress_file(sweep_dir: str | Path) -> Path:
    """The progress file of the sweep whose launcher this process is, or works for: one per
    launcher, so sweeps sharing a folder (``runs/hydra/study``) count their own cells."""
    return Path(sweep_dir) / f"progress-{os.environ.get(SWEEP_PID, os.getpid())}.jsonl"


# Hydra's own log level (``hydra.hydra_logging`` in configs/study.yaml): its launcher lists
# every job at INFO, which only ``verbose=true`` shows.
OmegaConf.register_new_resolver(
    "log_level", lambda verbose: "INFO" if verbose else "WARNING", replace=True
)

#: The console's (stdout, stderr) while a cell's own output goes to its log file.
_console: tuple[TextIO, TextIO] | None = None


def say(message: str, error: bool = False) -> None:
    """One line for the console (stderr if ``error``), even inside a cell."""
    streams = _console or (sys.stdout, sys.stderr)
    print(message, file=streams[error], flush=True)


def _console_handlers() -> list[logging.Handler]:
    return [
        h
        for h in logging.getLogger().handlers
        if isinstance(h, logging.StreamHandler) and not isinstance(h, logging.FileHandler)
    ]


def route_logging(cfg: DictConfig) -> None:
    """Send library log lines once through the root logger; the console shows warnings and up
    unless ``cfg.verbose``. Call at the start of an entry point (after Hydra set up logging)."""
    os.environ["MLFLOW_CONFIGURE_LOGGING"] = "false"  # MLflow's own stderr handler, on import
    import lightning  # noqa: F401 - it adds its own stderr handler on import: import it first

    for name in LIBRARY_LOGGERS:
        log = logging.getLogger(name)
        for handler in list(log.handlers):
            if isinstance(handler, logging.StreamHandler) and not isinstance(
                handler, logging.FileHandler
            ):
                log.removeHandler(handler)
        log.propagate = True
    logging.getLogger("alembic").setLevel(logging.WARNING)  # MLflow's store migrations
    if not cfg.get("verbose", False):
        for handler in _console_handlers():
            handler.setLevel(logging.WARNING)


def model_summary():
    """Lightning's model summary as log lines (the log file; the console only if verbose)."""
    from lightning.pytorch.callbacks import ModelSummary

    return ModelSummary(max_depth=1)


def _log_file(cfg: DictConfig, name: str) -> Path:
    """The job's Hydra log file, or ``<runs_dir>/logs/<cell>.log`` outside Hydra."""
    targets = _file_targets()
    if targets:
        return sorted(targets)[0]
    return Path(cfg.paths.runs_dir) / "logs" / (name.replace("/", "_").replace(" ", "") + ".log")


def _metrics_text(cfg: DictConfig, run_id: str) -> str:
    import mlflow

    metrics = mlflow.MlflowClient(tracking_uri=cfg.paths.tracking_uri).get_run(run_id).data.metrics
    shown = [
        f"{label(key)} {metrics[key]:{fmt}}" for key, fmt in KEY_METRICS.items() if key in metrics
    ]
    return "  ".join(shown + ([timeout_split(metrics)] if "plan/timeout_rate" in metrics else []))


def timeout_split(metrics: dict[str, float], prefix: str = "plan") -> str:
    """``TR 0.20 (frozen 0.15, time_limit 0.05)``: the timeout rate and its causes above 0."""
    causes = {
        key.removeprefix(f"{prefix}/timeout_").removesuffix("_rate"): value
        for key, value in metrics.items()
        if key.startswith(f"{prefix}/timeout_") and key != f"{prefix}/timeout_rate" and value > 0
    }
    split = ", ".join(f"{cause} {value:.2f}" for cause, value in sorted(causes.items()))
    return f"TR {metrics[f'{prefix}/timeout_rate']:.2f}" + (f" ({split})" if split else "")


def _progress(seconds: float, cell: str) -> str:
    """``[done/total] … ~N min left`` from the sweep's progress file (empty outside a sweep)."""
    from hydra.core.hydra_config import HydraConfig
    from hydra.types import RunMode

    if not HydraConfig.initialized() or HydraConfig.get().mode != RunMode.MULTIRUN:
        return ""
    path = progress_file(HydraConfig.get().sweep.dir)
    if not path.is_file():
        return ""
    with path.open("a") as handle:  # one short O_APPEND write: safe beside parallel jobs
        handle.write(json.dumps({"cell": cell, "seconds": round(seconds, 1)}) + "\n")
    head, *entries = [json.loads(line) for line in path.read_text().splitlines() if line]
    done = [e for e in entries if "cell" in e]
    total, elapsed = head["total"], time.time() - head["start"]
    left = elapsed / len(done) * max(total - len(done), 0)
    return f"[{len(done)}/{total}, {_duration(left)} left] "


def _duration(seconds: float) -> str:
    if seconds < 90:
        return f"{seconds:.0f} s"
    return f"{seconds / 60:.0f} min" if seconds < 5400 else f"{seconds / 3600:.1f} h"


class Cell:
    """Handle of a running cell: ``done(run_id)`` or ``failed(error)`` prints its end line."""

    def __init__(self, cfg: DictConfig, name: str, log: Path) -> None:
        self.cfg, self.name, self.log, self.start = cfg, name, log, time.perf_counter()

    def done(self, run_id: str) -> None:
        seconds = time.perf_counter() - self.start
        progress = _progress(seconds, self.name)
        _end(f"{progress}done {self.name} in {seconds:.0f} s  {_metrics_text(self.cfg, run_id)}")

    def failed(self, error: BaseException) -> None:
        seconds = time.perf_counter() - self.start
        traceback.print_exception(error)  # into the log file
        progress = _progress(seconds, self.name)
        message = f"{progress}FAILED {self.name} after {seconds:.0f} s: {type(error).__name__}: "
        _end(f"{message}{error} (log: {self.log})", error=True)


def _end(line: str, error: bool = False) -> None:
    """A cell's end line: on the console, and in the sweep's progress file, from which a
    launcher whose jobs run elsewhere (SLURM) echoes it (:class:`EchoProgress`)."""
    say(line, error)
    from hydra.core.hydra_config import HydraConfig

    if HydraConfig.initialized() and (path := progress_file(HydraConfig.get().sweep.dir)).is_file():
        with path.open("a") as handle:
            handle.write(json.dumps({"line": line, "error": error}) + "\n")


_echo: EchoProgress | None = None


class EchoProgress:
    """Print each end line that cells running elsewhere (SLURM) add to the progress file
    ``path``: a daemon thread of the launcher, and :meth:`flush` as the sweep ends."""

    def __init__(self, path: Path, poll_s: float = 2.0) -> None:
        self.path, self.poll_s, self.seen = path, poll_s, 0
        self.lock = threading.Lock()
        threading.Thread(target=self._follow, name="echo-progress", daemon=True).start()

    def flush(self) -> None:
        with self.lock:
            lines = self.path.read_text().splitlines() if self.path.is_file() else []
            for line in lines[self.seen :]:
                entry = json.loads(line) if line else {}
                if "line" in entry:
                    say(entry["line"], entry.get("error", False))
            self.seen = max(self.seen, len(lines))

    def _follow(self) -> None:
        while True:
            self.flush()
            time.sleep(self.poll_s)


def quiet_sacct() -> None:
    """On a cluster without SLURM accounting, ``sacct`` fails at every poll of submitit's job
    watcher (a warning and sacct's own stderr line every few seconds); submitit then follows
    the jobs through their result files anyway. Say so once, and let the watcher ask a command
    that answers nothing instead (``true``: the same empty job states, no noise)."""
    import shutil
    import subprocess

    from submitit.slurm.slurm import SlurmInfoWatcher

    if shutil.which("sacct") is None:
        return
    probe = subprocess.run(["sacct", "-n", "-X", "-j", "1"], capture_output=True, text=True)
    if probe.returncode == 0:
        return
    say(
        f"note: SLURM accounting is off here ({probe.stderr.strip() or 'sacct fails'}); the "
        "jobs are followed through their result files."
    )
    SlurmInfoWatcher._make_command = lambda self: ["true"]


@contextmanager
def study_cell(cfg: DictConfig, name: str) -> Iterator[Cell]:
    """Run one cell with its prints, warnings and log lines in its log file (unless verbose)."""
    global _console
    log = _log_file(cfg, name)
    if cfg.get("verbose", False):
        yield Cell(cfg, name, log)
        return
    log.parent.mkdir(parents=True, exist_ok=True)
    root = logging.getLogger()
    own = logging.FileHandler(log) if log not in _file_targets() else None
    if own is not None:
        root.addHandler(own)
    levels = {h: h.level for h in _console_handlers()}
    for handler in levels:
        handler.setLevel(logging.CRITICAL + 1)
    _console = (sys.stdout, sys.stderr)
    try:
        with open(log, "a", buffering=1) as out, redirect_stdout(out), redirect_stderr(out):
            yield Cell(cfg, name, log)
    finally:
        _console = None
        for handler, level in levels.items():
            handler.setLevel(level)
        if own is not None:
            root.removeHandler(own)
            own.close()


def _file_targets() -> set[Path]:
    """Files the root logger writes to (Hydra's job log), less ``/dev/null``."""
    return {
        Path(h.baseFilename)
        for h in logging.getLogger().handlers
        if isinstance(h, logging.FileHandler) and h.baseFilename != os.devnull
    }


def count_jobs(config: DictConfig) -> int:
    """Jobs of the sweep that ``config`` (the multirun's config) launches."""
    from hydra._internal.core_plugins.basic_sweeper import BasicSweeper
    from hydra.core.override_parser.overrides_parser import OverridesParser

    params = [f"{k}={v}" for k, v in (config.hydra.sweeper.get("params") or {}).items()]
    overrides = OverridesParser.create().parse_overrides(params + list(config.hydra.overrides.task))
    return sum(len(batch) for batch in BasicSweeper.split_arguments(overrides, None))


class SweepProgress(Callback):
    """Hydra callback: record the sweep's job count and start time for the cells' end lines."""

    def on_multirun_start(self, config: DictConfig, **kwargs) -> None:
        os.environ["MLFLOW_CONFIGURE_LOGGING"] = "false"  # store migrations: log, not console
        total = count_jobs(config)
        mark_launcher()
        path = progress_file(config.hydra.sweep.dir)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps({"total": total, "start": time.time()}) + "\n")
        say(f"{total} cells; their output goes to {config.hydra.sweep.dir}/<cell>/")
        launcher = str(OmegaConf.select(config, "hydra.launcher._target_", default=""))
        if launcher.endswith("SlurmLauncher"):  # the cells print on the cluster's nodes
            global _echo  # not an attribute: submitit pickles the callbacks with each job
            quiet_sacct()
            _echo = EchoProgress(path)

    def on_multirun_end(self, config: DictConfig, **kwargs) -> None:
        if _echo is not None:
            _echo.flush()
