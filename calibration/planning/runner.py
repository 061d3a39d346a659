"""Run the planner over every scenario × start–goal pair of a dataset, in parallel.

Each worker process builds its own predictor (from a picklable factory, e.g.
:class:`~calibration.planning.predictors.PredictorSpec`; its answers are remembered, as the
pairs of a scenario ask the same) and its own MPCs. A predictor that
fails ends its episode as ``predictor_failure``; any other exception is recorded (outcome
``timeout``, the message in ``error``, counted in ``plan/errors``); neither stops the run.
"""

from __future__ import annotations

import multiprocessing
import os
import traceback
from collections.abc import Callable, Collection, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path

import numpy as np
import pandas as pd
from rich.progress import Progress

from calibration.data.tracks import read_tracks
from calibration.planning.config import PlannerConfig, SimConfig
from calibration.planning.memory import Memory, prepare_memory
from calibration.planning.predictors import MemoPredictor, Predictor
from calibration.planning.scenarios import (
    PAIRS,
    Scenario,
    build_scenario,
    dataset_scenarios,
    start_goal,
)
from calibration.planning.simulator import ARTEFACT_COLUMNS, Episode, simulate

PredictorFactory = Callable[[], Predictor]
_WORKER: dict = {}


def _init_worker(
    factory: PredictorFactory,
    planner_cfg: PlannerConfig,
    sim_cfg: SimConfig,
    memory: Memory | None = None,
) -> None:
    """Per-process state: the predictor (built once here), the configs and the online
    calibrator's memory. A factory that fails is remembered, so that every episode reports its
    message (not a broken pool)."""
    _WORKER.update(planner_cfg=planner_cfg, sim_cfg=sim_cfg, memory=memory)
    try:
        _WORKER["predictor"] = MemoPredictor(factory())
    except Exception as exc:  # noqa: BLE001 - reported per episode
        _WORKER["predictor"] = exc


def _run_episode(
    scenario: Scenario, pair: str, keep_artefacts: bool, steps: bool, checks: bool = False
) -> dict:
    """One episode as a row; an exception becomes a ``timeout`` row with its message."""
    try:
        if isinstance(_WORKER["predictor"], Exception):
            raise _WORKER["predictor"]
        start, goal = start_goal(scenario.rect, pair)
        memory = _WORKER["memory"]
        episode = simulate(
            scenario,
            start,
            goal,
            _WORKER["predictor"],
            _WORKER["planner_cfg"],
            _WORKER["sim_cfg"],
            pair,
            replay=memory.replay(scenario) if memory else None,
            record_checks=checks,
        )
    except Exception as exc:  # noqa: BLE001 - one bad episode must not stop a dataset run
        episode = Episode(scenario.name, pair, _WORKER["sim_cfg"].protocol, error=_describe(exc))
        episode.timeout_cause = "error"
    return _row(episode, keep_artefacts, steps, checks)


def _row(episode: Episode, keep_artefacts: bool, steps: bool = False, checks: bool = False) -> dict:
    """``Episode.record()``, without the arrays unless ``keep_artefacts``, without the
    per-step ``trace`` unless ``steps`` and without the per-check rows unless ``checks``."""
    row = episode.record()
    for column in ARTEFACT_COLUMNS:
        if not {"trace": steps, "checks": checks}.get(column, keep_artefacts):
            del row[column]
    return row


def _describe(exc: BaseException) -> str:
    """``Type: message`` plus the innermost frame, for the ``error`` column."""
    frame = traceback.extract_tb(exc.__traceback__)[-1:] if exc.__traceback__ else []
    where = f" at {frame[0].filename}:{frame[0].lineno}" if frame else ""
    return f"{type(exc).__name__}: {exc}{where}"


