"""Dataset runs, user scene files, metrics, the rollout figure and the ensemble predictor."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from planning_helpers import scenario_of

from calibration.data.tracks import DataFileError
from calibration.planning.config import PlannerConfig, SimConfig
from calibration.planning.metrics import summarise
from calibration.planning.plots import plot_rollout
from calibration.planning.predictors import (
    ConstantVelocityPredictor,
    EnsemblePredictor,
    PredictorSpec,
)
from calibration.planning.runner import plan_scene_file, run_dataset, run_scenarios
from calibration.planning.scenarios import start_goal
from calibration.planning.simulator import OUTCOMES, simulate


class _FailsInCrowds:
    """A predictor that fails once it sees two pedestrians (a stand-in for a bad checkpoint)."""

    def predict(self, obs):
        if len(obs) > 1:
            raise RuntimeError("checkpoint produced NaNs")
        return ConstantVelocityPredictor().predict(obs)


def _missing_checkpoint():
    """A predictor factory that fails (as a missing checkpoint would, inside a worker)."""
    raise FileNotFoundError("checkpoint x.ckpt does not exist")


class _Exploding:
    def predict(self, obs):
        raise RuntimeError("checkpoint produced NaNs")


def _crossing() -> np.ndarray:
    """Two pedestrians crossing a 10 m square over 40 frames ``[40, 2, 2]``."""
    t = np.arange(40.0)
    a = np.stack([10 - 0.3 * t, 4 + 0.05 * t], axis=1)
    b = np.stack([2 + 0.2 * t, 9 - 0.25 * t], axis=1)
    return np.stack([a, b], axis=1)


def test_run_scenarios_rows_and_error_capture():
    scenario = scenario_of(_crossing(), "cross")
    episodes = run_scenarios([scenario], PredictorSpec(), workers=1, progress=False)
    assert episodes["pair"].tolist() == [
        "bottom_top",
        "right_left",
        "bottomleft_topright",
        "bottomright_topleft",
    ]
    assert set(episodes["outcome"]) <= {"success", "collision", "timeout"}
    assert (episodes["error"] == "").all() and (episodes["protocol"] == "paper").all()
    assert not {"path", "predictions"} & set(episodes.columns)  # lean rows by default
    kept = run_scenarios(
        [scenario],
        PredictorSpec(),
        workers=1,
        progress=False,
        pairs=["bottom_top"],
        keep_artefacts=True,
    )
    assert kept.loc[0, "path"].shape == (kept.loc[0, "steps"] + 1, 2)
    assert len(kept.loc[0, "predictions"]) == kept.loc[0, "steps"]
    summary = summarise(episodes)
    rates = [summary[f"plan/{o}_rate"] for o in OUTCOMES]
    assert sum(rates) == pytest.approx(1.0)
    lone = scenario_of(_crossing()[:, :1], "lone")
    mixed = run_scenarios([lone, scenario], _FailsInCrowds, workers=1, progress=False)
    assert (mixed["error"][:4] == "").all()
    failed = mixed[mixed["error"] != ""]
    assert len(failed) == 4 and (failed["outcome"] == "predictor_failure").all()
    assert failed["error"].str.contains("checkpoint produced NaNs").all()
    summary = summarise(mixed)
    assert summary["plan/predictor_failure_rate"] == 0.5 and summary["plan/errors"] == 0
    assert summary["plan/success_rate"] + summary["plan/timeout_rate"] <= 0.5
    with pytest.raises(RuntimeError, match="every one of the 4 episodes failed"):
        run_scenarios([scenario], _Exploding, workers=1, progress=False)
    with pytest.raises(RuntimeError, match="checkpoint x.ckpt does not exist"):
        run_scenarios([scenario], _missing_checkpoint, workers=1, progress=False)


def test_summarise_over_successes_only():
    rows = pd.DataFrame(
        {
            "outcome": ["success", "success", "collision", "timeout"],
            "protocol": ["paper"] * 4,
            "steps": [10, 20, 3, 39],
            "nav_time_s": [4.0, 8.0, 1.2, 15.6],
            "path_length_m": [10.0, 12.0, 3.0, 9.0],
            "intrusion_ratio": [0.0, 0.1, 0.5, 0.0],
            "min_intrusion_m": [np.nan, 0.5, 0.3, np.nan],
            "min_distance_m": [1.0, 0.5, 0.3, 2.0],
            "goal_distance_m": [0.1, 0.2, 5.0, 2.0],
            "solver_failures": [0, 1, 0, 0],
            "failed_solves": [0, 2, 0, 0],
            "solves": [20, 40, 6, 80],
            "median_solve_ms": [10.0, 12.0, 11.0, 13.0],
            "kappa_zero": [1, 0, 0, 1],
            "kappa_total": [10, 10, 10, 10],
            "frozen": [False, False, False, True],
            "timeout_cause": ["", "", "", "frozen"],
            "error": ["", "", "", ""],
        }
    )
    s = summarise(rows)
    assert (s["plan/success_rate"], s["plan/collision_rate"], s["plan/timeout_rate"]) == (
        0.5,
        0.25,
        0.25,
    )
    assert s["plan/nav_time_s_mean"] == pytest.approx(6.0)
    assert s["plan/nav_time_s_se"] == pytest.approx(np.std([4.0, 8.0], ddof=1) / np.sqrt(2))
    assert s["plan/path_length_m_mean"] == pytest.approx(11.0)
    assert s["plan/intrusion_ratio_pct_mean"] == pytest.approx(15.0)
    assert s["plan/min_intrusion_m_mean"] == pytest.approx(0.4)
    assert s["plan/kappa_zero_share"] == pytest.approx(0.05)
    assert s["plan/freeze_count"] == 1 and s["plan/solver_failures"] == 1
    assert s["plan/timeout_frozen_rate"] == s["plan/timeout_rate"] == 0.25
    assert s["plan/timeout_time_limit_rate"] == 0.0
    assert summarise(rows, "plan_strict")["plan_strict/success_rate"] == 0.5
    with pytest.raises(ValueError, match="no episodes"):
        summarise(rows.iloc[:0])


def _write_tracks(path: Path, positions: np.ndarray) -> Path:
    lines = [
        f"{10 * f}\t{p}\t{positions[f, p, 0]:.3f}\t{positions[f, p, 1]:.3f}"
        for f in range(len(positions))
        for p in range(positions.shape[1])
    ]
    path.write_text("\n".join(lines) + "\n")
    return path


def test_plan_scene_file_and_its_answers(tmp_path):
    path = _write_tracks(tmp_path / "mine.txt", _crossing())
    cv = ConstantVelocityPredictor()
    scenario, episode, notes = plan_scene_file(path, [5.0, 0.0], [5.0, 10.0], cv)
    assert episode.outcome in OUTCOMES and episode.steps > 0 and notes == []
    assert scenario.window == scenario.n_steps + 1 == 40  # the whole file
    _, far, notes = plan_scene_file(path, [30.0, 0.0], [5.0, 10.0], cv)  # allowed, with a note
    assert far.steps > 0 and len(notes) == 1 and "outside the pedestrians' rectangle" in notes[0]
    with pytest.raises(ValueError, match="two finite numbers"):
        plan_scene_file(path, [5.0, np.nan], [5.0, 10.0], cv)
    with pytest.raises(ValueError, match="nothing to plan"):
        plan_scene_file(path, [5.0, 5.0], [5.1, 5.0], cv)
    with pytest.raises(ValueError, match="inside the collision radius"):
        plan_scene_file(path, [10.1, 4.0], [5.0, 10.0], cv)  # pedestrian 0 starts at (10, 4)
    one = _write_tracks(tmp_path / "one.txt", _crossing()[:1])
    with pytest.raises(ValueError, match="at least two frames"):
        plan_scene_file(one, [5.0, 0.0], [5.0, 10.0], cv)
    bad = tmp_path / "bad.txt"
    bad.write_text(path.read_text() + "10 3 1.0\n")
    with pytest.raises(DataFileError, match=r"bad.txt:\d+: expected 4 columns"):
        plan_scene_file(bad, [5.0, 0.0], [5.0, 10.0], cv)


def test_rollout_figure(tmp_path):
    scenario = scenario_of(_crossing(), "cross")
    start, goal = start_goal(scenario.rect, "bottom_top")
    episode = simulate(
        scenario,
        start,
        goal,
        ConstantVelocityPredictor(),
        PlannerConfig(),
        SimConfig(),
        "bottom_top",
    )
    paths = plot_rollout(scenario, episode, start, goal, tmp_path / "fig" / "cross.bottom_top")
    assert [p.name for p in paths] == ["cross.bottom_top.pdf", "cross.bottom_top.png"]
    assert all(p.stat().st_size > 1000 for p in paths)


def test_constant_velocity_on_a_dataset_scenario(data_dir):
    episodes = run_dataset(
        "eth", data_dir, 0.7, PredictorSpec(), workers=1, max_scenarios=1, progress=False
    )
    assert len(episodes) == 4 and (episodes["dataset"] == "eth").all()
    assert (episodes["error"] == "").all() and (episodes["steps"] > 0).all()
    assert set(episodes["outcome"]) <= {"success", "collision", "timeout"}


@pytest.mark.slow
def test_parallel_run_matches_serial():
    scenarios = [scenario_of(_crossing(), "cross"), scenario_of(_crossing()[:, ::-1], "swap")]
    serial = run_scenarios(scenarios, PredictorSpec(), workers=1, progress=False)
    parallel = run_scenarios(scenarios, PredictorSpec(), workers=2, progress=False)
    columns = ["scenario", "pair", "outcome", "steps", "path_length_m"]
    pd.testing.assert_frame_equal(serial[columns], parallel[columns])


def test_own_scene_writes_the_dataset_modes_columns(tmp_path, capsys):
    from calibration.core.config import compose_config
    from calibration.planning.closed_loop import plan

    path = _write_tracks(tmp_path / "mine.txt", _crossing())
    cfg = compose_config(
        "plan",
        [
            f"scene_file={path}",
            "start=[30.0,0.0]",
            "goal=[5.0,10.0]",
            f"out_dir={tmp_path / 'out'}",
            f"paths.runs_dir={tmp_path}",
            "planning.sim.max_time_s=2",
        ],
    )
    row = plan(cfg)
    written = pd.read_csv(tmp_path / "out" / "episodes.csv")
    lone = scenario_of(_crossing(), "cross")
    dataset_mode = run_scenarios(
        [lone], PredictorSpec(), None, SimConfig(max_time_s=0.4), 1, ["bottom_top"], False
    )
    assert list(written.columns) == ["dataset", *dataset_mode.columns]
    assert written.loc[0, "dataset"] == "mine" and written.loc[0, "steps"] == row["steps"] == 5
    assert "outside the pedestrians' rectangle" in capsys.readouterr().out
    assert (tmp_path / "out" / "episode.json").is_file()


def test_pairs_of_a_scenario_share_the_predictors_answers():
    from calibration.planning import runner
    from calibration.planning.predictors import MemoPredictor

    class Counting:
        calls = 0

        def predict(self, obs):
            Counting.calls += 1
            return ConstantVelocityPredictor().predict(obs)

    scenario = scenario_of(_crossing(), "cross")
    sim = SimConfig(max_time_s=2.0)  # 5 steps per episode
    episodes = run_scenarios([scenario], Counting, None, sim, 1, progress=False)
    assert (episodes["steps"] == 5).all() and Counting.calls == 5  # 4 pairs, 5 frames
    memo = runner._WORKER["predictor"]
    assert isinstance(memo, MemoPredictor)
    small = MemoPredictor(ConstantVelocityPredictor(), size=2)
    first = scenario.observation(0)[1]
    mean, _ = small.predict(first)
    np.testing.assert_array_equal(mean, ConstantVelocityPredictor().predict(first)[0])
    assert small.predict(first.copy())[0] is mean  # remembered by value
    for step in (1, 2):
        small.predict(scenario.observation(step)[1])
    assert len(small._answers) == 2 and small.predict(first)[0] is not mean  # evicted


def test_ensemble_predictor_is_the_mixture_of_its_members():
    obs = _crossing()[:8].transpose(1, 0, 2)  # [2 pedestrians, 8, 2]
    narrow, wide = ConstantVelocityPredictor(0.1, 0.0), ConstantVelocityPredictor(0.3, 0.0)
    mean, cov = EnsemblePredictor((narrow, wide)).predict(obs)
    # the same means: the mixture's covariance is the mean of the members' (0.01 + 0.09) / 2
    assert np.allclose(mean, narrow.predict(obs)[0])
    assert np.allclose(cov, 0.05 * np.eye(2))
    one = EnsemblePredictor((narrow, narrow)).predict(obs)
    assert all(np.allclose(a, b) for a, b in zip(one, narrow.predict(obs), strict=True))


def test_ensemble_spec_needs_two_checkpoints():
    with pytest.raises(ValueError, match="two or more checkpoints"):
        PredictorSpec(kind="ensemble", checkpoints=("a.ckpt",))()
