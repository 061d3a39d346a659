"""The retired claims report (``reports/claims/``): only its pointer to the fidelity report and
the one table the fidelity report reads (``report.compare_with``), which parses and names the
commit that wrote it."""

from __future__ import annotations

import re
from pathlib import Path

import pandas as pd

from calibration.core.config import compose_config

ROOT = Path(__file__).resolve().parent.parent
REPORT = ROOT / "reports" / "claims"


def test_the_claims_report_is_a_pointer_and_the_table_fidelity_compares_with():
    files = sorted(p.relative_to(REPORT).as_posix() for p in REPORT.rglob("*") if p.is_file())
    assert files == ["README.md", "tables/paper_comparison.csv"]
    assert "../fidelity/README.md" in (REPORT / "README.md").read_text(encoding="utf-8")
    table = REPORT / "tables" / "paper_comparison.csv"
    head = "\n".join(table.read_text(encoding="utf-8").splitlines()[:8])
    assert re.search(r"git commit: [0-9a-f]{40} \(report\)", head)
    frame = pd.read_csv(table, comment="#")
    assert {"table", "dataset", "architecture", "loss", "metric", "paper", "ours"} <= set(frame)
    assert frame["ours"].notna().sum() > 100
    compare_with = compose_config("report", ["profile=fidelity"]).report.compare_with
    assert (ROOT / compare_with) == REPORT