def run_scenarios(
    scenarios: Sequence[Scenario],
    predictor_factory: PredictorFactory,
    planner_cfg: PlannerConfig | None = None,
    sim_cfg: SimConfig | None = None,
    workers: int | None = None,
    pairs: Sequence[str] = PAIRS,
    progress: bool = True,
    keep_artefacts: bool | Collection[tuple[str, str]] = False,
    record_steps: bool = False,
    memory: Memory | None = None,
    record_checks: bool = False,
) -> pd.DataFrame:
    """Episodes ``[len(scenarios) × len(pairs)]`` rows, in scenario then pair order.

    ``workers``: processes (default all cores); 1 runs in this process. ``keep_artefacts``
    keeps the ``path`` and ``predictions`` columns (arrays, for plots): of every episode
    (``True``) or of the (scenario name, pair) episodes listed (NaN in the other rows);
    ``record_steps`` keeps every episode's ``trace`` (one dict per control step),
    ``record_checks`` its ``checks`` (one row per check of a planned region).
    Episodes that raise become rows with an ``error``; a run in which every episode failed
    raises RuntimeError. ``memory``: the online calibrator's levels carried over the dataset
    (``memory.prepare_memory``; ``None``: each episode starts its own).
    With ``workers > 1`` the caller's main module must be import-safe (``if __name__ ==
    "__main__":``), since workers are spawned.
    """
    planner_cfg, sim_cfg = planner_cfg or PlannerConfig(), sim_cfg or SimConfig()

    def keep(scenario: Scenario, pair: str) -> bool:
        if isinstance(keep_artefacts, bool):
            return keep_artefacts
        return (scenario.name, pair) in keep_artefacts

    tasks = [
        (scenario, pair, keep(scenario, pair), record_steps, record_checks)
        for scenario in scenarios
        for pair in pairs
    ]
    workers = max(1, min(workers or os.cpu_count() or 1, len(tasks) or 1))
    rows: list[dict | None] = [None] * len(tasks)
    with Progress(disable=not progress, transient=True) as bar:
        task_bar = bar.add_task("planning episodes", total=len(tasks))
        if workers == 1:
            _init_worker(predictor_factory, planner_cfg, sim_cfg, memory)
            for i, task in enumerate(tasks):
                rows[i] = _run_episode(*task)
                bar.advance(task_bar)
        else:
            context = multiprocessing.get_context("spawn")  # safe beside torch / MLflow threads
            with ProcessPoolExecutor(
                workers, context, _init_worker, (predictor_factory, planner_cfg, sim_cfg, memory)
            ) as pool:
                futures = {pool.submit(_run_episode, *task): i for i, task in enumerate(tasks)}
                for future in as_completed(futures):
                    i = futures[future]
                    try:
                        rows[i] = future.result()
                    except Exception as exc:  # noqa: BLE001 - e.g. a worker that died
                        scenario, pair, kept = tasks[i][:3]
                        episode = Episode(
                            scenario.name, pair, sim_cfg.protocol, error=_describe(exc)
                        )
                        episode.timeout_cause = "error"
                        rows[i] = _row(episode, kept, record_steps, record_checks)
                    bar.advance(task_bar)
    any_kept = any(task[2] for task in tasks)
    template = _row(Episode("", ""), any_kept, record_steps, record_checks)
    episodes = pd.DataFrame(rows, columns=list(template))
    if len(episodes) and (episodes["error"] != "").all():
        raise RuntimeError(
            f"every one of the {len(episodes)} episodes failed, so there is nothing to score; "
            f"the first error: {episodes['error'].iloc[0]}"
        )
    return episodes


def configured_scenarios(
    dataset: str,
    data_dir: str | Path,
    cut: float | None,
    planner_cfg: PlannerConfig,
    sim_cfg: SimConfig,
) -> list[Scenario]:
    """The dataset's scenarios after the temporal ``cut`` (``None``: whole files), carrying as
    much of the recording past each window as the protocol may replay."""
    length = None
    if sim_cfg.past_window:
        length = 1 + sim_cfg.time_steps(planner_cfg.dt)
    return dataset_scenarios(
        dataset, data_dir, sim_cfg.window_frames, sim_cfg.window_stride, cut, length
    )


def run_dataset(
    dataset: str,
    data_dir: str | Path,
    cut: float | None,
    predictor_factory: PredictorFactory,
    planner_cfg: PlannerConfig | None = None,
    sim_cfg: SimConfig | None = None,
    workers: int | None = None,
    max_scenarios: int | None = None,
    progress: bool = True,
    keep_artefacts: bool = False,
) -> pd.DataFrame:
    """Plan every scenario (window) × pair of ``dataset``; ``max_scenarios`` keeps the first few.

    ``cut``: the temporal cut of the predictor's training split (``None`` under leave-one-out).
    One row per episode (columns of :class:`Episode`, plus ``dataset`` first).
    """
    planner_cfg, sim_cfg = planner_cfg or PlannerConfig(), sim_cfg or SimConfig()
    scenarios = configured_scenarios(dataset, data_dir, cut, planner_cfg, sim_cfg)
    if max_scenarios is not None:
        scenarios = scenarios[:max_scenarios]
    memory = prepare_memory(
        dataset, data_dir, cut, predictor_factory, planner_cfg, sim_cfg, scenarios
    )
    episodes = run_scenarios(
        scenarios,
        predictor_factory,
        planner_cfg,
        sim_cfg,
        workers,
        progress=progress,
        keep_artefacts=keep_artefacts,
        memory=memory,
    )
    episodes.insert(0, "dataset", dataset)
    return episodes


