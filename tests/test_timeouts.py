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
    tables = sorted(RECORD.glob("*/files-*/**/episodes.csv"))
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
def test_the_fidelity_profile_plans_under_the_rule_its_record_was_planned_under():
    """Else its study would call every committed cell unplanned (and re-plan the record)."""
    from calibration.core.config import compose_config
    from calibration.planning.config import freeze_label, from_node

    cfg = compose_config("study", ["model=vlstm", "loss=nll", "data=hotel", "profile=fidelity"])
    rule = freeze_label(from_node(cfg.planning)[1])
    planned = {
        freeze_label(json.loads(path.read_text())["sim"])
        for path in RECORD.glob("*/files-*/**/planning.json")
    }
    assert planned == {rule}
    quick = compose_config("study", ["profile=quick"])
    assert freeze_label(from_node(quick.planning)[1]) == "standstill/5s"
