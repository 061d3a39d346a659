"""Online calibration with memory across episodes (``planning.sim.aci_memory=dataset``).

The predictor sees the recording only, never the robot, so the stream of (prediction,
observation) pairs an online calibrator learns from is a property of the dataset's frames, not
of the robot's path: every pedestrian present at a frame is predicted and later checked,
whatever the robot does. A robot that stays deployed over a dataset therefore has, at each
frame, one calibrator state, computed here as one pass over the dataset's frames in time order
(:func:`stream_pass`): at frame f it observes frame f (the checks of the predictions made at
f − τ), takes the level it plans with at f, then predicts everybody present at f.

**Order rule.** Episodes (windows every ``window_stride`` frames, ``window_frames`` long, and
under ``paper`` replayed past their window) overlap in time. They do not feed each other: an
episode at frame f plans with the deployed calibrator's level at f (:meth:`Memory.replay`),
which has read the frames ≤ f of the dataset and nothing later, whichever episode is at f.
So episodes stay independent and run in parallel, and overlapping ones plan with the same
level at the same frame. Scene files of one dataset follow each other in ``scenes_of`` order
(the level at the end of one file starts the next; predictions still pending at a file's end
are dropped). Each episode still counts its own checks for ``region_coverage``.

**Warm start.** The pass starts at the split-conformal scales of the dataset's validation part
(the last ``val_share`` of each file's frames before the test cut, pooled over the files, as
``posthoc.ConformalRecalibrator`` fits them; the same predictor and observation rule as the
loop). A step with too few validation scores for the conformal rank, and every step under
leave-one-out (no temporal validation part here), starts at scale 1.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from calibration.data.datasets import scene_file, scenes_of
from calibration.data.splits import temporal_parts
from calibration.data.tracks import read_tracks
from calibration.forecasting.posthoc import SCALE_BOUND, conformal_rank
from calibration.planning.aci import OnlineCalibrator, online_calibrator
from calibration.planning.config import PlannerConfig, SimConfig
from calibration.planning.predictors import Predictor
from calibration.planning.scenarios import Scenario, build_scenario
from calibration.planning.simulator import PredictorFailure, padded_flags, scene_predictions

#: calibrations whose level has one entry per predicted step (they need the model's horizon)
PER_HORIZON = ("aci_horizon", "quantile")


@dataclass(frozen=True)
class Memory:
    """The deployed calibrator's levels over a dataset: per scene file, its window frame
    numbers ``frames[scene] [F]`` and the level planned with at each ``levels[scene] [F, L]``;
    ``start_scales [H]``: the warm start."""

    frames: dict[str, np.ndarray]
    levels: dict[str, np.ndarray]
    start_scales: np.ndarray

    def replay(self, scenario: Scenario) -> np.ndarray:
        """The levels ``[steps + 1, L]`` of ``scenario``'s window frames (from its first)."""
        scene = scenario.name.rsplit("/", 1)[0]
        frames, wanted = self.frames[scene], scenario.frames[scenario.history :]
        at = np.searchsorted(frames, wanted)
        if at.max(initial=0) >= len(frames) or np.any(
            frames[np.minimum(at, len(frames) - 1)] != wanted
        ):
            raise ValueError(f"scenario {scenario.name} has frames outside the dataset's pass.")
        return self.levels[scene][at]


def check_horizon(predictor: Predictor, scenario: Scenario, planner_cfg: PlannerConfig, sim_cfg):
    """Refuse a predictor whose step count is not ``planning.planner.horizon`` (one line)."""
    for step in range(len(scenario.frames) - scenario.history):
        index, obs = scenario.observation(step, sim_cfg.obs_len, sim_cfg.short_history)
        if len(index):
            steps = np.shape(predictor.predict(obs)[0])[1]
            if steps != planner_cfg.horizon:
                raise ValueError(
                    f"planning.planner.horizon={planner_cfg.horizon} but the predictor forecasts "
                    f"{steps} steps; planning.sim.calibration={sim_cfg.calibration} keeps one "
                    f"level per predicted step: set planning.planner.horizon={steps}."
                )
            return


def stream_pass(
    scenario: Scenario, predictor: Predictor, calibrator: OnlineCalibrator, sim_cfg: SimConfig
) -> np.ndarray:
    """Run ``calibrator`` over every window frame of ``scenario`` in time order; returns the
    level ``[F, L]`` it plans with at each (read after observing that frame, never later
    ones). A frame whose prediction fails is left unpredicted."""
    levels = []
    for step in range(len(scenario.frames) - scenario.history):
        calibrator.observe(step, scenario.at(step))
        levels.append(calibrator.level.copy())
        try:
            index, _, mean, cov = scene_predictions(
                predictor, scenario, step, sim_cfg, calibrator.horizon
            )
        except PredictorFailure:
            continue
        padded = padded_flags(calibrator, scenario, step, index, sim_cfg.obs_len)
        calibrator.planned(step, index, mean, cov, padded=padded)
    return np.asarray(levels).reshape(len(levels), -1)


