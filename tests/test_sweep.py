"""A sweep's processes stop together: real processes, real signals."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time

import pytest

from calibration.core.sweep import SWEEP_PID, follow_sweep

pytestmark = pytest.mark.skipif(sys.platform == "win32", reason="POSIX signals")

#: A worker: follows its sweep, then "trains" inside the commands' signal handling, and is
#: kept waiting for work after its cell, as joblib keeps its workers.
WORKER = """
from calibration.core.config import user_errors_exit
from calibration.core.sweep import follow_sweep, leave_if_stopped
import sys, time
assert follow_sweep(poll_s=0.05)
open(sys.argv[1], "w").close()  # ready: inside its handlers
try:
    try:
        with user_errors_exit():
            time.sleep(60)
    finally:
        leave_if_stopped()
except SystemExit:
    time.sleep(60)
"""
#: The sweep's process: names itself, starts the worker, prints its pid, waits.
LAUNCHER = """
import os, subprocess, sys, time
os.environ[{var!r}] = str(os.getpid())
with open({err!r}, "w") as err:
    worker = subprocess.Popen([sys.executable, "-c", {worker!r}, {ready!r}], stderr=err)
print(worker.pid, flush=True)
time.sleep(60)
"""


def _gone(pid: int, within_s: float) -> bool:
    deadline = time.monotonic() + within_s
    while time.monotonic() < deadline:
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return True
        time.sleep(0.05)
    return False


def test_a_worker_stops_as_interrupted_once_its_sweep_is_killed(tmp_path):
    err, ready = tmp_path / "worker.err", tmp_path / "ready"
    code = LAUNCHER.format(var=SWEEP_PID, err=str(err), worker=WORKER, ready=str(ready))
    launcher = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    worker = int(launcher.stdout.readline())
    deadline = time.monotonic() + 120
    while not ready.exists() and time.monotonic() < deadline:
        time.sleep(0.05)
    launcher.kill()  # SIGKILL: the launcher can tell no one
    launcher.wait()
    assert _gone(worker, within_s=20)
    # the worker ended as a SIGTERM'd command does: one line (its run would be KILLED)
    assert err.read_text().strip().splitlines()[-1] == "error: stopped by SIGTERM."


def test_only_a_sweeps_worker_follows(monkeypatch):
    monkeypatch.delenv(SWEEP_PID, raising=False)
    assert not follow_sweep()  # a single run: its parent is a shell, nohup or a scheduler
    monkeypatch.setenv(SWEEP_PID, str(os.getppid() + 1))
    assert not follow_sweep()  # launched by another process


def test_the_sweep_answers_sigterm_with_one_line_and_143():
    code = textwrap.dedent(
        """
        import os, time
        from calibration.core.sweep import SWEEP_PID, StopTogether
        StopTogether().on_multirun_start(None)
        assert os.environ[SWEEP_PID] == str(os.getpid())
        print("ready", flush=True)
        time.sleep(60)
        """
    )
    proc = subprocess.Popen(
        [sys.executable, "-c", code], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    assert proc.stdout.readline().strip() == "ready"
    proc.send_signal(signal.SIGTERM)
    _, stderr = proc.communicate(timeout=20)
    assert proc.returncode == 128 + signal.SIGTERM
    assert stderr.strip().splitlines() == [
        "error: study stopped by SIGTERM; its running cells stop too (their runs marked "
        "KILLED) and the same command resumes them."
    ]


def test_a_cell_stopped_in_the_launcher_itself_ends_the_sweep(monkeypatch):
    """One job at a time, a cell runs in the launcher: a signal that stopped it must end the
    process (Hydra would go on with the next cell); a cell that just ended must not."""
    from calibration.core import sweep

    ended = []
    monkeypatch.setattr(sweep, "_exit", ended.append)
    monkeypatch.setenv(SWEEP_PID, str(os.getpid()))
    sweep.leave_if_stopped(None)
    assert ended == []
    sweep.leave_if_stopped(128 + signal.SIGINT)
    assert ended == [130]
    monkeypatch.setenv(SWEEP_PID, str(os.getpid() + 1))  # a worker of a live sweep
    sweep.leave_if_stopped(143)
    assert ended == [130]
