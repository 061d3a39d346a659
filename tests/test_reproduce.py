"""``make reproduce``'s pool: the checks' and readings' cells one at a time on each job slot."""

from __future__ import annotations

import subprocess

import pytest

from calibration.experiments import stages as reproduce


def test_a_sweep_splits_into_its_cells_as_hydra_reads_it():
    cells = reproduce.cells_of(["model=a,b", "loss=cdf", "data=x,y", "profile.epoch_scale=[]"])
    assert cells == [
        ["model=a", "loss=cdf", "data=x", "profile.epoch_scale=[]"],
        ["model=a", "loss=cdf", "data=y", "profile.epoch_scale=[]"],
        ["model=b", "loss=cdf", "data=x", "profile.epoch_scale=[]"],
        ["model=b", "loss=cdf", "data=y", "profile.epoch_scale=[]"],
    ]
    assert reproduce.cells_of(["data=[x,y]", "+extra=1"]) == [["data=[x,y]", "+extra=1"]]


class FakeCell:
    """A sweep process that ends after ``polls[cell]`` polls (exit status 1 for ``fail=...``)."""

    log: list[tuple[str, str, int]] = []  # (event, cell, running count)
    polls: dict[str, int] = {}
    running = 0

    def __init__(self, cmd: list[str]) -> None:
        self.cell = next(a for a in cmd if a.startswith(("cell=", "fail=")))
        self.left = self.polls[self.cell]
        self.returncode = None
        FakeCell.running += 1
        self.log.append(("start", self.cell, FakeCell.running))

    def poll(self):
        self.left -= 1
        if self.left <= 0 and self.returncode is None:
            self.returncode = 1 if self.cell.startswith("fail=") else 0
            FakeCell.running -= 1
            self.log.append(("end", self.cell, FakeCell.running))
        return self.returncode


@pytest.fixture
def fake_cells(monkeypatch):
    monkeypatch.setattr(subprocess, "Popen", FakeCell)
    monkeypatch.setattr(reproduce, "POLL_S", 0.0)
    FakeCell.log, FakeCell.running = [], 0
    return FakeCell


def test_a_free_slot_takes_the_next_cell_while_a_long_one_runs(fake_cells):
    fake_cells.polls = {"cell=long": 10, "cell=a": 2, "cell=b": 2, "cell=c": 2}
    reproduce.run_pool([[c] for c in fake_cells.polls], ["profile=claims"], jobs=2)
    starts = [cell for event, cell, _ in fake_cells.log if event == "start"]
    assert starts == ["cell=long", "cell=a", "cell=b", "cell=c"]
    assert max(n for _, _, n in fake_cells.log) == 2  # never more than the slots
    ends = [cell for event, cell, _ in fake_cells.log if event == "end"]
    assert ends[-1] == "cell=long"  # a, b and c ran one after another beside it


def test_after_a_failure_the_pool_starts_no_more_and_exits(fake_cells, capsys):
    fake_cells.polls = {"cell=long": 5, "fail=x": 1, "cell=later": 1}
    with pytest.raises(SystemExit) as stop:
        reproduce.run_pool([[c] for c in fake_cells.polls], [], jobs=2)
    assert stop.value.code == 1
    events = [(event, cell) for event, cell, _ in fake_cells.log]
    assert ("start", "cell=later") not in events and ("end", "cell=long") in events
    assert "the sweeps fail=x failed; re-run `make reproduce`" in capsys.readouterr().err


def test_the_closing_line_gives_each_stage_and_the_total(monkeypatch):
    clock = iter([0.0, 90.0, 4290.0])
    monkeypatch.setattr(reproduce.time, "monotonic", lambda: next(clock))
    laps = reproduce.Laps()
    laps.lap("Table III")
    laps.lap("report")
    assert str(laps) == "Table III 2 min, report 70 min; 72 min in all"


def test_the_projection_counts_each_paper_cell_once(tracking_uri):
    import mlflow

    client = mlflow.MlflowClient(tracking_uri)
    exp = client.create_experiment("projection")
    cell = {"arch": "vlstm", "loss": "nll", "dataset": "hotel", "split": "in_distribution"}
    for tags in (cell, {**cell, "differs": "space=position"}, {**cell, "arch": "unknown"}):
        run = client.create_run(exp, tags={**tags, "profile": "claims", "cell_key": "k"})
        client.log_metric(run.info.run_id, "time/batch_s", 0.01)
        client.log_metric(run.info.run_id, "time/full_epoch_batches", 20)
    line = reproduce.projected_paper_hours(tracking_uri, "projection", "claims")
    hours = reproduce.cell_training_seconds("vlstm", "nll", 0.01, 20) * 3 / 3600
    assert "1 cells × 3 seeds" in line and f"({hours:,.0f} job-hours)" in line


