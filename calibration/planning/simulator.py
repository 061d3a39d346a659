"""Closed-loop episodes: the MPC drives a unicycle among pedestrians replayed from the data.

Each control step: the predictor sees the last ``obs_len`` frames of every pedestrian present
at that frame (``Scenario.observation``), exactly the scene it is scored on; of its
predictions, those of the pedestrians within ``sensing_range`` of the robot (the nearest
``max_slots``) enter the MPC's cost and constraints. The robot executes the plan's first
control for one frame (Euler, so it moves on a straight segment).

Collisions (centre distance below ``r_rob + r_ped``) are checked at the frames (protocol
``paper``) or continuously (``strict``): between two frames both the robot and every
pedestrian present at both move linearly, and the closest approach of the two motions (closed
form) is checked; a pedestrian present at only one of the two frames is checked at that frame.
The episode ends at the first collision; success when the robot's segment passes within
``goal_tolerance`` of the goal; a timeout when the freeze rule fires (``frozen``), when the
window ends (``strict``), the recording ends (``paper``) or ``max_time_s`` is reached: its
``timeout_cause`` says which (:data:`TIMEOUT_CAUSES`). The freeze rules
(``planning.sim.freeze``, over the last ``freeze_window_s`` seconds): ``motion``, the robot
moved less than ``freeze_distance``; ``standstill``, it moved less than that and turned less
than ``freeze_turn`` (turning on the spot is not a freeze); ``progress``, its distance to the
goal fell by less than ``freeze_distance``; ``infeasible``, no plan met its own collision
constraints; ``none``, no freeze. A predictor that raises or returns NaN, a wrong shape or a
covariance that is not positive definite ends the episode as ``predictor_failure`` (its
message in ``error``); any other exception in a step ends it as a timeout with cause
``error``, its steps kept.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np

from calibration.planning.aci import KEPT_COLUMNS, online_calibrator
from calibration.planning.config import PlannerConfig, SimConfig
from calibration.planning.geometry import closest_approach, rollout, segment_point_distance
from calibration.planning.mpc import MPC
from calibration.planning.predictors import Predictor
from calibration.planning.scenarios import Scenario

OUTCOMES = ("success", "collision", "timeout", "predictor_failure")
#: Why a timeout happened (``Episode.timeout_cause``; empty for the other outcomes).
TIMEOUT_CAUSES = ("frozen", "window_end", "recording_end", "time_limit", "error")
#: Episode columns holding arrays (for plots), per-step or per-check rows; drop them before
#: writing a table.
ARTEFACT_COLUMNS = ("path", "predictions", "trace", "checks")
#: What ``record_checks`` tags each prediction with: the frames of its observed history that
#: were seen (fewer than ``obs_len``: padded), its distance to the robot when it was made (m),
#: 1 if it was among the MPC's sensed pedestrians.
CHECK_TAGS = ("history", "distance_m", "sensed")
#: ``Episode.checks`` columns: one row per check of a planned region (``aci.KEPT_COLUMNS``).
CHECK_COLUMNS = KEPT_COLUMNS + CHECK_TAGS


class PredictorFailure(ValueError):
    """The predictor raised, or returned predictions the planner cannot use."""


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
    ``nav_time_s`` = ``steps`` × dt. ``region_coverage``: the share of the ``region_checks``
    predicted positions (every pedestrian and predicted step whose frame the episode reached)
    that fell inside the (1 − p_col) ellipse planned with; ``region_skipped``: those absent at
    their frame; ``aci_alpha_final`` / ``aci_alpha_mean``: the online level (``aci.py``).
    ``checks [region_checks, 8]`` (with ``record_checks``): each of those checks,
    :data:`CHECK_COLUMNS`.
    """

    scenario: str
    pair: str
    protocol: str = ""
    outcome: str = "timeout"
    timeout_cause: str = ""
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
    region_coverage: float = math.nan
    region_checks: int = 0
    region_skipped: int = 0
    aci_alpha_final: float = math.nan
    aci_alpha_mean: float = math.nan
    error: str = ""
    path: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    predictions: list = field(default_factory=list)
    trace: list = field(default_factory=list)
    checks: np.ndarray = field(default_factory=lambda: np.zeros((0, len(CHECK_COLUMNS))))

    def record(self) -> dict:
        """The episode as one flat row (arrays kept as objects) for a DataFrame."""
        return dict(self.__dict__)


