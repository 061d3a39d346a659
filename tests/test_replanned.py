"""The re-plan's staged records (``results/replanned/fidelity/``, docs/fidelity.md): each is
whole and replaces a record of ``results/fidelity/`` without retraining it; its training run is
planned under the default freeze rule, and its side runs under that rule or their former one
(a cell's side runs are planned again in a later stage)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from calibration.analysis.runs import PLAN_PREFIXES
from calibration.experiments.record import checkpoint_bytes, load_records
from calibration.planning.config import SimConfig, freeze_label

ROOT = Path(__file__).resolve().parent.parent
RECORD, STAGED = ROOT / "results" / "fidelity", ROOT / "results" / "replanned" / "fidelity"

pytestmark = pytest.mark.skipif(not STAGED.is_dir(), reason="no re-plan staged")


def test_every_staged_record_loads_whole():
    loaded = load_records(STAGED)
    assert loaded.records and not loaded.refused and not loaded.stale


@pytest.mark.parametrize("folder", sorted(p.parent.name for p in STAGED.glob("*/record.json")))
def test_a_staged_record_replans_its_committed_cell_without_training_it(folder):
    staged = json.loads((STAGED / folder / "record.json").read_text())
    committed = json.loads((RECORD / folder / "record.json").read_text())
    assert staged["cell_key"] == committed["cell_key"]
    ours = STAGED / folder / staged["files_dir"] / "best.ckpt"
    theirs = RECORD / folder / committed["files_dir"] / "best.ckpt"
    assert checkpoint_bytes(ours) == checkpoint_bytes(theirs)  # the same weights
    rule = freeze_label(SimConfig())

    def plannings(record: dict) -> dict[tuple[str, str], str | None]:
        return {
            (run["run_name"], prefix): run["tags"].get(f"{prefix}_freeze")
            for run in record["runs"]
            for prefix in PLAN_PREFIXES
            if run["tags"].get(f"{prefix}_dir")
        }

    now, before = plannings(staged), plannings(committed)
    assert set(before) <= set(now)  # no planning lost
    training = staged["runs"][0]["run_name"]
    assert {f for (run, _), f in now.items() if run == training} == {rule}  # the cell moved
    assert all(f in (rule, before.get(key)) for key, f in now.items())
