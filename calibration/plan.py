"""Plan with the uncertainty-aware MPC in closed loop.

``python -m calibration.plan ckpt=<path> data=zara`` (or ``predictor=constant_velocity``)
runs every scenario × start–goal pair of the dataset's test part over the CPU cores, logs
``plan/*`` to the checkpoint's MLflow run (or a new run), writes ``episodes.csv`` and rollout
figures into ``out_dir``. ``scene_file=<tracks.txt> start=[x,y] goal=[x,y]`` plans one
episode in a user's own scene. ``recalibration=<method>`` plans a checkpoint with its post-hoc
recalibrated covariances (:mod:`calibration.recalibrate`), logged to the recalibrated run.
"""

from __future__ import annotations

import json
from pathlib import Path

import hydra
from omegaconf import DictConfig, OmegaConf

from calibration.config import user_errors_exit
from calibration.tracking import git_commit, log_to_run, prepare_tracking_uri


def _configs(planning: DictConfig):
    from calibration.planning.mpc import PlannerConfig
    from calibration.planning.simulator import SimConfig

    return (
        PlannerConfig.from_dict(OmegaConf.to_container(planning.planner, resolve=True)),
        SimConfig.from_dict(OmegaConf.to_container(planning.sim, resolve=True)),
    )


def predictor_spec(predictor: str, ckpt: str | None, params: dict):
    """The picklable predictor recipe: a checkpoint, or the constant-velocity baseline."""
    from calibration.planning.predictors import PredictorSpec

    if ckpt:
        from calibration.forecaster import load_forecaster

        load_forecaster(ckpt)  # refuse a non-predictor checkpoint before spawning workers
        return PredictorSpec(kind="checkpoint", checkpoint=str(ckpt))
    if predictor != "constant_velocity":
        raise ValueError(
            f"unknown predictor {predictor!r}; pass ckpt=<checkpoint> or "
            "predictor=constant_velocity."
        )
    return PredictorSpec(kind="constant_velocity", params=params)


def plan_dataset(
    spec,
    dataset: str,
    planning: DictConfig,
    data_dir: str,
    out_dir: Path,
    max_scenarios: int | None,
    workers: int | None,
) -> dict[str, float]:
    """Episodes of ``dataset`` → ``episodes.csv``, figures and the ``plan/*`` summary."""
    from calibration.planning import rollout_stem
    from calibration.planning.metrics import summarise
    from calibration.planning.plots import plot_rollout
    from calibration.planning.runner import configured_scenarios, run_dataset
    from calibration.planning.scenarios import start_goal
    from calibration.planning.simulator import simulate

    planner_cfg, sim_cfg = _configs(planning)
    episodes = run_dataset(dataset, data_dir, spec, planner_cfg, sim_cfg, workers, max_scenarios)
    out_dir.mkdir(parents=True, exist_ok=True)
    tmp = out_dir / "episodes.csv.tmp"
    episodes.to_csv(tmp, index=False)
    tmp.replace(out_dir / "episodes.csv")
    summary = summarise(episodes)
    scenarios = configured_scenarios(dataset, data_dir, sim_cfg)
    predictor = spec()
    for index in planning.figures.scenarios:
        if index >= len(scenarios):
            continue
        scenario = scenarios[index]
        for pair in planning.figures.pairs:
            start, goal = start_goal(scenario.rect, pair)
            episode = simulate(scenario, start, goal, predictor, planner_cfg, sim_cfg, pair)
            plot_rollout(
                scenario, episode, start, goal, out_dir / rollout_stem(scenario.name, pair)
            )
    (out_dir / "planning.json").write_text(
        json.dumps(OmegaConf.to_container(planning, resolve=True), indent=2) + "\n"
    )
    return summary


def record(summary: dict[str, float], out_dir: Path, tracking_uri: str, run_id: str) -> None:
    """Log the summary, the episodes and the figures to ``run_id``."""
    artifacts = sorted(out_dir.glob("*.png")) + [
        out_dir / "episodes.csv",
        out_dir / "planning.json",
    ]
    log_to_run(tracking_uri, run_id, summary, artifacts, tags={"plan_dir": str(out_dir.resolve())})


def plan_checkpoint(cfg: DictConfig, ckpt: str, dataset: str) -> dict[str, float]:
    """The study's planning stage: plan ``ckpt`` on ``dataset`` and log to its training run
    (with ``cfg.recalibration``, to its recalibrated run)."""
    from calibration.forecaster import read_tracking

    out_dir = Path(ckpt).parent / "plan"
    spec, tracking = predictor_spec("checkpoint", ckpt, {}), read_tracking(ckpt)
    if cfg.get("recalibration"):
        from calibration.recalibrate import prepare_planning

        spec, tracking, out_dir = prepare_planning(cfg, spec, tracking, out_dir)
    summary = plan_dataset(
        spec,
        dataset,
        cfg.planning,
        str(cfg.paths.data_dir),
        out_dir,
        cfg.study.max_scenarios,
        cfg.planning.workers,
    )
    record(
        summary, out_dir, tracking.get("tracking_uri") or cfg.paths.tracking_uri, tracking["run_id"]
    )
    return summary


