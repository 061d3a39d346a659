"""A predictor (a checkpoint, or constant velocity) planned in closed loop over a dataset's test
part, tracked: :func:`plan` (``python -m calibration.plan``), :func:`plan_checkpoint` (a study
cell), :func:`plan_ensemble` (a cell's seeds as one ensemble), :func:`plan_own_scene` (one
user-supplied tracks file)."""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

from omegaconf import DictConfig, OmegaConf

from calibration.core.tracking import joined_side_run, log_to_run, new_run, prepare_tracking_uri
from calibration.planning.aci import SCALE_MAX
from calibration.planning.config import freeze_label, from_node, metric_prefix
from calibration.planning.memory import PER_HORIZON


def scenario_cut(split: str, cut: float | None) -> float | None:
    """The temporal cut whose later frames are the test part of ``split`` (``None``: whole
    files, as under leave-one-out)."""
    return None if split == "leave_one_out" else float(cut)


def predictor_spec(predictor: str, ckpt: str | None, params: dict, split) -> tuple:
    """``(picklable predictor recipe, test cut)``: a checkpoint, planned after the cut of its
    own training split, or the constant-velocity baseline under the config's ``split``."""
    from calibration.planning.predictors import PredictorSpec

    if ckpt:
        from calibration.forecasting.forecaster import load_forecaster

        data = load_forecaster(ckpt).hparams.meta["data"]  # refuses a non-predictor checkpoint
        if data.get("unit", "frames") != "frames":
            raise ValueError(
                f"{ckpt} was trained under split.unit={data['unit']}, whose test part is not "
                "the frames after the cut the planner's scenarios start from; plan a "
                "split.unit=frames checkpoint."
            )
        cut = scenario_cut(data["split"], data.get("cut"))
        return PredictorSpec(kind="checkpoint", checkpoint=str(ckpt)), cut
    if predictor != "constant_velocity":
        raise ValueError(
            f"unknown predictor {predictor!r}; pass ckpt=<checkpoint> or "
            "predictor=constant_velocity."
        )
    spec = PredictorSpec(kind="constant_velocity", params=params)
    return spec, scenario_cut(split.name, split.get("cut"))


def plan_dataset(
    spec,
    dataset: str,
    cut: float | None,
    planning: DictConfig,
    protocol: str | None,
    data_dir: str,
    out_dir: Path,
    max_scenarios: int | None,
) -> dict[str, float]:
    """Episodes of ``dataset`` under ``protocol`` (default: the config's) → ``episodes.csv``,
    figures, ``planning.json`` in ``out_dir``; returns the ``<prefix>/*`` summary."""
    from calibration.planning import rollout_stem
    from calibration.planning.memory import prepare_memory
    from calibration.planning.metrics import summarise
    from calibration.planning.plots import plot_rollout
    from calibration.planning.runner import configured_scenarios, run_scenarios
    from calibration.planning.scenarios import start_goal
    from calibration.planning.simulator import ARTEFACT_COLUMNS, Episode

    planner_cfg, sim_cfg = from_node(planning, protocol)
    scenarios = configured_scenarios(dataset, data_dir, cut, planner_cfg, sim_cfg)
    scenarios = scenarios[:max_scenarios]
    drawn = {
        (scenarios[i].name, pair)
        for i in planning.figures.scenarios
        if i < len(scenarios)
        for pair in planning.figures.pairs
    }
    record_steps = bool(planning.get("record_steps", False))
    record_checks = bool(planning.get("record_checks", False))
    memory = prepare_memory(dataset, data_dir, cut, spec, planner_cfg, sim_cfg, scenarios)
    episodes = run_scenarios(
        scenarios,
        spec,
        planner_cfg,
        sim_cfg,
        planning.workers,
        keep_artefacts=drawn,
        record_steps=record_steps,
        memory=memory,
        record_checks=record_checks,
    )
    out_dir.mkdir(parents=True, exist_ok=True)
    if record_steps:
        write_table(step_table(episodes, dataset), out_dir / "steps.csv")
    if record_checks:
        write_table(check_table(episodes, dataset), out_dir / "checks.csv")
    by_name = {scenario.name: scenario for scenario in scenarios}
    fields = [f.name for f in dataclasses.fields(Episode)]
    for row in episodes.to_dict("records"):
        if (row["scenario"], row["pair"]) in drawn:
            scenario = by_name[row["scenario"]]
            episode = Episode(**{k: row[k] for k in fields if k in row})
            start, goal = start_goal(scenario.rect, episode.pair)
            stem = rollout_stem(scenario.name, episode.pair)
            plot_rollout(scenario, episode, start, goal, out_dir / stem)
    episodes = episodes.drop(columns=[c for c in ARTEFACT_COLUMNS if c in episodes])
    episodes.insert(0, "dataset", dataset)
    write_episodes(episodes, out_dir)
    summary = summarise(episodes, metric_prefix(sim_cfg.protocol))
    resolved = OmegaConf.to_container(planning, resolve=True)
    resolved["sim"]["protocol"], resolved["scenario_cut"] = sim_cfg.protocol, cut
    (out_dir / "planning.json").write_text(json.dumps(resolved, indent=2) + "\n")
    return summary