def own_scene(path: str | Path) -> Scenario:
    """A user's four-column tracks file as one scenario, its first frame to its last.

    Parse errors come from ``read_tracks`` (``DataFileError``); a file of one frame raises
    ``ValueError``.
    """
    tracks = read_tracks(path)
    frames = len(np.unique(tracks[:, 0]))
    if frames < 2:
        raise ValueError(
            f"scene_file={path} holds {frames} frame; the planner replays pedestrians over "
            "time, so give it at least two frames (one line per pedestrian and frame)."
        )
    return build_scenario(tracks, 0, frames, Path(path).stem)


def check_own_scene(
    scenario: Scenario,
    start: np.ndarray,
    goal: np.ndarray,
    planner_cfg: PlannerConfig,
    sim_cfg: SimConfig,
) -> list[str]:
    """Refuse a start–goal pair that cannot make an episode (``ValueError``); return notes.

    Refused: a point that is not two finite numbers, start within ``goal_tolerance`` of the
    goal, a start inside a pedestrian at the first frame. Noted: a start or goal more than
    ``scene_margin`` outside the pedestrians' rectangle (allowed: the robot may come from
    afar, but then meets nobody for a while).
    """
    notes = []
    lo, hi = scenario.rect[:2], scenario.rect[2:]
    for name, point in (("start", start), ("goal", goal)):
        if point.shape != (2,) or not np.all(np.isfinite(point)):
            raise ValueError(f"{name}={list(point.ravel())} must be two finite numbers [x, y].")
        outside = float(np.linalg.norm(np.maximum(lo - point, 0) + np.maximum(point - hi, 0)))
        if outside > sim_cfg.scene_margin:
            notes.append(
                f"note: {name}={point.tolist()} lies {outside:.1f} m outside the pedestrians' "
                f"rectangle x in [{lo[0]:.2f}, {hi[0]:.2f}], y in [{lo[1]:.2f}, {hi[1]:.2f}]."
            )
    gap = float(np.linalg.norm(goal - start))
    if gap < sim_cfg.goal_tolerance:
        raise ValueError(
            f"start and goal are {gap:.2f} m apart, within the goal tolerance "
            f"{sim_cfg.goal_tolerance} m, so there is nothing to plan; pick a goal farther away."
        )
    first = np.linalg.norm(scenario.at(0) - start, axis=1)
    if np.any(first < planner_cfg.collision_radius):
        p = int(np.nanargmin(first))
        raise ValueError(
            f"start={start.tolist()} lies {first[p]:.2f} m from pedestrian "
            f"{scenario.ped_ids[p]:g} at the file's first frame, inside the collision radius "
            f"{planner_cfg.collision_radius} m; move the start away from it."
        )
    return notes


def plan_scene_file(
    path: str | Path,
    start: Sequence[float],
    goal: Sequence[float],
    predictor: Predictor,
    planner_cfg: PlannerConfig | None = None,
    sim_cfg: SimConfig | None = None,
) -> tuple[Scenario, Episode, list[str]]:
    """One episode through a user's tracks file: ``(scenario, episode, console notes)``.

    Errors (``ValueError`` / ``DataFileError``) as in :func:`own_scene` and
    :func:`check_own_scene`. The whole file is the window, under either protocol.
    """
    planner_cfg, sim_cfg = planner_cfg or PlannerConfig(), sim_cfg or SimConfig()
    scenario = own_scene(path)
    start, goal = np.asarray(start, np.float64), np.asarray(goal, np.float64)
    notes = check_own_scene(scenario, start, goal, planner_cfg, sim_cfg)
    return scenario, simulate(scenario, start, goal, predictor, planner_cfg, sim_cfg), notes
