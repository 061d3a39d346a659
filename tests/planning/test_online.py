"""Per-horizon online calibration: per-step ACI and the quantile tracker reach 1 − p_col at every
predicted step after a shift where one α cannot, memory across episodes keeps ACI's long-run
bound, no update reads a frame the robot has not reached, bad options are refused."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable

import numpy as np
import pytest
import torch
from omegaconf import OmegaConf
from planning_helpers import scenario_of, tracks_from

from calibration.core.gaussian import Gaussian2D
from calibration.forecasting.posthoc import build
from calibration.planning.aci import (
    AdaptiveConformal,
    HorizonACI,
    OnlineCalibrator,
    QuantileTracker,
    online_calibrator,
)
from calibration.planning.closed_loop import online_differs
from calibration.planning.config import PlannerConfig, SimConfig, online_row
from calibration.planning.memory import (
    Memory,
    check_horizon,
    conformal_scales,
    stream_pass,
)
from calibration.planning.predictors import ConstantVelocityPredictor
from calibration.planning.scenarios import build_scenario
from calibration.planning.simulator import simulate

P_COL, PEDS, H = 0.2, 20, 4
SHIFT, STEPS, WINDOW = 1500, 3000, 400
#: updates after the shift from which every trailing window is within ±0.02 of 1 − p_col
SETTLE = 600


def random_walk(steps: int, seed: int, shift: int | None = SHIFT) -> np.ndarray:
    """``PEDS`` pedestrians' positions ``[steps, PEDS, 2]``: a random walk whose step variance
    (so every τ-step error's) doubles at frame ``shift``."""
    rng = np.random.default_rng(seed)
    sigma = np.where(np.arange(steps) < (shift if shift is not None else steps), 1.0, math.sqrt(2))
    return np.cumsum(rng.normal(size=(steps, PEDS, 2)) * sigma[:, None, None], axis=0)


STEP = np.arange(1, H + 1)


def drive(
    make: Callable[[], OnlineCalibrator],
    frames: np.ndarray,
    restart: int | None = None,
    variance: np.ndarray = 0.5 * STEP**2,
):
    """Feed ``frames [T, P, 2]``; the predictor keeps the last position with covariance
    ``variance [H]`` · I at step τ (default 0.5 τ²; the truth is τ I before the shift: the
    growth is wrong, so every step needs its own scale), calibrated by ``make()``;
    ``restart``: a fresh one every that many frames (episodes). Returns each frame's checks and
    misses per step, ``[T, H]`` each."""
    cov = np.tile(variance[:, None, None] * np.eye(2), (PEDS, 1, 1, 1))
    index, checked, missed = np.arange(PEDS), [], []
    calibrator = make()
    for t, positions in enumerate(frames):
        if restart and t % restart == 0:
            calibrator = make()
        before = calibrator.checks_by_step.copy(), calibrator.misses_by_step.copy()
        calibrator.observe(t, positions)
        checked.append(calibrator.checks_by_step - before[0])
        missed.append(calibrator.misses_by_step - before[1])
        calibrator.planned(t, index, np.repeat(positions[:, None], H, axis=1), cov)
    return np.asarray(checked), np.asarray(missed)


def trailing_coverage(checked: np.ndarray, missed: np.ndarray) -> np.ndarray:
    """Coverage per step over the last ``WINDOW`` frames, every window ending after the shift
    plus ``SETTLE``: ``[windows, H]``."""
    c, m = np.cumsum(checked, axis=0), np.cumsum(missed, axis=0)
    ends = np.arange(SHIFT + SETTLE, len(checked))
    return 1 - (m[ends] - m[ends - WINDOW]) / (c[ends] - c[ends - WINDOW])


@pytest.mark.parametrize(
    "make",
    [lambda: HorizonACI(P_COL, H, gamma=0.01), lambda: QuantileTracker(P_COL, H, eta=0.05)],
    ids=["aci_horizon", "quantile"],
)
def test_per_step_calibration_returns_to_target_after_the_scale_doubles(make):
    frames = random_walk(STEPS, seed=0)
    checked, missed = drive(make, frames)
    coverage = trailing_coverage(checked, missed)
    assert np.abs(coverage - (1 - P_COL)).max() <= 0.02  # every step, every window
    just_after = 1 - missed[SHIFT : SHIFT + 20].sum() / checked[SHIFT : SHIFT + 20].sum()
    assert just_after < 1 - P_COL - 0.05  # the shift did throw it off


def test_one_alpha_cannot_serve_every_step():
    frames = random_walk(STEPS, seed=0)
    checked, missed = drive(lambda: AdaptiveConformal(P_COL, H, gamma=0.01), frames)
    coverage = trailing_coverage(checked, missed)
    pooled = 1 - missed[SHIFT + SETTLE :].sum() / checked[SHIFT + SETTLE :].sum()
    assert abs(pooled - (1 - P_COL)) <= 0.02  # on average over the steps it is right,
    worst = np.abs(coverage - (1 - P_COL)).max(axis=0)  # [H]
    assert (worst > 0.05).sum() >= H - 1 and worst.max() > 0.2  # not step by step


@pytest.mark.parametrize("method", ["aci_horizon", "quantile"])
def test_the_largest_scale_bounds_what_online_calibration_can_reach(method):
    """A predictor 10× too narrow in σ (its covariance 0.01 τ² against the truth's τ): under
    the default cap (25, regions up to 5σ) the per-horizon methods stay far below 1 − p_col;
    with ``online_scale_max=400`` they reach it."""
    frames = random_walk(STEPS, seed=1, shift=None)

    def reached(cap: float) -> float:
        sim = SimConfig(calibration=method, aci_gamma=0.01, online_scale_max=cap)
        checked, missed = drive(
            lambda: online_calibrator(PlannerConfig(horizon=H), sim),
            frames,
            variance=0.01 * STEP**2,
        )
        return 1 - missed[STEPS // 2 :].sum() / checked[STEPS // 2 :].sum()

    assert reached(25.0) < 1 - P_COL - 0.15
    assert abs(reached(400.0) - (1 - P_COL)) <= 0.02


def test_a_largest_scale_of_at_most_one_is_refused():
    for cap in (1.0, 0.5):
        with pytest.raises(ValueError, match="online_scale_max"):
            SimConfig(calibration="aci_horizon", online_scale_max=cap)


def coverage_by_history(by_history: bool, method: str) -> np.ndarray:
    """Per-horizon calibration of a stream where the odd pedestrians (flagged padded) walk
    with twice the step σ of the even ones, one predicted covariance τ I for all (right for
    the even ones): the coverage of full and padded histories over the second half, ``[2]``."""
    rng = np.random.default_rng(3)
    sigma = np.where(np.arange(PEDS) % 2, 2.0, 1.0)[None, :, None]
    frames = np.cumsum(rng.normal(size=(STEPS, PEDS, 2)) * sigma, axis=0)
    sim = SimConfig(calibration=method, aci_gamma=0.01, online_by_history=by_history)
    calibrator = online_calibrator(PlannerConfig(horizon=H), sim)
    calibrator.keep_checks(0)
    cov = np.tile(STEP[:, None, None] * np.eye(2), (PEDS, 1, 1, 1))
    index, padded = np.arange(PEDS), np.arange(PEDS) % 2 == 1
    for t, positions in enumerate(frames):
        calibrator.observe(t, positions)
        calibrator.planned(t, index, np.repeat(positions[:, None], H, axis=1), cov, None, padded)
    step, _, pedestrian, _, missed = calibrator.kept().T
    late = step >= STEPS // 2
    return np.array([1 - missed[late & (pedestrian % 2 == g)].mean() for g in (0, 1)])


@pytest.mark.parametrize("method", ["aci_horizon", "quantile"])
def test_a_level_per_history_covers_each_history_where_one_per_step_cannot(method):
    """One level per step covers the pooled stream but not each history; by history (a level
    per step and history, ``online_by_history``) each history is within ±0.02 of 1 − p_col."""
    full, padded = coverage_by_history(False, method)
    assert full > 1 - P_COL + 0.05 and padded < 1 - P_COL - 0.1
    assert np.abs(coverage_by_history(True, method) - (1 - P_COL)).max() <= 0.02


def test_a_level_per_history_is_refused_without_a_level_per_step():
    with pytest.raises(ValueError, match="online_by_history"):
        SimConfig(calibration="aci", online_by_history=True)
    with pytest.raises(ValueError, match="padded flag"):
        calibrator = HorizonACI(P_COL, H, by_history=True, gamma=0.01)
        calibrator.planned(0, np.arange(2), np.zeros((2, H, 2)), np.tile(np.eye(2), (2, H, 1, 1)))


@pytest.mark.parametrize(
    "entry",
    [
        "aci",
        "aci-dataset",
        "quantile-history",
        "aci_horizon-dataset-history",
        "aci_horizon-dataset-cap400",
        "quantile-history-cap50.5",
    ],
)
def test_a_study_online_entry_names_its_row_both_ways(entry):
    """``study.online`` entry → ``planning.sim`` options → the side run's ``differs``: the same
    name, so a row planned by history is never taken for one planned per step."""
    sim = online_row(entry)
    assert SimConfig(**sim).online_by_history == ("-history" in entry)
    assert SimConfig(**sim).online_scale_max == float(entry.partition("-cap")[2] or 25)
    assert online_differs(OmegaConf.create({"planning": {"sim": sim}})) == {"online": entry}


@pytest.mark.parametrize(
    "entry",
    [
        "aci-history",
        "quantile-history-dataset",
        "aci_horizon-week",
        "aci-cap400",
        "quantile-cap",
        "quantile-cap25",  # the default: its row has no suffix
    ],
)
def test_a_study_online_entry_out_of_its_grammar_is_refused(entry):
    with pytest.raises(ValueError, match=f"study.online entry '{entry}'"):
        online_row(entry)


def guarantee_gap(checked: np.ndarray, missed: np.ndarray, alpha1: float, gamma: float):
    """Per step: the running |mean err − p_col| over the frames with checks, and Gibbs &
    Candès' bound (max(α₁, 1 − α₁) + γ) / (γ T) at each T: ``([T, H], [T, H])``."""
    due = checked > 0
    err = np.where(due, missed / np.maximum(checked, 1), 0.0)
    T = np.cumsum(due, axis=0)
    gap = np.abs(np.cumsum(err, axis=0) / np.maximum(T, 1) - P_COL)
    return gap, (max(alpha1, 1 - alpha1) + gamma) / (gamma * np.maximum(T, 1))


def test_memory_across_episodes_keeps_the_long_run_bound_a_restart_breaks():
    frames, gamma = random_walk(6000, seed=3, shift=None), 0.05
    make = lambda: HorizonACI(P_COL, H, gamma=gamma)  # noqa: E731
    narrow = 0.25 * STEP  # every step's covariance 4 times too small
    kept = guarantee_gap(*drive(make, frames, variance=narrow), P_COL, gamma)
    assert (kept[0] <= kept[1] + 1e-12).all()  # every step, every T
    restarted = drive(make, frames, restart=40, variance=narrow)
    gap, bound = guarantee_gap(*restarted, P_COL, gamma)
    assert (gap[-1] > 3 * bound[-1]).all()  # 150 restarts: the gap stops shrinking


def walkers(frames: int = 60) -> np.ndarray:
    """Five pedestrians crossing at different speeds, with a turn halfway: ``[frames, 5, 2]``."""
    t = np.arange(frames)[:, None]
    speed = np.array([0.2, 0.3, 0.4, 0.5, 0.6])[None, :]
    x = speed * t
    y = np.where(t < frames // 2, 0.0, 0.5 * speed * (t - frames // 2)) + np.arange(5)
    return np.stack([x, y], -1)


@pytest.mark.parametrize("method", ["aci", "aci_horizon", "quantile"])
def test_a_pass_over_the_frames_never_reads_a_later_frame(method):
    sim = SimConfig(calibration=method, aci_memory="dataset", aci_gamma=0.2)
    predictor = ConstantVelocityPredictor(sigma0=0.02, growth=0.01)  # over-confident
    scenario = scenario_of(walkers())

    def levels(poison_after: int | None = None) -> np.ndarray:
        seen = scenario
        if poison_after is not None:
            positions = scenario.positions.copy()
            positions[poison_after + 1 :] = np.nan
            seen = dataclasses.replace(scenario, positions=positions)
        return stream_pass(seen, predictor, online_calibrator(PlannerConfig(), sim), sim)

    clean = levels()
    assert len(np.unique(clean, axis=0)) > 10  # it adapted
    for step in (5, 20, 40):
        assert np.array_equal(levels(step)[: step + 1], clean[: step + 1])


def test_warm_start_is_split_conformal_of_the_scores():
    rng = np.random.default_rng(4)
    d2 = [rng.chisquare(2, size=n) * (1 + tau) for tau, n in enumerate((50, 120, 3))]
    scales = conformal_scales(d2, P_COL)
    for tau in range(2):  # posthoc's fit of the same scores: an identity Gaussian and √d² targets
        target = torch.as_tensor(np.sqrt(d2[tau]))[:, None, None].expand(-1, 1, 2) / math.sqrt(2)
        zero = torch.zeros_like(target, dtype=torch.float64)
        gauss = Gaussian2D(zero, torch.eye(2, dtype=torch.float64).expand(len(d2[tau]), 1, 2, 2))
        fit = build("conformal", p_col=P_COL).fit(gauss, target.double())
        assert scales[tau] == pytest.approx(fit.scales[0], rel=1e-9)
    assert scales[2] == 1.0  # 3 scores are too few for the rank at p_col = 0.2
    tracker = QuantileTracker(P_COL, 3)
    tracker.start_from(scales)
    assert np.allclose(tracker.scales(), scales)


def test_bad_online_options_are_refused():
    with pytest.raises(ValueError, match="aci_memory"):
        SimConfig(aci_memory="forever")
    for eta in (0.0, -0.1):
        with pytest.raises(ValueError, match="tracker_eta"):
            SimConfig(calibration="quantile", tracker_eta=eta)
    scenario = scenario_of(walkers())
    sim = SimConfig(calibration="aci_horizon")
    with pytest.raises(ValueError, match=r"planning.planner.horizon=12 .* 8 steps"):
        check_horizon(ConstantVelocityPredictor(horizon=8), scenario, PlannerConfig(), sim)


def test_absent_pedestrians_are_skipped_and_counted_per_step():
    online = HorizonACI(P_COL, 2, gamma=0.1)
    cov = np.tile(np.eye(2), (2, 2, 1, 1))
    online.planned(0, np.arange(2), np.zeros((2, 2, 2)), cov)
    online.observe(1, np.array([[np.nan, np.nan], [5.0, 5.0]]))  # one gone, one far outside
    assert (online.checks, online.misses, online.skipped) == (1, 1, 1)
    assert online.level == pytest.approx([P_COL + 0.1 * (P_COL - 1), P_COL])  # step 1 only


def test_episodes_plan_with_the_deployed_levels_of_their_frames():

    sim = SimConfig(protocol="strict", calibration="aci_horizon", aci_memory="dataset")
    predictor = ConstantVelocityPredictor(sigma0=0.02, growth=0.01)
    tracks = tracks_from(walkers())
    whole = build_scenario(tracks, 0, 60, "synthetic", history=0)
    levels = stream_pass(whole, predictor, online_calibrator(PlannerConfig(), sim), sim)
    memory = Memory({"synthetic": whole.frames}, {"synthetic": levels}, np.ones(12))
    window = build_scenario(tracks, 20, 30, "synthetic/001")  # 7 frames of history
    replay = memory.replay(window)
    assert np.array_equal(replay, levels[20:50])
    episode = simulate(
        window,
        np.array([4.0, -3.0]),
        np.array([4.0, 8.0]),
        predictor,
        PlannerConfig(),
        sim,
        replay=replay,
    )
    assert episode.aci_alpha_final == pytest.approx(np.mean(levels[20 + episode.steps - 1]))
