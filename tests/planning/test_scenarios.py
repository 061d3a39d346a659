"""Scenario windows, start–goal pairs, predictor inputs and the constant-velocity predictor."""

from __future__ import annotations

import numpy as np
import pytest
from planning_helpers import tracks_from

from calibration.data.datasets import scene_file
from calibration.data.tracks import read_tracks
from calibration.planning.predictors import ConstantVelocityPredictor, PredictorSpec
from calibration.planning.scenarios import (
    PAIRS,
    build_scenario,
    dataset_scenarios,
    scene_scenarios,
    start_goal,
)


def test_start_goal_pairs_on_the_rectangle():
    rect = np.array([0.0, -1.0, 4.0, 3.0])
    expected = {
        "bottom_top": ([2, -1], [2, 3]),
        "right_left": ([4, 1], [0, 1]),
        "bottomleft_topright": ([0, -1], [4, 3]),
        "bottomright_topleft": ([4, -1], [0, 3]),
    }
    assert tuple(expected) == PAIRS
    for pair, (s, g) in expected.items():
        start, goal = start_goal(rect, pair)
        assert np.array_equal(start, s) and np.array_equal(goal, g)
    with pytest.raises(ValueError, match="unknown start-goal pair"):
        start_goal(rect, "left_right")


def test_windows_history_and_rectangle():
    # 100 frames; pedestrian 0 walks along x for all of them, pedestrian 1 appears at frame 72.
    positions = np.full((100, 2, 2), np.nan)
    positions[:, 0] = np.stack([np.arange(100.0), np.zeros(100)], axis=1)
    positions[72:, 1] = [50.0, 5.0]
    tracks = tracks_from(positions)
    scenarios = scene_scenarios(tracks, "toy", window_frames=20, stride=5)
    # test part = last 30 frames (70..99) → windows at 70, 75, 80
    assert [s.name for s in scenarios] == ["toy/000", "toy/001", "toy/002"]
    first = scenarios[0]
    assert first.history == 7 and first.n_steps == 19
    assert first.frames[first.history] == 700.0  # window starts at frame index 70
    assert np.array_equal(first.rect, [50.0, 0.0, 89.0, 5.0])
    index, obs = first.observation(0)
    assert index.tolist() == [0] and np.array_equal(obs[0, :, 0], np.arange(63.0, 71.0))
    index, obs = first.observation(3, short_history="pad")  # frame 73: pedestrian 1 seen twice
    assert index.tolist() == [0, 1]
    assert np.array_equal(obs[1], np.tile([50.0, 5.0], (8, 1)))
    index, _ = first.observation(3, short_history="skip")
    assert index.tolist() == [0]


def test_gaps_inside_a_track_are_forward_filled():
    positions = np.full((10, 2, 2), np.nan)
    positions[:, 1] = [20.0, 20.0]  # someone is annotated in every frame
    positions[[0, 1, 4, 9], 0] = [[0.0, 0.0], [1.0, 0.0], [4.0, 0.0], [9.0, 0.0]]
    scenario = build_scenario(tracks_from(positions), 0, 10, "gappy", history=0)
    _, obs = scenario.observation(4, obs_len=4)  # frames 1..4: 1, -, -, 4
    assert obs[0, :, 0].tolist() == [1.0, 1.0, 1.0, 4.0]
    _, obs = scenario.observation(9, obs_len=8)  # frames 2..9: -, -, 4, -, -, -, -, 9
    assert obs[0, :, 0].tolist() == [4.0] * 7 + [9.0]


def test_constant_velocity_predictor():
    obs = np.stack([np.arange(8.0), 2 * np.arange(8.0)], axis=1)[None]  # 1 m/frame in x
    mean, cov = ConstantVelocityPredictor(sigma0=0.1, growth=0.05).predict(obs)
    assert mean.shape == (1, 12, 2) and cov.shape == (1, 12, 2, 2)
    assert np.allclose(mean[0, :, 0], 7 + np.arange(1, 13))
    assert np.allclose(mean[0, :, 1], 14 + 2 * np.arange(1, 13))
    assert np.allclose(np.sqrt(cov[0, :, 0, 0]), 0.1 + 0.05 * np.arange(1, 13))
    assert np.all(cov[..., 0, 1] == 0)
    assert isinstance(PredictorSpec(params={"growth": 0.1})(), ConstantVelocityPredictor)
    with pytest.raises(ValueError, match="unknown predictor kind"):
        PredictorSpec(kind="oracle")()
    with pytest.raises(ValueError, match="unknown constant-velocity predictor option"):
        PredictorSpec(params={"sigma": 1.0})()


def test_scenario_counts_on_the_data(real_data):
    data = real_data
    counts = {ds: len(dataset_scenarios(ds, data)) for ds in ("eth", "hotel", "univ", "zara")}
    assert counts == {"eth": 12, "hotel": 16, "univ": 12, "zara": 26}
    scenario = dataset_scenarios("eth", data)[0]
    tracks = read_tracks(scene_file(data, "biwi_eth"))
    assert scenario.frames[scenario.history] in tracks[:, 0]
    assert len(scenario.frames) == scenario.history + 40
