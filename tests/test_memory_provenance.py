"""Every cell's record states the peak resident memory of its job (issue 32, item 5): the
training run's tag ``peak_rss_mib``, the largest over the cell's tries, in ``provenance``."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path
from types import SimpleNamespace

import mlflow
import pytest

from calibration.experiments.cells import add_cell_usage, own_peak_mib, peak_rss_mib
from calibration.experiments.record import provenance

HERE = Path(__file__).resolve().parent
STATUS = Path("/proc/self/status")


def status_mib(field: str) -> float:
    """A memory field of this process's ``/proc/self/status`` (kB there) [MiB]."""
    line = next(line for line in STATUS.read_text().splitlines() if line.startswith(field))
    return int(line.split()[1]) / 1024


@pytest.mark.skipif(not STATUS.is_file(), reason="needs Linux's /proc/self/status")
def test_the_peak_is_the_kernels_high_water_mark_and_grows_with_what_is_touched():
    assert own_peak_mib() == status_mib("VmHWM")
    assert peak_rss_mib() >= own_peak_mib()  # or a finished child's, if larger
    code = (
        "import numpy as np; from test_memory_provenance import status_mib; "
        "from calibration.experiments.cells import peak_rss_mib; "
        "now = status_mib('VmRSS'); a = np.ones(64 * 2**20); print(now, peak_rss_mib())"
    )  # 512 MiB of float64, every page written, on top of what the process holds now; not the
    # parent's memory before the exec (ru_maxrss of the child would count it: pytest's ~1 GiB)
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(HERE), *sys.path])}
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True, env=env
    )
    now, peak = map(float, out.stdout.split())
    assert 500 < peak - now < 540


def test_a_cell_keeps_its_largest_peak_over_its_tries_and_the_record_states_it(tracking_uri):
    client = mlflow.MlflowClient(tracking_uri)
    exp = client.create_experiment("memory")
    now = peak_rss_mib()
    earlier = client.create_run(exp, tags={"peak_rss_mib": f"{now * 10:.0f}"}).info.run_id
    fresh = client.create_run(exp).info.run_id
    for run_id in (earlier, fresh):
        add_cell_usage(client, run_id, time.monotonic())
    assert client.get_run(earlier).data.tags["peak_rss_mib"] == f"{now * 10:.0f}"  # kept
    assert abs(float(client.get_run(fresh).data.tags["peak_rss_mib"]) - now) <= 1
    tagged = client.get_run(fresh)
    assert provenance(tagged)["peak_rss_mib"] == int(tagged.data.tags["peak_rss_mib"])
    info = SimpleNamespace(start_time=0, end_time=1000)
    untagged = SimpleNamespace(data=SimpleNamespace(tags={}), info=info)
    assert "peak_rss_mib" not in provenance(untagged)  # a record from before the tag