def write_episodes(episodes, out_dir: Path) -> Path:
    """``episodes.csv`` (one row per episode; ``steps`` and ``nav_time_s`` both), atomically."""
    return write_table(episodes, out_dir / "episodes.csv")


def write_table(table, path: Path) -> Path:
    """``table`` as the CSV ``path``, atomically (a crash leaves the old file or the new)."""
    tmp = path.with_name(path.name + ".tmp")
    table.to_csv(tmp, index=False)
    return tmp.replace(path)


def step_table(episodes, dataset: str):
    """``steps.csv`` of ``planning.record_steps``: one row per control step of every episode
    (``dataset, scenario, pair``, then :func:`calibration.planning.simulator.step_row`)."""
    import pandas as pd

    rows = [
        {"dataset": dataset, "scenario": e.scenario, "pair": e.pair} | step
        for e in episodes.itertuples()
        for step in e.trace
    ]
    return pd.DataFrame(rows)


def check_table(episodes, dataset: str):
    """``checks.csv`` of ``planning.record_checks``: one row per check of a planned region in
    every episode (``dataset, scenario, pair``, then ``simulator.CHECK_COLUMNS``)."""
    import pandas as pd

    from calibration.planning.simulator import CHECK_COLUMNS

    integer = ["step", "tau", "pedestrian", "missed", "history", "sensed"]
    tables = [
        pd.DataFrame(e.checks, columns=list(CHECK_COLUMNS))
        .astype({c: "int64" for c in integer})
        .assign(dataset=dataset, scenario=e.scenario, pair=e.pair)
        for e in episodes.itertuples()
    ]
    columns = ["dataset", "scenario", "pair", *CHECK_COLUMNS]
    return (
        pd.concat(tables, ignore_index=True)[columns] if tables else pd.DataFrame(columns=columns)
    )


def record(summary: dict[str, float], out_dir: Path, tracking_uri: str, run_id: str) -> None:
    """Log the summary to ``run_id``, the folder's files under the protocol's prefix, then the
    tags ``<prefix>_dir``, ``<prefix>_freeze`` (the freeze rule) and ``<prefix>_protocol``
    (last: it marks the planning complete)."""
    import mlflow

    sim = json.loads((out_dir / "planning.json").read_text())["sim"]
    protocol, prefix = sim["protocol"], metric_prefix(sim["protocol"])
    log_to_run(tracking_uri, run_id, summary)
    client = mlflow.MlflowClient(tracking_uri=prepare_tracking_uri(tracking_uri))
    client.log_artifacts(run_id, str(out_dir), artifact_path=prefix)
    tags = {f"{prefix}_dir": str(out_dir.resolve()), f"{prefix}_freeze": freeze_label(sim)}
    tags[f"{prefix}_protocol"] = protocol
    log_to_run(tracking_uri, run_id, {}, tags=tags)


