"""Closed-loop episodes: the MPC drives a unicycle among pedestrians replayed from the data.

Each control step: the predictor sees the last ``obs_len`` frames of every pedestrian present
(``Scenario.observation``); those within ``sensing_range`` of the robot (the nearest
``max_slots``) go to the MPC; the robot executes the plan's first control for one frame
(Euler, so it moves on a straight segment). Between two frames both the robot and every
pedestrian present at both move linearly, and the closest approach of the two motions (closed
form) is checked against ``r_rob + r_ped``; a pedestrian present at only one of the two
frames is checked at that frame (``continuous_collision=False`` checks the frames only, for
comparison with frame-sampled evaluations). The episode ends at the first collision; success
when the robot's segment passes within ``goal_tolerance`` of the goal; a timeout when it
moved less than ``freeze_distance`` over the last ``freeze_steps`` steps (flagged
``frozen``) or when the window ends.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np

from calibration import OBS_LEN
from calibration.planning.config import DictConfig
from calibration.planning.mpc import MPC, PlannerConfig, rollout
from calibration.planning.predictors import Predictor
from calibration.planning.scenarios import SHORT_HISTORY, Scenario

OUTCOMES = ("success", "collision", "timeout")
#: Episode columns holding arrays (for plots); drop them before writing a table.
ARTEFACT_COLUMNS = ("path", "predictions")


@dataclass(frozen=True)
class SimConfig(DictConfig):
    """Scenario extraction and closed-loop rules (the choices ``design/mpc.md`` leaves open)."""

    goal_tolerance: float = 0.3
    intrusion_radius: float = 0.6
    freeze_steps: int = 5
    freeze_distance: float = 0.1
    obs_len: int = OBS_LEN
    short_history: str = "pad"  # pad: repeat the first position seen; skip: leave out
    window_frames: int = 40
    window_stride: int = 20
    split_cut: float = 0.7
    split_val_share: float = 0.1
    scene_margin: float = 1.0  # a user's start / goal may lie this far outside the scene
    continuous_collision: bool = True  # False: check distances at the frames only

    def __post_init__(self) -> None:
        if self.short_history not in SHORT_HISTORY:
            raise ValueError(
                f"short_history={self.short_history!r}; choose one of {SHORT_HISTORY}."
            )
        if self.obs_len < 2 or self.freeze_steps < 1 or self.goal_tolerance <= 0:
            raise ValueError(
                f"simulator config needs obs_len >= 2, freeze_steps >= 1 and "
                f"goal_tolerance > 0: {self}."
            )


@dataclass
class Episode:
    """One closed-loop run.

    ``path [steps + 1, 2]`` robot positions; ``predictions`` per executed step:
    ``(pedestrian index [N], mean [N, H, 2], cov [N, H, 2, 2])`` of the sensed pedestrians
    (float32). ``intrusion_ratio``: share of steps whose closest approach to any pedestrian
    was below ``intrusion_radius``; ``min_intrusion_m``: the smallest such approach (NaN
    without intrusion); ``violating_steps``: steps whose plan could not meet its own collision
    constraints (slack in use); ``solver_failures``: steps run on the fallback plan;
    ``median_solve_ms``: median wall time of one control step's MPC (all SCP iterations);
    ``kappa_zero`` of ``kappa_total`` sensed (pedestrian, step) pairs had κ = 0;
    ``start_clearance_m``: distance from the start to the nearest pedestrian at frame 0 (the
    rectangle's edges pass through pedestrians, so a start can already be in contact).
    """

    scenario: str
    pair: str
    outcome: str = "timeout"
    steps: int = 0
    nav_time_s: float = 0.0
    path_length_m: float = 0.0
    goal_distance_m: float = math.nan
    intrusion_ratio: float = 0.0
    min_intrusion_m: float = math.nan
    min_distance_m: float = math.nan
    start_clearance_m: float = math.nan
    frozen: bool = False
    violating_steps: int = 0
    solver_failures: int = 0
    failed_solves: int = 0
    solves: int = 0
    median_solve_ms: float = math.nan
    kappa_zero: int = 0
    kappa_total: int = 0
    error: str = ""
    path: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    predictions: list = field(default_factory=list)

    def record(self) -> dict:
        """The episode as one flat row (arrays kept as objects) for a DataFrame."""
        return dict(self.__dict__)


@lru_cache(maxsize=8)
def mpc_for(cfg: PlannerConfig, n_slots: int) -> MPC:
    """The MPC of one size, built once per process (DPP: later solves skip compilation)."""
    return MPC(cfg, n_slots)


def closest_approach(a0: np.ndarray, a1: np.ndarray, b0: np.ndarray, b1: np.ndarray) -> np.ndarray:
    """Minimum distance ``[P]`` between a point moving a0 → a1 and points ``b0 → b1 [P, 2]``.

    Both move linearly over the same interval. A NaN end (pedestrian absent at that frame)
    reduces the check to the other end; NaN at both gives NaN.
    """
    b0 = np.where(np.isnan(b0), b1, b0)
    b1 = np.where(np.isnan(b1), b0, b1)
    r0, dr = a0 - b0, (a1 - a0) - (b1 - b0)
    denom = np.einsum("pi,pi->p", dr, dr)
    tau = np.clip(-np.einsum("pi,pi->p", r0, dr) / np.where(denom > 0, denom, 1.0), 0.0, 1.0)
    return np.linalg.norm(r0 + tau[:, None] * dr, axis=1)


def _segment_point_distance(a0: np.ndarray, a1: np.ndarray, g: np.ndarray) -> float:
    """Distance from point ``g [2]`` to the segment a0 → a1."""
    return float(closest_approach(a0, a1, g[None], g[None])[0])


def _sense(robot: np.ndarray, obs: np.ndarray, cfg: PlannerConfig, n_slots: int) -> np.ndarray:
    """Rows of ``obs [N, T, 2]`` within sensing range of ``robot [2]``, nearest first, ≤ n_slots."""
    distance = np.linalg.norm(obs[:, -1] - robot, axis=1)
    near = np.flatnonzero(distance <= cfg.sensing_range)
    return near[np.argsort(distance[near], kind="stable")][:n_slots]


def _checked(mean: np.ndarray, cov: np.ndarray, n: int, horizon: int):
    """The first ``horizon`` steps of a prediction, after checking its shapes and values."""
    mean, cov = np.asarray(mean, np.float64), np.asarray(cov, np.float64)
    if mean.shape[0] != n or mean.shape[2:] != (2,) or cov.shape != mean.shape + (2,):
        raise ValueError(
            f"the predictor returned mean {mean.shape} and cov {cov.shape} for {n} pedestrians; "
            f"expected [{n}, T, 2] and [{n}, T, 2, 2] in position space."
        )
    if mean.shape[1] < horizon:
        raise ValueError(
            f"the predictor forecasts {mean.shape[1]} steps, the planner needs {horizon}."
        )
    mean, cov = mean[:, :horizon], cov[:, :horizon]
    if not (np.all(np.isfinite(mean)) and np.all(np.isfinite(cov))):
        raise ValueError("the predictor returned NaN or infinite values; check the checkpoint.")
    if np.any(np.linalg.eigvalsh(0.5 * (cov + np.swapaxes(cov, -1, -2)))[..., 0] <= 0):
        raise ValueError("the predictor returned a covariance that is not positive definite.")
    return mean, cov


def simulate(
    scenario: Scenario,
    start: np.ndarray,
    goal: np.ndarray,
    predictor: Predictor,
    planner_cfg: PlannerConfig,
    sim_cfg: SimConfig,
    pair: str = "custom",
) -> Episode:
    """Run one episode from ``start [2]`` to ``goal [2]`` through ``scenario``."""
    start, goal = np.asarray(start, np.float64), np.asarray(goal, np.float64)
    H = planner_cfg.horizon
    present = ~np.isnan(scenario.positions[scenario.history :, :, 0])
    mpc = mpc_for(planner_cfg, planner_cfg.slots_for(int(present.sum(axis=1).max())))
    heading = math.atan2(goal[1] - start[1], goal[0] - start[0])
    state = np.array([start[0], start[1], heading])
    previous = np.tile([planner_cfg.v_start, 0.0], (H, 1))
    episode = Episode(scenario.name, pair)
    first = np.linalg.norm(scenario.at(0) - start, axis=1)
    if np.any(~np.isnan(first)):
        episode.start_clearance_m = float(np.nanmin(first))
    path, step_ms, step_min, plans = [start.copy()], [], [], []
    at_goal = np.linalg.norm(start - goal) < sim_cfg.goal_tolerance
    outcome = "success" if at_goal else "timeout"
    for step in range(0 if at_goal else scenario.n_steps):
        index, obs = scenario.observation(step, sim_cfg.obs_len, sim_cfg.short_history)
        sensed = _sense(state[:2], obs, planner_cfg, mpc.n_slots)
        if len(sensed):
            mean, cov = _checked(*predictor.predict(obs[sensed]), len(sensed), H)
        else:
            mean, cov = np.zeros((0, H, 2)), np.zeros((0, H, 2, 2))
        plan = mpc.plan(state, goal, obs[sensed, -1], mean, cov, previous)
        plans.append(plan)
        episode.predictions.append((index[sensed], mean.astype(np.float32), cov.astype(np.float32)))
        new_state = rollout(state, plan.controls[:1], planner_cfg.dt)[1]
        if sim_cfg.continuous_collision:
            distances = closest_approach(
                state[:2], new_state[:2], scenario.at(step), scenario.at(step + 1)
            )
        else:
            distances = np.linalg.norm(scenario.at(step + 1) - new_state[:2], axis=1)
        nearest = float(np.nanmin(distances)) if np.any(~np.isnan(distances)) else math.nan
        step_min.append(nearest)
        step_ms.append(plan.plan_ms)
        path.append(new_state[:2].copy())
        state, previous = new_state, plan.controls
        if nearest < planner_cfg.collision_radius:
            outcome = "collision"
            break
        if _segment_point_distance(path[-2], path[-1], goal) < sim_cfg.goal_tolerance:
            outcome = "success"
            break
        if len(path) > sim_cfg.freeze_steps:
            recent = np.diff(np.asarray(path[-sim_cfg.freeze_steps - 1 :]), axis=0)
            if np.linalg.norm(recent, axis=1).sum() < sim_cfg.freeze_distance:
                episode.frozen = True
                break
    trace = np.asarray(path)
    minima = np.asarray(step_min, dtype=np.float64)
    intruding = minima < sim_cfg.intrusion_radius  # NaN compares False
    episode.outcome, episode.path, episode.steps = outcome, trace, len(plans)
    episode.nav_time_s = len(plans) * planner_cfg.dt
    episode.path_length_m = float(np.linalg.norm(np.diff(trace, axis=0), axis=1).sum())
    episode.goal_distance_m = float(np.linalg.norm(trace[-1] - goal))
    if plans:
        episode.intrusion_ratio = float(intruding.mean())
        if np.any(~np.isnan(minima)):
            episode.min_distance_m = float(np.nanmin(minima))
        if intruding.any():
            episode.min_intrusion_m = float(minima[intruding].min())
        episode.violating_steps = sum(p.violation > 0 for p in plans)
        episode.solver_failures = sum(p.fallback for p in plans)
        episode.failed_solves = sum(p.failed_solves for p in plans)
        episode.solves = sum(p.solves for p in plans)
        episode.median_solve_ms = float(np.median(step_ms))
        episode.kappa_zero = sum(p.kappa_zero for p in plans)
        episode.kappa_total = sum(p.kappa_total for p in plans)
    return episode
