"""Timeout causes: inferred for tables written before the column, exactly as planned."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from calibration.analysis.timeouts import timeout_causes
from calibration.planning.config import PlannerConfig, SimConfig
from calibration.planning.predictors import ConstantVelocityPredictor
from calibration.planning.simulator import TIMEOUT_CAUSES, simulate
from tests.planning.planning_helpers import empty_scenario, scenario_of

RECORD = Path(__file__).resolve().parent.parent / "results" / "fidelity"


@pytest.mark.parametrize("protocol", ["paper", "strict"])
def test_inferred_causes_are_the_simulators(protocol):
    """Episodes that end at the goal, the window / recording, the time limit and a freeze:
    the cause inferred without the column equals the one the simulator wrote."""
    angles = np.linspace(0, 2 * np.pi, 13)[:-1]
    ring = np.stack([1.3 * np.cos(angles), 1.3 * np.sin(angles)], axis=1)
    boxed = scenario_of(np.repeat(ring[None], 80, axis=0))
    cases = [
        (empty_scenario(), [3.0, 0.0], SimConfig(protocol)),
        (empty_scenario(10), [60.0, 0.0], SimConfig(protocol)),
        (empty_scenario(90), [200.0, 0.0], SimConfig(protocol, max_time_s=20.0)),
        (boxed, [5.0, 0.0], SimConfig(protocol, freeze="motion")),
    ]
    rows = [
        simulate(
            s, np.zeros(2), np.array(goal), ConstantVelocityPredictor(), PlannerConfig(), sim
        ).record()
        for s, goal, sim in cases
    ]
    episodes = pd.DataFrame(rows)
    assert set(episodes["timeout_cause"]) - {""} <= set(TIMEOUT_CAUSES)
    assert len(set(episodes["timeout_cause"])) == 4  # the four cases end four ways
    for (_, _, sim), row in zip(cases, rows, strict=True):
        one = pd.DataFrame([row]).drop(columns="timeout_cause")
        assert timeout_causes(one, protocol, sim.max_time_s).iloc[0] == row["timeout_cause"]


@pytest.mark.skipif(not RECORD.is_dir(), reason="no committed fidelity record")
def test_every_committed_cells_causes_add_up_to_its_timeout_rate():
    staged = RECORD.parent / "replanned" / RECORD.name  # the re-plan's (docs/fidelity.md)
    tables = sorted(
        [*RECORD.glob("*/files-*/**/episodes.csv"), *staged.glob("*/files-*/**/episodes.csv")]
    )
    assert len(tables) > 100
    for path in tables:
        episodes = pd.read_csv(path, keep_default_na=False)
        sim = json.loads((path.parent / "planning.json").read_text())["sim"]
        causes = timeout_causes(episodes, sim["protocol"], sim["max_time_s"])
        timeout = episodes["outcome"] == "timeout"
        assert (causes != "").sum() == timeout.sum(), path
        assert set(causes[timeout]) <= set(TIMEOUT_CAUSES), path
        assert (causes == "frozen").sum() == episodes["frozen"].astype(bool).sum(), path


@pytest.mark.skipif(not RECORD.is_dir(), reason="no committed fidelity record")
def test_the_report_reads_only_plannings_under_the_rule_in_force():
    """A run planned under another freeze rule reads as not planned under that protocol: its
    metrics and folder are blanked, and the provenance counts it (a re-plan fills it)."""
    from types import SimpleNamespace

    from calibration.analysis.runs import _record

    tags = {
        "plan_protocol": "paper",
        "plan_dir": "/a",
        "plan_freeze": "standstill/5s",
        "plan_strict_protocol": "strict",
        "plan_strict_dir": "/b",
    }  # strict: planned before the tag, so under the legacy rule
    run = SimpleNamespace(
        data=SimpleNamespace(
            tags=tags,
            params={},
            metrics={"plan/success_rate": 0.9, "plan_strict/success_rate": 0.8},
        ),
        info=SimpleNamespace(run_id="r", run_name="n", status="FINISHED", start_time=0),
    )
    row = _record(run, "standstill/5s")
    assert row["other_rule"] == ("strict (motion/2s)",)
    assert row["plan/success_rate"] == 0.9 and row["plan_dir"] == "/a"
    assert np.isnan(row["plan_strict/success_rate"]) and row["plan_strict_dir"] is None
    legacy = _record(run, "motion/2s")
    assert legacy["other_rule"] == ("paper (standstill/5s)",)
    assert _record(run)["other_rule"] == ()  # no rule given: every planning reads


@pytest.mark.skipif(not RECORD.is_dir(), reason="no committed fidelity record")
def test_the_committed_report_counts_the_records_plannings_under_another_rule():
    """The report's tally of plannings left out for their rule is the record's."""
    import re

    from calibration.core.config import compose_config
    from calibration.planning.config import freeze_label, rule_in_force

    rule = rule_in_force(compose_config("report", ["profile=fidelity"]).planning)
    assert rule == rule_in_force(compose_config("study", ["profile=fidelity"]).planning)
    other = sum(
        freeze_label(json.loads(path.read_text())["sim"]) != rule
        for path in RECORD.glob("*/files-*/**/planning.json")
    )
    readme = (RECORD.parent.parent / "reports" / "fidelity" / "README.md").read_text()
    quoted = re.search(r"freeze rule (\S+?); (\d+) plannings", readme) or re.search(
        r"freeze rule (\S+?)\.", readme
    )
    assert quoted and quoted.group(1) == rule
    assert (int(quoted.group(2)) if quoted.lastindex == 2 else 0) == other
    quick = compose_config("study", ["profile=quick"])
    assert rule_in_force(quick.planning) == "standstill/5s"