def new_run(cfg: DictConfig, tags: dict[str, str]) -> tuple[str, str]:
    """A fresh MLflow run for planning without a training run; returns (uri, run id)."""
    import mlflow

    uri = prepare_tracking_uri(cfg.paths.tracking_uri)
    client = mlflow.MlflowClient(tracking_uri=uri)
    exp = client.get_experiment_by_name(cfg.paths.mlflow_experiment)
    exp_id = exp.experiment_id if exp else client.create_experiment(cfg.paths.mlflow_experiment)
    run = client.create_run(
        exp_id,
        tags=tags | {"git_commit": git_commit()},
        run_name=f"plan-{tags['arch']}-{tags['dataset']}",
    )
    client.set_terminated(run.info.run_id)
    return uri, run.info.run_id


def plan(cfg: DictConfig) -> dict[str, float]:
    from calibration.forecaster import read_tracking

    if cfg.scene_file:
        return plan_own_scene(cfg)
    if "data" not in cfg:
        raise ValueError("pass data=<eth|hotel|univ|zara> (the dataset whose test part to plan).")
    dataset = cfg.data.name
    params = OmegaConf.to_container(cfg.constant_velocity, resolve=True)
    spec = predictor_spec(cfg.predictor, cfg.ckpt, params)
    name = Path(cfg.ckpt).parent.name if cfg.ckpt else cfg.predictor
    out_dir = Path(cfg.out_dir or Path(cfg.paths.runs_dir) / "plan" / f"{name}-{dataset}")
    tracking = read_tracking(cfg.ckpt) if cfg.ckpt else {}
    if cfg.recalibration:
        from calibration.recalibrate import prepare_planning

        spec, tracking, out_dir = prepare_planning(cfg, spec, tracking, out_dir)
    summary = plan_dataset(
        spec,
        dataset,
        cfg.planning,
        str(cfg.paths.data_dir),
        out_dir,
        cfg.max_scenarios,
        cfg.planning.workers,
    )
    if tracking.get("run_id"):
        uri, run_id = tracking.get("tracking_uri") or cfg.paths.tracking_uri, tracking["run_id"]
    else:
        uri, run_id = new_run(
            cfg, {"arch": cfg.predictor, "dataset": dataset, "profile": "planning"}
        )
    record(summary, out_dir, uri, run_id)
    for key, value in summary.items():
        print(f"{key:>32s}  {value: .4f}")
    print(f"wrote {out_dir / 'episodes.csv'}; logged to run {run_id}")
    return summary


def plan_own_scene(cfg: DictConfig) -> dict:
    """One episode in a user's tracks file from ``start`` to ``goal``."""
    import numpy as np

    from calibration.data.tracks import read_tracks
    from calibration.planning.plots import plot_rollout
    from calibration.planning.runner import plan_scene_file
    from calibration.planning.scenarios import build_scenario
    from calibration.planning.simulator import ARTEFACT_COLUMNS

    if cfg.start is None or cfg.goal is None:
        raise ValueError("scene_file= needs start=[x,y] and goal=[x,y].")
    params = OmegaConf.to_container(cfg.constant_velocity, resolve=True)
    predictor = predictor_spec(cfg.predictor, cfg.ckpt, params)()
    planner_cfg, sim_cfg = _configs(cfg.planning)
    start, goal = np.asarray(list(cfg.start), float), np.asarray(list(cfg.goal), float)
    episode = plan_scene_file(cfg.scene_file, start, goal, predictor, planner_cfg, sim_cfg)
    out_dir = Path(cfg.out_dir or Path(cfg.paths.runs_dir) / "plan" / Path(cfg.scene_file).stem)
    out_dir.mkdir(parents=True, exist_ok=True)
    tracks = read_tracks(cfg.scene_file)
    scenario = build_scenario(tracks, 0, len(np.unique(tracks[:, 0])), Path(cfg.scene_file).stem)
    plot_rollout(scenario, episode, start, goal, out_dir / "rollout")
    row = {k: v for k, v in episode.record().items() if k not in ARTEFACT_COLUMNS}
    (out_dir / "episode.json").write_text(json.dumps(row, indent=2, default=str) + "\n")
    print(json.dumps(row, indent=2, default=str))
    return row


@hydra.main(config_path="../configs", config_name="plan", version_base="1.3")
def main(cfg: DictConfig) -> None:
    with user_errors_exit():
        plan(cfg)


if __name__ == "__main__":
    main()
