"""``planning.record_checks``: one row per check of a planned region, whose tags (history
seen, distance to the robot, sensed) are those of the step the prediction was made at."""

from __future__ import annotations

import math

import numpy as np
import pytest
from planning_helpers import scenario_of

from calibration.planning.closed_loop import check_table
from calibration.planning.config import PlannerConfig, SimConfig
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
