"""Closed-loop episodes on synthetic scenes: straight runs, avoidance, walls, collisions."""

from __future__ import annotations

import numpy as np
import pytest
from planning_helpers import empty_scenario, scenario_of

from calibration.planning.config import PlannerConfig, SimConfig
from calibration.planning.geometry import closest_approach
from calibration.planning.predictors import ConstantVelocityPredictor
from calibration.planning.simulator import simulate

CV = ConstantVelocityPredictor()


def test_empty_scene_goes_straight_to_the_goal():
    goal = np.array([10.0, 3.0])
    episode = simulate(empty_scenario(), np.zeros(2), goal, CV, PlannerConfig(), SimConfig())
    assert episode.outcome == "success" and not episode.frozen
    assert episode.path_length_m == pytest.approx(np.linalg.norm(goal), rel=0.03)
    assert episode.steps == len(episode.path) - 1 == len(episode.predictions)
    assert episode.nav_time_s == pytest.approx(0.4 * episode.steps)
    assert np.isnan(episode.min_distance_m) and episode.intrusion_ratio == 0.0


@pytest.mark.parametrize(
    "planner, sim",
    [
        ({}, {}),
        ({"md_cost": "linearise"}, {}),
        ({"ed_substeps": 1}, {}),
        ({"omega_min": -2.0, "omega_max": 2.0}, {}),
        ({}, {"protocol": "strict"}),
    ],
)
def test_pedestrian_on_the_line_is_avoided(static_ped, planner, sim):
    cfg = PlannerConfig(**planner)
    episode = simulate(static_ped, np.zeros(2), np.array([16.0, 0.0]), CV, cfg, SimConfig(**sim))
    assert episode.outcome == "success"
    assert episode.min_distance_m >= cfg.r_rob + cfg.r_ped
    assert np.abs(episode.path[:, 1]).max() > 0.4  # it went around, not through


def test_unavoidable_wall_is_never_a_success():
    ys = np.arange(-20.0, 20.01, 0.3)
    wall = np.stack([np.full_like(ys, 5.0), ys], axis=1)
    scenario = scenario_of(np.tile(wall, (40, 1, 1)))
    episode = simulate(
        scenario, np.zeros(2), np.array([10.0, 0.0]), CV, PlannerConfig(), SimConfig()
    )
    assert episode.outcome in ("collision", "timeout")
    assert episode.outcome == "collision" or episode.frozen or episode.steps == scenario.n_steps


def test_pedestrian_walking_into_the_robot_is_a_collision():
    # A fast pedestrian runs straight at the robot along its line; the robot cannot dodge in time.
    xs = 6.0 - 2.0 * np.arange(40)
    runner = np.stack([xs, np.zeros(40)], axis=1)[:, None, :]
    cfg = PlannerConfig(v_max=0.0)  # the robot cannot move at all
    episode = simulate(
        scenario_of(runner),
        np.zeros(2),
        np.array([10.0, 0.0]),
        CV,
        cfg,
        SimConfig(freeze_window_s=12.0),
    )
    assert episode.outcome == "collision"
    assert episode.min_distance_m < cfg.r_rob + cfg.r_ped


def test_protocols_differ_in_the_collision_check_only_between_frames():
    # A pedestrian runs across the standing robot at 7.5 m/s: 1.5 m away at every frame,
    # straight through it between two frames.
    ys = -4.5 + 3.0 * np.arange(6)
    runner = scenario_of(np.stack([np.zeros(6), ys], axis=1)[:, None, :])
    cfg = PlannerConfig(v_max=0.0)
    outcome = {
        protocol: simulate(
            runner,
            np.zeros(2),
            np.array([10.0, 0.0]),
            CV,
            cfg,
            SimConfig(protocol, freeze_window_s=3.6),
        ).outcome
        for protocol in ("paper", "strict")
    }
    assert outcome == {"paper": "timeout", "strict": "collision"}


def test_closest_approach_matches_dense_sampling():
    rng = np.random.default_rng(1)
    a0, a1 = rng.normal(size=2), rng.normal(size=2)
    b0, b1 = rng.normal(size=(50, 2)), rng.normal(size=(50, 2))
    tau = np.linspace(0, 1, 20001)[:, None, None]
    dense = np.linalg.norm(
        (a0 + tau[..., 0] * (a1 - a0))[:, None] - (b0 + tau * (b1 - b0)), axis=-1
    ).min(axis=0)
    np.testing.assert_allclose(closest_approach(a0, a1, b0, b1), dense, atol=1e-5)
    # crossing between the frames: both ends far apart, the paths meet in the middle
    crossing = closest_approach(
        np.array([0.0, 0.0]), np.array([2.0, 0.0]), np.array([[1.0, 1.0]]), np.array([[1.0, -1.0]])
    )
    assert crossing[0] == pytest.approx(0.0, abs=1e-12)
    # a pedestrian absent at one end is checked at the other
    half = closest_approach(
        np.zeros(2), np.ones(2), np.array([[np.nan, np.nan]]), np.array([[1.0, 2.0]])
    )
    assert half[0] == pytest.approx(1.0)


def test_intrusions_are_counted():
    # A pedestrian standing 0.45 m beside the straight line: intrusion, no collision.
    scenario = scenario_of(np.tile([5.0, 0.45], (40, 1, 1)))
    cfg = PlannerConfig(d_safe=0.0, q_md=0.0)  # nothing pushes the robot off its line
    episode = simulate(scenario, np.zeros(2), np.array([10.0, 0.0]), CV, cfg, SimConfig())
    assert episode.outcome == "success"
    assert 0 < episode.intrusion_ratio < 1
    assert episode.min_intrusion_m == pytest.approx(episode.min_distance_m)
    assert cfg.collision_radius <= episode.min_intrusion_m < 0.6


def test_start_at_goal_and_config_errors():
    episode = simulate(
        empty_scenario(), np.zeros(2), np.array([0.1, 0.0]), CV, PlannerConfig(), SimConfig()
    )
    assert episode.outcome == "success" and episode.steps == 0
    with pytest.raises(ValueError, match="short_history"):
        SimConfig(short_history="drop")


class _Broken:
    def __init__(self, mode: str):
        self.mode = mode

    def predict(self, obs):
        mean, cov = CV.predict(obs)
        if self.mode == "nan":
            mean[0, 3] = np.nan
        elif self.mode == "short":
            mean, cov = mean[:, :6], cov[:, :6]
        else:
            cov = -cov
        return mean, cov


@pytest.mark.parametrize(
    "mode, message", [("nan", "NaN"), ("short", "forecasts 6 steps"), ("negative", "definite")]
)
def test_bad_predictions_end_the_episode_as_predictor_failure(static_ped, mode, message):
    episode = simulate(
        static_ped, np.zeros(2), np.array([16.0, 0.0]), _Broken(mode), PlannerConfig(), SimConfig()
    )
    assert episode.outcome == "predictor_failure" and episode.steps == 0
    assert message in episode.error