def test_the_pool_wall_time_is_each_slot_taking_the_next_job_when_free():
    assert reproduce.pool_wall_s([3.0, 1.0, 1.0, 1.0], jobs=2) == 3.0  # the short ones beside
    assert reproduce.pool_wall_s([2.0, 2.0, 2.0], jobs=2) == 4.0
    assert reproduce.pool_wall_s([2.0, 2.0, 2.0], jobs=1) == 6.0


def test_the_stage_projection_counts_what_each_open_cell_still_does_once(tracking_uri):
    """On an empty store each measured cell trains and plans every row: stage 1 trains and
    plans NLL and NLL + scaling under both protocols, the shift stage (the same cells) adds
    only conformal and ACI; a dataset without a measured cost is listed, not projected."""
    cell = ["experiment=fidelity", "model=vlstm", "loss=nll"]
    shift = ["study.recalibrations=[scale,conformal]", "study.online=[aci]"]
    stages = [[[*cell, "data=zara,eth"]], [[*cell, *shift, "data=zara"]]]
    costs = {("zara", "vlstm", "nll"): {"train": 3000.0, "paper": 90.0, "strict": 270.0}}
    cells = reproduce.staged_cells(stages, "0,1")
    lines = reproduce.projected_stages(stages, "0,1", cells, ["profile=fidelity"], costs, 2)
    trained = 3000 + 2 * (90 + 270)  # train, then nll and nll+scale under both protocols
    shifted = 2 * (90 + 270)  # nll+conformal and nll+aci under both
    assert lines == [
        f"stage 1: 2 open cells projected at {2 * trained / 3600:.1f} job-hours, about "
        f"{trained / 3600:.1f} h wall on 2 jobs (stage_cost.csv)",
        f"stage 2: 2 open cells projected at {2 * shifted / 3600:.1f} job-hours, about "
        f"{shifted / 3600:.1f} h wall on 2 jobs (stage_cost.csv)",
        "not projected (no measured cost in stage_cost.csv): 2 on eth",
    ]
    assert reproduce.projected_stages(stages, "0,1", [], ["profile=fidelity"], costs, 2) == []


def test_a_sweep_that_names_its_seeds_runs_only_those_stage_by_stage():
    """ZARA's seeds 0-2 in one stage, the rest in a later one: each stage seed by seed."""
    first = [["model=vlstm", "data=eth"], ["model=slstm", "data=zara", "seed=0,1"]]
    later = [["model=slstm", "data=zara", "seed=2"]]
    cells = reproduce.staged_cells([first, later], "0,1,2")
    assert cells == [
        ["model=vlstm", "data=eth", "seed=0"],
        ["model=slstm", "data=zara", "seed=0"],
        ["model=vlstm", "data=eth", "seed=1"],
        ["model=slstm", "data=zara", "seed=1"],
        ["model=vlstm", "data=eth", "seed=2"],
        ["model=slstm", "data=zara", "seed=2"],
    ]
    assert reproduce.staged_cells([later], "0,1") == []  # a seed outside the study's: none


def test_stages_on_the_command_line_run_only_those_and_keep_their_numbers():
    """``stages=2,3`` of the fidelity profile: the others emptied, numbers kept; a stage the
    profile lacks, or not a number, is refused in one line naming the range."""
    profile, seeds, rest, chosen = reproduce.parse(["profile=fidelity", "stages=2,3", "x=1"])
    assert (profile, rest, chosen) == ("fidelity", ["x=1"], frozenset({2, 3}))
    stages = reproduce.profile_file("fidelity")["reproduce"]["stages"]
    kept = reproduce.chosen_stages(stages, chosen)
    assert len(kept) == len(stages) and [n for n, s in enumerate(kept, 1) if s] == [2, 3]
    assert reproduce.staged_cells(kept, "0") == reproduce.staged_cells(stages[1:3], "0")
    assert reproduce.chosen_stages(stages, None) == stages
    for bad in ("0", "2,x", f"{len(stages) + 1}", ""):
        with pytest.raises(
            ValueError, match=rf"stages='{bad}' must be stage numbers .* \(1\.\.{len(stages)}\)"
        ):
            reproduce.parse(["profile=fidelity", f"stages={bad}"])