def online_differs(cfg: DictConfig) -> dict[str, str]:
    """``{"online": <method>[-dataset][-history][-cap<c>]}`` when the planner calibrates in
    its loop (``planning.sim.calibration``; ``-dataset``: with memory across episodes;
    ``-history``: a level per step and history; ``-cap<c>``: a per-horizon method's largest
    scale where it is not the default), else empty (the names of ``config.online_row``)."""
    method = OmegaConf.select(cfg, "planning.sim.calibration", default="none")
    memory = OmegaConf.select(cfg, "planning.sim.aci_memory", default="episode")
    history = OmegaConf.select(cfg, "planning.sim.online_by_history", default=False)
    cap = float(OmegaConf.select(cfg, "planning.sim.online_scale_max", default=SCALE_MAX))
    name = method + "-dataset" * (memory == "dataset") + "-history" * bool(history)
    name += f"-cap{cap:g}" if method in PER_HORIZON and cap != SCALE_MAX else ""
    return {} if method == "none" else {"online": name}


def recalibrated(cfg: DictConfig, spec, out_dir: Path) -> tuple:
    """``(spec, differs, out_dir)``: with ``cfg.recalibration``, the checkpoint's ``spec``
    with its recalibrated covariances; with an online calibration (``online_differs``) of a
    checkpoint, the same spec; then the side run's ``differs`` and its folder beside the
    checkpoint. Else unchanged and ``{}``."""
    from calibration.forecasting.posthoc import planning_spec, recalibration_differs
    from calibration.forecasting.scorecard import side_folder

    differs = recalibration_differs(cfg)
    if differs:
        spec = planning_spec(cfg, spec)  # refuses a predictor that is no checkpoint
    if spec.kind == "checkpoint":
        differs |= online_differs(cfg)
    if not differs:
        return spec, {}, out_dir
    folder = Path(spec.checkpoint).parent / "eval" / side_folder(differs) / out_dir.name
    return spec, differs, folder


def record_in(summary, out_dir: Path, tracking_uri: str, run_id: str, differs: dict) -> str:
    """:func:`record` into ``run_id``, or into its side run of ``differs``; returns the run."""
    if not differs:
        record(summary, out_dir, tracking_uri, run_id)
        return run_id
    with joined_side_run(tracking_uri, run_id, differs) as side:
        record(summary, out_dir, tracking_uri, side)
    return side


def plan_checkpoint(cfg: DictConfig, ckpt: str, dataset: str, protocol: str) -> dict[str, float]:
    """The study's planning stage: plan ``ckpt`` on ``dataset`` under ``protocol`` and log to
    its training run (with ``recalibration``, to that side run)."""
    spec, cut = predictor_spec("checkpoint", ckpt, {}, None)
    spec, differs, out_dir = recalibrated(cfg, spec, Path(ckpt).parent / metric_prefix(protocol))
    return plan_into_run(cfg, spec, cut, ckpt, differs, dataset, protocol, out_dir)


def plan_ensemble(
    cfg: DictConfig, ckpts: list[str], differs: dict, dataset: str, protocol: str
) -> dict[str, float]:
    """The study's ensemble row: the moment-matched ensemble of ``ckpts`` (one cell's seeds)
    planned on ``dataset`` under ``protocol``, logged to the side run ``differs`` of the
    first checkpoint's training run."""
    from calibration.forecasting.scorecard import side_folder
    from calibration.planning.predictors import PredictorSpec

    cuts = {predictor_spec("checkpoint", c, {}, None)[1] for c in ckpts}
    if len(cuts) != 1:
        raise ValueError(
            f"the ensemble's checkpoints {ckpts} were trained on different splits (test cuts "
            f"{sorted(map(str, cuts))}); an ensemble needs one cell's seeds."
        )
    spec = PredictorSpec(kind="ensemble", checkpoints=tuple(map(str, ckpts)))
    out_dir = Path(ckpts[0]).parent / "eval" / side_folder(differs) / metric_prefix(protocol)
    return plan_into_run(cfg, spec, cuts.pop(), ckpts[0], differs, dataset, protocol, out_dir)


