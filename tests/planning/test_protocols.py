"""The two protocols, the planner's config group, what the predictor sees, and the temporal cut
the planner takes from a checkpoint."""

from __future__ import annotations

import subprocess
import sys

import lightning as L
import numpy as np
import pytest
import torch
from hydra.errors import ConfigCompositionException
from planning_helpers import tracks_from

from calibration.core.config import compose_config
from calibration.planning.config import PlannerConfig, SimConfig, from_node
from calibration.planning.predictors import ConstantVelocityPredictor
from calibration.planning.scenarios import build_scenario, scene_scenarios
from calibration.planning.simulator import scene_predictions, simulate, step_limit

CV = ConstantVelocityPredictor()


def _far_walker(frames: int) -> np.ndarray:
    """One pedestrian walking 50 m away from the robot's line ``[frames, 1, 2]``."""
    return np.stack([np.linspace(0, 10, frames), np.full(frames, 50.0)], axis=1)[:, None, :]


def test_paper_replays_past_the_window_strict_stops_with_it():
    # A 10-frame window (9 steps, 3.6 s) inside a 60-frame recording; the goal is 8 m away and
    # the robot drives at most 1 m/s, so it needs about 20 steps.
    scenario = build_scenario(tracks_from(_far_walker(60)), 0, 10, "long", history=0, length=60)
    assert scenario.window == 10 and scenario.n_steps == 59
    assert scenario.rect[2] == pytest.approx(10 * 9 / 59)  # the window's rectangle only
    cfg, goal = PlannerConfig(v_max=1.0), np.array([8.0, 0.0])
    paper = simulate(scenario, np.zeros(2), goal, CV, cfg, SimConfig("paper"))
    strict = simulate(scenario, np.zeros(2), goal, CV, cfg, SimConfig("strict"))
    assert paper.outcome == "success" and paper.steps > 9 and paper.protocol == "paper"
    assert strict.outcome == "timeout" and strict.steps == 9 and not strict.frozen
    capped = simulate(scenario, np.zeros(2), goal, CV, cfg, SimConfig("paper", max_time_s=4.0))
    assert capped.outcome == "timeout" and capped.steps == 10
    assert capped.nav_time_s == pytest.approx(4.0)
    short = SimConfig("strict", max_time_s=2.0)
    assert step_limit(scenario, cfg, short) == 5  # max_time_s binds under strict too


def test_scenarios_carry_the_recording_to_the_file_end():
    tracks = tracks_from(_far_walker(200))
    windows = scene_scenarios(tracks, "toy", window_frames=40, stride=20, cut=0.7, length=76)
    assert [s.n_steps for s in windows] == [59, 39]  # 60 test frames: replayed to the end
    whole = scene_scenarios(tracks, "toy", window_frames=40, stride=20, cut=None)
    assert len(whole) == 9 and all(s.n_steps == 39 for s in whole)  # leave-one-out: whole file


class _Spy:
    """Constant velocity, remembering how many pedestrians each call saw."""

    def __init__(self):
        self.seen: list[int] = []

    def predict(self, obs):
        self.seen.append(len(obs))
        return CV.predict(obs)


def test_predictor_sees_everyone_the_mpc_only_the_sensed():
    # Pedestrian 0 stands 3 m ahead of the robot's start beside its line; 1 and 2 walk 30 m
    # away, far outside the 5 m sensing range.
    frames = 30
    near = np.tile([3.0, 1.5], (frames, 1))
    positions = np.stack([near, _far_walker(frames)[:, 0], _far_walker(frames)[:, 0] + 2], 1)
    scenario = build_scenario(tracks_from(positions), 0, frames, "crowd", history=0)
    spy = _Spy()
    episode = simulate(
        scenario, np.zeros(2), np.array([10.0, 0.0]), spy, PlannerConfig(), SimConfig()
    )
    assert episode.steps > 3 and spy.seen == [3] * episode.steps
    sensed = [set(index.tolist()) for index, _, _ in episode.predictions]
    assert sensed[0] == {0} and all(s <= {0} for s in sensed)