def stream_scores(scenario: Scenario, predictor: Predictor, sim_cfg: SimConfig, horizon: int):
    """Squared Mahalanobis distances of the observed positions under the raw predictions made
    at each frame of ``scenario``, per predicted step: a list of ``horizon`` arrays."""
    scores = [[] for _ in range(horizon)]
    frames = len(scenario.frames) - scenario.history
    for step in range(frames):
        try:
            index, _, mean, cov = scene_predictions(predictor, scenario, step, sim_cfg, horizon)
        except PredictorFailure:
            continue
        for tau in range(min(horizon, frames - 1 - step)):
            error = scenario.at(step + tau + 1)[index] - mean[:, tau]  # [N, 2]
            seen = ~np.isnan(error[:, 0])
            solved = np.linalg.solve(cov[seen, tau], error[seen][..., None])[..., 0]
            scores[tau].append(np.einsum("ni,ni->n", error[seen], solved))
    return [np.concatenate(s) if s else np.zeros(0) for s in scores]


def conformal_scales(scores: list[np.ndarray], p_col: float) -> np.ndarray:
    """Split conformal's covariance scale per step (``posthoc.ConformalRecalibrator``) from
    ``scores [H][n_τ]``; 1 where a step has fewer than the rank needs."""
    scales = np.ones(len(scores))
    for tau, d2 in enumerate(scores):
        if len(d2) >= math.ceil(1 / p_col - 1e-12):
            q = np.sort(d2)[conformal_rank(len(d2), p_col) - 1]
            scales[tau] = np.clip(q / (-2 * math.log(p_col)), 1 / SCALE_BOUND, SCALE_BOUND)
    return scales


def dataset_memory(
    dataset: str,
    data_dir: str | Path,
    cut: float | None,
    predictor: Predictor,
    planner_cfg: PlannerConfig,
    sim_cfg: SimConfig,
    val_share: float = 0.1,
) -> Memory:
    """One deployed calibrator's pass over the test parts of ``dataset``'s scene files (after
    ``cut``; whole files under ``None``), warm-started from their validation parts."""
    tracks = {scene: read_tracks(scene_file(data_dir, scene)) for scene in scenes_of(dataset)}
    H = planner_cfg.horizon
    tests, vals = {}, []
    for scene, rows in tracks.items():
        frames = np.unique(rows[:, 0])
        first = 0
        if cut is not None:
            parts = temporal_parts(rows, cut, val_share)
            first = int(np.searchsorted(frames, parts["test"][0, 0]))
            if len(np.unique(parts["val"][:, 0])) >= 2:
                start = int(np.searchsorted(frames, parts["val"][0, 0]))
                vals.append(build_scenario(rows, start, first - start, scene))
        tests[scene] = build_scenario(rows, first, len(frames) - first, scene)
    check_horizon(predictor, next(iter(tests.values())), planner_cfg, sim_cfg)
    scores = [stream_scores(v, predictor, sim_cfg, H) for v in vals if len(v.frames) > 1]
    pooled = [np.concatenate([s[tau] for s in scores] or [np.zeros(0)]) for tau in range(H)]
    start_scales = conformal_scales(pooled, planner_cfg.p_col)
    calibrator = online_calibrator(planner_cfg, sim_cfg)
    calibrator.start_from(start_scales)
    levels = {}
    for scene, scenario in tests.items():
        calibrator.drop_pending()
        levels[scene] = stream_pass(scenario, predictor, calibrator, sim_cfg)
    frames = {scene: s.frames[s.history :] for scene, s in tests.items()}
    return Memory(frames, levels, start_scales)


def prepare_memory(
    dataset: str,
    data_dir: str | Path,
    cut: float | None,
    predictor_factory,
    planner_cfg: PlannerConfig,
    sim_cfg: SimConfig,
    scenarios: list[Scenario],
) -> Memory | None:
    """Before any episode: the :class:`Memory` of ``aci_memory=dataset`` (else ``None``), and
    for the per-horizon calibrations the horizon check (:func:`check_horizon`)."""
    if sim_cfg.calibration == "none" or not scenarios:
        return None
    if sim_cfg.aci_memory == "episode" and sim_cfg.calibration not in PER_HORIZON:
        return None
    predictor = predictor_factory()
    if sim_cfg.aci_memory == "episode":
        check_horizon(predictor, scenarios[0], planner_cfg, sim_cfg)
        return None
    return dataset_memory(dataset, data_dir, cut, predictor, planner_cfg, sim_cfg)