@lru_cache(maxsize=8)
def mpc_for(cfg: PlannerConfig, n_slots: int) -> MPC:
    """The MPC of one size, built once per process (DPP: later solves skip compilation)."""
    return MPC(cfg, n_slots)


def _sense(robot: np.ndarray, obs: np.ndarray, cfg: PlannerConfig, n_slots: int) -> np.ndarray:
    """Rows of ``obs [N, T, 2]`` within sensing range of ``robot [2]``, nearest first, ≤ n_slots."""
    distance = np.linalg.norm(obs[:, -1] - robot, axis=1)
    near = np.flatnonzero(distance <= cfg.sensing_range)
    return near[np.argsort(distance[near], kind="stable")][:n_slots]


def _checked(mean: np.ndarray, cov: np.ndarray, n: int, horizon: int):
    """The first ``horizon`` steps of a prediction, after checking its shapes and values."""
    mean, cov = np.asarray(mean, np.float64), np.asarray(cov, np.float64)
    if mean.shape[0] != n or mean.shape[2:] != (2,) or cov.shape != mean.shape + (2,):
        raise PredictorFailure(
            f"the predictor returned mean {mean.shape} and cov {cov.shape} for {n} pedestrians; "
            f"expected [{n}, T, 2] and [{n}, T, 2, 2] in position space."
        )
    if mean.shape[1] < horizon:
        raise PredictorFailure(
            f"the predictor forecasts {mean.shape[1]} steps, the planner needs {horizon}."
        )
    mean, cov = mean[:, :horizon], cov[:, :horizon]
    if not (np.all(np.isfinite(mean)) and np.all(np.isfinite(cov))):
        raise PredictorFailure("the predictor returned NaN or infinite values.")
    if np.any(np.linalg.eigvalsh(0.5 * (cov + np.swapaxes(cov, -1, -2)))[..., 0] <= 0):
        raise PredictorFailure("the predictor returned a covariance that is not positive definite.")
    return mean, cov