def test_planner_predictions_equal_evaluate_predictions(tmp_path):
    """For a recorded scene, the checkpoint's predictions at a frame of a planning episode are
    the ones ``evaluate`` scores for the window observed up to that frame."""
    from calibration.data.windows import build_windows
    from calibration.forecasting.forecaster import Forecaster, load_predictor
    from calibration.forecasting.scoring import score

    rng = np.random.default_rng(0)
    frames, peds = 30, 5
    start = rng.uniform(0, 8, (1, peds, 2))
    velocity = rng.uniform(-0.5, 0.5, (1, peds, 2))
    wiggle = 0.05 * rng.normal(size=(frames, peds, 2))
    positions = start + np.arange(frames)[:, None, None] * velocity + wiggle
    tracks = tracks_from(positions)
    torch.manual_seed(0)
    module = Forecaster(
        model={"name": "social_stgcnn", "kernel_size": 3, "dropout": 0.0},
        loss={"name": "nll"},
        optim={"lr": 1e-3},
        meta={"data": {"split": "in_distribution", "cut": 0.7}},
    ).eval()
    path = tmp_path / "model.ckpt"
    hparams = dict(module.hparams)
    torch.save(
        {
            "state_dict": module.state_dict(),
            "hyper_parameters": hparams,
            "pytorch-lightning_version": L.__version__,
        },
        path,
    )
    _, scored = score(module, build_windows(tracks, "toy"), "position", batch_size=4)
    scenario = build_scenario(tracks, 7, frames - 7, "toy", history=7)
    predictor = load_predictor(path)
    for step in (0, 5):
        index, _, mean, cov = scene_predictions(predictor, scenario, step, SimConfig(), 12)
        rows = scored["scene_start_frame"] == scenario.frames[step]
        assert np.array_equal(scenario.ped_ids[index], scored["ped_id"][rows])
        np.testing.assert_allclose(mean, scored["pos_mean"][rows], atol=1e-5)
        np.testing.assert_allclose(cov, scored["pos_cov"][rows], atol=1e-5)
    # In closed loop, the sensed pedestrians' predictions are rows of the scored scene's.
    sim = SimConfig(max_time_s=2.4)
    cfg = PlannerConfig(sensing_range=3.0)
    episode = simulate(scenario, np.array([0.0, 4.0]), np.array([8.0, 4.0]), predictor, cfg, sim)
    assert episode.steps == 6 and episode.error == ""
    sensed = 0
    for step, (index, mean, _) in enumerate(episode.predictions):
        rows = np.flatnonzero(scored["scene_start_frame"] == scenario.frames[step])
        by_id = dict(zip(scored["ped_id"][rows], rows, strict=True))
        expected = scored["pos_mean"][[by_id[i] for i in scenario.ped_ids[index]]]
        np.testing.assert_allclose(mean, expected, atol=1e-5)
        sensed += len(index)
    assert 0 < sensed < peds * episode.steps  # some, not all, were in range


def test_plan_takes_the_cut_of_the_checkpoints_split(monkeypatch):
    from calibration.planning import closed_loop as plan

    class _Module:
        def __init__(self, data):
            self.hparams = type("H", (), {"meta": {"data": data}})

    for data, cut in [
        ({"split": "in_distribution", "cut": 0.8}, 0.8),
        ({"split": "leave_one_out", "cut": 0.7}, None),
    ]:
        monkeypatch.setattr(
            "calibration.forecasting.forecaster.load_forecaster", lambda _, d=data: _Module(d)
        )
        spec, planned_cut = plan.predictor_spec("ignored", "x.ckpt", {}, None)
        assert spec.kind == "checkpoint" and planned_cut == cut
    baseline = compose_config("plan", ["split.cut=0.6"])
    assert plan.predictor_spec("constant_velocity", None, {}, baseline.split)[1] == 0.6


def test_planning_group_is_the_dataclasses():
    cfg = compose_config(
        "plan", ["planning.sim.protocol=strict", "planning.planner.q_u=[2,3]", "planning.workers=2"]
    )
    planner, sim = from_node(cfg.planning)
    assert planner == PlannerConfig(q_u=(2.0, 3.0)) and sim == SimConfig(protocol="strict")
    assert from_node(cfg.planning, "paper")[1].protocol == "paper"
    assert cfg.planning.workers == 2 and hash(planner) == hash(PlannerConfig(q_u=(2, 3)))
    with pytest.raises(ConfigCompositionException):
        compose_config("plan", ["planning.planner.q_mdd=1.0"])  # unknown keys are refused
    with pytest.raises(ValueError, match=r"planning.sim.protocol='fast' is unknown"):
        from_node(compose_config("plan", ["planning.sim.protocol=fast"]).planning)
    with pytest.raises(ValueError, match=r"planning.sim.max_time_s=0.0 must be > 0"):
        from_node(compose_config("plan", ["planning.sim.max_time_s=0"]).planning)


def test_unknown_protocol_is_one_line_on_the_command_line(tmp_path):
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "calibration.plan",
            "data=eth",
            "planning.sim.protocol=fast",
            f"paths.runs_dir={tmp_path}",
        ],
        capture_output=True,
        text=True,
    )
    assert proc.returncode == 1
    assert proc.stderr.strip().splitlines() == [
        "error: planning.sim.protocol='fast' is unknown; choose one of ['paper', 'strict']."
    ]
