"""``planning.record_checks``: one row per check of a planned region, whose tags (history
seen, distance to the robot, sensed) are those of the step the prediction was made at; the
loop coverage split by them."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest
from planning_helpers import scenario_of

from calibration.planning.closed_loop import check_table
from calibration.planning.config import PlannerConfig, SimConfig
from calibration.planning.metrics import coverage_split
from calibration.planning.predictors import PredictorSpec
from calibration.planning.runner import run_scenarios
from calibration.planning.simulator import CHECK_COLUMNS

LATE, GONE = 5, 3  # the walker right of the line appears, the first stander leaves


def crossing() -> np.ndarray:
    """Positions [40, 6, 2] on a 20 m square: a stander until frame ``GONE``, a walker from
    frame ``LATE`` right of the robot's line x = 10, two from frame 0 left of it, two
    standing at the corners."""
    t = np.arange(40.0)
    walkers = [(19.0, 0 * t), (13.0, -8 + 0.3 * t), (4.0, 8 - 0.3 * t), (7.0, 9 - 0.3 * t)]
    positions = np.stack([np.stack([np.full(40, x), y], -1) for x, y in walkers], axis=1)
    corners = np.broadcast_to(np.array([[0.0, -10.0], [20.0, 10.0]]), (40, 2, 2))
    positions = np.concatenate([positions, corners], axis=1)
    positions[GONE:, 0] = positions[:LATE, 1] = np.nan
    return positions


def test_each_check_carries_the_facts_of_its_prediction():
    positions = crossing()
    scenario = scenario_of(positions, "crossing")
    planner, sim, pairs = (
        PlannerConfig(),
        SimConfig(protocol="strict"),
        ["bottom_top", "right_left"],
    )
    episodes = run_scenarios(
        [scenario],
        PredictorSpec(),
        planner,
        sim,
        1,
        pairs=pairs,
        progress=False,
        keep_artefacts=True,
        record_checks=True,
    )
    table = check_table(episodes, "synthetic")
    assert list(table.columns) == ["dataset", "scenario", "pair", *CHECK_COLUMNS]
    assert len(table) == episodes["region_checks"].sum() > 500
    for episode in episodes.itertuples():
        rows = table[table["pair"] == episode.pair]
        assert rows["missed"].mean() == pytest.approx(1 - episode.region_coverage)
        assert ((rows["d2"] > -2 * math.log(planner.p_col)) == rows["missed"].astype(bool)).all()
        assert (rows["step"] + rows["tau"] < episode.steps + 1).all()  # frames it reached
        # history: frames seen of the last 8 (the scenario has no frames before its window)
        first = np.where(rows["pedestrian"] == 1, LATE, 0)
        assert (rows["history"] == np.minimum(rows["step"] - first + 1, 8)).all()
        assert rows.loc[rows["pedestrian"] == 1, "history"].min() == 1  # a padded one
        robot = episode.path[rows["step"].to_numpy()]
        seen = positions[rows["step"], rows["pedestrian"]]
        np.testing.assert_allclose(rows["distance_m"], np.linalg.norm(seen - robot, axis=1))
        sensed = {(s, p) for s, (index, _, _) in enumerate(episode.predictions) for p in index}
        expected = [(s, p) in sensed for s, p in zip(rows["step"], rows["pedestrian"], strict=True)]
        assert rows["sensed"].astype(bool).tolist() == expected
        assert 0 < rows["sensed"].mean() < 1  # both kinds occur
    plain = run_scenarios([scenario], PredictorSpec(), planner, sim, 1, pairs, progress=False)
    assert "checks" not in plain  # off by default, and recording changes nothing
    assert plain["region_checks"].tolist() == episodes["region_checks"].tolist()


def test_the_split_counts_each_check_in_its_groups():
    """Three 3-step predictions: one with full history whose steps are all checked (what a
    test window counts), one padded, one with full history but cut short; coverage per group
    by hand."""
    rows = [  # step, tau, pedestrian, missed, history, distance_m, sensed
        (0, 1, 0, 0, 8, 1.0, 1),
        (0, 2, 0, 1, 8, 1.5, 1),
        (0, 3, 0, 0, 8, 4.0, 1),
        (0, 1, 1, 1, 3, 6.0, 0),
        (0, 2, 1, 1, 3, 2.0, 0),
        (1, 1, 2, 0, 8, 3.0, 1),
        (1, 2, 2, 0, 8, 3.0, 1),
    ]
    columns = ["step", "tau", "pedestrian", "missed", "history", "distance_m", "sensed"]
    checks = pd.DataFrame(rows, columns=columns).assign(scenario="s", pair="p", d2=0.0)
    split = coverage_split(checks, obs_len=8, horizon=3).set_index(["split", "group"])
    expected = {
        ("all", "all"): (7, 4 / 7),
        ("history", "full"): (5, 4 / 5),
        ("history", "padded"): (2, 0.0),
        ("tau", "01"): (3, 2 / 3),
        ("tau", "02"): (3, 1 / 3),
        ("tau", "03"): (1, 1.0),
        ("distance", "<2 m"): (2, 0.5),
        ("distance", "2-5 m"): (4, 3 / 4),
        ("distance", ">=5 m"): (1, 0.0),
        ("sensed", "in MPC"): (5, 4 / 5),
        ("sensed", "not"): (2, 0.0),
        ("window", "test-window"): (3, 2 / 3),
        ("window", "other"): (4, 0.5),
    }
    assert set(split.index) == set(expected)
    for key, (n, coverage) in expected.items():
        assert split.loc[key, "checks"] == n and split.loc[key, "share"] == n / 7
        assert split.loc[key, "coverage"] == pytest.approx(coverage)