def scene_predictions(
    predictor: Predictor, scenario: Scenario, step: int, sim_cfg: SimConfig, horizon: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """What the predictor forecasts at window frame ``step`` for everybody observed then.

    Returns ``index [N]`` (columns of ``scenario.positions``), ``obs [N, obs_len, 2]``,
    ``mean [N, horizon, 2]`` and ``cov [N, horizon, 2, 2]``; raises :class:`PredictorFailure`.
    """
    index, obs = scenario.observation(step, sim_cfg.obs_len, sim_cfg.short_history)
    if not len(index):
        return index, obs, np.zeros((0, horizon, 2)), np.zeros((0, horizon, 2, 2))
    try:
        prediction = predictor.predict(obs)
    except Exception as exc:  # noqa: BLE001 - any failure of the predictor ends the episode
        raise PredictorFailure(f"the predictor raised {type(exc).__name__}: {exc}") from exc
    return index, obs, *_checked(*prediction, len(index), horizon)


def seen_frames(scenario: Scenario, step: int, index: np.ndarray, obs_len: int) -> np.ndarray:
    """``[N]``: how many of the last ``obs_len`` frames up to window frame ``step`` saw each
    pedestrian of ``index [N]`` (fewer than ``obs_len``: its history is padded)."""
    now = scenario.history + step
    recent = scenario.positions[max(0, now - obs_len + 1) : now + 1, index]  # [T ≤ obs_len, N, 2]
    return np.count_nonzero(~np.isnan(recent[..., 0]), axis=0)


def padded_flags(online, scenario: Scenario, step: int, index: np.ndarray, obs_len: int):
    """``[N]`` padded histories for an online calibrator by history (else ``None``)."""
    return seen_frames(scenario, step, index, obs_len) < obs_len if online.groups > 1 else None


def check_tags(
    scenario: Scenario, step: int, index: np.ndarray, robot: np.ndarray, sensed, obs_len: int
) -> np.ndarray:
    """:data:`CHECK_TAGS` ``[N, 3]`` of the predictions made at window frame ``step`` for the
    pedestrians ``index [N]``, the robot at ``robot [2]``, ``sensed`` the rows in the MPC."""
    seen = seen_frames(scenario, step, index, obs_len)
    distance = np.linalg.norm(scenario.positions[scenario.history + step, index] - robot, axis=1)
    return np.column_stack([seen, distance, np.isin(np.arange(len(index)), sensed)])


def frozen(rule: str, history: dict[str, list], steps: int, sim_cfg: SimConfig) -> bool:
    """Whether the last ``steps`` control steps freeze the robot under ``rule`` (module
    docstring). ``history``: ``path`` (positions [2]), ``heading`` (rad) and
    ``goal_distance``, one entry per pose (the start's included), and ``feasible``, one per
    executed plan."""
    if rule == "none" or len(history["feasible"]) < steps:
        return False
    if rule in ("motion", "standstill"):
        moves = np.diff(np.asarray(history["path"][-steps - 1 :]), axis=0)
        still = bool(np.linalg.norm(moves, axis=1).sum() < sim_cfg.freeze_distance)
        if rule == "motion" or not still:
            return still
        return bool(np.abs(np.diff(history["heading"][-steps - 1 :])).sum() < sim_cfg.freeze_turn)
    if rule == "progress":
        fell = history["goal_distance"][-steps - 1] - history["goal_distance"][-1]
        return bool(fell < sim_cfg.freeze_distance)
    return not any(history["feasible"][-steps:])


def step_row(step: int, state: np.ndarray, plan, sensed: int, goal: np.ndarray) -> dict:
    """One control step of ``planning.record_steps``: the robot's state before it, the control
    executed, the solver's status, κ and the number of active constraints."""
    return {
        "step": step,
        "x": state[0],
        "y": state[1],
        "theta": state[2],
        "v": plan.controls[0, 0],
        "omega": plan.controls[0, 1],
        "goal_distance_m": float(np.linalg.norm(state[:2] - goal)),
        "sensed": sensed,
        "status": plan.status,
        "violation": plan.violation,
        "kappa_mean": plan.kappa_mean,
        "active_constraints": plan.active,
        "plan_ms": plan.plan_ms,
    }


def end_cause(steps: int, planner_cfg: PlannerConfig, sim_cfg: SimConfig) -> str:
    """The timeout cause of an episode that ran out of its ``steps`` (:func:`step_limit`)."""
    if steps >= sim_cfg.time_steps(planner_cfg.dt):
        return "time_limit"
    return "recording_end" if sim_cfg.past_window else "window_end"


def step_limit(scenario: Scenario, planner_cfg: PlannerConfig, sim_cfg: SimConfig) -> int:
    """Control steps an episode may take: the window's (``strict``) or the recording's
    (``paper``), and never more than ``max_time_s``."""
    recorded = scenario.n_steps if sim_cfg.past_window else scenario.window - 1
    return min(recorded, sim_cfg.time_steps(planner_cfg.dt))


def simulate(
    scenario: Scenario,
    start: np.ndarray,
    goal: np.ndarray,
    predictor: Predictor,
    planner_cfg: PlannerConfig,
    sim_cfg: SimConfig,
    pair: str = "custom",
    heading: float | None = None,
    replay: np.ndarray | None = None,
    record_checks: bool = False,
) -> Episode:
    """Run one episode from ``start [2]`` to ``goal [2]`` through ``scenario``, starting with
    ``heading`` (rad; default: facing the goal); ``replay``: the online calibrator's levels
    per step from a pass over the dataset (``memory.py``); ``record_checks``: keep every check
    of the planned regions (``Episode.checks``)."""
    start, goal = np.asarray(start, np.float64), np.asarray(goal, np.float64)
    H = planner_cfg.horizon
    present = ~np.isnan(scenario.positions[scenario.history :, :, 0])
    mpc = mpc_for(planner_cfg, planner_cfg.slots_for(int(present.sum(axis=1).max(initial=0))))
    if heading is None:
        heading = math.atan2(goal[1] - start[1], goal[0] - start[0])
    state = np.array([start[0], start[1], heading])
    v_start = float(np.clip(planner_cfg.v_start, planner_cfg.v_min, planner_cfg.v_max))
    previous = np.tile([v_start, 0.0], (H, 1))
    episode = Episode(scenario.name, pair, sim_cfg.protocol)
    first = np.linalg.norm(scenario.at(0) - start, axis=1)
    if np.any(~np.isnan(first)):
        episode.start_clearance_m = float(np.nanmin(first))
    path, step_ms, step_min, plans = [start.copy()], [], [], []
    at_goal = np.linalg.norm(start - goal) < sim_cfg.goal_tolerance
    outcome = "success" if at_goal else "timeout"
    online = online_calibrator(planner_cfg, sim_cfg, replay)
    if record_checks:
        online.keep_checks(len(CHECK_TAGS))
    history = {"path": path, "heading": [heading], "feasible": []}
    history["goal_distance"] = [float(np.linalg.norm(start - goal))]
    window, limit = sim_cfg.freeze_steps(planner_cfg.dt), step_limit(scenario, planner_cfg, sim_cfg)
    cause = "" if at_goal else end_cause(limit, planner_cfg, sim_cfg)
    for step in range(0 if at_goal else limit):
        online.observe(step, scenario.at(step))  # frame `step` is observed now
        try:
            index, obs, mean, cov = scene_predictions(predictor, scenario, step, sim_cfg, H)
        except PredictorFailure as failure:
            outcome, episode.error, cause = "predictor_failure", f"step {step}: {failure}", ""
            break
        try:
            sensed = _sense(state[:2], obs, planner_cfg, mpc.n_slots)
            tags = None
            if record_checks:
                tags = check_tags(scenario, step, index, state[:2], sensed, sim_cfg.obs_len)
            padded = padded_flags(online, scenario, step, index, sim_cfg.obs_len)
            cov = online.planned(step, index, mean, cov, tags, padded)
            mean, cov = mean[sensed], cov[sensed]
            plan = mpc.plan(state, goal, obs[sensed, -1], mean, cov, previous)
        except Exception as exc:  # noqa: BLE001 - the steps so far are kept, the error recorded
            episode.error, cause = f"step {step}: {type(exc).__name__}: {exc}", "error"
            break
        plans.append(plan)
        episode.trace.append(step_row(step, state, plan, len(sensed), goal))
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
        history["goal_distance"].append(float(np.linalg.norm(new_state[:2] - goal)))
        history["heading"].append(float(new_state[2]))
        history["feasible"].append(plan.feasible)
        state, previous = new_state, plan.controls
        if nearest < planner_cfg.collision_radius:
            outcome, cause = "collision", ""
            break
        if segment_point_distance(path[-2], path[-1], goal) < sim_cfg.goal_tolerance:
            outcome, cause = "success", ""
            break
        if frozen(sim_cfg.freeze, history, window, sim_cfg):
            episode.frozen, cause = True, "frozen"
            break
    episode.timeout_cause = cause
    trace = np.asarray(path)
    minima = np.asarray(step_min, dtype=np.float64)
    intruding = minima < sim_cfg.intrusion_radius  # NaN compares False
    episode.outcome, episode.path, episode.steps = outcome, trace, len(plans)
    episode.nav_time_s = len(plans) * planner_cfg.dt
    episode.path_length_m = float(np.linalg.norm(np.diff(trace, axis=0), axis=1).sum())
    episode.goal_distance_m = float(np.linalg.norm(trace[-1] - goal))
    episode.region_coverage, episode.region_checks = online.coverage, online.checks
    episode.region_skipped = online.skipped
    if record_checks:
        episode.checks = online.kept()
    if online.alphas:
        episode.aci_alpha_final = float(online.alphas[-1])
        episode.aci_alpha_mean = float(np.mean(online.alphas))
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
