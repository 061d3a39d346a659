"""The committed claims result (``reports/claims/``): every table parses, and every file names
the commit of the code that wrote it (regenerate: ``python -m calibration.report
profile=claims out_dir=reports/claims`` on the claims run's MLflow store)."""

from __future__ import annotations

import re
import subprocess
from pathlib import Path

import pandas as pd

REPORT = Path(__file__).resolve().parent.parent / "reports" / "claims"
COMMIT = re.compile(r"git commit: ([0-9a-f]{40}) \(report\)")


def _commit(path: Path) -> str:
    head = "\n".join(path.read_text(encoding="utf-8").splitlines()[:8])
    found = COMMIT.search(head)
    assert found, f"{path} names no clean git commit in its header"
    return found.group(1)


def test_committed_tables_parse_and_name_their_commit():
    tables = sorted((REPORT / "tables").glob("*.csv"))
    assert len(tables) >= 16 and (REPORT / "README.md").is_file()
    commits = {
        _commit(p) for p in [*tables, *(REPORT / "tables").glob("*.tex"), REPORT / "README.md"]
    }
    assert len(commits) == 1, f"the report's files name several commits: {sorted(commits)}"
    for path in tables:
        frame = pd.read_csv(path, comment="#")
        assert len(frame.columns) >= 2, f"{path} has no table"
    cells = pd.read_csv(REPORT / "tables" / "tp_result.csv", comment="#")
    assert cells["mean"].notna().all() and (cells["n_seeds"] >= 1).all()
    assert "Profile `claims`" in (REPORT / "README.md").read_text(encoding="utf-8")
    (commit,) = commits
    root = REPORT.parent.parent
    here = subprocess.run(["git", "cat-file", "-e", f"{commit}^{{commit}}"], cwd=root)
    if here.returncode == 0:  # a full checkout: the commit is part of this history
        ancestor = subprocess.run(["git", "merge-base", "--is-ancestor", commit, "HEAD"], cwd=root)
        assert ancestor.returncode == 0, f"the report's commit {commit} is not in this history"
