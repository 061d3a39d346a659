"""The freeze rules (``planning.sim.freeze``) and the timeout causes of episodes."""

from __future__ import annotations

import math

import numpy as np
import pytest
from planning_helpers import empty_scenario, scenario_of

from calibration.planning.config import FREEZE_RULES, PlannerConfig, SimConfig
from calibration.planning.predictors import ConstantVelocityPredictor
from calibration.planning.simulator import TIMEOUT_CAUSES, frozen, simulate

CV = ConstantVelocityPredictor()


def test_turning_on_the_spot_is_not_a_freeze_under_standstill():
    """Facing 90° away from a goal 1.5 m off, the paper's robot (|ω| ≤ 0.2 rad/s) turns on
    the spot for about 3 s before it drives: the former default (motion, 2 s) called that
    frozen, the default does not."""
    start, goal = np.zeros(2), np.array([1.5, 0.0])
    rules = {"motion": SimConfig(freeze="motion", freeze_window_s=2.0), "standstill": SimConfig()}
    runs = {
        rule: simulate(
            empty_scenario(80), start, goal, CV, PlannerConfig(), sim, heading=math.pi / 2
        )
        for rule, sim in rules.items()
    }
    assert runs["motion"].outcome == "timeout" and runs["motion"].timeout_cause == "frozen"
    turning = runs["standstill"]
    assert turning.outcome == "success" and turning.timeout_cause == "" and not turning.frozen
    first = turning.trace[: runs["motion"].steps]
    assert all(abs(step["v"]) < 1e-6 and abs(step["omega"]) > 0.19 for step in first)


def test_a_robot_boxed_in_by_standing_pedestrians_is_frozen():
    """A ring of 12 pedestrians standing 1.3 m around the start: the robot brakes to a halt."""
    angles = np.linspace(0, 2 * np.pi, 13)[:-1]
    ring = np.stack([1.3 * np.cos(angles), 1.3 * np.sin(angles)], axis=1)
    scenario = scenario_of(np.repeat(ring[None], 80, axis=0))
    goal = np.array([5.0, 0.0])
    episode = simulate(scenario, np.zeros(2), goal, CV, PlannerConfig(), SimConfig())
    assert SimConfig().freeze == "standstill"
    assert episode.outcome == "timeout" and episode.timeout_cause == "frozen" and episode.frozen
    assert episode.nav_time_s < 8.0  # caught within the window of standing still
    unfrozen = simulate(scenario, np.zeros(2), goal, CV, PlannerConfig(), SimConfig(freeze="none"))
    assert unfrozen.timeout_cause == "time_limit" and unfrozen.nav_time_s == pytest.approx(30.0)


def _history(path, heading, feasible):
    goal = np.array([10.0, 0.0])
    path = [np.asarray(p, float) for p in path]
    return {
        "path": path,
        "heading": list(heading),
        "goal_distance": [float(np.linalg.norm(p - goal)) for p in path],
        "feasible": list(feasible),
    }


@pytest.mark.parametrize(
    "rule, path, heading, feasible, fires",
    [
        ("motion", [[0, 0]] * 6, [0, 0.2, 0.4, 0.6, 0.8, 1.0], [True] * 5, True),  # turning
        ("standstill", [[0, 0]] * 6, [0, 0.2, 0.4, 0.6, 0.8, 1.0], [True] * 5, False),
        ("standstill", [[0, 0]] * 6, [0.0] * 6, [True] * 5, True),
        ("standstill", [[0.03 * k, 0] for k in range(6)], [0.0] * 6, [True] * 5, False),
        ("progress", [[0, 0], [0, 1], [0, 2], [0, 3], [0, 4], [0, 5]], [0.0] * 6, [True] * 5, True),
        ("progress", [[0.5 * k, 0] for k in range(6)], [0.0] * 6, [True] * 5, False),
        ("infeasible", [[0.5 * k, 0] for k in range(6)], [0.0] * 6, [False] * 5, True),
        ("infeasible", [[0, 0]] * 6, [0.0] * 6, [False] * 4 + [True], False),
        ("none", [[0, 0]] * 6, [0.0] * 6, [False] * 5, False),
    ],
)
def test_each_freeze_rule_reads_its_window(rule, path, heading, feasible, fires):
    sim = SimConfig(freeze=rule, freeze_window_s=2.0)  # 5 steps of 0.4 s
    assert frozen(rule, _history(path, heading, feasible), sim.freeze_steps(0.4), sim) is fires


def test_a_window_shorter_than_the_episode_never_fires():
    sim = SimConfig(freeze="standstill")
    assert not frozen("standstill", _history([[0, 0]] * 3, [0.0] * 3, [True] * 2), 5, sim)


@pytest.mark.parametrize(
    "options, named",
    [
        ({"freeze": "stuck"}, "planning.sim.freeze='stuck' is unknown"),
        ({"freeze_window_s": 0.0}, "freeze_window_s=0.0 must be > 0 seconds"),
        ({"freeze_window_s": -2.0}, "freeze_window_s=-2.0 must be > 0 seconds"),
    ],
)
def test_a_bad_freeze_reading_is_refused_with_the_choices(options, named):
    with pytest.raises(ValueError, match=named) as error:
        SimConfig(**options)
    assert all(rule in str(error.value) for rule in FREEZE_RULES)


def test_every_timeout_has_one_cause_and_only_timeouts_have_one():
    walls = {
        "paper": simulate(
            empty_scenario(10),
            np.zeros(2),
            np.array([60.0, 0]),
            CV,
            PlannerConfig(),
            SimConfig("paper"),
        ),
        "strict": simulate(
            empty_scenario(50),
            np.zeros(2),
            np.array([60.0, 0]),
            CV,
            PlannerConfig(),
            SimConfig("strict", window_frames=40),
        ),
    }
    assert walls["paper"].timeout_cause == "recording_end" and walls["paper"].steps == 9
    assert walls["strict"].timeout_cause == "window_end"
    done = simulate(
        empty_scenario(), np.zeros(2), np.array([3.0, 0]), CV, PlannerConfig(), SimConfig()
    )
    assert done.outcome == "success" and done.timeout_cause == ""
    assert set(TIMEOUT_CAUSES) >= {walls["paper"].timeout_cause, walls["strict"].timeout_cause}