def plan_into_run(cfg, spec, cut, ckpt: str, differs: dict, dataset: str, protocol: str, out_dir):
    """Plan ``spec`` on ``dataset`` after ``cut`` into ``out_dir`` and log it to ``ckpt``'s
    training run (its side run ``differs``, when not empty); returns the summary."""
    from calibration.forecasting.forecaster import read_tracking

    summary = plan_dataset(
        spec,
        dataset,
        cut,
        cfg.planning,
        protocol,
        str(cfg.paths.data_dir),
        out_dir,
        cfg.study.max_scenarios,
    )
    tracking = read_tracking(ckpt)
    uri = tracking.get("tracking_uri") or cfg.paths.tracking_uri
    record_in(summary, out_dir, uri, tracking["run_id"], differs)
    return summary


def plan(cfg: DictConfig) -> dict[str, float]:
    from calibration.forecasting.forecaster import read_tracking

    if cfg.scene_file:
        return plan_own_scene(cfg)
    if "data" not in cfg:
        raise ValueError("pass data=<eth|hotel|univ|zara> (the dataset whose test part to plan).")
    dataset = cfg.data.name
    params = OmegaConf.to_container(cfg.constant_velocity, resolve=True)
    spec, cut = predictor_spec(cfg.predictor, cfg.ckpt, params, cfg.split)
    if cfg.get("episode"):
        return plan_episode(cfg, spec, cut)
    name = Path(cfg.ckpt).parent.name if cfg.ckpt else cfg.predictor
    protocol = from_node(cfg.planning)[1].protocol
    default_dir = Path(cfg.paths.runs_dir) / "plan" / f"{name}-{dataset}-{protocol}"
    spec, differs, default_dir = recalibrated(cfg, spec, default_dir)
    out_dir = Path(cfg.out_dir or default_dir)
    summary = plan_dataset(
        spec, dataset, cut, cfg.planning, None, str(cfg.paths.data_dir), out_dir, cfg.max_scenarios
    )
    tracking = read_tracking(cfg.ckpt) if cfg.ckpt else {}
    if tracking.get("run_id"):
        uri = tracking.get("tracking_uri") or cfg.paths.tracking_uri
        run_id = record_in(summary, out_dir, uri, tracking["run_id"], differs)
    else:
        uri = cfg.paths.tracking_uri
        tags = {"arch": cfg.predictor, "dataset": dataset, "profile": "planning"}
        name = f"plan-{cfg.predictor}-{dataset}"
        with new_run(uri, cfg.paths.mlflow_experiment, tags, name) as run_id:
            record(summary, out_dir, uri, run_id)
    for key, value in summary.items():
        print(f"{key:>36s}  {value: .4f}")
    print(f"wrote {out_dir / 'episodes.csv'} (protocol {protocol}); logged to run {run_id}")
    return summary


def find_episode(scenarios: list, name: str) -> tuple:
    """``(scenario, pair)`` of ``episode=<scenario>:<pair>`` (e.g. ``hotel/003:bottom_top``),
    or one error naming the episodes there are."""
    from calibration.planning.scenarios import PAIRS

    scenario_name, _, pair = str(name).rpartition(":")
    found = [s for s in scenarios if s.name == scenario_name]
    if not found or pair not in PAIRS:
        names = [s.name for s in scenarios]
        shown = ", ".join(names[:3]) + (f", ... {names[-1]}" if len(names) > 3 else "")
        raise ValueError(
            f"episode={name} does not exist; episodes are <scenario>:<pair> with scenario one "
            f"of the {len(names)} {shown} and pair one of {', '.join(PAIRS)}."
        )
    return found[0], pair


