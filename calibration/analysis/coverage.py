"""The coverage of the planner's region on the test windows, per dataset, row and step.

For every counted run with predictions (the cells and their post-hoc recalibrations), the
share of test positions inside the (1 − p_col) ellipse of its position Gaussians — the region
the planner keeps away from, and the one split conformal guarantees — per predicted step,
pooled over architectures and seeds, with a Clopper–Pearson 95 % interval (binomial over
the pooled points; windows overlap, so the interval is narrower than the points' dependence
warrants: see docs/conformal.md). :func:`coverage_gaps` gives each run's distance from the
level it claims, the unit of the fidelity report's paired shift verdicts.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
from scipy.stats import beta

from calibration.analysis.tables import run_values
from calibration.forecasting.posthoc import inside_region

COLUMNS = ["dataset", "loss", "step", "runs", "points", "covered", "coverage", "low", "high"]


def clopper_pearson(k: int, n: int, level: float = 0.95) -> tuple[float, float]:
    """The exact binomial interval of ``k`` successes in ``n``."""
    tail = (1 - level) / 2
    low = beta.ppf(tail, k, n - k + 1) if k > 0 else 0.0
    high = beta.ppf(1 - tail, k + 1, n - k) if k < n else 1.0
    return float(low), float(high)


def _inside(runs: pd.DataFrame, p_col: float):
    """Per in-distribution run whose ``predictions.npz`` is on disk: (the run's row, ``[N, T]``
    whether each test position lies inside its (1 − p_col) ellipse)."""
    mine = runs[(runs["split"] == "in_distribution") & runs["predictions"].notna()]
    for index, run in mine.iterrows():
        path = Path(run["predictions"])
        if not path.is_file():
            continue
        p = np.load(path)
        yield index, run, inside_region(p["gt"], p["pos_mean"], p["pos_cov"], p_col)


def region_coverage(runs: pd.DataFrame, p_col: float) -> pd.DataFrame:
    """``COLUMNS``: per (dataset, loss row, step 1..12) of the in-distribution runs."""
    counts: dict[tuple, list[int]] = {}
    for _, run, inside in _inside(runs, p_col):
        for t, k in enumerate(inside.sum(0)):
            cell = counts.setdefault((run["dataset"], run["loss"], t + 1), [0, 0, 0])
            cell[0] += 1
            cell[1] += inside.shape[0]
            cell[2] += int(k)
    rows = []
    for (dataset, loss, step), (n_runs, n, k) in sorted(counts.items()):
        rows.append([dataset, loss, step, n_runs, n, k, k / n, *clopper_pearson(k, n)])
    return pd.DataFrame(rows, columns=COLUMNS)


def coverage_gaps(runs: pd.DataFrame, p_col: float) -> pd.DataFrame:
    """``run_values`` rows of metric ``coverage_gap``: per in-distribution run with predictions,
    |its coverage over every test point and step − (1 − p_col)| (0: the region covers what it
    claims)."""
    gap = {i: abs(inside.mean() - (1 - p_col)) for i, _, inside in _inside(runs, p_col)}
    frame = runs.loc[list(gap)].assign(coverage_gap=pd.Series(gap, dtype=float))
    return run_values(frame, {"coverage_gap": "coverage_gap"})


def coverage_markdown(table: pd.DataFrame, p_col: float) -> list[str]:
    """Per dataset, one line: each row's pooled coverage over runs and steps with its interval
    (the steps' range in ``tables/coverage.csv``)."""
    if table.empty:
        return []
    out = [
        "",
        f"### Coverage of the planner's region (1 − p_col = {1 - p_col:g}) on the test windows",
        "",
        "Pooled over architectures, seeds and steps; per-step values with their Clopper–Pearson "
        "95 % intervals in `tables/coverage.csv` (split conformal guarantees ≥ "
        f"{1 - p_col:g} for exchangeable windows; docs/conformal.md says where ETH/UCY is not).",
        "",
    ]
    for dataset, rows in table.groupby("dataset", sort=True):
        shown = []
        for loss, g in rows.groupby("loss", sort=True):
            n, k = int(g["points"].sum()), int(g["covered"].sum())
            low, high = clopper_pearson(k, n)
            shown.append(f"{loss} {k / n:.3f} [{low:.3f}, {high:.3f}]")
        out.append(f"- {dataset.upper()}: " + "; ".join(shown) + ".")
    return out
