"""The committed fidelity result is the committed record's: ``reports/fidelity/`` regenerated
from ``results/fidelity/`` alone (imported into an empty store, no training) gives the same
tables, number for number, made by the same runs' commits."""

from __future__ import annotations

import os
import re
from pathlib import Path

import pytest
from synthetic import run_module

ROOT = Path(__file__).resolve().parent.parent
RECORD, REPORT = ROOT / "results" / "fidelity", ROOT / "reports" / "fidelity"


def body(path: Path) -> str:
    """A report file without its provenance comments."""
    return "".join(line for line in path.open() if not line.startswith(("#", "%")))


def runs_line(path: Path) -> str:
    """The commits of the runs behind a table (its provenance's ``git commit`` line)."""
    found = re.search(r"\(report\); runs: (.*)$", path.read_text(), re.MULTILINE)
    return found.group(1) if found else ""


@pytest.mark.skipif(not RECORD.is_dir(), reason="no committed fidelity record")
def test_committed_fidelity_tables_come_from_the_committed_record(real_data, tmp_path):
    env = os.environ | {
        "CALIBRATION_RESULTS": str(ROOT / "results"),
        "MLFLOW_TRACKING_URI": f"sqlite:///{tmp_path}/mlflow.db",
        "CALIBRATION_DATA": str(real_data),
    }
    out = tmp_path / "fidelity"
    args = ["profile=fidelity", f"out_dir={out}", f"paths.runs_dir={tmp_path}/runs"]
    proc = run_module("calibration.report", args, env, ROOT)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "0 stale, 0 refused" in proc.stdout
    committed = sorted((REPORT / "tables").glob("*.csv"))
    assert committed, "reports/fidelity/tables is empty"
    for table in committed:
        fresh = out / "tables" / table.name
        assert fresh.is_file(), f"{table.name} is not regenerated"
        assert body(fresh) == body(table), f"{table.name} differs from its regeneration"
        assert runs_line(fresh) == runs_line(table) != ""
