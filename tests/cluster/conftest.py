"""The cluster tier (``make test-cluster``, ``pytest -m cluster``): a one-node SLURM cluster
and an MLflow tracking server on 127.0.0.1, started for the session and stopped by their PIDs.

SLURM comes from Debian's ``slurm-wlm`` and ``munge`` (installed with apt-get when missing);
the tier skips with one line where that or root is missing. The cluster's ``slurm.conf`` is
written under the session's temporary folder: this host, its CPUs, ``select/cons_tres``,
``proctrack/linuxproc``, no accounting, one partition ``debug``. The server keeps its runs in
its own sqlite file and its artifacts in its own folder (``--artifacts-destination``), so
clients reach them only over HTTP.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import pytest

MUNGE_SOCKET = Path("/run/munge/munge.socket.2")


def pytest_collection_modifyitems(items) -> None:
    for item in items:
        if "tests/cluster" in str(item.fspath):
            item.add_marker(pytest.mark.cluster)


def _root_with_apt() -> bool:
    return os.geteuid() == 0 and shutil.which("apt-get") is not None


def _install() -> None:
    """slurm-wlm and munge from Debian's packages, when sbatch is missing."""
    if shutil.which("sbatch"):
        return
    if not _root_with_apt():
        pytest.skip("cluster tier: needs root and apt-get to install slurm-wlm and munge")
    env = os.environ | {"DEBIAN_FRONTEND": "noninteractive"}
    for cmd in (
        ["apt-get", "update", "-qq"],
        ["apt-get", "install", "-y", "-qq", "--no-install-recommends", "slurm-wlm", "munge"],
    ):
        subprocess.run(cmd, check=True, env=env, capture_output=True)


def _wait(what: str, ready, timeout_s: float = 60.0) -> None:
    start = time.monotonic()
    while not ready():
        if time.monotonic() - start > timeout_s:
            raise RuntimeError(f"{what} did not come up within {timeout_s:.0f} s")
        time.sleep(0.5)


def _munge_alive() -> bool:
    """Whether a munged answers (a socket left by a daemon that is gone does not)."""
    made = subprocess.run(["munge", "-n"], capture_output=True)
    if made.returncode != 0:
        return False
    return subprocess.run(["unmunge"], input=made.stdout, capture_output=True).returncode == 0


def _start_munge() -> None:
    """munged, after clearing what a daemon that is gone left behind (socket, lock, PID)."""
    for sub in ("/run/munge", "/var/log/munge", "/var/lib/munge"):
        Path(sub).mkdir(parents=True, exist_ok=True)
    for stale in MUNGE_SOCKET.parent.glob("munge*"):
        stale.unlink()
    subprocess.run(["munged", "--force"], check=True, capture_output=True)
    _wait("munged", _munge_alive, 20)


def _node_line() -> str:
    """This host as slurmd sees it (``slurmd -C``: CPUs, sockets, cores, memory), so the
    node registers with what it has instead of going INVALID on a smaller machine."""
    out = subprocess.run(["slurmd", "-C"], capture_output=True, text=True, check=True).stdout
    line = next(ln for ln in out.splitlines() if ln.startswith("NodeName="))
    return f"{line} State=UNKNOWN"


def _slurm_conf(folder: Path) -> Path:
    host = socket.gethostname().split(".")[0]
    conf = folder / "slurm.conf"
    conf.write_text(
        "\n".join(
            [
                "ClusterName=calibration",
                f"SlurmctldHost={host}",
                "AuthType=auth/munge",
                "ProctrackType=proctrack/linuxproc",
                "TaskPlugin=task/none",
                "SelectType=select/cons_tres",
                "SelectTypeParameters=CR_Core_Memory",
                "SchedulerType=sched/backfill",
                "ReturnToService=2",
                "KillWait=10",
                f"StateSaveLocation={folder}/state",
                f"SlurmdSpoolDir={folder}/spool",
                f"SlurmctldPidFile={folder}/slurmctld.pid",
                f"SlurmdPidFile={folder}/slurmd.pid",
                f"SlurmctldLogFile={folder}/slurmctld.log",
                f"SlurmdLogFile={folder}/slurmd.log",
                "JobAcctGatherType=jobacct_gather/none",
                "AccountingStorageType=accounting_storage/none",
                "MpiDefault=none",
                "SlurmUser=root",
                _node_line(),
                f"PartitionName=debug Nodes={host} Default=YES MaxTime=INFINITE State=UP",
            ]
        )
        + "\n"
    )
    for sub in ("state", "spool"):
        (folder / sub).mkdir(exist_ok=True)
    return conf


