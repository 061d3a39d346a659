"""``planning.record_steps``: one row per control step, kept up to an error; one episode by id."""

from __future__ import annotations

import numpy as np
import pytest
from planning_helpers import empty_scenario, scenario_of

from calibration.planning import simulator
from calibration.planning.closed_loop import find_episode, step_table
from calibration.planning.config import PlannerConfig, SimConfig
from calibration.planning.predictors import ConstantVelocityPredictor, PredictorSpec
from calibration.planning.runner import run_scenarios

CV = ConstantVelocityPredictor()


def test_every_control_step_has_a_row():
    walker = np.stack([np.linspace(8, 2, 40), np.full(40, 0.3)], axis=1)[:, None]
    scenarios = [empty_scenario(), scenario_of(walker, "walker")]
    episodes = run_scenarios(
        scenarios,
        PredictorSpec(),
        PlannerConfig(),
        SimConfig(),
        1,
        progress=False,
        record_steps=True,
    )
    steps = step_table(episodes, "synthetic")
    assert len(steps) == episodes["steps"].sum()
    for _, rows in steps.groupby(["scenario", "pair"], sort=False):
        assert list(rows["step"]) == list(range(len(rows)))
    assert set(steps["status"]) <= {"solved", "slack", "fallback"}
    assert (steps["v"].between(0, 3) & steps["omega"].abs().le(0.2 + 1e-9)).all()
    near = steps[steps["scenario"] == "walker"]
    assert near["kappa_mean"].gt(0).any() and (steps["active_constraints"] >= 0).all()
    assert "trace" not in run_scenarios(scenarios[:1], PredictorSpec(), progress=False, workers=1)


def test_an_error_mid_episode_keeps_the_steps_before_it(monkeypatch):
    real = simulator.mpc_for(PlannerConfig(), 5)

    class FailsAtStep3:
        n_slots, calls = real.n_slots, 0

        def plan(self, *args):
            FailsAtStep3.calls += 1
            if FailsAtStep3.calls > 3:
                raise FloatingPointError("solver blew up")
            return real.plan(*args)

    monkeypatch.setattr(simulator, "mpc_for", lambda cfg, n: FailsAtStep3())
    episode = simulator.simulate(
        empty_scenario(), np.zeros(2), np.array([10.0, 0]), CV, PlannerConfig(), SimConfig()
    )
    assert episode.outcome == "timeout" and episode.timeout_cause == "error"
    assert "step 3: FloatingPointError: solver blew up" in episode.error
    assert len(episode.trace) == episode.steps == 3 and len(episode.path) == 4


def test_an_episode_id_that_does_not_exist_names_the_ones_that_do():
    scenarios = [scenario_of(np.zeros((5, 1, 2)) + k, f"scene/{k:03d}") for k in range(5)]
    assert find_episode(scenarios, "scene/002:right_left") == (scenarios[2], "right_left")
    for wrong in ("scene/009:right_left", "scene/002:sideways", "scene/002"):
        with pytest.raises(ValueError, match=r"does not exist.*5 scene/000.*scene/004") as error:
            find_episode(scenarios, wrong)
        assert "bottom_top" in str(error.value) and "\n" not in str(error.value)
