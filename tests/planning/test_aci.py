"""Adaptive conformal in the planner's loop: it restores coverage after a shift where split
conformal cannot, it never reads a frame the robot has not reached, bad options are refused."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import torch
from planning_helpers import scenario_of

from calibration.core.gaussian import Gaussian2D
from calibration.forecasting.posthoc import build
from calibration.planning import simulator
from calibration.planning.aci import AdaptiveConformal, online_calibrator
from calibration.planning.config import PlannerConfig, SimConfig
from calibration.planning.predictors import ConstantVelocityPredictor

P_COL, PEDS, SHIFT, STEPS, WINDOW = 0.2, 20, 1000, 3000, 200


def stream_errors(online: AdaptiveConformal, seed: int = 0, scale: float = 1.0) -> np.ndarray:
    """One-step-ahead predictions N(0, scale · I) of 20 pedestrians per step, whose positions
    are N(0, I) for ``SHIFT`` steps, then N(0, 2 I): each step's share outside the region."""
    rng = np.random.default_rng(seed)
    mean, index = np.zeros((PEDS, 1, 2)), np.arange(PEDS)
    cov = np.tile(scale * np.eye(2), (PEDS, 1, 1, 1))
    errors = []
    for t in range(STEPS):
        sigma = 1.0 if t < SHIFT else math.sqrt(2.0)
        misses, checks = online.misses, online.checks
        online.observe(t, rng.normal(scale=sigma, size=(PEDS, 2)))
        if online.checks > checks:
            errors.append((online.misses - misses) / (online.checks - checks))
        online.planned(t, index, mean, cov)
    return np.asarray(errors)  # [STEPS - 1]: the first step has nothing to check


def trailing_coverage(errors: np.ndarray) -> np.ndarray:
    """Coverage over the last ``WINDOW`` steps, for every window after the shift."""
    after = errors[SHIFT - 1 :]
    return np.array([1 - after[t - WINDOW : t].mean() for t in range(WINDOW, len(after) + 1)])


def test_aci_restores_coverage_after_the_variance_doubles_where_split_conformal_stays_low():
    errors = stream_errors(AdaptiveConformal(P_COL, gamma=0.01, horizon=1))
    aci = trailing_coverage(errors)
    # within ±0.02 of 1 − p_col over every 200-step window ending 400 steps or more after it
    assert np.abs(aci[400 - WINDOW :] - (1 - P_COL)).max() <= 0.02
    assert 1 - errors[SHIFT - 1 : SHIFT + 19].mean() < 1 - P_COL - 0.15  # before it adapted
    # split conformal fitted on the 1000 steps before the shift: a fixed region
    rng = np.random.default_rng(1)
    before = torch.as_tensor(rng.normal(size=(SHIFT * PEDS, 1, 2)))
    zero = torch.zeros_like(before)
    fit = build("conformal", p_col=P_COL).fit(
        Gaussian2D(zero, torch.eye(2).expand(*zero.shape[:2], 2, 2)), before
    )
    fixed = AdaptiveConformal(P_COL, gamma=0.0, horizon=1)
    split = trailing_coverage(stream_errors(fixed, scale=fit.scales[0]))
    assert abs(fit.scales[0] - 1) < 0.05 and (split[400 - WINDOW :] < 1 - P_COL - 0.15).all()
    assert fixed.alphas == [P_COL] * STEPS  # γ = 0: the level never moves


def test_no_feedback_keeps_alpha_and_absent_pedestrians_are_skipped_and_counted():
    online = AdaptiveConformal(P_COL, gamma=0.05, horizon=3)
    cov = np.tile(np.eye(2), (2, 3, 1, 1))
    online.observe(0, np.zeros((2, 2)))
    assert online.alpha == P_COL and online.scale() == 1.0  # nothing to check yet
    online.planned(0, np.arange(2), np.zeros((2, 3, 2)), cov)
    online.observe(1, np.array([[np.nan, np.nan], [5.0, 5.0]]))  # one gone, one far outside
    assert (online.checks, online.misses, online.skipped) == (1, 1, 1)
    assert online.alpha == pytest.approx(P_COL + 0.05 * (P_COL - 1))
    assert online.scale() > 1  # a miss widens the region


@pytest.mark.parametrize("gamma", [0.0, 1.0, -0.1, 2.0])
def test_gamma_outside_zero_one_is_refused(gamma):
    with pytest.raises(ValueError, match="aci_gamma"):
        SimConfig(calibration="aci", aci_gamma=gamma)
    with pytest.raises(ValueError, match="calibration"):
        SimConfig(calibration="online")


def walkers() -> np.ndarray:
    """Three pedestrians walking across the robot's line, positions [40, 3, 2]."""
    t = np.arange(40)[:, None]
    xs = np.array([4.0, 7.0, 10.0])[None, :]
    ys = 4.0 - 0.3 * t + np.array([0.0, 1.0, 2.5])[None, :]
    return np.stack([np.broadcast_to(xs, ys.shape), ys], -1)


def alpha_trace(monkeypatch, poison_after: int | None = None, method: str = "aci") -> list:
    """The level after each control step of one ``method`` episode among :func:`walkers`; with
    ``poison_after``, every frame after that one is NaN in the scenario."""
    made = []

    def recorded(*args, **kwargs):
        made.append(online_calibrator(*args, **kwargs))
        return made[-1]

    monkeypatch.setattr(simulator, "online_calibrator", recorded)
    sim = SimConfig(protocol="strict", calibration=method, aci_gamma=0.2)
    predictor = ConstantVelocityPredictor(sigma0=0.05, growth=0.01)  # over-confident
    scenario = scenario_of(walkers())
    if poison_after is not None:
        positions = scenario.positions.copy()
        positions[scenario.history + poison_after + 1 :] = np.nan
        scenario = dataclasses.replace(scenario, positions=positions)
    goal = np.array([14.0, 0.0])
    simulator.simulate(scenario, np.zeros(2), goal, predictor, PlannerConfig(), sim)
    return made[0].alphas


@pytest.mark.parametrize("method", ["aci", "aci_horizon", "quantile"])
def test_aci_never_reads_a_frame_the_robot_has_not_reached(monkeypatch, method):
    clean = alpha_trace(monkeypatch, method=method)
    assert len(set(clean)) > 3  # it adapted
    for step in (3, 8, 15):
        # at step s the robot has seen frames 0..s: poison every later one
        trace = alpha_trace(monkeypatch, poison_after=step, method=method)
        assert trace[: step + 1] == clean[: step + 1]