def _stop(pid_file: Path, grace_s: float = 10.0) -> None:
    """SIGTERM to the daemon of ``pid_file``, SIGKILL if it is still there ``grace_s`` later."""
    if not pid_file.is_file():
        return
    with contextlib.suppress(ProcessLookupError, ValueError):
        pid = int(pid_file.read_text().split()[0])
        os.kill(pid, signal.SIGTERM)
        start = time.monotonic()
        while time.monotonic() - start < grace_s:
            os.kill(pid, 0)  # ProcessLookupError once it is gone
            time.sleep(0.2)
        os.kill(pid, signal.SIGKILL)


@pytest.fixture(scope="session")
def slurm(tmp_path_factory) -> dict[str, str]:
    """A one-node SLURM cluster; yields the environment its clients need (SLURM_CONF)."""
    if not _root_with_apt() and not shutil.which("sbatch"):
        pytest.skip("cluster tier: needs root and apt-get (slurm-wlm, munge not installed)")
    if os.geteuid() != 0:
        pytest.skip("cluster tier: needs root to start munged, slurmctld and slurmd")
    _install()
    folder = tmp_path_factory.mktemp("slurm")
    conf = _slurm_conf(folder)
    env = os.environ | {"SLURM_CONF": str(conf)}
    started_munge = not _munge_alive()
    if started_munge:
        _start_munge()
    subprocess.run(["slurmctld", "-f", str(conf)], check=True, env=env)
    subprocess.run(["slurmd", "-f", str(conf)], check=True, env=env)

    def idle() -> bool:
        out = subprocess.run(["sinfo", "-h", "-o", "%T"], env=env, capture_output=True, text=True)
        return out.stdout.strip() == "idle"

    try:
        try:
            _wait("the SLURM node", idle)
        except RuntimeError as err:
            raise RuntimeError(f"{err}\n{_diagnosis(folder, env)}") from None
        yield {"SLURM_CONF": str(conf)}
    finally:
        subprocess.run(["scancel", "--user", "root"], env=env, capture_output=True)
        _stop(folder / "slurmd.pid")
        _stop(folder / "slurmctld.pid")
        if started_munge:
            _stop(Path("/run/munge/munged.pid"))


def _diagnosis(folder: Path, env: dict[str, str]) -> str:
    """What to read when the node does not come up: its state and reason, the daemons' logs."""
    state = subprocess.run(
        ["sinfo", "-N", "-h", "-o", "%N %T %E"], env=env, capture_output=True, text=True
    )
    parts = [f"sinfo: {state.stdout.strip()} {state.stderr.strip()}"]
    for log in ("slurmctld.log", "slurmd.log"):
        path = folder / log
        tail = path.read_text().splitlines()[-15:] if path.is_file() else ["(no log)"]
        parts.append(f"--- {path}\n" + "\n".join(tail))
    return "\n".join(parts)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Server:
    """``mlflow server`` on 127.0.0.1 with its own sqlite store and artifact folder."""

    def __init__(self, folder: Path) -> None:
        self.folder, self.port, self.proc = folder, free_port(), None
        self.uri = f"http://127.0.0.1:{self.port}"

    def start(self) -> None:
        mlflow = Path(sys.executable).with_name("mlflow")
        args = [str(mlflow), "server", "--host", "127.0.0.1", "--port", str(self.port)]
        args += ["--backend-store-uri", f"sqlite:///{self.folder}/server.db"]
        args += ["--artifacts-destination", str(self.folder / "artifacts"), "--workers", "1"]
        log = open(self.folder / "server.log", "a")  # noqa: SIM115 - kept for the process
        self.proc = subprocess.Popen(args, stdout=log, stderr=log, start_new_session=True)
        _wait("the MLflow server", self.healthy, 90)

    def healthy(self) -> bool:
        try:
            with urllib.request.urlopen(f"{self.uri}/health", timeout=2):
                return True
        except OSError:
            return False

    def stop(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            os.killpg(self.proc.pid, signal.SIGTERM)
            self.proc.wait(30)
        self.proc = None


@pytest.fixture(scope="session")
def server(tmp_path_factory):
    """A running tracking server (``.uri``; ``.stop()`` / ``.start()`` on the same port)."""
    srv = Server(tmp_path_factory.mktemp("mlflow_server"))
    srv.start()
    try:
        yield srv
    finally:
        srv.stop()
