"""The metric registry is the one description of every logged key: what scoring and planning
emit, what the reports read and print, and which statistics may be undefined."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest

from calibration.analysis.tables import COLUMNS, PAPER_DIR
from calibration.core import registry
from calibration.planning.metrics import summarise


def episodes(outcomes: list[str], intruded: bool) -> pd.DataFrame:
    """Episode rows as ``Episode.record`` writes them."""
    n = len(outcomes)
    return pd.DataFrame(
        {
            "outcome": outcomes,
            "steps": np.arange(10, 10 + n),
            "nav_time_s": 0.4 * np.arange(10, 10 + n),
            "path_length_m": np.full(n, 9.0),
            "intrusion_ratio": np.full(n, 0.2 if intruded else 0.0),
            "min_intrusion_m": np.full(n, 0.3 if intruded else np.nan),
            "min_distance_m": np.full(n, 1.0),
            "goal_distance_m": np.full(n, 2.0),
            "solver_failures": np.zeros(n, int),
            "failed_solves": np.zeros(n, int),
            "solves": np.full(n, 30),
            "median_solve_ms": np.full(n, 10.0),
            "kappa_zero": np.zeros(n, int),
            "kappa_total": np.full(n, 10),
            "frozen": np.zeros(n, bool),
            "timeout_cause": [""] * n,
            "region_coverage": np.full(n, 0.8 if intruded else np.nan),  # no check: undefined
            "region_checks": np.full(n, 50 if intruded else 0),
            "region_skipped": np.zeros(n, int),
            "aci_alpha_mean": np.full(n, 0.2 if intruded else np.nan),
            "error": [""] * n,
        }
    )


def test_planning_emits_exactly_the_registered_keys_under_its_prefix():
    assert list(summarise(episodes(["success", "collision"], True))) == list(registry.keys("plan"))
    strict = summarise(episodes(["success"], True), "plan_strict")
    assert list(strict) == [f"plan_strict/{name}" for name in registry.names("plan")]


def test_record_refuses_a_name_the_registry_lacks_or_a_registered_one_missing():
    values = dict.fromkeys(registry.names("test"), 1)
    assert registry.record("test", values) == dict.fromkeys(registry.keys("test"), 1.0)
    with pytest.raises(KeyError, match=r"unregistered \['ade_typo'\], not computed \[\]"):
        registry.record("test", values | {"ade_typo": 0.0})
    with pytest.raises(KeyError, match=r"unregistered \[\], not computed \['nll'\]"):
        registry.record("test", {k: v for k, v in values.items() if k != "nll"})


def test_may_be_undefined_is_exactly_what_comes_out_nan():
    """No success and no intrusion: the undefined statistics are NaN, every other is a number."""
    summary = summarise(episodes(["collision", "timeout"], intruded=False))
    nan = {key for key, value in summary.items() if math.isnan(value)}
    assert nan == {m.key for m in registry.METRICS if m.may_be_undefined}
    full = summarise(episodes(["success", "success", "collision"], intruded=True))
    assert not any(math.isnan(v) for v in full.values())


def test_every_paper_metric_and_printed_column_is_registered_with_its_direction():
    printed = {c.metric.removeprefix("strict_"): c.better for c in COLUMNS.values()}
    assert printed.keys() <= registry.BY_PAPER.keys()
    assert {m: registry.BY_PAPER[m].direction for m in printed} == printed
    paper = set().union(*(set(pd.read_csv(f)["metric"]) for f in PAPER_DIR.glob("*.csv")))
    assert paper <= registry.BY_PAPER.keys() | {f"{m}_pm" for m in registry.BY_PAPER}


def test_keys_are_unique_and_groups_known():
    keys = [m.key for m in registry.METRICS]
    assert len(keys) == len(set(keys)) and {m.group for m in registry.METRICS} == {"test", "plan"}
    assert {m.direction for m in registry.METRICS} <= {"lower", "higher", "zero", "none"}
    assert registry.label("test/mean_abs_desv") == "mean_abs_dESV"
    assert registry.label("plan_strict/success_rate") == "SR"
    with pytest.raises(KeyError):
        registry.label("test/nope")