def plan_episode(cfg: DictConfig, spec, cut) -> dict:
    """One episode of a dataset (``episode=<scenario>:<pair>``), every step recorded: its row
    (``episodes.csv``), its steps (``steps.csv``) and a figure (``episode.png`` / ``.pdf``):
    the robot's path, the pedestrians' tracks, the regions predicted at ``figure_step`` (default
    the last step) and where and why it ended."""
    import pandas as pd

    from calibration.planning.plots import plot_rollout
    from calibration.planning.runner import configured_scenarios, run_scenarios
    from calibration.planning.scenarios import start_goal
    from calibration.planning.simulator import ARTEFACT_COLUMNS, Episode

    planner_cfg, sim_cfg = from_node(cfg.planning)
    scenarios = configured_scenarios(cfg.data.name, cfg.paths.data_dir, cut, planner_cfg, sim_cfg)
    scenario, pair = find_episode(scenarios, cfg.episode)
    row = run_scenarios(
        [scenario],
        spec,
        planner_cfg,
        sim_cfg,
        1,
        [pair],
        progress=False,
        keep_artefacts=True,
        record_steps=True,
    ).iloc[0]
    episode = Episode(**{k: row[k] for k in Episode.__dataclass_fields__})
    stem = f"{scenario.name}:{pair}".replace("/", "-").replace(":", "_")
    out_dir = Path(cfg.out_dir or Path(cfg.paths.runs_dir) / "plan" / "episodes" / stem)
    out_dir.mkdir(parents=True, exist_ok=True)
    step = episode.steps - 1 if cfg.get("figure_step") is None else int(cfg.figure_step)
    if not 0 <= step < max(episode.steps, 1):
        raise ValueError(f"figure_step={step}: the episode ran steps 0..{episode.steps - 1}.")
    start, goal = start_goal(scenario.rect, pair)
    plot_rollout(scenario, episode, start, goal, out_dir / "episode", at_steps=[step])
    frame = pd.DataFrame([row]).drop(columns=list(ARTEFACT_COLUMNS))
    frame.insert(0, "dataset", cfg.data.name)
    write_episodes(frame, out_dir)
    write_table(step_table(pd.DataFrame([row]), cfg.data.name), out_dir / "steps.csv")
    ending = episode.outcome + (f" ({episode.timeout_cause})" if episode.timeout_cause else "")
    print(f"{scenario.name}:{pair}: {ending} after {episode.steps} steps; wrote {out_dir}")
    return json_safe({k: row[k] for k in frame.columns if k in row})


def plan_own_scene(cfg: DictConfig) -> dict:
    """One episode in a user's tracks file from ``start`` to ``goal``: ``episodes.csv`` (the
    dataset mode's columns), ``episode.json`` and the rollout figure in ``out_dir``."""
    import pandas as pd

    from calibration.planning.plots import plot_rollout
    from calibration.planning.runner import plan_scene_file
    from calibration.planning.simulator import ARTEFACT_COLUMNS

    if cfg.start is None or cfg.goal is None:
        raise ValueError("scene_file= needs start=[x,y] and goal=[x,y].")
    params = OmegaConf.to_container(cfg.constant_velocity, resolve=True)
    predictor = predictor_spec(cfg.predictor, cfg.ckpt, params, cfg.split)[0]()
    planner_cfg, sim_cfg = from_node(cfg.planning)
    start, goal = point("start", cfg.start), point("goal", cfg.goal)
    scenario, episode, notes = plan_scene_file(
        cfg.scene_file, start, goal, predictor, planner_cfg, sim_cfg
    )
    for note in notes:
        print(note)
    out_dir = Path(cfg.out_dir or Path(cfg.paths.runs_dir) / "plan" / Path(cfg.scene_file).stem)
    out_dir.mkdir(parents=True, exist_ok=True)
    plot_rollout(scenario, episode, start, goal, out_dir / "rollout")
    row = {"dataset": scenario.name} | {
        k: v for k, v in episode.record().items() if k not in ARTEFACT_COLUMNS
    }
    write_episodes(pd.DataFrame([row]), out_dir)
    text = json.dumps(json_safe(row), indent=2, default=str, allow_nan=False)
    (out_dir / "episode.json").write_text(text + "\n")
    print(text)
    return row


def point(key: str, value):
    """``start=[x,y]`` / ``goal=[x,y]`` as two finite numbers (metres), or one clear error."""
    import numpy as np

    try:
        xy = np.asarray(list(value), dtype=float) if not isinstance(value, str) else None
    except (TypeError, ValueError):
        xy = None
    if xy is None or xy.shape != (2,) or not np.isfinite(xy).all():
        raise ValueError(f"{key}={value} must be two numbers in metres, e.g. {key}=[3.5,-1.0].")
    return xy


def json_safe(row: dict) -> dict:
    """``row`` with NaN (an undefined statistic) as null: JSON has no NaN."""
    return {k: None if isinstance(v, float) and math.isnan(v) else v for k, v in row.items()}
