"""Planning metrics of the paper (Sec. IV-B) from a table of episodes.

One outcome per episode (success / collision / timeout / predictor failure, rates summing to
1); navigation time (seconds, and steps) and path length over successful episodes (mean and
standard error of the mean); the timeout rate split by its causes; intrusion ratio (%)
averaged over all episodes; minimum intrusion distance averaged over the episodes that had
an intrusion; the coverage of the planned (1 − p_col) ellipses, pooled over every checked
position (from the per-check rows of ``planning.record_checks``, also split by what the
prediction saw: :func:`coverage_split`). Keys follow ``<prefix>/<name>``: ``plan/`` under the
paper protocol, ``plan_strict/`` under the strict one
(:func:`calibration.planning.config.metric_prefix`); the names are exactly the ``plan`` group
of :mod:`calibration.core.registry`, which describes each (unit, direction, paper column).
"""

from __future__ import annotations

import math

import numpy as np
import pandas as pd

from calibration.core import registry
from calibration.planning.simulator import OUTCOMES, TIMEOUT_CAUSES

#: Distance to the robot when the prediction was made: bin edges (m; sensing range 5 m), labels.
DISTANCES = ([0.0, 2.0, 5.0, math.inf], ["<2 m", "2-5 m", ">=5 m"])


def _mean_se(values: pd.Series) -> tuple[float, float]:
    """Mean and standard error of the finite ``values`` (NaN when there are none)."""
    values = values.dropna().astype(float)
    if values.empty:
        return math.nan, math.nan
    se = float(values.std(ddof=1) / np.sqrt(len(values))) if len(values) > 1 else 0.0
    return float(values.mean()), se


def summarise(episodes: pd.DataFrame, prefix: str = "plan") -> dict[str, float]:
    """``<prefix>/*`` metrics of ``episodes`` (rows from ``Episode.record``)."""
    n = len(episodes)
    if n == 0:
        raise ValueError("no episodes to summarise; did the scenario list come out empty?")
    out: dict[str, float] = {"episodes": float(n)}
    for outcome in OUTCOMES:
        out[f"{outcome}_rate"] = float((episodes["outcome"] == outcome).mean())
    success = episodes[episodes["outcome"] == "success"]
    for column, key in [
        ("nav_time_s", "nav_time_s"),
        ("steps", "nav_steps"),
        ("path_length_m", "path_length_m"),
    ]:
        out[f"{key}_mean"], out[f"{key}_se"] = _mean_se(success[column])
    out["intrusion_ratio_pct_mean"], out["intrusion_ratio_pct_se"] = _mean_se(
        100.0 * episodes["intrusion_ratio"]
    )
    out["min_intrusion_m_mean"], out["min_intrusion_m_se"] = _mean_se(episodes["min_intrusion_m"])
    out["min_distance_m_mean"], _ = _mean_se(episodes["min_distance_m"])
    out["goal_distance_m_mean"], _ = _mean_se(episodes["goal_distance_m"])
    steps = max(int(episodes["steps"].sum()), 1)
    out["solver_failures"] = float(episodes["solver_failures"].sum())
    out["solver_failure_step_share"] = float(episodes["solver_failures"].sum() / steps)
    out["failed_solves"] = float(episodes["failed_solves"].sum())
    out["solves_per_step"] = float(episodes["solves"].sum() / steps)
    out["median_solve_ms"] = float(episodes["median_solve_ms"].median())
    total = int(episodes["kappa_total"].sum())
    out["kappa_zero_share"] = float(episodes["kappa_zero"].sum() / total) if total else 0.0
    out["freeze_count"] = float(episodes["frozen"].sum())
    for cause in TIMEOUT_CAUSES:
        out[f"timeout_{cause}_rate"] = float((episodes["timeout_cause"] == cause).mean())
    none = pd.Series(math.nan, index=episodes.index)  # tables written before the columns
    checked = episodes.get("region_checks", none).fillna(0)
    inside = (episodes.get("region_coverage", none).fillna(0) * checked).sum()
    out["region_coverage"] = float(inside / checked.sum()) if checked.sum() else math.nan
    out["region_checks"] = float(checked.sum())
    out["aci_alpha_mean"] = float(episodes.get("aci_alpha_mean", none).mean())
    crashed = (episodes["error"] != "") & (episodes["outcome"] != "predictor_failure")
    out["errors"] = float(crashed.sum())
    return registry.record("plan", out, prefix)


def coverage_split(checks: pd.DataFrame, obs_len: int, horizon: int) -> pd.DataFrame:
    """Loop coverage of ``checks`` (``closed_loop.check_table`` rows) per group: ``all``;
    ``history`` full (``obs_len`` frames seen) or padded; ``tau``; ``distance`` (bins of
    :data:`DISTANCES`); ``sensed``: among the MPC's pedestrians or not; ``window``: as the
    offline test windows count (full history and all ``horizon`` steps of the prediction
    checked) or not. Columns: split, group, checks, share (of all checks), coverage."""
    full = checks["history"] >= obs_len
    prediction = ["scenario", "pair", "step", "pedestrian"]
    complete = checks.groupby(prediction)["tau"].transform("size") == horizon
    groups = {
        "all": pd.Series("all", index=checks.index),
        "history": pd.Series(np.where(full, "full", "padded"), index=checks.index),
        "tau": checks["tau"].map("{:02d}".format),
        "distance": pd.cut(checks["distance_m"], DISTANCES[0], right=False, labels=DISTANCES[1]),
        "sensed": pd.Series(np.where(checks["sensed"] == 1, "in MPC", "not"), index=checks.index),
        "window": pd.Series(np.where(full & complete, "test-window", "other"), index=checks.index),
    }
    inside = 1 - checks["missed"]
    rows = [
        {"split": split, "group": str(group), "checks": len(part), "coverage": part.mean()}
        for split, labels in groups.items()
        for group, part in inside.groupby(labels, observed=True)
    ]
    table = pd.DataFrame(rows)
    return table.assign(share=table["checks"] / len(checks))[
        ["split", "group", "checks", "share", "coverage"]
    ]
