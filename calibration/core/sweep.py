"""A study sweep's processes stop together.

Hydra's joblib launcher runs the cells in worker processes. Without this module, a SIGTERM to
the sweep's own process (a scheduler's preemption, ``kill <pid>``) ended it silently and left
its workers training on as orphans, and a SIGKILL to it left them running with no one to
report to. Now:

- the launcher process (:class:`StopTogether`, a Hydra callback) answers SIGTERM / SIGINT with
  one line and exit code 128 + the signal's number, and tells its workers who it is;
- each worker (:func:`follow_sweep`) watches that process; once it is gone, however it ended,
  the worker sends itself SIGTERM, so its cell's run is marked KILLED (``user_errors_exit``)
  and the same command resumes it from ``last.ckpt``; then it exits
  (:func:`leave_if_stopped` as the cell ends, or after ``grace_s`` at the latest), where
  joblib would keep it waiting for work.
"""

from __future__ import annotations

import os
import signal
import sys
import threading
import time

from hydra.experimental.callback import Callback
from omegaconf import DictConfig

#: The launcher's pid, as its workers inherit it.
SWEEP_PID = "CALIBRATION_SWEEP_PID"
_followed: set[int] = set()
_orphaned = threading.Event()
QUIET_TRACKER = "ignore:resource_tracker:UserWarning"


def _stop(signum: int, frame) -> None:
    name = signal.Signals(signum).name
    print(
        f"error: study stopped by {name}; its running cells stop too (their runs marked KILLED) "
        "and the same command resumes them.",
        file=sys.stderr,
    )
    _exit(128 + signum)  # workers notice this process is gone (follow_sweep)


def _exit(code: int = 128 + signal.SIGTERM) -> None:
    sys.stderr.flush()
    os._exit(code)


def leave_if_stopped(stopped: int | None = None) -> None:
    """Call it as a cell ends, however it ends; ``stopped``: the exit code if a signal stopped
    the cell. End this process now if its sweep is gone (a worker), or if a signal stopped a
    cell that ran in the launcher itself (one job at a time), where Hydra would go on with the
    next cell."""
    in_launcher = os.environ.get(SWEEP_PID) == str(os.getpid())
    if _orphaned.is_set() or (stopped and in_launcher):
        _exit(stopped or 128 + signal.SIGTERM)


def mark_launcher() -> None:
    """Name this process as the sweep's launcher to the workers it starts."""
    os.environ[SWEEP_PID] = str(os.getpid())


class StopTogether(Callback):
    """Hydra callback (the launcher process): one line and a non-zero exit on SIGTERM /
    SIGINT, and the launcher's pid in the environment its workers inherit."""

    def on_multirun_start(self, config: DictConfig, **kwargs) -> None:
        mark_launcher()
        # after a stop, joblib's resource tracker would list the semaphores it cleans up
        rules = [os.environ.get("PYTHONWARNINGS"), QUIET_TRACKER]
        os.environ["PYTHONWARNINGS"] = ",".join(r for r in rules if r)
        for sig in (signal.SIGTERM, signal.SIGINT):
            signal.signal(sig, _stop)


def follow_sweep(poll_s: float = 1.0, grace_s: float = 120.0) -> bool:
    """In a sweep's worker (its parent is the process named by ``SWEEP_PID``): start a daemon
    thread that sends this process SIGTERM once that parent is gone, and ends it ``grace_s``
    later if nothing did. Elsewhere (a single run, another launcher) nothing. Returns whether
    it watches; once per process."""
    parent = os.environ.get(SWEEP_PID)
    if parent is None or parent != str(os.getppid()):
        return False
    if os.getpid() in _followed:
        return True
    _followed.add(os.getpid())

    def watch() -> None:
        while os.getppid() == int(parent):
            time.sleep(poll_s)
        _orphaned.set()
        os.kill(os.getpid(), signal.SIGTERM)
        time.sleep(grace_s)  # meanwhile the cell marks its run KILLED (leave_if_stopped)
        _exit()

    threading.Thread(target=watch, name="follow-sweep", daemon=True).start()
    return True
