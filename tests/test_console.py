"""The console: a study cell prints only its own lines, the rest lands in its log file."""

from __future__ import annotations

import logging
import sys

import pytest
from omegaconf import OmegaConf

from calibration.core.console import count_jobs, say, study_cell


def test_sweep_size_counts_the_experiment_and_the_command_line():
    def config(params, task):
        return OmegaConf.create(
            {"hydra": {"sweeper": {"params": params}, "overrides": {"task": task}}}
        )

    grid = {"model": "vlstm,slstm", "loss": "nll,mhd,cdf"}
    assert count_jobs(config(grid, ["seed=0,1", "data=eth"])) == 12
    assert count_jobs(config(grid, ["loss=nll"])) == 2  # the command line wins, as in Hydra
    assert count_jobs(config(None, ["loss=nll"])) == 1


@pytest.mark.parametrize("verbose", [False, True])
def test_a_cell_prints_its_own_lines_and_logs_the_rest(tmp_path, capsys, caplog, verbose):
    caplog.set_level(logging.INFO)
    cfg = OmegaConf.create({"paths": {"runs_dir": str(tmp_path)}, "verbose": verbose})
    with study_cell(cfg, "vlstm/nll/eth/in_distribution/seed 0") as cell:
        say("train vlstm/nll/eth")
        print("model summary")
        logging.getLogger("some.library").info("a tip")
        print("a library notice", file=sys.stderr)
        try:
            raise RuntimeError("diverged")
        except RuntimeError as err:
            cell.failed(err)
    out, err = capsys.readouterr()
    log = tmp_path / "logs" / "vlstm_nll_eth_in_distribution_seed0.log"
    assert "FAILED vlstm/nll/eth/in_distribution/seed 0 after 0 s: RuntimeError: diverged" in err
    if verbose:
        assert "model summary" in out and "a library notice" in err
        assert not log.exists()
    else:
        assert out == "train vlstm/nll/eth\n" and "notice" not in err
        text = log.read_text()
        assert all(s in text for s in ("model summary", "a tip", "a library notice", "Traceback"))


def test_reproduce_passes_verbose_to_every_sweep():
    from calibration.experiments.stages import parse

    assert parse(["-v", "profile=paper", "trainer=gpu"]) == (
        "paper",
        "0,1,2",
        ["verbose=true", "trainer=gpu"],
        None,
    )


def test_sweeps_sharing_a_folder_keep_their_own_progress(tmp_path, monkeypatch):
    """Two launchers (pids 111, 222) start sweeps of 2 and 6 cells in one folder: each writes,
    and its workers (which inherit its pid) read, a progress file of its own."""
    import json
    import os

    from calibration.core.console import SweepProgress, progress_file
    from calibration.core.sweep import SWEEP_PID

    files = {}
    for pid, task in ((111, ["model=vlstm,slstm"]), (222, ["model=vlstm,slstm", "seed=0,1,2"])):
        monkeypatch.setattr(os, "getpid", lambda pid=pid: pid)
        sweep = {"sweeper": {"params": None}, "overrides": {"task": task}}
        config = OmegaConf.create({"hydra": sweep | {"sweep": {"dir": str(tmp_path)}}})
        SweepProgress().on_multirun_start(config)
        assert os.environ[SWEEP_PID] == str(pid)  # what its workers inherit
        files[pid] = progress_file(tmp_path)
    assert files[111] != files[222]
    totals = {
        pid: json.loads(path.read_text().splitlines()[0])["total"] for pid, path in files.items()
    }
    assert totals == {111: 2, 222: 6}
